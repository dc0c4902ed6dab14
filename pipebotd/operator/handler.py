"""The operator handler on top of the task manager.

The runner owns the mission state; it exposes a :class:`MissionControl` (step the
machine with an event and perform the actions; report the status; drive the
base by hand) and this adapter turns operator requests into task-manager events,
refusals (``Rejected`` actions) into :class:`RequestRefused`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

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
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus
from pipebotd.operator.server import RequestRefused


class MissionControl(Protocol):
    def submit(self, event: Event) -> Sequence[Action]:
        """Step the task manager with `event`, start performing the actions, return them."""
        ...

    def status(self) -> OperatorStatus: ...

    def describe(self) -> str:
        """The task manager's one-line state (task_manager.describe)."""
        ...

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        """Drive the base; RequestRefused if not allowed (task_manager.base_teleop_refusal)."""
        ...


class TaskManagerHandler:
    """Implements :class:`pipebotd.operator.server.OperatorHandler`."""

    def __init__(self, control: MissionControl) -> None:
        self.control = control

    def _submit(
        self, event: OperatorPause | OperatorResume | OperatorAbort | OperatorReturnHome
    ) -> str:
        actions = self.control.submit(event)
        for a in actions:
            if isinstance(a, Rejected):
                raise RequestRefused(a.reason)
        return self.control.describe()

    async def status(self) -> OperatorStatus:
        return self.control.status()

    async def start(self) -> str:
        """Begin the mission (the daemon on the robot waits for this; the dry-run starts)."""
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
        return await self.control.base_teleop(teleop)
