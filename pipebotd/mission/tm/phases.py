"""The mission's phases and commands, built from the plan: checks, timeouts, safe exits."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from pipebotd.config.models import Mission
from pipebotd.planning.plan import Plan, Segment, SegmentKind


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
