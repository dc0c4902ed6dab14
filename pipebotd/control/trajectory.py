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

Given ``JointRateLimits`` the generator also *fits* the trajectory to them before it
checks it, so that a move can never fail its own check:

- a joint-space path (deploy, retrieve, retract, the rest move) stretches each leg
  whose cosine blend would peak above ``margin`` × a joint's speed or acceleration
  limit (``JointPath.fitted_to``, closed form);
- a Cartesian path (the contour) is slowed uniformly — t → t / k for the whole path —
  until every joint's sampled speed and acceleration are within ``margin`` × the limits.

What is checked is the goal stream as sent: speed = Δgoal / period, acceleration = the
second difference / period², with the goals looked up at the quantised playtime. Under
END_OF_PROFILE the servo must cover one period's step within the (shorter) quantised
playtime, on a trapezoid that cruises for ``1 − 2·SERVO_ACCEL_RATIO`` of it, so its
speed is ``profile_speed_factor`` (2.4 at 50 Hz) × the stream's; MIDPOINT cruises at the
stream's speed (factor 1). The check allows one position count of the joint's servo per
period (per period² for the acceleration) beyond the limit: the servo cannot resolve
less, so a move planned exactly at a limit passes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from operator import attrgetter
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from pipebotd.control.arm import ALL_JOINTS, ArmJoints, ArmKinematics, JointLimitError
from pipebotd.frames import Vec

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl

HERKULEX_TICK_S = 0.0112
MAX_PLAYTIME_TICKS = 255
SERVO_ACCEL_RATIO = 0.25
"""Share of a playtime the servos spend accelerating, and the same braking (HerkuleX RAM 8
default, the micro-servo protocol's fixed 25 %)."""
_FIT_ROUNDS = 8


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


def profile_speed_factor(timing: GoalTiming, period_s: float, playtime_s: float) -> float:
    """The servo's profile speed over the goal stream's (Δgoal / period); module docstring."""
    if timing is GoalTiming.MIDPOINT or playtime_s <= 0:
        return 1.0
    return max(1.0, period_s / ((1.0 - SERVO_ACCEL_RATIO) * playtime_s))


@dataclass(frozen=True)
class JointRateLimits:
    """Speed and acceleration limits of every joint and the position count of its servo.

    SI units: rad/s, rad/s², rad (m/s, m/s², m for the guide). A joint missing from a
    mapping is unlimited (or, for ``count``, checked without a resolution allowance).
    """

    speed: Mapping[str, float]
    accel: Mapping[str, float]
    count: Mapping[str, float] = field(default_factory=dict)
    margin: float = 0.9
    """Trajectories are planned to this share of every limit."""

    def __post_init__(self) -> None:
        if not 0.0 < self.margin <= 1.0:
            raise ValueError(f"margin {self.margin} must lie in (0, 1]")
        for what, table in (("speed", self.speed), ("accel", self.accel)):
            for name, v in table.items():
                if not v > 0:
                    raise ValueError(f"{name} {what} limit {v} must be positive")

    def speed_allowed(self, name: str, period_s: float) -> float:
        """The check's bound: the limit plus one count per period."""
        return self.speed.get(name, math.inf) + self.count.get(name, 0.0) / period_s

    def accel_allowed(self, name: str, period_s: float) -> float:
        return self.accel.get(name, math.inf) + self.count.get(name, 0.0) / period_s**2

    @classmethod
    def from_config(cls, cfg: ArmControl) -> JointRateLimits:
        speed = max_speeds_from_config(cfg)
        accel = {name: math.radians(v) for name, v in cfg.max_accel_deg_s2.items()}
        accel["linear_guide"] = cfg.guide_max_accel_m_s2
        count = {name: math.radians(v) for name, v in cfg.servo_count_deg.items()}
        count["linear_guide"] = cfg.guide_count_m
        return cls(speed, accel, count, cfg.limit_margin)


def limits_from_config(cfg: ArmControl) -> JointRateLimits:
    return JointRateLimits.from_config(cfg)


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


@runtime_checkable
class FittableJointPath(JointPathLike, Protocol):
    def fitted_to(
        self, max_speed: Mapping[str, float], max_accel: Mapping[str, float]
    ) -> FittableJointPath:
        """The same path with legs stretched so no joint peaks above these bounds."""
        ...


@dataclass(frozen=True)
class _SlowedPath:
    """A Cartesian path run ``factor`` times slower (t → t / factor)."""

    path: CartesianPath
    factor: float

    @property
    def duration_s(self) -> float:
        return self.path.duration_s * self.factor

    def position(self, t_s: float) -> Vec:
        return self.path.position(t_s / self.factor)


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
        limits: JointRateLimits | None = None,
    ) -> TrajectoryGenerator:
        """Goals for a TCP path in {0} at fixed guide travel d0.

        The wrist holds the seed's q4, q5 unless ``tool_direction(t)`` gives the
        direction in {0} the tool should point along. With ``limits`` the whole path is
        slowed uniformly until every joint is within them (module docstring); with
        ``max_speeds`` alone the speeds are only checked.
        """
        playtime = playtime_for(timing, period_s, playtime_quantum_s)
        factor = profile_speed_factor(timing, period_s, playtime)
        slow = 1.0
        for round_ in range(_FIT_ROUNDS):
            goals = _cartesian_goals(
                kinematics, path, d0, seed, period_s, playtime, tool_direction, slow
            )
            if limits is None:
                break
            need = _slowdown_needed(goals, period_s, factor, limits, first=round_ == 0)
            if need <= 1.0:
                break
            slow *= need
        check_goal_stream(goals, period_s, limits or _speeds_only(max_speeds), factor)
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
        limits: JointRateLimits | None = None,
    ) -> TrajectoryGenerator:
        """Goals streamed along a joint-space path (the deploy / retrieve keyframes).

        With ``limits`` the path's legs are first stretched to ``margin`` × the limits
        (the path must then offer ``fitted_to``, as ``JointPath`` does).
        """
        playtime = playtime_for(timing, period_s, playtime_quantum_s)
        factor = profile_speed_factor(timing, period_s, playtime)
        if limits is not None:
            if not isinstance(path, FittableJointPath):
                raise TypeError(f"{type(path).__name__} cannot be fitted to joint limits")
            path = path.fitted_to(
                {n: limits.margin * v / factor for n, v in limits.speed.items()},
                {n: limits.margin * a for n, a in limits.accel.items()},
            )
        n = max(1, math.ceil(path.duration_s / period_s - 1e-9))
        goals: list[ServoGoals] = []
        for k in range(n + 1):
            t = k * period_s
            tg = min(t + playtime, path.duration_s)
            q = path.at(tg)
            kinematics.check_limits(q)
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
        check_goal_stream(goals, period_s, limits or _speeds_only(max_speeds), factor)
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


def _cartesian_goals(
    kinematics: ArmKinematics,
    path: CartesianPath,
    d0: float,
    seed: ArmJoints | None,
    period_s: float,
    playtime: float,
    tool_direction: Callable[[float], Vec] | None,
    slow: float,
) -> list[ServoGoals]:
    """IK of the path run ``slow`` times slower, one goal per period, a playtime ahead."""
    run: CartesianPath = path if slow == 1.0 else _SlowedPath(path, slow)
    duration = run.duration_s
    q = seed or ArmJoints(linear_guide=d0)
    n = max(1, math.ceil(duration / period_s - 1e-9))
    goals: list[ServoGoals] = []
    for k in range(n + 1):
        t = k * period_s
        tg = min(t + playtime, duration)
        r_goal = run.position(tg)
        q = kinematics.ik_joints(r_goal, d0, q)
        if tool_direction is not None:
            q4, q5 = kinematics.wrist_for_tool_direction(
                q.shoulder_pitch, q.shoulder_yaw, q.elbow, tool_direction(tg / slow)
            )
            q = ArmJoints(d0, q.shoulder_pitch, q.shoulder_yaw, q.elbow, q4, q5)
            kinematics.check_limits(q)
        goals.append(ServoGoals(k, t, q, playtime, run.position(t), r_goal, k == n))
    return goals


def _stream_peaks(
    goals: list[ServoGoals], period_s: float
) -> tuple[dict[str, float], dict[str, float]]:
    """Peak |Δgoal| / period and |Δ²goal| / period² of every joint over the stream."""
    joints = attrgetter(*ALL_JOINTS)
    q = np.array([joints(g.goals) for g in goals], dtype=float)
    zero = np.zeros(len(ALL_JOINTS))
    v = np.abs(np.diff(q, axis=0)).max(axis=0) / period_s if len(q) > 1 else zero
    a = np.abs(np.diff(q, 2, axis=0)).max(axis=0) / period_s**2 if len(q) > 2 else zero
    return (
        {n: float(v[i]) for i, n in enumerate(ALL_JOINTS)},
        {n: float(a[i]) for i, n in enumerate(ALL_JOINTS)},
    )


def _slowdown_needed(
    goals: list[ServoGoals],
    period_s: float,
    factor: float,
    limits: JointRateLimits,
    *,
    first: bool,
) -> float:
    """How much slower the path must run for every joint to be within margin × limits.

    Speeds scale as 1/k. Accelerations scale as 1/k² where the path is smooth but only as
    1/k at a step in speed (the contour's joins), so the first round assumes 1/k² and
    later rounds, if it was not enough, 1/k.
    """
    speed, accel = _stream_peaks(goals, period_s)
    need = 1.0
    for n in ALL_JOINTS:
        v_lim = limits.speed.get(n)
        if v_lim is not None:
            need = max(need, speed[n] * factor / (limits.margin * v_lim))
        a_lim = limits.accel.get(n)
        if a_lim is not None:
            ratio = accel[n] / (limits.margin * a_lim)
            need = max(need, math.sqrt(ratio) if first else ratio)
    return need * (1.0 + 1e-6) if need > 1.0 else 1.0


def _speeds_only(max_speeds: Mapping[str, float] | None) -> JointRateLimits | None:
    return JointRateLimits(speed=max_speeds, accel={}) if max_speeds else None


def check_goal_stream(
    goals: list[ServoGoals],
    period_s: float,
    limits: JointRateLimits | None,
    speed_factor: float = 1.0,
) -> None:
    """Raise JointLimitError where the stream exceeds a limit by more than one servo count
    per period (speeds, times ``speed_factor``) or per period² (accelerations)."""
    if limits is None:
        return
    speed, accel = _stream_peaks(goals, period_s)
    for n in ALL_JOINTS:
        if speed[n] * speed_factor > limits.speed_allowed(n, period_s):
            lim = limits.speed[n]
            raise JointLimitError(n, speed[n] * speed_factor, -lim, lim, what="speed")
        if accel[n] > limits.accel_allowed(n, period_s):
            lim = limits.accel[n]
            raise JointLimitError(n, accel[n], -lim, lim, what="acceleration")
