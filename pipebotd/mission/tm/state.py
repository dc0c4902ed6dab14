"""The machine's state (mode, program, cursor, epoch, the vehicle's facts) and step helpers."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

from pipebotd.mission.tm.actions import Action, MarkedDefect
from pipebotd.mission.tm.events import (
    ArmAtRest,
    ArmOut,
    CommandDone,
    CommandFailed,
    Event,
    FixLost,
    FixRestored,
    LinkLost,
    LinkRestored,
    LowBattery,
    PhaseDone,
    PhaseFailed,
    VehicleReport,
)
from pipebotd.mission.tm.phases import (
    _COMMAND_CHECKS,
    _COMMAND_WAITS_FOR,
    Check,
    Command,
    Phase,
    Step,
    TaskConfig,
    mission_program,
)
from pipebotd.planning.plan import SegmentKind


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
