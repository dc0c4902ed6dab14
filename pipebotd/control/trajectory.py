"""50 Hz trajectory generator: Cartesian references → IK (Eq. 9) → servo goals + playtime.

The servos run their own trapezoidal profile towards each goal and a new goal
replaces the running profile (``servo_model.py``). §III-C sends each goal "at the
midpoint of the trapezoidal velocity profile": the rule made explicit here is

    MIDPOINT:        playtime = 2·Δt,  goal = q_ref(t + playtime)

so when the next goal arrives, Δt later, the servo is halfway along its profile —
cruising at the reference speed, on the reference (q_ref(t + Δt) for a steady motion)
— and the new profile carries on from there with no stop in between. The comparison:

    END_OF_PROFILE:  playtime = Δt,    goal = q_ref(t + playtime)

lands each goal at the end of its profile, so the servo brakes to a stop and starts
again every period: the acceleration peaks the rule avoids. Playtimes are rounded to
``playtime_quantum_s`` (the HerkuleX counts 11.2 ms ticks) — to the nearest tick for
MIDPOINT (2 × 20 ms → 4 ticks, 44.8 ms), down for END_OF_PROFILE so the profile is over
before the next goal (20 ms → 1 tick) — and the goal is looked up at the rounded
playtime, so the two stay consistent.

The whole trajectory is solved and checked (reach, joint limits, joint speeds) when the
generator is built: an impossible trajectory fails before the arm moves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Protocol

import numpy as np

from pipebotd.control.arm import ALL_JOINTS, ArmJoints, ArmKinematics, JointLimitError
from pipebotd.frames import Vec

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl

HERKULEX_TICK_S = 0.0112
MAX_PLAYTIME_TICKS = 255


class GoalTiming(StrEnum):
    MIDPOINT = "midpoint"
    END_OF_PROFILE = "end_of_profile"


def playtime_for(timing: GoalTiming, period_s: float, quantum_s: float = HERKULEX_TICK_S) -> float:
    """The playtime sent with every goal under ``timing`` (see the module docstring)."""
    if timing is GoalTiming.MIDPOINT:
        nominal = 2.0 * period_s
        if quantum_s <= 0:
            return nominal
        ticks = round(nominal / quantum_s)
    else:
        # The profile must be over before the next goal arrives: round down.
        if quantum_s <= 0:
            return period_s
        ticks = math.floor(period_s / quantum_s + 1e-9)
    return max(1, min(MAX_PLAYTIME_TICKS, ticks)) * quantum_s


def timing_from_config(cfg: ArmControl) -> GoalTiming:
    return GoalTiming(cfg.goal_timing)


def max_speeds_from_config(cfg: ArmControl) -> dict[str, float]:
    """Joint speed limits (rad/s; m/s for the guide) for the trajectory check."""
    out = {name: math.radians(v) for name, v in cfg.max_speed_deg_s.items()}
    out["linear_guide"] = cfg.guide_max_speed_m_s
    return out


def playtime_ticks(playtime_s: float, tick_s: float = HERKULEX_TICK_S) -> int:
    """Playtime in HerkuleX ticks (11.2 ms), 1…255."""
    return max(1, min(MAX_PLAYTIME_TICKS, round(playtime_s / tick_s)))


class CartesianPath(Protocol):
    @property
    def duration_s(self) -> float: ...

    def position(self, t_s: float) -> Vec: ...


class JointPathLike(Protocol):
    @property
    def duration_s(self) -> float: ...

    def at(self, t_s: float) -> ArmJoints: ...


@dataclass(frozen=True)
class ServoGoals:
    """What the 50 Hz runner sends at ``t_s`` (relative to the trajectory's start)."""

    index: int
    t_s: float
    goals: ArmJoints
    """Goal of every joint (rad; m for the guide), to be reached after ``playtime_s``."""
    playtime_s: float
    r_ref_0: Vec
    """The Cartesian reference at t_s: where the TCP should be now (collision detector)."""
    r_goal_0: Vec
    """The reference the goals correspond to (at t_s + playtime_s)."""
    final: bool = False


class TrajectoryGenerator:
    """Precomputed servo goals for one trajectory; ``step()`` gives one per period."""

    def __init__(
        self,
        kinematics: ArmKinematics,
        goals: list[ServoGoals],
        period_s: float,
        timing: GoalTiming,
    ) -> None:
        if not goals:
            raise ValueError("empty trajectory")
        self.kinematics = kinematics
        self.period_s = period_s
        self.timing = timing
        self._goals = goals
        self._next = 0

    # -- construction ----------------------------------------------------------------

    @classmethod
    def cartesian(
        cls,
        kinematics: ArmKinematics,
        path: CartesianPath,
        d0: float,
        *,
        seed: ArmJoints | None = None,
        period_s: float = 0.02,
        timing: GoalTiming = GoalTiming.MIDPOINT,
        playtime_quantum_s: float = HERKULEX_TICK_S,
        tool_direction: Callable[[float], Vec] | None = None,
        max_speeds: Mapping[str, float] | None = None,
    ) -> TrajectoryGenerator:
        """Goals for a TCP path in {0} at fixed guide travel d0.

        The wrist holds the seed's q4, q5 unless ``tool_direction(t)`` gives the
        direction in {0} the tool should point along.
        """
        playtime = playtime_for(timing, period_s, playtime_quantum_s)
        q = seed or ArmJoints(linear_guide=d0)
        n = max(1, math.ceil(path.duration_s / period_s - 1e-9))
        goals: list[ServoGoals] = []
        prev: ArmJoints | None = None
        for k in range(n + 1):
            t = k * period_s
            tg = min(t + playtime, path.duration_s)
            r_goal = path.position(tg)
            q = kinematics.ik_joints(r_goal, d0, q)
            if tool_direction is not None:
                q4, q5 = kinematics.wrist_for_tool_direction(
                    q.shoulder_pitch, q.shoulder_yaw, q.elbow, tool_direction(tg)
                )
                q = ArmJoints(d0, q.shoulder_pitch, q.shoulder_yaw, q.elbow, q4, q5)
                kinematics.check_limits(q)
            _check_speed(prev, q, period_s, max_speeds)
            prev = q
            goals.append(ServoGoals(k, t, q, playtime, path.position(t), r_goal, k == n))
        return cls(kinematics, goals, period_s, timing)

    @classmethod
    def joint_space(
        cls,
        kinematics: ArmKinematics,
        path: JointPathLike,
        *,
        period_s: float = 0.02,
        timing: GoalTiming = GoalTiming.MIDPOINT,
        playtime_quantum_s: float = HERKULEX_TICK_S,
        max_speeds: Mapping[str, float] | None = None,
    ) -> TrajectoryGenerator:
        """Goals streamed along a joint-space path (the deploy / retrieve keyframes)."""
        playtime = playtime_for(timing, period_s, playtime_quantum_s)
        n = max(1, math.ceil(path.duration_s / period_s - 1e-9))
        goals: list[ServoGoals] = []
        prev: ArmJoints | None = None
        for k in range(n + 1):
            t = k * period_s
            tg = min(t + playtime, path.duration_s)
            q = path.at(tg)
            kinematics.check_limits(q)
            _check_speed(prev, q, period_s, max_speeds)
            prev = q
            goals.append(
                ServoGoals(
                    k,
                    t,
                    q,
                    playtime,
                    kinematics.fk_joints(path.at(t)),
                    kinematics.fk_joints(q),
                    k == n,
                )
            )
        return cls(kinematics, goals, period_s, timing)

    # -- running -----------------------------------------------------------------------

    @property
    def goals(self) -> list[ServoGoals]:
        return list(self._goals)

    @property
    def duration_s(self) -> float:
        return self._goals[-1].t_s

    @property
    def finished(self) -> bool:
        return self._next >= len(self._goals)

    def step(self) -> ServoGoals | None:
        """The next period's goals, or None once the trajectory has been sent."""
        if self.finished:
            return None
        g = self._goals[self._next]
        self._next += 1
        return g

    def at(self, t_s: float) -> ServoGoals:
        """The goals of the period containing t_s (for a runner that keeps its own clock)."""
        k = min(len(self._goals) - 1, max(0, math.floor(t_s / self.period_s + 1e-9)))
        return self._goals[k]

    def reference_at(self, t_s: float) -> Vec:
        k = min(len(self._goals) - 1, max(0, math.floor(t_s / self.period_s + 1e-9)))
        return np.asarray(self._goals[k].r_ref_0, dtype=float)


def _check_speed(
    prev: ArmJoints | None, q: ArmJoints, period_s: float, max_speeds: Mapping[str, float] | None
) -> None:
    if prev is None or not max_speeds:
        return
    a, b = prev.as_dict(), q.as_dict()
    for name in ALL_JOINTS:
        limit = max_speeds.get(name)
        if limit is None:
            continue
        speed = abs(b[name] - a[name]) / period_s
        if speed > limit:
            raise JointLimitError(name, speed, -limit, limit, what="speed")
