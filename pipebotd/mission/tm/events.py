"""The events the runner feeds the task manager: facts, completions, failsafes, the operator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from pipebotd.mission.tm.phases import Command


@dataclass(frozen=True, slots=True)
class Start:
    """Begin the mission (the runner sends it once the devices are connected)."""


@dataclass(frozen=True, slots=True)
class VehicleReport:
    """Armed / in-air as the autopilot's telemetry says (sent whenever either changes)."""

    armed: bool
    airborne: bool


@dataclass(frozen=True, slots=True)
class PhaseDone:
    phase: int
    epoch: int


@dataclass(frozen=True, slots=True)
class PhaseFailed:
    phase: int
    epoch: int
    reason: str


@dataclass(frozen=True, slots=True)
class CommandDone:
    command: Command
    epoch: int


@dataclass(frozen=True, slots=True)
class CommandFailed:
    command: Command
    epoch: int
    reason: str


@dataclass(frozen=True, slots=True)
class Timeout:
    """The timer set by ``SetTimer(epoch, …)`` expired."""

    epoch: int


@dataclass(frozen=True, slots=True)
class LinkLost:
    """MAVLink heartbeats stopped."""


@dataclass(frozen=True, slots=True)
class LinkRestored:
    """MAVLink heartbeats are back, with the vehicle's state as telemetry now reports it.

    While the link was down a step may have gone on without us (a take-off climbing, a
    landing touching down): the machine must judge the step from these facts, not from
    what it knew before the loss. ``None`` leaves a fact as it was.
    """

    armed: bool | None = None
    airborne: bool | None = None


@dataclass(frozen=True, slots=True)
class PilotTakeover:
    """The safety pilot switched out of offboard."""

    detail: str = ""


@dataclass(frozen=True, slots=True)
class FixLost:
    """The total station lost the prism or reports a degraded fix."""

    detail: str = ""


@dataclass(frozen=True, slots=True)
class FixRestored:
    pass


@dataclass(frozen=True, slots=True)
class OffboardRejected:
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ArmCollision:
    """The collision detector saw the TCP error exceed its threshold."""

    detail: str = ""


@dataclass(frozen=True, slots=True)
class ServoFault:
    servo: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ArmOut:
    """The arm is away from rest and the runner cannot bring it back (found so at start-up)."""

    detail: str = ""


@dataclass(frozen=True, slots=True)
class ArmAtRest:
    """The arm reads at rest again (after ArmOut): the mission may start."""


@dataclass(frozen=True, slots=True)
class LowBattery:
    fraction: float


@dataclass(frozen=True, slots=True)
class GeofenceBreach:
    detail: str = ""


@dataclass(frozen=True, slots=True)
class DefectFound:
    """The inspection sensor saw a defect along the contour (§II-B: "marked on the map")."""

    position_e: tuple[float, float, float]
    """Where, in {E} (m)."""
    array: str | None = None
    pipe: int | None = None
    kind: str = "defect"
    size_m: float | None = None
    reading: float | None = None
    """The probe's peak reading over it (0 = sound surface, 1 = the defect's centre)."""


@dataclass(frozen=True, slots=True)
class OperatorPause:
    request: ClassVar[str] = "pause"


@dataclass(frozen=True, slots=True)
class OperatorResume:
    request: ClassVar[str] = "resume"


@dataclass(frozen=True, slots=True)
class OperatorAbort:
    request: ClassVar[str] = "abort"


@dataclass(frozen=True, slots=True)
class OperatorReturnHome:
    request: ClassVar[str] = "return-home"


OperatorEvent = OperatorPause | OperatorResume | OperatorAbort | OperatorReturnHome

Event = (
    Start
    | VehicleReport
    | PhaseDone
    | PhaseFailed
    | CommandDone
    | CommandFailed
    | Timeout
    | LinkLost
    | LinkRestored
    | PilotTakeover
    | FixLost
    | FixRestored
    | OffboardRejected
    | ArmCollision
    | ServoFault
    | ArmOut
    | ArmAtRest
    | LowBattery
    | GeofenceBreach
    | DefectFound
    | OperatorEvent
)
