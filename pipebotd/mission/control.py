"""What the mission offers its operator: a status report and a refusal.

The operator (``pipebotd.operator.handler``) turns a :class:`MissionStatus` into its
protocol's status and a :class:`MissionRefused` into its refusal reply; the mission
knows nothing of the operator's socket or protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipebotd.mission import task_manager as tm


class MissionRefused(Exception):
    """A request the mission's state does not allow; the message says why."""


@dataclass(frozen=True)
class MissionStatus:
    """The machine's state and the latest device facts beside it."""

    state: tm.MissionState
    elapsed_s: float | None = None
    position_e: tuple[float, float, float] | None = None
    fix_quality: str = "unknown"
    battery_fraction: float | None = None
    battery_voltage_v: float | None = None
    alarms: list[str] = field(default_factory=list)
