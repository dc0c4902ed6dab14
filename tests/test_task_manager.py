"""The task manager: phases from the plan, the nominal mission, every failsafe, random sequences."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mission_plans import inspection_plan

from pipebotd.config.models import Mission
from pipebotd.mission import task_manager as tm
from pipebotd.mission.task_manager import (
    ACTIVE_MODES,
    SUSPENDED_MODES,
    TERMINAL_MODES,
    TRANSITIONS,
    Action,
    Arm,
    ArmCollision,
    ArmOut,
    CancelTimer,
    Check,
    Command,
    CommandDone,
    CommandFailed,
    Disarm,
    Event,
    Finish,
    FixLost,
    FixRestored,
    GeofenceBreach,
    HandToPilot,
    Hold,
    LandNow,
    LinkLost,
    LinkRestored,
    LowBattery,
    MissionState,
    Mode,
    OffboardRejected,
    OperatorAbort,
    OperatorPause,
    OperatorResume,
    OperatorReturnHome,
    Outcome,
    Phase,
    PhaseDone,
    PhaseFailed,
    PilotTakeover,
    PlanError,
    Rejected,
    RetractArm,
    ServoFault,
    SetTimer,
    Start,
    StartPhase,
    StopArm,
    StopRollers,
    TaskConfig,
    Timeout,
    VehicleReport,
)
from pipebotd.operator.ctl import format_status
from pipebotd.operator.status import mission_status
from pipebotd.planning.plan import Plan, Segment, SegmentKind

K = SegmentKind
CONFIG = TaskConfig()
PAPER = tm.build_phases(inspection_plan(2), CONFIG)

# ------------------------------------------------------------------ phases from the plan


def test_paper_mission_has_the_13_phases_of_section_v_a() -> None:
    assert [p.kind for p in PAPER] == [
        K.TAKEOFF,
        K.FLY,
        K.LAND,
        K.ROLL,
        K.INSPECT,
        K.TAKEOFF,
        K.FLY,
        K.LAND,
        K.ROLL,
        K.INSPECT,
        K.TAKEOFF,
        K.FLY,
        K.LAND,
    ]
    assert [p.title for p in PAPER] == [
        "take-off",
        "go to the landing point on array-1",
        "land on array-1",
        "roll to ip1 on array-1",
        "inspect ip1",
        "take-off from array-1",
        "go to the landing point on array-2",
        "land on array-2",
        "roll to ip2 on array-2",
        "inspect ip2",
        "take-off from array-2",
        "go home",
        "land at home",
    ]
    assert [p.index for p in PAPER] == list(range(13))


def test_program_arms_before_every_take_off_and_disarms_after_every_landing() -> None:
    program = tm.mission_program(PAPER)
    names = [s.value if isinstance(s, Command) else s.index for s in program]
    assert names == [
        "arm",
        0,
        1,
        2,
        "disarm",
        3,
        4,
        "arm",
        5,
        6,
        7,
        "disarm",
        8,
        9,
        "arm",
        10,
        11,
        12,
        "disarm",
    ]


@pytest.mark.parametrize("n_points", [1, 3, 5])
def test_n_points_give_the_same_pattern_longer(n_points: int) -> None:
    phases = tm.build_phases(inspection_plan(n_points), CONFIG)
    assert len(phases) == 5 * n_points + 3
    pattern = [K.FLY, K.LAND, K.ROLL, K.INSPECT, K.TAKEOFF]
    assert [p.kind for p in phases] == [K.TAKEOFF, *pattern * n_points, K.FLY, K.LAND]


def test_entry_checks_and_safe_exits_per_kind() -> None:
    by_kind = {p.kind: p for p in PAPER}
    assert set(by_kind[K.TAKEOFF].checks) == {
        Check.LINK,
        Check.FIX,
        Check.ON_GROUND,
        Check.ARMED,
        Check.ARM_STOWED,
    }
    assert set(by_kind[K.FLY].checks) == {Check.LINK, Check.FIX, Check.AIRBORNE, Check.ARMED}
    assert set(by_kind[K.ROLL].checks) == {Check.FIX, Check.ON_GROUND, Check.DISARMED}
    assert set(by_kind[K.INSPECT].checks) == {Check.ON_GROUND, Check.DISARMED}
    assert by_kind[K.TAKEOFF].safe_exit is tm.SafeExit.LAND_HERE
    assert by_kind[K.FLY].safe_exit is tm.SafeExit.HOLD
    assert by_kind[K.ROLL].safe_exit is tm.SafeExit.STOP_ROLLERS
    assert by_kind[K.INSPECT].safe_exit is tm.SafeExit.RETRACT_ARM
    no_disarm = tm.build_phases(
        inspection_plan(1), dataclasses.replace(CONFIG, disarm_on_array=False)
    )
    assert Check.DISARMED not in no_disarm[3].checks


def test_timeouts_grow_with_the_segment_length() -> None:
    cfg = TaskConfig(
        phase_timeout_s=10.0, cruise_speed_m_s=1.0, roll_speed_m_s=0.1, timeout_margin=3.0
    )
    plan = inspection_plan(1)
    long_fly = plan.segments[1].model_copy(update={"length_m": 100.0})
    plan = plan.model_copy(update={"segments": [plan.segments[0], long_fly, *plan.segments[2:]]})
    phases = tm.build_phases(plan, cfg)
    assert phases[1].timeout_s == pytest.approx(300.0)
    assert phases[3].timeout_s == pytest.approx(3.0 * 1.2 / 0.1)  # 1.2 m roll
    assert phases[0].timeout_s == 10.0


def test_config_comes_from_the_mission_section() -> None:
    cfg = TaskConfig.from_mission(Mission(on_arm_fault="abort", link_lost_timeout_s=4.0))
    assert cfg.on_arm_fault == "abort"
    assert cfg.link_lost_timeout_s == 4.0


def _seg(kind: K, array: str | None = None) -> Segment:
    return Segment(kind=kind, waypoints_e=[(0.0, 0.0, 0.0)], array=array)


@pytest.mark.parametrize(
    ("segments", "message"),
    [
        ([], "no segments"),
        ([_seg(K.FLY)], "fly cannot come first"),
        ([_seg(K.TAKEOFF), _seg(K.ROLL, "a")], "roll cannot come after takeoff"),
        ([_seg(K.TAKEOFF), _seg(K.FLY), _seg(K.LAND, "a")], "must end landing at home"),
        ([_seg(K.TAKEOFF), _seg(K.LAND), _seg(K.ROLL)], "roll without an array"),
        (
            [_seg(K.TAKEOFF), _seg(K.FLY), _seg(K.LAND, "a"), _seg(K.FLY)],
            "fly cannot come after land",
        ),
    ],
)
def test_plans_that_cannot_be_flown_are_refused(segments: list[Segment], message: str) -> None:
    plan = Plan(
        scenario="x",
        mode="exact",
        segments=segments,
        cost=0.0,
        distance_flown_m=0.0,
        distance_rolled_m=0.0,
        energy_j=0.0,
    )
    with pytest.raises(PlanError, match=message):
        tm.build_phases(plan, CONFIG)


# ------------------------------------------------------------------ a faithful runner


def completion(action: Action) -> Event | None:
    """What a runner that succeeds at everything reports back for an action."""
    if isinstance(action, StartPhase):
        return PhaseDone(action.phase.index, action.epoch)
    if isinstance(action, Arm | Disarm | RetractArm | LandNow):
        return CommandDone(action.command, action.epoch)
    return None


def reports(action: Action) -> list[Event]:
    """Telemetry a real vehicle would send along with the completion."""
    if isinstance(action, StartPhase) and action.phase.kind is K.TAKEOFF:
        return [VehicleReport(armed=True, airborne=True)]
    if isinstance(action, StartPhase) and action.phase.kind is K.LAND:
        return [VehicleReport(armed=True, airborne=False)]
    if isinstance(action, LandNow):
        return [VehicleReport(armed=True, airborne=False)]
    return []


@dataclass
class Trace:
    state: MissionState
    actions: list[Action] = field(default_factory=list)

    def feed(self, event: Event) -> tuple[Action, ...]:
        self.state, out = tm.step(self.state, event)
        self.actions += out
        return out

    def run(self, first: Iterable[Action], until: Any = None, limit: int = 500) -> None:
        """Complete every step-starting action until `until(action)` is true (not completed)."""
        todo = list(first)
        for _ in range(limit):
            if not todo:
                return
            a = todo.pop(0)
            if until is not None and until(a):
                return
            for r in reports(a):
                todo += self.feed(r)
            c = completion(a)
            if c is not None:
                todo += self.feed(c)
        raise AssertionError("runner did not settle")

    def started(self) -> list[int]:
        return [a.phase.index for a in self.actions if isinstance(a, StartPhase)]


def started_phase(n: int) -> Any:
    return lambda a: isinstance(a, StartPhase) and a.phase.index == n


def run_to(phase: int, config: TaskConfig = CONFIG, phases: Sequence[Phase] = PAPER) -> Trace:
    """A trace whose machine has just started `phase` (its completion not yet reported)."""
    t = Trace(
        tm.initial_state(
            tm.build_phases(inspection_plan(2), config) if config is not CONFIG else phases, config
        )
    )
    t.run(t.feed(Start()), until=started_phase(phase))
    assert t.state.mode is Mode.RUNNING
    assert isinstance(t.state.current, Phase) and t.state.current.index == phase
    return t


def finishes(actions: Iterable[Action]) -> list[Finish]:
    return [a for a in actions if isinstance(a, Finish)]


def test_nominal_mission_runs_the_13_phases_in_order() -> None:
    t = Trace(tm.initial_state(PAPER, CONFIG))
    first = t.feed(Start())
    assert isinstance(first[0], Arm)
    assert isinstance(first[1], SetTimer) and first[1].epoch == first[0].epoch
    t.run(first)
    assert t.state.mode is Mode.COMPLETED
    assert t.started() == list(range(13))
    assert t.state.done_phases == tuple(range(13))
    assert finishes(t.actions) == [Finish(Outcome.SUCCESS, "mission complete")]
    assert not t.state.facts.armed and not t.state.facts.airborne
    # disarmed before each roll, armed before each take-off
    kinds = [
        type(a).__name__ if not isinstance(a, StartPhase) else a.phase.index
        for a in t.actions
        if isinstance(a, StartPhase | Arm | Disarm)
    ]
    assert kinds == [
        "Arm",
        0,
        1,
        2,
        "Disarm",
        3,
        4,
        "Arm",
        5,
        6,
        7,
        "Disarm",
        8,
        9,
        "Arm",
        10,
        11,
        12,
        "Disarm",
    ]
    # every step-starting action comes with its timer
    timers = [a for a in t.actions if isinstance(a, SetTimer)]
    assert len(timers) == 19
    assert tm.describe(t.state) == "COMPLETED (mission complete)"


def test_progress_and_status_line() -> None:
    t = run_to(3)
    p = tm.progress(t.state)
    assert (p.phase_index, p.phase_count, p.title) == (3, 13, "roll to ip1 on array-1")
    assert p.waiting_for == "the rolling base to reach the last waypoint"
    assert tm.describe(t.state) == (
        "RUNNING phase 4/13 roll to ip1 on array-1: waiting for the rolling base to reach the "
        "last waypoint"
    )
    t.feed(OperatorPause())
    assert "waiting for the operator" in tm.describe(t.state)


def test_stale_completions_and_timeouts_are_ignored() -> None:
    t = run_to(1)
    before = t.state
    for ev in (
        PhaseDone(1, before.epoch - 1),
        PhaseDone(0, before.epoch),
        Timeout(before.epoch - 1),
        CommandDone(Command.ARM, before.epoch),
        PhaseFailed(2, before.epoch, "x"),
    ):
        assert t.feed(ev) == ()
    assert t.state.mode is Mode.RUNNING and t.state.cursor == before.cursor


# ------------------------------------------------------------------ failsafes, table-driven


def kinds_of(actions: Iterable[Action]) -> list[str]:
    return [type(a).__name__ for a in actions]


@dataclass(frozen=True)
class Case:
    name: str
    phase: int
    events: tuple[Event, ...]
    mode: Mode
    actions: tuple[str, ...]
    """Action types emitted by the last event, in order."""
    config: TaskConfig = CONFIG


CASES = [
    Case(
        "link lost flying", 1, (LinkLost(),), Mode.LINK_LOST, ("StopRollers", "StopArm", "SetTimer")
    ),
    Case(
        "link lost flying too long",
        1,
        (LinkLost(), Timeout(-1)),
        Mode.PILOT,
        ("CancelTimer", "StopRollers", "RetractArm", "HandToPilot", "Finish"),
    ),
    Case(
        "link back while flying",
        1,
        (LinkLost(), LinkRestored()),
        Mode.HOLD,
        ("Hold", "CancelTimer"),
    ),
    Case(
        "link lost on the array",
        3,
        (LinkLost(),),
        Mode.LINK_LOST,
        ("StopRollers", "StopArm", "CancelTimer"),
    ),
    Case(
        "link back on the array",
        3,
        (LinkLost(), LinkRestored()),
        Mode.ROLLERS_STOPPED,
        ("StopRollers", "CancelTimer"),
    ),
    Case(
        "pilot takes over",
        6,
        (PilotTakeover("POSCTL"),),
        Mode.PILOT,
        ("CancelTimer", "StopRollers", "RetractArm", "HandToPilot", "Finish"),
    ),
    Case(
        "pilot takes over while paused",
        6,
        (OperatorPause(), PilotTakeover()),
        Mode.PILOT,
        ("CancelTimer", "StopRollers", "RetractArm", "HandToPilot", "Finish"),
    ),
    Case("fix lost flying", 1, (FixLost("prism lost"),), Mode.HOLD, ("Hold", "SetTimer")),
    Case("fix lost landing", 2, (FixLost(),), Mode.HOLD, ("Hold", "SetTimer")),
    Case(
        "fix lost holding too long",
        1,
        (FixLost(), Timeout(-1)),
        Mode.PILOT,
        ("CancelTimer", "StopRollers", "RetractArm", "HandToPilot", "Finish"),
    ),
    Case(
        "fix back flying", 1, (FixLost(), FixRestored()), Mode.RUNNING, ("StartPhase", "SetTimer")
    ),
    Case("fix lost rolling", 3, (FixLost(),), Mode.ROLLERS_STOPPED, ("StopRollers", "CancelTimer")),
    Case(
        "fix back rolling", 3, (FixLost(), FixRestored()), Mode.RUNNING, ("StartPhase", "SetTimer")
    ),
    Case("fix lost inspecting", 4, (FixLost(),), Mode.RUNNING, ()),
    Case(
        "fix lost inspecting, then the take-off waits",
        4,
        (FixLost(), PhaseDone(4, -1)),
        Mode.ROLLERS_STOPPED,
        ("StopRollers", "CancelTimer"),
    ),
    Case(
        "fix lost while paused before the take-off from the array",
        5,
        (OperatorPause(), FixLost(), OperatorResume()),
        Mode.ROLLERS_STOPPED,
        ("StopRollers", "CancelTimer"),
    ),
    Case("fix lost during the take-off", 5, (FixLost(),), Mode.HOLD, ("Hold", "SetTimer")),
    Case(
        "offboard rejected",
        1,
        (OffboardRejected("no setpoints"),),
        Mode.HOLD,
        ("Hold", "CancelTimer"),
    ),
    Case(
        "offboard rejected, resume",
        1,
        (OffboardRejected(), OperatorResume()),
        Mode.RUNNING,
        ("StartPhase", "SetTimer"),
    ),
    Case(
        "arm collision, continue",
        4,
        (ArmCollision("tcp error 4 cm"),),
        Mode.RUNNING,
        ("StopArm", "StopRollers", "RetractArm", "SetTimer"),
    ),
    Case(
        "arm collision, abort",
        4,
        (ArmCollision(),),
        Mode.RETURNING,
        ("StopArm", "StopRollers", "StopRollers", "StopArm", "RetractArm", "SetTimer"),
        TaskConfig(on_arm_fault="abort"),
    ),
    Case(
        "servo fault, continue",
        4,
        (ServoFault("elbow", "overload"),),
        Mode.RUNNING,
        ("StopArm", "StopRollers", "RetractArm", "SetTimer"),
    ),
    Case(
        "arm does not retract, disarmed on the array",
        4,
        (ServoFault("elbow"), Timeout(-1)),
        Mode.ABORTED,
        ("StopRollers", "StopArm", "CancelTimer", "Finish"),
    ),
    Case(
        "arm does not retract, armed",
        4,
        (
            OperatorPause(),
            VehicleReport(armed=True, airborne=False),
            ServoFault("elbow"),
            OperatorResume(),
            Timeout(-1),
        ),
        Mode.ABORTING,
        ("StopRollers", "StopArm", "Disarm", "SetTimer"),
    ),
    Case(
        "low battery rolling",
        3,
        (LowBattery(0.2),),
        Mode.RETURNING,
        ("StopRollers", "StopArm", "RetractArm", "SetTimer"),
    ),
    Case(
        "low battery flying",
        6,
        (LowBattery(0.2),),
        Mode.RETURNING,
        ("Hold", "RetractArm", "SetTimer"),
    ),
    Case(
        "geofence flying",
        1,
        (GeofenceBreach("north fence"),),
        Mode.ABORTING,
        ("LandNow", "SetTimer"),  # no Hold: performed concurrently it could land after it
    ),
    Case(
        "geofence rolling",
        3,
        (GeofenceBreach(),),
        Mode.ABORTING,
        ("StopRollers", "StopArm", "RetractArm", "SetTimer"),
    ),
    Case(
        "take-off times out",
        5,
        (Timeout(-1),),
        Mode.ABORTING,
        ("StopRollers", "StopArm", "RetractArm", "SetTimer"),
    ),
    Case(
        "fly fails", 6, (PhaseFailed(6, -1, "offboard lost"),), Mode.HOLD, ("Hold", "CancelTimer")
    ),
    Case("land times out", 7, (Timeout(-1),), Mode.HOLD, ("Hold", "CancelTimer")),
    Case(
        "roll fails",
        8,
        (PhaseFailed(8, -1, "base not answering"),),
        Mode.ROLLERS_STOPPED,
        ("StopRollers", "CancelTimer"),
    ),
    Case(
        "inspect times out",
        9,
        (Timeout(-1),),
        Mode.RUNNING,
        ("StopArm", "StopRollers", "RetractArm", "SetTimer"),
    ),
    Case("pause flying", 1, (OperatorPause(),), Mode.PAUSED, ("Hold", "CancelTimer")),
    Case(
        "pause rolling",
        3,
        (OperatorPause(),),
        Mode.PAUSED,
        ("StopRollers", "StopArm", "CancelTimer"),
    ),
    Case(
        "resume", 3, (OperatorPause(), OperatorResume()), Mode.RUNNING, ("StartPhase", "SetTimer")
    ),
    Case(
        "resume twice",
        3,
        (OperatorPause(), OperatorResume(), OperatorResume()),
        Mode.RUNNING,
        ("Rejected",),
    ),
    Case("abort flying", 6, (OperatorAbort(),), Mode.ABORTING, ("LandNow", "SetTimer")),
    Case(
        "abort on the array",
        8,
        (OperatorAbort(),),
        Mode.ABORTING,
        ("StopRollers", "StopArm", "RetractArm", "SetTimer"),
    ),
    Case("abort twice", 8, (OperatorAbort(), OperatorAbort()), Mode.ABORTING, ("Rejected",)),
    Case(
        "return home from the array",
        4,
        (OperatorReturnHome(),),
        Mode.RETURNING,
        ("StopRollers", "StopArm", "RetractArm", "SetTimer"),
    ),
    Case(
        "return home while link lost",
        6,
        (LinkLost(), OperatorReturnHome()),
        Mode.RETURNING,
        ("Hold", "RetractArm", "SetTimer"),
    ),
]


def _resolve(event: Event, state: MissionState) -> Event:
    """Events written with epoch -1 in the table mean 'the current epoch'."""
    if getattr(event, "epoch", None) == -1:
        return dataclasses.replace(event, epoch=state.epoch)  # type: ignore[type-var]
    return event


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_failsafe_reaches_its_safe_state(case: Case) -> None:
    t = run_to(case.phase, case.config)
    if case.phase in (1, 2, 6, 7, 11):  # telemetry says airborne by now
        assert t.state.facts.airborne
    out: tuple[Action, ...] = ()
    for ev in case.events:
        out = t.feed(_resolve(ev, t.state))
    assert t.state.mode is case.mode, tm.describe(t.state)
    assert tuple(kinds_of(out)) == case.actions
    if case.mode in SUSPENDED_MODES:
        assert t.state.resume_mode in ACTIVE_MODES


def test_pilot_takeover_stops_commanding_and_finishes_once() -> None:
    t = run_to(6)
    t.feed(PilotTakeover())
    assert finishes(t.actions) == [Finish(Outcome.FAILURE, "the safety pilot took over")]
    assert [a for a in t.actions if isinstance(a, HandToPilot)]
    for ev in (OperatorResume(), PhaseDone(6, t.state.epoch), LinkLost(), LowBattery(0.1)):
        out = t.feed(ev)
        assert all(isinstance(a, Rejected) for a in out)
    assert t.state.mode is Mode.PILOT


def test_arm_fault_continue_skips_the_inspection_and_completes() -> None:
    t = run_to(4)
    t.run(t.feed(ServoFault("wrist_pitch", "overload")))
    assert t.state.mode is Mode.COMPLETED
    assert t.state.skipped_inspections == (4,)
    assert 4 not in t.state.done_phases and 9 in t.state.done_phases
    # The fault came during phase 4 (started once, never again); 5 to 12 ran once each.
    assert t.started() == list(range(13))
    (fin,) = finishes(t.actions)
    # phase index 4 is the console's "phase 5"
    assert fin.outcome is Outcome.SUCCESS and "skipped in phases [5]" in fin.reason


def test_arm_fault_abort_returns_home_and_lands() -> None:
    cfg = TaskConfig(on_arm_fault="abort")
    t = run_to(4, cfg)
    t.run(t.feed(ArmCollision()))
    assert t.state.mode is Mode.ABORTED
    returned = [a.phase for a in t.actions if isinstance(a, StartPhase) and a.phase.return_home]
    assert [p.kind for p in returned] == [K.TAKEOFF, K.FLY, K.LAND]
    assert returned[1].segment.waypoints_e == [(0.0, 0.0, 4.0)]  # above home
    assert returned[2].segment.waypoints_e == [(0.0, 0.0, 0.0)]  # home
    assert not t.state.facts.armed and not t.state.facts.airborne
    assert t.state.facts.on_array is None
    (fin,) = finishes(t.actions)
    assert fin == Finish(Outcome.FAILURE, "returned home: arm fault: arm collision")


def test_the_return_flight_climbs_to_the_cruise_height_before_it_descends_home() -> None:
    """The plan's last approach ends low over home: the return goes over it at cruise height.

    A straight line from an array's take-off point down to that approach can clip the
    array's edge (it did, in the compact scenario's low-battery return).
    """
    plan = inspection_plan(2)
    *rest, fly_home, land_home = plan.segments
    low = (0.0, 0.0, 1.0)
    plan = plan.model_copy(
        update={
            "segments": [
                *rest,
                fly_home.model_copy(update={"waypoints_e": [fly_home.waypoints_e[0], low]}),
                land_home.model_copy(update={"waypoints_e": [low, (0.0, 0.0, 0.0)]}),
            ]
        }
    )
    cfg = TaskConfig()
    t = Trace(tm.initial_state(tm.build_phases(plan, cfg), cfg))
    t.run(t.feed(Start()), until=started_phase(3))
    t.run(t.feed(OperatorReturnHome()))
    returned = [a.phase for a in t.actions if isinstance(a, StartPhase) and a.phase.return_home]
    fly = returned[1]
    assert fly.segment.waypoints_e == [(0.0, 0.0, 4.0), low]  # over home at cruise height
    # its timeout covers the longest dog-leg: from the farthest planned point across, then down
    assert fly.timeout_s >= (math.hypot(17.2, 3.0) + 3.0) / cfg.cruise_speed_m_s
    assert t.state.mode is Mode.ABORTED and t.state.facts.on_array is None


@pytest.mark.parametrize("phase", [0, 1, 3, 4, 6, 8, 11])
def test_low_battery_always_ends_home_landed_and_disarmed(phase: int) -> None:
    t = run_to(phase)
    t.run(t.feed(LowBattery(0.18)))
    assert t.state.mode is Mode.ABORTED
    assert not t.state.facts.armed and not t.state.facts.airborne
    assert t.state.facts.on_array is None
    assert finishes(t.actions)[-1].reason == "returned home: low battery (18%)"


@pytest.mark.parametrize("phase", list(range(13)))
def test_abort_ends_landed_and_disarmed_from_every_phase(phase: int) -> None:
    t = run_to(phase)
    t.run(t.feed(OperatorAbort()))
    assert t.state.mode is Mode.ABORTED
    assert not t.state.facts.armed and not t.state.facts.airborne
    assert finishes(t.actions) == [Finish(Outcome.FAILURE, "operator abort")]


def test_abort_that_cannot_land_hands_to_the_pilot() -> None:
    t = run_to(6)
    out = t.feed(OperatorAbort())
    land = next(a for a in out if isinstance(a, LandNow))
    t.feed(CommandFailed(Command.LAND_NOW, land.epoch, "land rejected"))
    assert t.state.mode is Mode.PILOT
    assert "abort could not complete" in t.state.reason


def test_px4_disarming_by_itself_before_take_off_re_arms() -> None:
    t = run_to(5)  # take-off from array-1 started: pause it, PX4 disarms on the ground
    t.feed(OperatorPause())
    t.feed(VehicleReport(armed=False, airborne=False))
    out = t.feed(OperatorResume())
    assert kinds_of(out) == ["Arm", "SetTimer"]
    t.run(out)
    assert t.state.mode is Mode.COMPLETED


def test_link_back_mid_return_take_off_judges_the_step_by_the_fresh_facts() -> None:
    t = run_to(3)  # rolling on array-1
    t.run(t.feed(OperatorReturnHome()), until=lambda a: isinstance(a, StartPhase))
    assert t.state.mode is Mode.RETURNING
    takeoff = t.state.current
    assert isinstance(takeoff, Phase) and takeoff.kind is K.TAKEOFF
    t.feed(LinkLost())  # the take-off climbs on while the link is down
    assert t.state.mode is Mode.LINK_LOST
    out = t.feed(LinkRestored(armed=True, airborne=True))
    # no second take-off: the first completed while suspended; the return flight goes on
    started = [a.phase for a in out if isinstance(a, StartPhase)]
    assert [p.kind for p in started] == [K.FLY] and started[0].return_home
    assert takeoff.index in t.state.done_phases
    t.run(out)
    assert t.state.mode is Mode.ABORTED and not t.state.facts.airborne
    assert t.state.reason == "returned home: operator request"  # not the link's


def test_link_back_on_the_array_still_on_the_array_holds_the_rollers() -> None:
    t = run_to(3)
    t.feed(LinkLost())
    out = t.feed(LinkRestored(armed=False, airborne=False))
    assert t.state.mode is Mode.ROLLERS_STOPPED and kinds_of(out) == ["StopRollers", "CancelTimer"]


def test_armed_on_the_array_disarms_before_rolling() -> None:
    t = run_to(3)
    t.feed(OperatorPause())
    t.feed(VehicleReport(armed=True, airborne=False))
    out = t.feed(OperatorResume())
    assert kinds_of(out) == ["Disarm", "SetTimer"]


def test_entry_check_failure_takes_the_safe_exit() -> None:
    t = run_to(6)  # flying to array-2; telemetry says landed: fly cannot be resumed
    t.feed(OperatorPause())
    t.feed(VehicleReport(armed=True, airborne=False))
    t.feed(OperatorResume())
    assert t.state.mode is Mode.HOLD
    assert "entry check failed (airborne)" in t.state.faults[-1]


def test_start_refused_with_low_battery_and_operator_requests_refused_when_idle() -> None:
    s = tm.initial_state(PAPER, CONFIG)
    s, out = tm.step(s, LowBattery(0.1))
    s, out = tm.step(s, Start())
    assert out == (Rejected("start", "battery low"),)
    for ev in (OperatorPause(), OperatorResume(), OperatorAbort(), OperatorReturnHome()):
        s, out = tm.step(s, ev)
        assert s.mode is Mode.IDLE and kinds_of(out) == ["Rejected"]


def test_base_teleop_only_landed_disarmed_and_not_running() -> None:
    t = run_to(3)
    assert tm.base_teleop_refusal(t.state) is not None
    t.feed(OperatorPause())
    assert tm.base_teleop_refusal(t.state) is None
    t2 = run_to(1)
    t2.feed(OperatorPause())
    assert tm.base_teleop_refusal(t2.state) == "the vehicle is airborne"


def test_the_table_covers_every_failsafe_in_every_non_terminal_mode() -> None:
    for mode in (*ACTIVE_MODES, *SUSPENDED_MODES):
        for ev in (
            PilotTakeover,
            LowBattery,
            GeofenceBreach,
            ArmCollision,
            ServoFault,
            OperatorAbort,
            Timeout,
        ):
            assert (mode, ev) in TRANSITIONS, (mode, ev)
    assert not [k for k in TRANSITIONS if k[0] in TERMINAL_MODES]


# ------------------------------------------------------------------ random event sequences

EPOCH_SHIFT = st.sampled_from([0, 0, 0, -1, 1])


@st.composite
def events(draw: st.DrawFn) -> Any:
    """An event template; epochs are relative to the state's when the event is fed."""
    return draw(
        st.one_of(
            st.builds(VehicleReport, st.booleans(), st.booleans()),
            st.tuples(st.just("phase_done"), EPOCH_SHIFT),
            st.tuples(st.just("phase_failed"), EPOCH_SHIFT),
            st.tuples(st.just("command_done"), EPOCH_SHIFT),
            st.tuples(st.just("command_failed"), EPOCH_SHIFT),
            st.tuples(st.just("timeout"), EPOCH_SHIFT),
            st.sampled_from(
                [
                    Start(),
                    LinkLost(),
                    LinkRestored(),
                    PilotTakeover(),
                    FixLost(),
                    FixRestored(),
                    OffboardRejected(),
                    ArmCollision(),
                    ServoFault("elbow"),
                    LowBattery(0.2),
                    GeofenceBreach(),
                    OperatorPause(),
                    OperatorResume(),
                    OperatorAbort(),
                    OperatorReturnHome(),
                    tm.DefectFound((1.0, 2.0, 1.3), "array-1", 0, "crack"),
                ]
            ),
        )
    )


def realise(template: Any, state: MissionState) -> Event:
    if not isinstance(template, tuple):
        return template  # type: ignore[no-any-return]
    kind, shift = template
    epoch = state.epoch + shift
    s = state.current
    phase = s.index if isinstance(s, Phase) else 0
    command = s if isinstance(s, Command) else Command.ARM
    return {
        "phase_done": PhaseDone(phase, epoch),
        "phase_failed": PhaseFailed(phase, epoch, "random"),
        "command_done": CommandDone(command, epoch),
        "command_failed": CommandFailed(command, epoch, "random"),
        "timeout": Timeout(epoch),
    }[kind]


def check_invariants(before: MissionState, after: MissionState, out: tuple[Action, ...]) -> None:
    assert after.mode in Mode
    assert 0 <= after.cursor <= len(after.program)
    assert after.epoch >= before.epoch
    if after.mode in ACTIVE_MODES:
        assert after.current is not None
    if after.mode in SUSPENDED_MODES:
        assert after.resume_mode in ACTIVE_MODES
    if before.terminal:
        assert after.mode is before.mode
        assert all(isinstance(a, Rejected) for a in out)
    fins = finishes(out)
    if after.terminal and not before.terminal:
        assert len(fins) == 1
        assert (fins[0].outcome is Outcome.SUCCESS) == (after.mode is Mode.COMPLETED)
        if after.mode in (Mode.COMPLETED, Mode.ABORTED):
            assert not after.facts.armed and not after.facts.airborne
        if after.mode is Mode.PILOT:
            assert [a for a in out if isinstance(a, HandToPilot)]
    else:
        assert fins == []
    for a in out:
        if isinstance(a, StartPhase):
            assert a.epoch == after.epoch and after.current is a.phase
            assert tm.failed_checks(a.phase.checks, after.facts) == ()
        elif isinstance(a, Arm | Disarm | LandNow) or (
            isinstance(a, RetractArm) and after.mode is not Mode.PILOT
        ):
            assert a.epoch == after.epoch and after.current is a.command
            assert tm.failed_checks(tm.step_checks(a.command), after.facts) == ()
        elif isinstance(a, SetTimer):
            assert a.epoch == after.epoch and a.timeout_s > 0
    if any(isinstance(a, StartPhase | Arm | Disarm | LandNow) for a in out):
        assert after.mode in ACTIVE_MODES
    # The runner performs a batch's actions concurrently: a Hold beside a flight-mode
    # command could reach PX4 after it and cancel it.
    if any(isinstance(a, Hold) for a in out):
        assert not any(
            isinstance(a, LandNow)
            or (isinstance(a, StartPhase) and a.phase.kind in (K.TAKEOFF, K.FLY, K.LAND))
            for a in out
        ), out


# ~12 s of CPU: on a loaded 2-core machine that is minutes of wall time
@pytest.mark.timeout(900)
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(events(), max_size=60), st.sampled_from(["continue", "abort"]))
def test_random_event_sequences_keep_the_machine_valid(templates: list[Any], on_fault: str) -> None:
    cfg = TaskConfig(on_arm_fault=on_fault)  # type: ignore[arg-type]
    state = tm.initial_state(PAPER, cfg)
    for template in templates:
        ev = realise(template, state)
        new, out = tm.step(state, ev)
        check_invariants(state, new, out)
        state = new
    tm.describe(state)
    tm.progress(state)


# ------------------------------------------------------------------ closed loop with a vehicle


@dataclass
class Vehicle:
    """The truth the machine never sees directly: what a faithful runner and PX4 would do."""

    armed: bool = False
    airborne: bool = False
    where: str = "home"
    arm_deployed: bool = False
    pilot: bool = False
    violations: list[str] = field(default_factory=list)
    now: int = 0
    """The harness's tick."""
    air_changed_at: int = -1000
    """The tick the vehicle last took off or touched down."""

    def report(self) -> VehicleReport:
        return VehicleReport(self.armed, self.airborne)

    def _repeats_the_last_manoeuvre(self, kind: K) -> bool:
        """Take-off (landing) started again before telemetry could show it had happened:
        the runner cannot know either; the command reaches PX4 as it finishes that very
        manoeuvre, and changes nothing."""
        recent = self.now - self.air_changed_at < TELEMETRY_LAG_TICKS
        return recent and (self.airborne if kind is K.TAKEOFF else not self.airborne)

    def perform(self, a: Action, fail: bool) -> list[Event]:
        out: list[Event] = []
        if self.pilot:
            return out
        if isinstance(a, StartPhase):
            p = a.phase
            if (
                p.kind in (K.TAKEOFF, K.LAND)
                and self.armed
                and self._repeats_the_last_manoeuvre(p.kind)
            ):
                return [PhaseDone(p.index, a.epoch)]
            if p.kind is K.TAKEOFF:
                if self.airborne or self.arm_deployed:
                    self.violations.append(
                        f"take-off {p.index} air={self.airborne} arm={self.arm_deployed}"
                    )
                if not self.armed:  # PX4 disarmed by itself meanwhile: it refuses
                    return [PhaseFailed(p.index, a.epoch, "not armed")]
            elif p.kind in (K.FLY, K.LAND):
                if not self.airborne:
                    self.violations.append(f"{p.kind} {p.index} on the ground")
            elif self.airborne or self.armed:
                self.violations.append(f"{p.kind} {p.index} armed={self.armed} air={self.airborne}")
            if fail:
                return [PhaseFailed(p.index, a.epoch, "injected")]
            if p.kind is K.TAKEOFF:
                self.airborne, self.where, self.air_changed_at = True, "air", self.now
                out.append(self.report())
            elif p.kind is K.LAND:
                self.airborne, self.where = False, p.segment.array or "home"
                self.air_changed_at = self.now
                out.append(self.report())
            elif p.kind is K.INSPECT:
                self.arm_deployed = False  # deployed and retrieved
            out.append(PhaseDone(p.index, a.epoch))
        elif isinstance(a, Arm | Disarm | LandNow | RetractArm):
            if fail:
                return [CommandFailed(a.command, a.epoch, "injected")]
            if isinstance(a, Arm):
                if self.airborne:
                    self.violations.append("arm in the air")
                self.armed = True
            elif isinstance(a, Disarm):
                if self.airborne:
                    self.violations.append("disarm in the air")
                self.armed = False
            elif isinstance(a, LandNow):
                self.airborne, self.air_changed_at = False, self.now
                self.where = "somewhere" if self.where == "air" else self.where
            else:
                self.arm_deployed = False
            out += [self.report(), CommandDone(a.command, a.epoch)]
        elif isinstance(a, HandToPilot):
            self.pilot = True
        return out


TELEMETRY_LAG_TICKS = 2
"""Ticks between a change of the vehicle's state and the telemetry showing it."""

DISTURBANCES = st.sampled_from(
    [
        "link",
        "fix",
        "pilot",
        "offboard",
        "collision",
        "servo",
        "battery",
        "geofence",
        "pause",
        "abort",
        "return",
        "fail",
        "timeout",
        "auto_disarm",
    ]
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.tuples(st.integers(0, 80), DISTURBANCES), max_size=8),
    st.sampled_from(["continue", "abort"]),
    st.integers(1, 3),
    st.lists(st.sampled_from(["resume", "abort", "return"]), min_size=1, max_size=5),
)
# Found by CI: the link drops while the return flight's take-off climbs; on its return the
# machine took off again with the vehicle already in the air.
@example([(11, "link"), (11, "return"), (15, "link")], "continue", 1, ["resume"])
# Found by `make fuzz`: the same with the return's landing, which touched down unseen;
# and a fix lost and back while the take-off climbed (before the monitor saw it airborne).
@example([(11, "offboard"), (12, "fix")], "continue", 1, ["resume"])
@example(
    [(10, "pause"), (19, "collision"), (19, "collision"), (19, "collision"), (21, "link")],
    "continue",
    1,
    ["return"],
)
def test_closed_loop_every_run_ends_in_a_safe_state(
    disturbances: list[tuple[int, str]], on_fault: str, n_points: int, operator: list[str]
) -> None:
    cfg = TaskConfig(on_arm_fault=on_fault)  # type: ignore[arg-type]
    phases = tm.build_phases(inspection_plan(n_points), cfg)
    state = tm.initial_state(phases, cfg)
    v = Vehicle()
    inbox: list[Event] = [Start()]
    later: list[tuple[int, Event]] = []
    timer: int | None = None
    fail_next = False
    finish: list[Finish] = []
    by_tick: dict[int, list[str]] = {}
    for tick, what in disturbances:
        by_tick.setdefault(tick, []).append(what)
    ops = iter([*operator, "resume"] * 20)  # an operator who eventually says resume
    link_up = True
    reported = last_truth = (v.armed, v.airborne)
    truth_since = 0
    for tick in range(3000):
        v.now = tick
        for what in by_tick.pop(tick, []):
            if what == "link":
                inbox.append(LinkLost())
                later.append((tick + 3, LinkRestored()))
            elif what == "fix":
                inbox.append(FixLost())
                later.append((tick + 2, FixRestored()))
            elif what == "fail":
                fail_next = True
            elif what == "timeout" and timer is not None:
                inbox.append(Timeout(timer))
            elif what == "auto_disarm" and v.armed and not v.airborne:
                v.armed = False
                inbox.append(v.report())
            else:
                inbox.append(
                    {
                        "pilot": PilotTakeover(),
                        "offboard": OffboardRejected(),
                        "collision": ArmCollision(),
                        "servo": ServoFault("elbow"),
                        "battery": LowBattery(0.2),
                        "geofence": GeofenceBreach(),
                        "pause": OperatorPause(),
                        "abort": OperatorAbort(),
                        "return": OperatorReturnHome(),
                        "timeout": Timeout(-99),
                        "auto_disarm": VehicleReport(v.armed, v.airborne),
                    }[what]
                )
        for due, ev in list(later):
            if due <= tick:
                later.remove((due, ev))
                inbox.append(ev)
        if not inbox:
            if state.terminal:
                break
            # Nothing pending: the timer fires, or the operator acts.
            if state.mode in SUSPENDED_MODES and not later:
                if timer is not None:
                    inbox.append(Timeout(timer))
                else:
                    inbox.append(
                        {
                            "resume": OperatorResume(),
                            "abort": OperatorAbort(),
                            "return": OperatorReturnHome(),
                        }[next(ops)]
                    )
            elif timer is not None and not later:
                inbox.append(Timeout(timer))
            continue
        ev = inbox.pop(0)
        if isinstance(ev, LinkRestored):
            # The runner samples the telemetry sent since the link came back and steps the
            # machine with it at once (MissionRunner.submit is synchronous).
            ev = LinkRestored(v.armed, v.airborne)
        batch: list[Event] = [ev]
        truth = (v.armed, v.airborne)
        if truth != last_truth:  # changed by the actions performed since the last tick
            last_truth, truth_since = truth, tick - 1
        if link_up and truth != reported and tick - truth_since >= TELEMETRY_LAG_TICKS:
            # The runner's 10 Hz monitor reports a change of the vehicle's state once its
            # telemetry shows it, ahead of whatever this harness still has queued.
            batch.insert(0, v.report())
        for e in batch:
            if isinstance(e, VehicleReport):
                reported = (e.armed, e.airborne)
            elif isinstance(e, LinkLost | LinkRestored):
                link_up = isinstance(e, LinkRestored)
            new, out = tm.step(state, e)
            check_invariants(state, new, out)
            state = new
            for a in out:
                if isinstance(a, SetTimer):
                    timer = a.epoch
                elif isinstance(a, CancelTimer):
                    timer = None
                elif isinstance(a, Finish):
                    finish.append(a)
                elif isinstance(a, Arm | Disarm | LandNow | RetractArm | StartPhase):
                    inbox += v.perform(a, fail_next)
                    fail_next = False
                elif isinstance(a, Hold | StopRollers | StopArm | HandToPilot | Rejected):
                    v.perform(a, False)
    assert state.terminal, tm.describe(state)
    assert len(finish) == 1
    assert v.violations == []
    if state.mode is Mode.PILOT:
        assert v.pilot
    else:
        assert not v.armed and not v.airborne, (state.mode, v)
    if state.mode is Mode.COMPLETED:
        assert v.where == "home"
        assert set(state.done_phases) | set(state.skipped_inspections) == set(range(len(phases)))


def test_progress_names_the_command_steps_after_their_phase() -> None:
    t = run_to(2)  # landing on array-1
    out = t.feed(PhaseDone(2, t.state.epoch))
    assert kinds_of(out) == ["Disarm", "SetTimer"]
    assert tm.describe(t.state) == (
        "RUNNING phase 3/13 land on array-1 (disarm): waiting for the autopilot to disarm"
    )


def test_defects_are_marked_with_their_phase_and_kept_for_the_summary() -> None:
    t = run_to(4)
    found = tm.DefectFound((9.3, 2.9, 1.32), "array-1", 1, "corrosion", 0.02)
    out = t.feed(found)
    assert out == (tm.MarkDefect(tm.MarkedDefect(1, 4, found)),)
    t.run(t.feed(PhaseDone(4, t.state.epoch)))
    assert t.state.mode is Mode.COMPLETED
    assert [d.found.position_e for d in t.state.defects] == [(9.3, 2.9, 1.32)]


FAILSAFES: dict[str, tuple[Event, frozenset[Mode]]] = {
    "link_lost": (LinkLost(), frozenset({Mode.LINK_LOST})),
    "pilot_takeover": (PilotTakeover(), frozenset({Mode.PILOT})),
    "fix_lost": (FixLost(), frozenset({Mode.HOLD, Mode.ROLLERS_STOPPED, Mode.RUNNING})),
    "offboard_rejected": (OffboardRejected(), frozenset({Mode.HOLD, Mode.RUNNING})),
    "arm_collision": (ArmCollision(), frozenset({Mode.RUNNING, Mode.RETURNING})),
    "servo_fault": (ServoFault("shoulder_pitch"), frozenset({Mode.RUNNING, Mode.RETURNING})),
    "low_battery": (LowBattery(0.2), frozenset({Mode.RETURNING})),
    "geofence_breach": (GeofenceBreach(), frozenset({Mode.ABORTING})),
}


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 60), st.sampled_from(sorted(FAILSAFES)), st.sampled_from(["continue", "abort"])
)
def test_a_failsafe_anywhere_in_the_mission_reaches_its_safe_state(
    completions: int, name: str, on_fault: str
) -> None:
    cfg = TaskConfig(on_arm_fault=on_fault)  # type: ignore[arg-type]
    t = Trace(tm.initial_state(tm.build_phases(inspection_plan(2), cfg), cfg))
    todo = list(t.feed(Start()))
    while completions > 0 and todo and not t.state.terminal:
        a = todo.pop(0)
        for r in reports(a):
            todo += t.feed(r)
        c = completion(a)
        if c is not None:
            todo += t.feed(c)
            completions -= 1
    if t.state.terminal:
        return
    before = t.state
    event, safe = FAILSAFES[name]
    out = t.feed(event)
    s = t.state
    assert s.mode in safe, (name, tm.describe(before), tm.describe(s))
    if name == "fix_lost" and s.mode is Mode.RUNNING:
        assert not (isinstance(s.current, Phase) and Check.FIX in s.current.checks)
    if name == "offboard_rejected" and s.mode is Mode.RUNNING:
        assert not before.facts.airborne  # only a flying phase holds
    if name in ("arm_collision", "servo_fault"):
        assert StopArm() in out
        if on_fault == "continue":
            assert s.mode is Mode.RUNNING and s.current is Command.RETRACT_ARM
        else:
            assert s.mode is Mode.RETURNING and s.program[0] is Command.RETRACT_ARM
    if name == "low_battery":
        assert s.program[-1] is Command.DISARM
        kinds = [p.kind for p in s.program if isinstance(p, Phase)]
        assert kinds in ([], [K.FLY, K.LAND], [K.TAKEOFF, K.FLY, K.LAND])
        assert (K.TAKEOFF in kinds) == (
            not before.facts.airborne and before.facts.on_array is not None
        )
    if name == "pilot_takeover":
        assert any(isinstance(a, HandToPilot) for a in out)
    # and from there a faithful runner (and an operator who resumes) finishes safely
    out = (*todo, *out)  # what was still pending (stale epochs are ignored)
    for _ in range(5):
        t.run(out)
        if t.state.terminal:
            break
        out = t.feed(
            LinkRestored()
            if t.state.mode is Mode.LINK_LOST
            else FixRestored()
            if t.state.hold_reason is tm.HoldReason.FIX
            else OperatorResume()
        )
    assert t.state.terminal, tm.describe(t.state)
    if t.state.mode is not Mode.PILOT:
        assert not t.state.facts.armed and not t.state.facts.airborne


# ------------------------------------------------------------------ arm out


def _fail_retract(t: Trace, out: Sequence[Action]) -> tuple[Action, ...]:
    retract = next(a for a in out if isinstance(a, RetractArm))
    return t.feed(CommandFailed(Command.RETRACT_ARM, retract.epoch, "herkulex chain: silent"))


@pytest.mark.parametrize(
    ("name", "config", "fault"),
    [
        ("inspect fails, continue", CONFIG, ServoFault("elbow", "no answer")),
        ("inspect fails, return home", TaskConfig(on_arm_fault="abort"), ServoFault("elbow")),
        ("low battery while inspecting", CONFIG, LowBattery(0.1)),
        ("operator abort while inspecting", CONFIG, OperatorAbort()),
    ],
)
def test_a_retract_that_fails_leaves_the_robot_landed_disarmed_and_says_arm_out(
    name: str, config: TaskConfig, fault: Event
) -> None:
    t = run_to(4, config)  # inspect ip1, on array-1, disarmed
    out = t.feed(fault)
    n = len(t.actions)
    t.run(_fail_retract(t, out))
    assert t.state.mode is Mode.ABORTED, name
    assert t.state.facts.arm_out and not t.state.facts.armed and not t.state.facts.airborne
    assert t.state.reason.startswith("arm out: "), t.state.reason
    assert finishes(t.actions)[-1].reason.startswith("arm out: ")
    # Nothing armed or took off after the retract failed.
    assert not any(isinstance(a, Arm) for a in t.actions[n:])
    assert not any(isinstance(a, StartPhase) and a.phase.kind is K.TAKEOFF for a in t.actions[n:])
    assert "arm out" in tm.describe(t.state)


def test_a_retract_that_fails_in_the_air_goes_to_the_pilot() -> None:
    t = run_to(1)  # flying
    _fail_retract(t, t.feed(LowBattery(0.1)))  # the return starts with a retract
    assert t.state.mode is Mode.PILOT and t.state.reason.startswith("arm out: ")


def test_arm_out_refuses_start_and_blocks_arming_and_take_off() -> None:
    t = Trace(tm.initial_state(PAPER, CONFIG))
    t.feed(ArmOut("found between the pipes"))
    out = t.feed(Start())
    assert t.state.mode is Mode.IDLE
    assert out == (Rejected("start", "arm out: bring the arm to rest first"),)
    assert "[arm out]" in tm.describe(t.state)  # STATUS=
    status = mission_status(t.state)  # pipebotctl status
    assert status.arm_out and "ARM OUT" in format_status(status)
    assert not mission_status(tm.initial_state(PAPER, CONFIG)).arm_out
    out_facts = tm.VehicleFacts(arm_out=True)
    assert Check.ARM_STOWED in tm.failed_checks(tm.step_checks(Command.ARM), out_facts)
    assert Check.ARM_STOWED in tm.failed_checks(PAPER[5].checks, out_facts)
