"""The transitions: ``step(state, event) -> (state, actions)`` over the table ``TRANSITIONS``."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from pipebotd.mission.tm.actions import (
    _COMMAND_ACTION,
    Action,
    CancelTimer,
    Finish,
    HandToPilot,
    Hold,
    MarkDefect,
    MarkedDefect,
    Outcome,
    Rejected,
    RetractArm,
    SetTimer,
    StartPhase,
    StopArm,
    StopRollers,
)
from pipebotd.mission.tm.events import (
    ArmCollision,
    CommandDone,
    CommandFailed,
    DefectFound,
    Event,
    FixLost,
    FixRestored,
    GeofenceBreach,
    LinkLost,
    LinkRestored,
    LowBattery,
    OffboardRejected,
    OperatorAbort,
    OperatorPause,
    OperatorResume,
    OperatorReturnHome,
    PhaseDone,
    PhaseFailed,
    PilotTakeover,
    ServoFault,
    Start,
    Timeout,
)
from pipebotd.mission.tm.phases import (
    _SAFE_EXIT,
    _WAITS_FOR,
    Check,
    Command,
    Phase,
    SafeExit,
    Step,
    _checks,
    _timeout_s,
)
from pipebotd.mission.tm.state import (
    ACTIVE_MODES,
    ARM_OUT,
    SUSPENDED_MODES,
    HoldReason,
    MissionState,
    Mode,
    Result,
    _already_done,
    _step_matches,
    _update_facts,
    failed_checks,
    step_checks,
    step_timeout_s,
    step_waits_for,
)
from pipebotd.planning.plan import Segment, SegmentKind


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
            # numbered as the console shows phases (1-based)
            skipped = [i + 1 for i in state.skipped_inspections]
            reason += f" (inspections skipped in phases {skipped})"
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
