"""What the state tells the operator: the progress, the one-line description, refusals."""

from __future__ import annotations

from dataclasses import dataclass

from pipebotd.mission.tm.phases import _COMMAND_WORDS, Command, Phase
from pipebotd.mission.tm.state import (
    ACTIVE_MODES,
    ARM_OUT,
    SUSPENDED_MODES,
    HoldReason,
    MissionState,
    Mode,
    step_waits_for,
)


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
