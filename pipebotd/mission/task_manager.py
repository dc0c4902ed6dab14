"""The task manager (§II-B, Fig. 19): the mission as a pure state machine.

The mission's phases come from the plan, one per segment: for the paper's two
arrays the 13 phases of §V-A (0 take-off, 1 go to the landing point on array 1,
2 land, 3 roll to inspection point 1, 4 inspect, 5 take-off, 6 go to array 2,
7 land, 8 roll to point 2, 9 inspect, 10 take-off, 11 go home, 12 land).

The machine holds a *program*: the steps still to run. A step is a phase (run by
the runner through the autopilot, base or arm controller) or a command (arm,
disarm, retract the arm, land here). The mission program puts an explicit
``ARM`` before every take-off and an explicit ``DISARM`` after every landing on an
array (no energy in the propellers while rolling or inspecting) and at home.

``step(state, event) -> (state, actions)`` is pure, in the style of h11's
``_state.py``: no clock, no I/O, no asyncio. The runner performs the actions,
arms the one timer it is told to (``SetTimer``; a new one replaces the old) and
feeds back events. Every step-starting action carries the state's ``epoch``;
completions and timeouts carry it back, so anything late or stale is ignored.

Every step has entry checks (armed / on the ground / link / fix, as its phase
needs), a completion event, a timeout and a safe exit. Failsafes end in stated
safe states:

==================  ===========================================================
event               safe state
==================  ===========================================================
link_lost           LINK_LOST: rollers and arm stopped, nothing commanded; back
                    → HOLD/ROLLERS_STOPPED for the operator (a return or abort in
                    progress resumes itself); airborne for ``link_lost_timeout_s``
                    → PILOT
pilot_takeover      PILOT: stop commanding, stop the rollers, retract the arm
fix_lost            HOLD if flying (→ PILOT after ``fix_lost_hold_s``),
                    ROLLERS_STOPPED if on an array; resumes on fix_restored.
                    Inspecting needs no fix (the robot is landed).
offboard_rejected   HOLD for the operator (PILOT when it happens on the way home)
arm_collision,      stop the arm and rollers, retract; then continue (an inspect
servo_fault         is skipped) or return home, per ``Mission.on_arm_fault``;
                    the arm not retracting (the runner retries for
                    ``retract_retry_s``) is "arm out": stay landed, disarm →
                    ABORTED in place (PILOT if flying); nothing arms or takes off
                    with the arm out
low_battery         RETURNING: retract, (arm, take off if landed on an array),
                    fly home, land, disarm → ABORTED
geofence_breach     ABORTING: land here (or stay, if on an array), disarm → ABORTED
phase failed /      the phase's safe exit: take-off → land here; fly/land →
timed out           HOLD; roll → ROLLERS_STOPPED; inspect → as an arm fault
operator abort      ABORTING → ABORTED (landed and disarmed) or PILOT
==================  ===========================================================

The runner's contract (what the async runner does with each action):

- ``StartPhase(phase, epoch)``: cancel whatever phase task runs, run this one
  (resumable: from wherever the vehicle is), answer ``PhaseDone(phase.index,
  epoch)`` or ``PhaseFailed(phase.index, epoch, reason)``. Return-home phases
  (``phase.return_home``) have indices from ``len(phases)`` on; their take-off
  has no waypoint (straight up to the take-off altitude); their fly segment ends
  above home, after a point at the return height over home when that is higher:
  the runner climbs straight up to the first point's height, flies level to it,
  then on (PX4's RTL shape).
- ``Arm/Disarm/RetractArm/LandNow(epoch)``: do it, answer ``CommandDone(command,
  epoch)`` or ``CommandFailed(command, epoch, reason)``.
- ``SetTimer(epoch, timeout_s, …)``: (re)arm the one timer, send
  ``Timeout(epoch)`` when it expires; ``CancelTimer``: disarm it.
- ``Hold``: stop the phase task, PX4 hold. ``StopRollers``: stop the phase task,
  zero speed to the base. ``StopArm``: no new arm goals. ``HandToPilot``: stop
  sending anything to the autopilot. ``MarkDefect``: record it (the map).
  ``Finish``: the mission is over (exit code, summary). ``Rejected``: the reply
  to the operator request just submitted.
- Feed ``VehicleReport(armed, airborne)`` whenever telemetry changes either, and
  the failsafe events as the drivers and detectors raise them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import ClassVar, Literal

from pipebotd.config.models import Mission
from pipebotd.planning.plan import Plan, Segment, SegmentKind

# --------------------------------------------------------------------------- phases


class Check(StrEnum):
    """An entry check of a step, on the facts the machine holds about the vehicle."""

    ON_GROUND = "on_ground"
    AIRBORNE = "airborne"
    ARMED = "armed"
    DISARMED = "disarmed"
    LINK = "link"
    FIX = "fix"
    ARM_STOWED = "arm_stowed"
    """The arm is not known to be out (a retract that failed, or found out at start-up)."""


class SafeExit(StrEnum):
    """What a phase does when it fails or times out."""

    LAND_HERE = "land_here"
    HOLD = "hold"
    STOP_ROLLERS = "stop_rollers"
    RETRACT_ARM = "retract_arm"


class PlanError(ValueError):
    """The plan cannot be flown: segments out of order for a vehicle that flies and rolls."""


@dataclass(frozen=True, slots=True)
class Phase:
    index: int
    """Mission phases are 0..N-1; the return-home phases are numbered from N on."""
    kind: SegmentKind
    title: str
    segment: Segment
    checks: tuple[Check, ...]
    waits_for: str
    """The completion condition, in words (for the console and STATUS=)."""
    timeout_s: float
    safe_exit: SafeExit
    array: str | None = None
    inspection_point: str | None = None
    return_home: bool = False


class Command(StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    RETRACT_ARM = "retract_arm"
    LAND_NOW = "land_now"


Step = Phase | Command

_COMMAND_CHECKS: dict[Command, tuple[Check, ...]] = {
    Command.ARM: (Check.LINK, Check.FIX, Check.ON_GROUND, Check.ARM_STOWED),
    Command.DISARM: (Check.LINK, Check.ON_GROUND),
    Command.RETRACT_ARM: (),
    Command.LAND_NOW: (Check.LINK,),
}
_COMMAND_WORDS: dict[Command, str] = {
    Command.ARM: "arm",
    Command.DISARM: "disarm",
    Command.RETRACT_ARM: "retract the arm",
    Command.LAND_NOW: "land here",
}
_COMMAND_WAITS_FOR: dict[Command, str] = {
    Command.ARM: "the autopilot to arm",
    Command.DISARM: "the autopilot to disarm",
    Command.RETRACT_ARM: "the arm to reach its rest configuration",
    Command.LAND_NOW: "the vehicle to land here",
}


@dataclass(frozen=True, slots=True)
class TaskConfig:
    on_arm_fault: Literal["continue", "abort"] = "continue"
    disarm_on_array: bool = True
    phase_timeout_s: float = 120.0
    cruise_speed_m_s: float = 1.0
    roll_speed_m_s: float = 0.15
    timeout_margin: float = 3.0
    command_timeout_s: float = 15.0
    retract_timeout_s: float = 25.0
    """The retract command's time: its retries (``Mission.retract_retry_s``) and a move."""
    link_lost_timeout_s: float = 10.0
    fix_lost_hold_s: float = 30.0

    @classmethod
    def from_mission(cls, mission: Mission) -> TaskConfig:
        return cls(
            on_arm_fault=mission.on_arm_fault,
            disarm_on_array=mission.disarm_on_array,
            phase_timeout_s=mission.phase_timeout_s,
            cruise_speed_m_s=mission.cruise_speed_m_s,
            roll_speed_m_s=mission.roll_speed_m_s,
            timeout_margin=mission.timeout_margin,
            command_timeout_s=mission.command_timeout_s,
            retract_timeout_s=mission.command_timeout_s + mission.retract_retry_s,
            link_lost_timeout_s=mission.link_lost_timeout_s,
            fix_lost_hold_s=mission.fix_lost_hold_s,
        )


def _path_length_m(segment: Segment) -> float:
    if segment.length_m > 0:
        return segment.length_m
    pts = segment.waypoints_e
    return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))


def _timeout_s(kind: SegmentKind, length_m: float, config: TaskConfig) -> float:
    speed = {SegmentKind.FLY: config.cruise_speed_m_s, SegmentKind.ROLL: config.roll_speed_m_s}
    if kind in speed:
        return max(config.phase_timeout_s, config.timeout_margin * length_m / speed[kind])
    return config.phase_timeout_s


def _checks(kind: SegmentKind, config: TaskConfig) -> tuple[Check, ...]:
    landed = (Check.ON_GROUND, Check.DISARMED) if config.disarm_on_array else (Check.ON_GROUND,)
    return {
        SegmentKind.TAKEOFF: (
            Check.LINK,
            Check.FIX,
            Check.ON_GROUND,
            Check.ARMED,
            Check.ARM_STOWED,
        ),
        SegmentKind.FLY: (Check.LINK, Check.FIX, Check.AIRBORNE, Check.ARMED),
        SegmentKind.LAND: (Check.LINK, Check.FIX, Check.AIRBORNE, Check.ARMED),
        SegmentKind.ROLL: (Check.FIX, *landed),
        SegmentKind.INSPECT: landed,
    }[kind]


_SAFE_EXIT = {
    SegmentKind.TAKEOFF: SafeExit.LAND_HERE,
    SegmentKind.FLY: SafeExit.HOLD,
    SegmentKind.LAND: SafeExit.HOLD,
    SegmentKind.ROLL: SafeExit.STOP_ROLLERS,
    SegmentKind.INSPECT: SafeExit.RETRACT_ARM,
}

_WAITS_FOR = {
    SegmentKind.TAKEOFF: "the vehicle to reach the take-off altitude",
    SegmentKind.FLY: "the vehicle to reach the last waypoint",
    SegmentKind.LAND: "the autopilot to report landed",
    SegmentKind.ROLL: "the rolling base to reach the last waypoint",
    SegmentKind.INSPECT: "deploy, contour tracking and retrieval of the arm",
}

# Which kinds may follow which (None: the start of the mission), with the
# vehicle airborne or landed in between.
_FOLLOWS: dict[SegmentKind | None, frozenset[SegmentKind]] = {
    None: frozenset({SegmentKind.TAKEOFF}),
    SegmentKind.TAKEOFF: frozenset({SegmentKind.FLY, SegmentKind.LAND}),
    SegmentKind.FLY: frozenset({SegmentKind.FLY, SegmentKind.LAND}),
    SegmentKind.LAND: frozenset({SegmentKind.ROLL, SegmentKind.INSPECT, SegmentKind.TAKEOFF}),
    SegmentKind.ROLL: frozenset({SegmentKind.ROLL, SegmentKind.INSPECT, SegmentKind.TAKEOFF}),
    SegmentKind.INSPECT: frozenset({SegmentKind.ROLL, SegmentKind.INSPECT, SegmentKind.TAKEOFF}),
}


def _title(segments: Sequence[Segment], i: int) -> str:
    seg = segments[i]
    if seg.kind is SegmentKind.TAKEOFF:
        return "take-off" + (f" from {seg.array}" if seg.array else "")
    if seg.kind is SegmentKind.FLY:
        nxt = segments[i + 1] if i + 1 < len(segments) else None
        if nxt is not None and nxt.kind is SegmentKind.LAND:
            if nxt.array:
                return f"go to the landing point on {nxt.array}"
            return "go home"
        return "fly"
    if seg.kind is SegmentKind.LAND:
        return f"land on {seg.array}" if seg.array else "land at home"
    if seg.kind is SegmentKind.ROLL:
        goal = seg.inspection_point or "the end of the roll"
        return f"roll to {goal}" + (f" on {seg.array}" if seg.array else "")
    return "inspect" + (f" {seg.inspection_point}" if seg.inspection_point else "")


def build_phases(plan: Plan, config: TaskConfig) -> tuple[Phase, ...]:
    """One phase per plan segment; raises PlanError if the segments cannot follow each other."""
    segments = plan.segments
    if not segments:
        raise PlanError("the plan has no segments")
    prev: SegmentKind | None = None
    for i, seg in enumerate(segments):
        if seg.kind not in _FOLLOWS[prev]:
            after = f"after {prev.value}" if prev else "first"
            raise PlanError(f"segment {i}: {seg.kind.value} cannot come {after}")
        if seg.kind in (SegmentKind.ROLL, SegmentKind.INSPECT) and not seg.array:
            raise PlanError(f"segment {i}: {seg.kind.value} without an array")
        prev = seg.kind
    if prev is not SegmentKind.LAND or segments[-1].array is not None:
        raise PlanError("the plan must end landing at home (a land segment with no array)")
    if not segments[0].waypoints_e:
        raise PlanError("the take-off segment has no waypoint (home)")
    return tuple(
        Phase(
            index=i,
            kind=seg.kind,
            title=_title(segments, i),
            segment=seg,
            checks=_checks(seg.kind, config),
            waits_for=_WAITS_FOR[seg.kind],
            timeout_s=_timeout_s(seg.kind, _path_length_m(seg), config),
            safe_exit=_SAFE_EXIT[seg.kind],
            array=seg.array,
            inspection_point=seg.inspection_point,
        )
        for i, seg in enumerate(segments)
    )


def mission_program(phases: Sequence[Phase]) -> tuple[Step, ...]:
    """Phases with an explicit ARM before every take-off and a DISARM after every landing."""
    program: list[Step] = []
    for phase in phases:
        if phase.kind is SegmentKind.TAKEOFF:
            program.append(Command.ARM)
        program.append(phase)
        if phase.kind is SegmentKind.LAND:
            program.append(Command.DISARM)
    return tuple(program)


# --------------------------------------------------------------------------- events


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

# --------------------------------------------------------------------------- actions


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

# --------------------------------------------------------------------------- state


class Mode(StrEnum):
    IDLE = "IDLE"
    RUNNING = "RUNNING"
    RETURNING = "RETURNING"
    ABORTING = "ABORTING"
    PAUSED = "PAUSED"
    HOLD = "HOLD"
    ROLLERS_STOPPED = "ROLLERS_STOPPED"
    LINK_LOST = "LINK_LOST"
    COMPLETED = "COMPLETED"
    ABORTED = "ABORTED"
    PILOT = "PILOT"


ACTIVE_MODES = frozenset({Mode.RUNNING, Mode.RETURNING, Mode.ABORTING})
"""A step of the program is in progress."""
SUSPENDED_MODES = frozenset({Mode.PAUSED, Mode.HOLD, Mode.ROLLERS_STOPPED, Mode.LINK_LOST})
"""Waiting (operator, fix, link); ``resume_mode`` says which program continues."""
TERMINAL_MODES = frozenset({Mode.COMPLETED, Mode.ABORTED, Mode.PILOT})


class HoldReason(StrEnum):
    OPERATOR = "operator pause"
    FIX = "total-station fix lost"
    LINK = "MAVLink link lost"
    OFFBOARD = "offboard rejected"
    PHASE_FAILED = "phase failed"


@dataclass(frozen=True, slots=True)
class VehicleFacts:
    armed: bool = False
    airborne: bool = False
    on_array: str | None = None
    """The array the vehicle last landed on (None: at home, or airborne)."""
    link_ok: bool = True
    fix_ok: bool = True
    battery_low: bool = False
    arm_out: bool = False
    """The arm is away from rest and would not come back (a retract failed, or bring-up
    found it out): nothing arms or takes off until a retract succeeds."""


@dataclass(frozen=True, slots=True)
class MissionState:
    mode: Mode
    phases: tuple[Phase, ...]
    program: tuple[Step, ...]
    cursor: int
    config: TaskConfig
    epoch: int = 0
    facts: VehicleFacts = field(default_factory=VehicleFacts)
    resume_mode: Mode | None = None
    hold_reason: HoldReason | None = None
    reason: str = ""
    """Why the machine is in a non-running mode, or why it finished."""
    faults: tuple[str, ...] = ()
    done_phases: tuple[int, ...] = ()
    skipped_inspections: tuple[int, ...] = ()
    defects: tuple[MarkedDefect, ...] = ()

    @property
    def current(self) -> Step | None:
        return self.program[self.cursor] if self.cursor < len(self.program) else None

    @property
    def current_phase(self) -> Phase | None:
        """The phase being run, or the next phase the program will run."""
        for s in self.program[self.cursor :]:
            if isinstance(s, Phase):
                return s
        return None

    @property
    def terminal(self) -> bool:
        return self.mode in TERMINAL_MODES


def initial_state(
    phases: Sequence[Phase], config: TaskConfig, facts: VehicleFacts | None = None
) -> MissionState:
    return MissionState(
        mode=Mode.IDLE,
        phases=tuple(phases),
        program=mission_program(phases),
        cursor=0,
        config=config,
        facts=facts or VehicleFacts(),
    )


def failed_checks(checks: Sequence[Check], facts: VehicleFacts) -> tuple[Check, ...]:
    ok = {
        Check.ON_GROUND: not facts.airborne,
        Check.AIRBORNE: facts.airborne,
        Check.ARMED: facts.armed,
        Check.DISARMED: not facts.armed,
        Check.LINK: facts.link_ok,
        Check.FIX: facts.fix_ok,
        Check.ARM_STOWED: not facts.arm_out,
    }
    return tuple(c for c in checks if not ok[c])


def step_checks(s: Step) -> tuple[Check, ...]:
    return s.checks if isinstance(s, Phase) else _COMMAND_CHECKS[s]


def step_waits_for(s: Step) -> str:
    return s.waits_for if isinstance(s, Phase) else _COMMAND_WAITS_FOR[s]


def step_timeout_s(s: Step, config: TaskConfig) -> float:
    if isinstance(s, Phase):
        return s.timeout_s
    return config.retract_timeout_s if s is Command.RETRACT_ARM else config.command_timeout_s


def _already_done(s: Step, facts: VehicleFacts) -> bool:
    if s is Command.ARM:
        return facts.armed and not facts.airborne
    if s is Command.DISARM:
        return not facts.armed and not facts.airborne
    if s is Command.LAND_NOW:
        return not facts.airborne
    if isinstance(s, Phase) and s.kind is SegmentKind.LAND:
        return not facts.airborne
    if isinstance(s, Phase) and s.kind is SegmentKind.TAKEOFF:
        return facts.airborne and facts.armed
    return False


Result = tuple[MissionState, tuple[Action, ...]]

ARM_OUT = "arm out"
"""How the console, STATUS=, ``status`` and the summary name an arm that did not come back."""

# --------------------------------------------------------------------------- transitions


def _fault(state: MissionState, text: str) -> MissionState:
    return replace(state, faults=(*state.faults, text))


def _enter_step(state: MissionState, pre: tuple[Action, ...] = ()) -> Result:
    """Start the step at the cursor, after its entry checks (or finish the program)."""
    assert state.mode in ACTIVE_MODES
    while True:
        s = state.current
        if s is None:
            return _finish_program(state, pre)
        if not _already_done(s, state.facts):
            break
        if isinstance(s, Phase):  # it completed while suspended (e.g. landed with no link)
            facts = replace(state.facts, on_array=s.array if s.kind is SegmentKind.LAND else None)
            state = replace(state, facts=facts, done_phases=(*state.done_phases, s.index))
        state = replace(state, cursor=state.cursor + 1)
    failed = failed_checks(step_checks(s), state.facts)
    if Check.LINK in failed:
        return _suspend(state, Mode.LINK_LOST, HoldReason.LINK, pre)
    if Check.FIX in failed:
        # not started yet: hold only if flying; on the ground nothing moves
        mode = Mode.HOLD if state.facts.airborne else Mode.ROLLERS_STOPPED
        return _suspend(state, mode, HoldReason.FIX, pre)
    fix = _REDO.get(failed)
    if isinstance(s, Phase) and fix is not None and s.kind in fix[0]:
        # PX4 disarmed by itself before a take-off, or armed on an array: redo the command.
        c = state.cursor
        state = replace(state, program=(*state.program[:c], fix[1], *state.program[c:]))
        return _enter_step(state, pre)
    if failed:
        names = ", ".join(c.value for c in failed)
        return _step_failed(state, f"entry check failed ({names}) for {_step_name(s)}", pre)
    epoch = state.epoch + 1
    state = replace(state, epoch=epoch, hold_reason=None, resume_mode=None)
    start: Action = StartPhase(s, epoch) if isinstance(s, Phase) else _COMMAND_ACTION[s](epoch)
    timer = SetTimer(epoch, step_timeout_s(s, state.config), step_waits_for(s))
    return state, (*pre, start, timer)


_REDO: dict[tuple[Check, ...], tuple[frozenset[SegmentKind], Command]] = {
    (Check.ARMED,): (frozenset({SegmentKind.TAKEOFF}), Command.ARM),
    (Check.DISARMED,): (frozenset({SegmentKind.ROLL, SegmentKind.INSPECT}), Command.DISARM),
}


def _fix_lost_mode(state: MissionState) -> Mode:
    """For a fix lost while a step runs: a take-off or landing under way holds too."""
    s = state.current
    in_air_phase = isinstance(s, Phase) and s.kind in (
        SegmentKind.TAKEOFF,
        SegmentKind.FLY,
        SegmentKind.LAND,
    )
    return Mode.HOLD if state.facts.airborne or in_air_phase else Mode.ROLLERS_STOPPED


def _step_name(s: Step) -> str:
    return f"phase {s.index} ({s.title})" if isinstance(s, Phase) else s.value


def _finish_program(state: MissionState, pre: tuple[Action, ...]) -> Result:
    # Every program ends with DISARM; telemetry may have contradicted it since.
    if state.facts.airborne:
        return _to_pilot(state, "the program ended but the vehicle reports airborne", pre)
    if state.facts.armed:
        state = replace(state, program=(*state.program, Command.DISARM))
        return _enter_step(state, pre)
    if state.mode is Mode.RUNNING:
        reason = "mission complete"
        if state.skipped_inspections:
            reason += f" (inspections skipped in phases {list(state.skipped_inspections)})"
        state = replace(state, mode=Mode.COMPLETED, reason=reason)
        return state, (*pre, CancelTimer(), Finish(Outcome.SUCCESS, reason))
    state = replace(state, mode=Mode.ABORTED)
    return state, (*pre, CancelTimer(), Finish(Outcome.FAILURE, state.reason))


def _to_pilot(state: MissionState, reason: str, pre: tuple[Action, ...] = ()) -> Result:
    state = replace(
        state,
        mode=Mode.PILOT,
        reason=reason,
        epoch=state.epoch + 1,
        resume_mode=None,
        hold_reason=None,
    )
    return state, (
        *pre,
        CancelTimer(),
        StopRollers(),
        RetractArm(state.epoch),
        HandToPilot(reason),
        Finish(Outcome.FAILURE, reason),
    )


def _stop_moving(state: MissionState) -> tuple[Action, ...]:
    return (Hold(),) if state.facts.airborne else (StopRollers(), StopArm())


def _suspend(
    state: MissionState, mode: Mode, why: HoldReason, pre: tuple[Action, ...] = ()
) -> Result:
    resume = state.resume_mode if state.mode in SUSPENDED_MODES else state.mode
    assert resume in ACTIVE_MODES
    epoch = state.epoch + 1
    actions: list[Action] = list(pre)
    if mode is Mode.HOLD:
        actions.append(Hold())
    elif mode is Mode.ROLLERS_STOPPED:
        actions.append(StopRollers())
    elif mode is Mode.LINK_LOST:
        actions += [StopRollers(), StopArm()]
    else:
        actions += _stop_moving(state)
    if mode is Mode.LINK_LOST and state.facts.airborne:
        actions.append(SetTimer(epoch, state.config.link_lost_timeout_s, "the MAVLink link"))
    elif mode is Mode.HOLD and why is HoldReason.FIX:
        actions.append(SetTimer(epoch, state.config.fix_lost_hold_s, "a total-station fix"))
    else:
        actions.append(CancelTimer())
    # A safety program suspended keeps its own reason: it is what the run ends with.
    reason = state.reason if resume in (Mode.RETURNING, Mode.ABORTING) else why.value
    state = replace(
        state, mode=mode, resume_mode=resume, hold_reason=why, epoch=epoch, reason=reason
    )
    return state, tuple(actions)


def _resume(state: MissionState, pre: tuple[Action, ...] = ()) -> Result:
    assert state.resume_mode in ACTIVE_MODES
    return _enter_step(replace(state, mode=state.resume_mode, hold_reason=None), pre)


def _begin_abort(
    state: MissionState, reason: str, retract: bool = True, pre: tuple[Action, ...] = ()
) -> Result:
    """Land here if flying, stay if landed; disarm. Ends ABORTED (or PILOT if that fails)."""
    program: tuple[Step, ...]
    stop: tuple[Action, ...]
    if state.facts.airborne:
        program = (Command.LAND_NOW, Command.DISARM)
        # No Hold before the landing: the runner performs actions concurrently, and a Hold
        # reaching PX4 after the Land would leave it hovering in HOLD.
        stop = ()
    else:
        program = (Command.RETRACT_ARM, Command.DISARM) if retract else (Command.DISARM,)
        stop = _stop_moving(state)
    state = replace(
        state,
        mode=Mode.ABORTING,
        program=program,
        cursor=0,
        reason=reason,
        resume_mode=None,
        hold_reason=None,
    )
    return _enter_step(state, (*pre, *stop))


_RETURN_HEIGHT_KINDS = (SegmentKind.FLY, SegmentKind.TAKEOFF)


def _return_phases(state: MissionState) -> tuple[Phase, ...]:
    first = state.phases[0].segment
    home = first.waypoints_e[0]
    flies = [p for p in state.phases if p.kind is SegmentKind.FLY and p.segment.waypoints_e]
    above_home = flies[-1].segment.waypoints_e[-1] if flies else home
    cfg = state.config
    n = len(state.phases)

    def phase(
        i: int,
        kind: SegmentKind,
        title: str,
        waypoints: list[tuple[float, float, float]],
        timeout_s: float,
    ) -> Phase:
        return Phase(
            index=n + i,
            kind=kind,
            title=title,
            segment=Segment(kind=kind, waypoints_e=waypoints),
            checks=_checks(kind, cfg),
            waits_for=_WAITS_FOR[kind],
            timeout_s=timeout_s,
            safe_exit=_SAFE_EXIT[kind],
            return_home=True,
        )

    # The return flight is PX4's RTL shape, not a straight line (a straight descent
    # from an array's take-off point towards home can clip the array's edge): the
    # runner climbs from wherever the vehicle is to the return height, flies level to
    # above home, then descends to the mission's last point above home. The return
    # height is the highest point of the planned flights and take-offs, which the
    # planner chose clear of every array.
    return_z = max(
        (
            w[2]
            for p in state.phases
            if p.kind in _RETURN_HEIGHT_KINDS
            for w in p.segment.waypoints_e
        ),
        default=above_home[2],
    )
    return_z = max(return_z, above_home[2])
    over_home = (above_home[0], above_home[1], return_z)
    span = max(
        (
            abs(return_z - a[2]) + math.dist(a[:2], above_home[:2]) + (return_z - above_home[2])
            for p in flies
            for a in p.segment.waypoints_e
        ),
        default=0,
    )
    return (
        phase(0, SegmentKind.TAKEOFF, "return: take-off", [], cfg.phase_timeout_s),
        phase(
            1,
            SegmentKind.FLY,
            "return: go home",
            [over_home, above_home] if over_home != above_home else [above_home],
            _timeout_s(SegmentKind.FLY, span, cfg),
        ),
        phase(2, SegmentKind.LAND, "return: land at home", [home], cfg.phase_timeout_s),
    )


def _begin_return(state: MissionState, reason: str, pre: tuple[Action, ...] = ()) -> Result:
    """Retract, (arm and take off if on an array), fly home, land, disarm. Ends ABORTED."""
    takeoff, fly, land = _return_phases(state)
    program: tuple[Step, ...]
    if state.facts.airborne:
        program = (Command.RETRACT_ARM, fly, land, Command.DISARM)
    elif state.facts.on_array is None:
        program = (Command.RETRACT_ARM, Command.DISARM)  # already at home
    else:
        program = (Command.RETRACT_ARM, Command.ARM, takeoff, fly, land, Command.DISARM)
    state = replace(
        state,
        mode=Mode.RETURNING,
        program=program,
        cursor=0,
        reason=f"returned home: {reason}",
        resume_mode=None,
        hold_reason=None,
    )
    return _enter_step(state, (*pre, *_stop_moving(state)))


def _step_failed(state: MissionState, reason: str, pre: tuple[Action, ...] = ()) -> Result:
    """The current step failed or timed out: take its safe exit."""
    s = state.current
    state = _fault(state, reason)
    if s is Command.RETRACT_ARM:
        # Whatever the program: never fly with the arm out. Landed, stay and disarm.
        text = f"{ARM_OUT}: {reason}"
        state = replace(state, facts=replace(state.facts, arm_out=True))
        if state.facts.airborne:
            return _to_pilot(state, text, pre)
        return _begin_abort(state, text, retract=False, pre=pre)
    if state.mode is Mode.ABORTING:
        return _to_pilot(state, f"abort could not complete: {reason}", pre)
    if state.mode is Mode.RETURNING:
        if state.facts.airborne:
            return _to_pilot(state, f"return home failed: {reason}", pre)
        return _begin_abort(state, f"return home failed: {reason}", retract=False, pre=pre)
    assert state.mode is Mode.RUNNING and s is not None
    if isinstance(s, Phase):
        if s.safe_exit is SafeExit.LAND_HERE:
            return _begin_abort(state, reason, pre=pre)
        if s.safe_exit is SafeExit.HOLD:
            return _suspend(state, Mode.HOLD, HoldReason.PHASE_FAILED, pre)
        if s.safe_exit is SafeExit.STOP_ROLLERS:
            return _suspend(state, Mode.ROLLERS_STOPPED, HoldReason.PHASE_FAILED, pre)
        return _arm_fault(state, reason, pre)
    if s is Command.ARM:
        return _begin_abort(state, reason, pre=pre)
    if s is Command.DISARM:
        return _suspend(state, Mode.ROLLERS_STOPPED, HoldReason.PHASE_FAILED, pre)
    return _to_pilot(state, reason, pre)  # LAND_NOW is not in the mission program


def _arm_fault(state: MissionState, reason: str, pre: tuple[Action, ...] = ()) -> Result:
    """Stop and retract the arm, then continue (skipping an inspect) or return home."""
    pre = (*pre, StopArm(), StopRollers())
    if state.config.on_arm_fault == "abort":
        return _begin_return(state, f"arm fault: {reason}", pre)
    c = state.cursor
    s = state.current
    program = state.program
    skipped = state.skipped_inspections
    if isinstance(s, Phase) and s.kind is SegmentKind.INSPECT:
        program = (*program[:c], Command.RETRACT_ARM, *program[c + 1 :])
        skipped = (*skipped, s.index)
    elif s is not Command.RETRACT_ARM:
        program = (*program[:c], Command.RETRACT_ARM, *program[c:])
    state = replace(state, program=program, skipped_inspections=skipped)
    if state.mode in SUSPENDED_MODES:
        return state, pre  # the retract runs first on resume
    return _enter_step(state, pre)


def _step_matches(
    state: MissionState, event: PhaseDone | PhaseFailed | CommandDone | CommandFailed
) -> bool:
    if state.mode not in ACTIVE_MODES or event.epoch != state.epoch:
        return False
    s = state.current
    if isinstance(event, PhaseDone | PhaseFailed):
        return isinstance(s, Phase) and s.index == event.phase
    return s is event.command


def _update_facts(state: MissionState, event: Event) -> MissionState:
    f = state.facts
    match event:
        case VehicleReport(armed=armed, airborne=airborne):
            f = replace(
                f, armed=armed, airborne=airborne, on_array=None if airborne else f.on_array
            )
        case LinkLost():
            f = replace(f, link_ok=False)
        case LinkRestored(armed=armed, airborne=airborne):
            f = replace(f, link_ok=True)
            if armed is not None:
                f = replace(f, armed=armed)
            if airborne is not None:
                f = replace(f, airborne=airborne, on_array=None if airborne else f.on_array)
        case FixLost():
            f = replace(f, fix_ok=False)
        case FixRestored():
            f = replace(f, fix_ok=True)
        case LowBattery():
            f = replace(f, battery_low=True)
        case ArmOut():
            f = replace(f, arm_out=True)
        case ArmAtRest():
            f = replace(f, arm_out=False)
        case CommandDone(command=Command.RETRACT_ARM) if _step_matches(state, event):
            f = replace(f, arm_out=False)
        case CommandDone(command=Command.ARM):
            f = replace(f, armed=True)
        case CommandDone(command=Command.DISARM):
            f = replace(f, armed=False)
        case CommandDone(command=Command.LAND_NOW) if _step_matches(state, event):
            f = replace(f, airborne=False)
        case PhaseDone() if _step_matches(state, event):
            s = state.current
            assert isinstance(s, Phase)
            if s.kind is SegmentKind.TAKEOFF:
                f = replace(f, airborne=True, on_array=None)
            elif s.kind is SegmentKind.LAND:
                f = replace(f, airborne=False, on_array=s.array)
        case _:
            pass
    return state if f == state.facts else replace(state, facts=f)


# Handlers, one per (mode, event type) in the table below.


def _on_start(state: MissionState, event: Event) -> Result:
    if state.facts.battery_low:
        return state, (Rejected("start", "battery low"),)
    if state.facts.arm_out:
        return state, (Rejected("start", f"{ARM_OUT}: bring the arm to rest first"),)
    return _enter_step(replace(state, mode=Mode.RUNNING))


def _on_step_done(state: MissionState, event: Event) -> Result:
    assert isinstance(event, PhaseDone | CommandDone)
    if not _step_matches(state, event):
        return state, ()
    s = state.current
    done = (*state.done_phases, s.index) if isinstance(s, Phase) else state.done_phases
    return _enter_step(replace(state, cursor=state.cursor + 1, done_phases=done))


def _on_step_failed(state: MissionState, event: Event) -> Result:
    assert isinstance(event, PhaseFailed | CommandFailed)
    if not _step_matches(state, event):
        return state, ()
    return _step_failed(state, f"{_step_name(_current(state))} failed: {event.reason}")


def _current(state: MissionState) -> Step:
    s = state.current
    assert s is not None
    return s


def _on_timeout(state: MissionState, event: Event) -> Result:
    assert isinstance(event, Timeout)
    if event.epoch != state.epoch:
        return state, ()
    if state.mode in ACTIVE_MODES:
        s = _current(state)
        return _step_failed(state, f"timeout in {_step_name(s)} waiting for {step_waits_for(s)}")
    if state.mode is Mode.LINK_LOST and state.facts.airborne:
        return _to_pilot(state, "MAVLink link lost while airborne")
    if state.mode is Mode.HOLD and state.hold_reason is HoldReason.FIX:
        return _to_pilot(state, "total-station fix lost while holding in the air")
    return state, ()


def _on_link_lost(state: MissionState, event: Event) -> Result:
    return _suspend(_fault(state, "MAVLink link lost"), Mode.LINK_LOST, HoldReason.LINK)


def _on_link_restored(state: MissionState, event: Event) -> Result:
    if state.resume_mode in (Mode.RETURNING, Mode.ABORTING):
        return _resume(state)  # a safety program carries on by itself
    mode = Mode.HOLD if state.facts.airborne else Mode.ROLLERS_STOPPED
    return _suspend(state, mode, HoldReason.LINK)


def _on_pilot_takeover(state: MissionState, event: Event) -> Result:
    assert isinstance(event, PilotTakeover)
    detail = f": {event.detail}" if event.detail else ""
    return _to_pilot(state, f"the safety pilot took over{detail}")


def _needs_fix(s: Step | None) -> bool:
    return isinstance(s, Phase) and Check.FIX in s.checks


def _on_fix_lost(state: MissionState, event: Event) -> Result:
    state = _fault(state, "total-station fix lost")
    if not _needs_fix(state.current):
        return state, ()  # landed and inspecting, or a command: the entry checks catch it later
    return _suspend(state, _fix_lost_mode(state), HoldReason.FIX)


def _on_fix_restored(state: MissionState, event: Event) -> Result:
    if state.hold_reason is HoldReason.FIX:
        return _resume(state)
    return state, ()


def _on_offboard_rejected(state: MissionState, event: Event) -> Result:
    state = _fault(state, "offboard rejected")
    s = state.current
    if not (isinstance(s, Phase) and state.facts.airborne):
        return state, ()
    if state.mode is Mode.RETURNING:
        return _to_pilot(state, "offboard rejected on the way home")
    return _suspend(state, Mode.HOLD, HoldReason.OFFBOARD)


def _on_arm_event(state: MissionState, event: Event) -> Result:
    match event:
        case ArmCollision(detail=d):
            text = "arm collision" + (f": {d}" if d else "")
        case ServoFault(servo=servo, detail=d):
            text = f"servo fault on {servo}" + (f": {d}" if d else "")
        case _:
            raise AssertionError(event)
    state = _fault(state, text)
    if state.mode in (Mode.RETURNING, Mode.ABORTING) or state.resume_mode in (
        Mode.RETURNING,
        Mode.ABORTING,
    ):
        return state, (StopArm(),)  # the safety program retracts (or has retracted) the arm
    return _arm_fault(state, text)


def _on_low_battery(state: MissionState, event: Event) -> Result:
    assert isinstance(event, LowBattery)
    if state.mode in (Mode.RETURNING, Mode.ABORTING) or state.resume_mode in (
        Mode.RETURNING,
        Mode.ABORTING,
    ):
        return state, ()
    text = f"low battery ({event.fraction:.0%})"
    return _begin_return(_fault(state, text), text)


def _on_geofence(state: MissionState, event: Event) -> Result:
    assert isinstance(event, GeofenceBreach)
    text = "geofence breach" + (f": {event.detail}" if event.detail else "")
    state = _fault(state, text)
    if state.mode is Mode.ABORTING or state.resume_mode is Mode.ABORTING:
        return state, ()
    return _begin_abort(state, text)


def _on_defect(state: MissionState, event: Event) -> Result:
    assert isinstance(event, DefectFound)
    s = state.current
    marked = MarkedDefect(len(state.defects) + 1, s.index if isinstance(s, Phase) else None, event)
    return replace(state, defects=(*state.defects, marked)), (MarkDefect(marked),)


def _on_pause(state: MissionState, event: Event) -> Result:
    return _suspend(state, Mode.PAUSED, HoldReason.OPERATOR)


def _on_resume(state: MissionState, event: Event) -> Result:
    if state.mode is Mode.LINK_LOST:
        return state, (Rejected("resume", "the MAVLink link is lost"),)
    return _resume(state)


def _on_abort(state: MissionState, event: Event) -> Result:
    if Mode.ABORTING in (state.mode, state.resume_mode):
        return state, (Rejected("abort", "already aborting"),)
    return _begin_abort(state, "operator abort")


def _on_return_home(state: MissionState, event: Event) -> Result:
    if state.resume_mode is Mode.ABORTING:
        return state, (Rejected("return-home", "aborting"),)
    if state.resume_mode is Mode.RETURNING:
        return state, (Rejected("return-home", "already returning home"),)
    return _begin_return(state, "operator request")


Handler = Callable[[MissionState, Event], Result]

_NOT_TERMINAL = (*ACTIVE_MODES, *SUSPENDED_MODES)


def _table() -> dict[tuple[Mode, type], Handler]:
    t: dict[tuple[Mode, type], Handler] = {(Mode.IDLE, Start): _on_start}
    for mode in ACTIVE_MODES:
        t[mode, PhaseDone] = t[mode, CommandDone] = _on_step_done
        t[mode, PhaseFailed] = t[mode, CommandFailed] = _on_step_failed
    for mode in _NOT_TERMINAL:
        t[mode, Timeout] = _on_timeout
        t[mode, PilotTakeover] = _on_pilot_takeover
        t[mode, ArmCollision] = t[mode, ServoFault] = _on_arm_event
        t[mode, LowBattery] = _on_low_battery
        t[mode, GeofenceBreach] = _on_geofence
        t[mode, OperatorAbort] = _on_abort
        t[mode, DefectFound] = _on_defect
        if mode is not Mode.LINK_LOST:
            t[mode, LinkLost] = _on_link_lost
    for mode in (Mode.RUNNING, Mode.RETURNING):
        t[mode, FixLost] = _on_fix_lost
        t[mode, OffboardRejected] = _on_offboard_rejected
        t[mode, OperatorPause] = _on_pause
    for mode in (Mode.RUNNING, *SUSPENDED_MODES):
        t[mode, OperatorReturnHome] = _on_return_home
    for mode in SUSPENDED_MODES:
        t[mode, OperatorResume] = _on_resume
    t[Mode.LINK_LOST, LinkRestored] = _on_link_restored
    t[Mode.HOLD, FixRestored] = t[Mode.ROLLERS_STOPPED, FixRestored] = _on_fix_restored
    return t


TRANSITIONS: dict[tuple[Mode, type], Handler] = _table()
"""(mode, event type) → handler. Anything else changes only the facts (operator
requests get a Rejected action)."""


def step(state: MissionState, event: Event) -> Result:
    """The pure transition: the new state and the actions for the runner to perform."""
    state = _update_facts(state, event)
    handler = TRANSITIONS.get((state.mode, type(event)))
    if handler is not None:
        return handler(state, event)
    if isinstance(event, OperatorPause | OperatorResume | OperatorAbort | OperatorReturnHome):
        return state, (Rejected(event.request, f"not possible in {state.mode.value}"),)
    if isinstance(event, Start):
        return state, (Rejected("start", f"already {state.mode.value}"),)
    return state, ()


# --------------------------------------------------------------------------- status


@dataclass(frozen=True, slots=True)
class Progress:
    mode: Mode
    phase_index: int | None
    phase_count: int
    title: str
    waiting_for: str
    reason: str


def progress(state: MissionState) -> Progress:
    """What the console, STATUS= and ``pipebotctl status`` show."""
    s = state.current
    phase = state.current_phase
    if s is Command.DISARM:  # the disarm belongs to the landing before it
        before = [p for p in state.program[: state.cursor] if isinstance(p, Phase)]
        phase = before[-1] if before else phase
    if state.mode in ACTIVE_MODES and s is not None:
        waiting = step_waits_for(s)
        title = phase.title if phase else ""
        if isinstance(s, Command):
            title = f"{title} ({_COMMAND_WORDS[s]})" if title else _COMMAND_WORDS[s]
    elif state.mode in SUSPENDED_MODES:
        if state.mode is Mode.LINK_LOST:
            waiting = "the MAVLink link"
        elif state.hold_reason is HoldReason.FIX:
            waiting = "a total-station fix"
        else:
            waiting = "the operator (resume, return-home or abort)"
        title = phase.title if phase else ""
    else:
        waiting = "start" if state.mode is Mode.IDLE else ""
        title = phase.title if phase and state.mode is Mode.IDLE else ""
    return Progress(
        mode=state.mode,
        phase_index=phase.index if phase else None,
        phase_count=len(state.phases),
        title=title,
        waiting_for=waiting,
        reason=state.reason,
    )


def describe(state: MissionState) -> str:
    """One line, e.g. ``RUNNING phase 3/13 roll to ip1 on array-1: waiting for …``."""
    p = progress(state)
    where = (
        f" phase {p.phase_index + 1}/{p.phase_count} {p.title}"
        if p.phase_index is not None and p.phase_index < p.phase_count
        else (f" {p.title}" if p.title else "")
    )
    text = f"{p.mode.value}{where}"
    if p.waiting_for:
        text += f": waiting for {p.waiting_for}"
    if p.reason and state.mode not in (Mode.RUNNING, Mode.IDLE):
        text += f" ({p.reason})"
    if state.facts.arm_out and ARM_OUT not in text:
        text += f" [{ARM_OUT}]"
    return text


def base_teleop_refusal(state: MissionState) -> str | None:
    """None if the operator may drive the rolling base by hand now, else why not."""
    if state.facts.airborne:
        return "the vehicle is airborne"
    if state.facts.armed:
        return "the vehicle is armed"
    if state.mode in ACTIVE_MODES:
        return f"a program is running ({state.mode.value}); pause first"
    if state.mode is not Mode.PAUSED:
        # docs/deploy.md: "landed, disarmed, paused only". Not in IDLE before a start, not
        # after the end, not in a failsafe hold: the operator pauses a program on purpose.
        return f"base-teleop only while a mission is paused (mode {state.mode.value})"
    return None
