"""A pure model of an embedded position-controlled servo (HerkuleX-like, §III-C).

The servo takes a (goal, playtime) pair and builds a trapezoidal velocity profile
that reaches the goal, at rest, exactly at the end of the playtime — ramping over
``accel_ratio`` of the playtime, cruising, then decelerating over the same share (the
DRS-0101's acceleration-ratio register). Its output follows that setpoint with
first-order dynamics [38], limited by the motor's top speed. A new command replaces
the running profile at once, which is why the timing of the goals matters
(``trajectory.py``).

Where a new profile starts is a modelling choice the datasheet does not settle:
with ``blend=True`` (default) it starts from the running setpoint's position and
speed, ramping from that speed to the new cruise speed — the reading under which
§III-C's rule (re-command at the profile's midpoint, i.e. while cruising) removes the
stop-and-go of goals that land at the end of their profile; with ``blend=False`` it
starts from the measured position at rest. ``tools/bench/arm_accuracy.py`` reports
both.

The position it reports is quantised to the encoder resolution. A blocked joint
(``blocked = True``) stays where it is; when the setpoint stays more than
``overload_error`` away for ``overload_time_s`` the servo latches an overload
flag, as the HerkuleX status register does, until ``clear_errors()``.

Units are whatever the caller uses (rad for the joints, m for the guide).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ServoParams:
    accel_ratio: float = 0.25
    """Share of the playtime spent accelerating (and the same decelerating), < 0.5."""
    time_constant_s: float = 0.03
    """First-order lag of the output on the profile's setpoint."""
    max_speed: float = math.radians(360.0)
    """DRS-0101 no-load speed: about 0.166 s / 60°."""
    resolution: float = math.radians(0.325)
    """Reported position quantum (DRS-0101: 0.325° per count); 0 for none."""
    overload_error: float = math.radians(10.0)
    overload_time_s: float = 0.3
    blend: bool = True
    """A new profile starts from the running setpoint's position *and speed* (True), or
    from the measured position at rest (False). See the module docstring."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.accel_ratio < 0.5:
            raise ValueError("accel_ratio must lie in [0, 0.5)")
        if self.time_constant_s < 0 or self.max_speed <= 0 or self.resolution < 0:
            raise ValueError("time constant, speed and resolution must be non-negative")


MICRO_SERVO = ServoParams(
    time_constant_s=0.04, max_speed=math.radians(300.0), resolution=math.radians(0.35)
)
"""The wrist micro-servos: about 300°/s (§II-D), a 10-bit read of the SV01 pot."""

LINEAR_GUIDE = ServoParams(
    time_constant_s=0.05, max_speed=0.1, resolution=0.0005, overload_error=0.01
)
"""The belt-driven guide carriage, in metres."""


@dataclass(frozen=True)
class TrapezoidProfile:
    """From ``start`` (at speed ``start_speed``) to ``goal`` (at rest) in ``duration_s``.

    Speed ramps linearly from start_speed to the cruise speed over accel_ratio·T,
    cruises, and ramps down to zero over the last accel_ratio·T.
    """

    start: float
    goal: float
    t0_s: float
    duration_s: float
    accel_ratio: float = 0.25
    start_speed: float = 0.0

    @property
    def _ta(self) -> float:
        return self.accel_ratio * self.duration_s

    @property
    def peak_speed(self) -> float:
        """Cruise speed: the area under the speed profile is the distance to go."""
        if self.duration_s <= 0:
            return 0.0
        ta = self._ta
        return (self.goal - self.start - 0.5 * self.start_speed * ta) / (self.duration_s - ta)

    def position(self, t_s: float) -> float:
        tau = t_s - self.t0_s
        if self.duration_s <= 0 or tau >= self.duration_s:
            return self.goal
        if tau <= 0:
            return self.start
        vp = self.peak_speed
        v0 = self.start_speed
        ta = self._ta
        if ta <= 0:
            return self.start + vp * tau
        if tau < ta:
            return self.start + v0 * tau + 0.5 * (vp - v0) * tau * tau / ta
        if tau <= self.duration_s - ta:
            return self.start + 0.5 * (v0 + vp) * ta + vp * (tau - ta)
        rem = self.duration_s - tau
        return self.goal - 0.5 * vp * rem * rem / ta

    def velocity(self, t_s: float) -> float:
        tau = t_s - self.t0_s
        if self.duration_s <= 0 or tau >= self.duration_s:
            return 0.0
        if tau <= 0:
            return self.start_speed
        vp = self.peak_speed
        ta = self._ta
        if ta <= 0:
            return vp
        if tau < ta:
            return self.start_speed + (vp - self.start_speed) * tau / ta
        if tau <= self.duration_s - ta:
            return vp
        return vp * (self.duration_s - tau) / ta


class PositionServo:
    """One servo: ``command(goal, playtime_s)`` then ``step(dt_s)`` at a fine rate."""

    def __init__(self, params: ServoParams | None = None, position: float = 0.0) -> None:
        self.params = params or ServoParams()
        self.t_s = 0.0
        self._x = position
        self._v = 0.0
        self._profile = TrapezoidProfile(position, position, 0.0, 0.0, self.params.accel_ratio)
        self.blocked = False
        self.overload = False
        self._over_error_s = 0.0
        self.commands = 0

    @property
    def position(self) -> float:
        """What the servo reports: the output quantised to its resolution."""
        q = self.params.resolution
        return round(self._x / q) * q if q > 0 else self._x

    @property
    def true_position(self) -> float:
        return self._x

    @property
    def velocity(self) -> float:
        return self._v

    @property
    def setpoint(self) -> float:
        return self._profile.position(self.t_s)

    @property
    def goal(self) -> float:
        return self._profile.goal

    def command(self, goal: float, playtime_s: float) -> None:
        """A new goal replacing the running profile (see ``ServoParams.blend``)."""
        if playtime_s < 0 or not math.isfinite(goal) or not math.isfinite(playtime_s):
            raise ValueError(f"bad servo command goal={goal} playtime={playtime_s}")
        if self.params.blend and not self.blocked:
            start = self._profile.position(self.t_s)
            speed = self._profile.velocity(self.t_s)
        else:
            start, speed = self._x, 0.0
        self._profile = TrapezoidProfile(
            start, goal, self.t_s, playtime_s, self.params.accel_ratio, speed
        )
        self.commands += 1

    def hold(self) -> None:
        """Stop where it is now (the profile collapses to the measured position)."""
        self._profile = TrapezoidProfile(self._x, self._x, self.t_s, 0.0, self.params.accel_ratio)
        self.commands += 1

    def clear_errors(self) -> None:
        self.overload = False
        self._over_error_s = 0.0

    def step(self, dt_s: float) -> None:
        if dt_s <= 0:
            return
        self.t_s += dt_s
        p = self.params
        sp = self._profile.position(self.t_s)
        if self.blocked:
            self._v = 0.0
        else:
            if p.time_constant_s > 0:
                dx = (sp - self._x) * (1.0 - math.exp(-dt_s / p.time_constant_s))
            else:
                dx = sp - self._x
            limit = p.max_speed * dt_s
            dx = max(-limit, min(limit, dx))
            self._x += dx
            self._v = dx / dt_s
        if abs(sp - self._x) > p.overload_error:
            self._over_error_s += dt_s
            if self._over_error_s >= p.overload_time_s:
                self.overload = True
        else:
            self._over_error_s = 0.0


class ArmServos:
    """One ``PositionServo`` per joint of the arm, addressed by joint name."""

    def __init__(self, params: dict[str, ServoParams], initial: dict[str, float]) -> None:
        self.servos = {name: PositionServo(p, initial.get(name, 0.0)) for name, p in params.items()}

    @classmethod
    def herkulex_arm(cls, initial: dict[str, float]) -> ArmServos:
        """Shoulder and elbow HerkuleX DRS-0101, wrist micro-servos, the guide carriage."""
        base = ServoParams()
        return cls(
            {
                "shoulder_pitch": base,
                "shoulder_yaw": base,
                "elbow": base,
                "wrist_roll": MICRO_SERVO,
                "wrist_pitch": MICRO_SERVO,
                "linear_guide": LINEAR_GUIDE,
            },
            initial,
        )

    def command(self, goals: dict[str, float], playtime_s: float) -> None:
        for name, goal in goals.items():
            self.servos[name].command(goal, playtime_s)

    def step(self, dt_s: float) -> None:
        for s in self.servos.values():
            s.step(dt_s)

    def measured(self) -> dict[str, float]:
        return {name: s.position for name, s in self.servos.items()}

    def true_positions(self) -> dict[str, float]:
        return {name: s.true_position for name, s in self.servos.items()}

    def overloads(self) -> dict[str, bool]:
        return {name: s.overload for name, s in self.servos.items()}

    def hold(self) -> None:
        for s in self.servos.values():
            s.hold()
