"""The operator handler on top of the task manager.

The runner owns the mission state; it exposes a :class:`MissionControl` (step the
machine with an event and perform the actions; report the status; drive the
base by hand) and this adapter turns operator requests into task-manager events,
and the mission's refusals (``Rejected`` actions, :class:`MissionRefused`) into
:class:`RequestRefused`; the mission's status into the protocol's.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from typing import Protocol

from pipebotd.mission.control import MissionRefused, MissionStatus
from pipebotd.mission.task_manager import (
    Action,
    Event,
    OperatorAbort,
    OperatorPause,
    OperatorResume,
    OperatorReturnHome,
    Rejected,
    Start,
)
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus, PreflightOverrideRecord
from pipebotd.operator.server import RequestRefused
from pipebotd.operator.status import mission_status
from pipebotd.preflight import Check, blocking

Preflight = Callable[[Sequence[str]], Awaitable[list[Check]]]
"""Gathers the devices' readings and evaluates them (``pipebotd.preflight.evaluate``), with
the given overrides applied."""


class MissionControl(Protocol):
    def submit(self, event: Event) -> Sequence[Action]:
        """Step the task manager with `event`, start performing the actions, return them."""
        ...

    def status(self) -> MissionStatus: ...

    def describe(self) -> str:
        """The task manager's one-line state (task_manager.describe)."""
        ...

    async def base_teleop(self, speed: float, steering_deg: float, duration_s: float) -> str:
        """Drive the base; MissionRefused if not allowed (task_manager.base_teleop_refusal)."""
        ...


class TaskManagerHandler:
    """Implements :class:`pipebotd.operator.server.OperatorHandler`."""

    def __init__(
        self,
        control: MissionControl,
        preflight: Preflight | None = None,
        record: Callable[[str, object], None] | None = None,
    ) -> None:
        self.control = control
        self._preflight = preflight
        self._record = record
        self.overrides_used: list[tuple[str, ...]] = []
        """Each ``start`` that overrode failed checks: the names overridden."""

    def _submit(
        self, event: OperatorPause | OperatorResume | OperatorAbort | OperatorReturnHome
    ) -> str:
        actions = self.control.submit(event)
        for a in actions:
            if isinstance(a, Rejected):
                raise RequestRefused(a.reason)
        return self.control.describe()

    async def status(self) -> OperatorStatus:
        s = self.control.status()
        return mission_status(
            s.state,
            elapsed_s=s.elapsed_s,
            position_e=s.position_e,
            fix_quality=s.fix_quality,
            battery_fraction=s.battery_fraction,
            battery_voltage_v=s.battery_voltage_v,
            alarms=s.alarms,
        )

    async def preflight(self) -> list[Check]:
        if self._preflight is None:
            raise RequestRefused("this daemon has no preflight check configured")
        return await self._preflight(())

    async def start(self, overrides: Sequence[str] = ()) -> str:
        """Begin the mission (the daemon on the robot waits for this; the dry-run starts).

        With a preflight configured, every failed check must be overridden by name; the
        overrides used are recorded (``operator/preflight-override``) before the start."""
        if self._preflight is not None:
            checks = await self._preflight(overrides)
            failed = blocking(checks)
            if failed:
                names = ", ".join(f"{c.name} ({c.value}; expected {c.expected})" for c in failed)
                raise RequestRefused(f"preflight fails: {names}; fix it or start --override NAME")
            used = tuple(c.name for c in checks if c.overridden)
            detail = [
                f"{c.name}: {c.value} (expected {c.expected})" for c in checks if c.overridden
            ]
            unknown = sorted(set(overrides) - {c.name for c in checks})
            if unknown:
                raise RequestRefused(f"no preflight check named {', '.join(unknown)}")
            if used:
                self.overrides_used.append(used)
                if self._record is not None:
                    self._record(
                        "operator/preflight-override", PreflightOverrideRecord(overridden=detail)
                    )
        for a in self.control.submit(Start()):
            if isinstance(a, Rejected):
                raise RequestRefused(a.reason)
        return self.control.describe()

    async def pause(self) -> str:
        return self._submit(OperatorPause())

    async def resume(self) -> str:
        return self._submit(OperatorResume())

    async def abort(self) -> str:
        return self._submit(OperatorAbort())

    async def return_home(self) -> str:
        return self._submit(OperatorReturnHome())

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        try:
            return await self.control.base_teleop(teleop.speed, teleop.steering, teleop.duration)
        except MissionRefused as exc:
            raise RequestRefused(str(exc)) from exc
