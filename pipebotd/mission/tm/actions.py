"""The actions the task manager returns for the runner to perform (the contract: task_manager)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar

from pipebotd.mission.tm.events import DefectFound
from pipebotd.mission.tm.phases import Command, Phase


@dataclass(frozen=True, slots=True)
class StartPhase:
    """Run the phase (cancelling whatever phase ran before); answer PhaseDone/PhaseFailed."""

    phase: Phase
    epoch: int


@dataclass(frozen=True, slots=True)
class Arm:
    epoch: int
    command: ClassVar[Command] = Command.ARM


@dataclass(frozen=True, slots=True)
class Disarm:
    epoch: int
    command: ClassVar[Command] = Command.DISARM


@dataclass(frozen=True, slots=True)
class RetractArm:
    epoch: int
    command: ClassVar[Command] = Command.RETRACT_ARM


@dataclass(frozen=True, slots=True)
class LandNow:
    epoch: int
    command: ClassVar[Command] = Command.LAND_NOW


CommandAction = Arm | Disarm | RetractArm | LandNow
_COMMAND_ACTION: dict[Command, Callable[[int], CommandAction]] = {
    Command.ARM: Arm,
    Command.DISARM: Disarm,
    Command.RETRACT_ARM: RetractArm,
    Command.LAND_NOW: LandNow,
}


@dataclass(frozen=True, slots=True)
class Hold:
    """Stop the running phase; the autopilot holds position (PX4 hold)."""


@dataclass(frozen=True, slots=True)
class StopRollers:
    """Stop the running phase; command zero speed to the rolling base."""


@dataclass(frozen=True, slots=True)
class StopArm:
    """Stop the arm where it is (no new goals)."""


@dataclass(frozen=True, slots=True)
class HandToPilot:
    """Stop commanding the autopilot altogether; the safety pilot flies."""

    reason: str


@dataclass(frozen=True, slots=True)
class SetTimer:
    """(Re)arm the single timer: send Timeout(epoch) after timeout_s."""

    epoch: int
    timeout_s: float
    waiting_for: str


@dataclass(frozen=True, slots=True)
class CancelTimer:
    pass


class Outcome(StrEnum):
    SUCCESS = "success"
    FAILURE = "failure"


@dataclass(frozen=True, slots=True)
class Finish:
    outcome: Outcome
    reason: str


@dataclass(frozen=True, slots=True)
class MarkDefect:
    """Put the defect on the map (record it; list it in the run summary)."""

    defect: MarkedDefect


@dataclass(frozen=True, slots=True)
class MarkedDefect:
    number: int
    """1, 2, … in the order found."""
    phase: int | None
    """The inspect phase during which it was found."""
    found: DefectFound


@dataclass(frozen=True, slots=True)
class Rejected:
    """An operator request (or Start) that the current state does not allow."""

    request: str
    reason: str


Action = (
    StartPhase
    | CommandAction
    | Hold
    | StopRollers
    | StopArm
    | HandToPilot
    | SetTimer
    | CancelTimer
    | Finish
    | MarkDefect
    | Rejected
)
