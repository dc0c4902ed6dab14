"""Rolling base: tricycle kinematics (Eq. 1–3) and waypoint following (Eq. 4–7).

Everything is in the array frame {P_i}: the base's pose is (x_B, y_B, ψ_B) with ψ_B
the yaw relative to the pipes (``frames.yaw_e_to_p``). The follower is a small
stateful class the 20 Hz runner calls with the latest pose:

    v_ref, gamma_ref = follower.step(pose, dt_s, fix_age_s=…, yaw_age_s=…)

Speed: Eq. 4 — v_max beyond the threshold e_p^th, PI below it. Anti-windup: the
integral only runs below the threshold and while the output is not saturated, is
clamped to ``integral_limit``, and is cleared at every waypoint and every change of
direction. Steering: Eq. 5 on Eq. 7's heading error, limited to ±γ_max. The base can
also back up to a waypoint behind it (the pipes do not let it turn round): then the
heading error is taken from the rear and the steering sign flips, because ψ̇ = v·tanγ/ℓ
changes sign with v.

It stops at once — and stays stopped until ``set_path`` or ``resume`` — on a lost fix
(no pose, or a fix older than ``fix_timeout_s``), stale yaw telemetry, or the end of
the array; it stops at the goal within ``goal_tolerance_m`` (Eq. 6), or within it along
the pipes with the cross-pipe offset under ``lateral_tolerance_m``: a tricycle on pipes
cannot correct a sideways error in place, and the arm's guide absorbs it (Eq. 10). Abeam
of the goal with a larger offset it stops too (``GOAL_OFFSET``) rather than rock back and
forth at the goal trying to steer the offset out in place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, NamedTuple

from pipebotd.frames import VecLike, point_e_to_p, wrap_angle, yaw_e_to_p

if TYPE_CHECKING:
    from pipebotd.config.models import BaseControl, RobotGeometry


@dataclass(frozen=True)
class BasePose:
    """Pose of the rolling base in {P_i}: x along the pipes, y across, ψ from X_P."""

    x_m: float
    y_m: float
    psi_rad: float


def base_pose_in_array(
    position_e: VecLike, yaw_e_rad: float, array_origin_e: VecLike, array_yaw_rad: float
) -> BasePose:
    """(x_B, y_B, ψ_B) in {P_i} from the body position in {E} (total station, see
    ``frames.body_position_from_prism``) and the autopilot's yaw (ENU, CCW from East)."""
    p = point_e_to_p(position_e, array_origin_e, array_yaw_rad)
    return BasePose(float(p[0]), float(p[1]), yaw_e_to_p(yaw_e_rad, array_yaw_rad))


@dataclass(frozen=True)
class Waypoint:
    x_m: float
    y_m: float
    psi_rad: float = 0.0
    """ψ_B^ref from the planner; Eq. 7 steers on the bearing, so it is informative only."""


class BaseCommand(NamedTuple):
    v_ref_m_s: float
    gamma_ref_rad: float


class FollowerState(StrEnum):
    IDLE = "idle"
    TRACKING = "tracking"
    ARRIVED = "arrived"
    STOPPED = "stopped"


class StopReason(StrEnum):
    NONE = "none"
    GOAL = "goal"
    GOAL_OFFSET = "goal_offset"
    """At the goal along the pipes, further across than ``lateral_tolerance_m``."""
    LOST_FIX = "lost_fix"
    STALE_TELEMETRY = "stale_telemetry"
    END_OF_ARRAY = "end_of_array"
    COMMANDED = "commanded"


STOP = BaseCommand(0.0, 0.0)


@dataclass(frozen=True)
class BaseGains:
    kp: float = 0.6
    ki: float = 0.1
    kh: float = 1.2
    e_p_threshold_m: float = 0.3
    goal_tolerance_m: float = 0.02
    lateral_tolerance_m: float = 0.05
    """Cross-pipe offset accepted at the goal: the base cannot roll sideways, and the
    linear guide takes up what is left (Eq. 10 measures Δy_B at the stop)."""
    waypoint_tolerance_m: float = 0.1
    integral_limit: float = 0.2
    """|∫e_p dt| bound (m·s)."""
    steer_deadzone_m: float = 0.05
    """Inside this distance the bearing to the goal is too noisy to steer on: γ = 0."""
    v_max_m_s: float = 71.0 / 60.0 * math.pi * 0.048
    gamma_max_rad: float = math.radians(30.0)
    wheelbase_m: float = 0.22
    """ℓ of Eq. 1."""
    fix_timeout_s: float = 0.5
    yaw_timeout_s: float = 0.5
    end_margin_m: float = 0.15
    """Closest approach to either end of the array (base centre, along X_P)."""
    reverse_hysteresis_rad: float = math.radians(15.0)

    @classmethod
    def from_config(cls, control: BaseControl, robot: RobotGeometry) -> BaseGains:
        return cls(
            kp=control.kp,
            ki=control.ki,
            kh=control.kh,
            e_p_threshold_m=control.e_p_threshold_m,
            goal_tolerance_m=control.goal_tolerance_m,
            lateral_tolerance_m=control.lateral_tolerance_m,
            waypoint_tolerance_m=control.waypoint_tolerance_m,
            integral_limit=control.integral_limit,
            steer_deadzone_m=control.steer_deadzone_m,
            v_max_m_s=robot.v_max_m_s,
            gamma_max_rad=math.radians(robot.steering_max_deg),
            wheelbase_m=robot.roller_separation_m,
            fix_timeout_s=control.fix_timeout_s,
            yaw_timeout_s=control.yaw_timeout_s,
            end_margin_m=control.end_margin_m,
        )


# --- Eq. 1–3 -----------------------------------------------------------------------------


def tricycle_rates(
    pose: BasePose, v_m_s: float, gamma_rad: float, wheelbase_m: float
) -> tuple[float, float, float]:
    """(ẋ_B, ẏ_B, ψ̇_B) of Eq. 1–3."""
    psi_dot = v_m_s / wheelbase_m * math.tan(gamma_rad)  # Eq. 1
    x_dot = math.cos(gamma_rad) * math.cos(pose.psi_rad) * v_m_s  # Eq. 2
    y_dot = math.cos(gamma_rad) * math.sin(pose.psi_rad) * v_m_s  # Eq. 3
    return x_dot, y_dot, psi_dot


def tricycle_step(
    pose: BasePose, v_m_s: float, gamma_rad: float, wheelbase_m: float, dt_s: float
) -> BasePose:
    """Integrate Eq. 1–3 over dt with v, γ held (midpoint rule on ψ)."""
    psi_dot = v_m_s / wheelbase_m * math.tan(gamma_rad)
    psi_mid = pose.psi_rad + 0.5 * psi_dot * dt_s
    k = math.cos(gamma_rad) * v_m_s * dt_s
    return BasePose(
        pose.x_m + k * math.cos(psi_mid),
        pose.y_m + k * math.sin(psi_mid),
        wrap_angle(pose.psi_rad + psi_dot * dt_s),
    )


@dataclass
class TricycleModel:
    """Eq. 1–3 with the servos' limits: what the base does with (v_ref, γ_ref).

    The speed servo saturates at v_max with a first-order lag; the steering servo
    saturates at ±γ_max and turns at most ``steer_rate_rad_s``. Used by tests and the
    HIL world; the real base applies the same limits in hardware.
    """

    pose: BasePose
    v_max_m_s: float = 71.0 / 60.0 * math.pi * 0.048
    gamma_max_rad: float = math.radians(30.0)
    wheelbase_m: float = 0.22
    speed_lag_s: float = 0.15
    steer_rate_rad_s: float = math.radians(300.0)
    v_m_s: float = 0.0
    gamma_rad: float = 0.0
    blocked: bool = False
    """Rollers held (slipping / stuck): the base does not move whatever it is told."""
    distance_m: float = field(default=0.0)

    def step(self, cmd: BaseCommand, dt_s: float) -> BasePose:
        v_goal = max(-self.v_max_m_s, min(self.v_max_m_s, cmd.v_ref_m_s))
        g_goal = max(-self.gamma_max_rad, min(self.gamma_max_rad, cmd.gamma_ref_rad))
        self.v_m_s += (v_goal - self.v_m_s) * (1.0 - math.exp(-dt_s / self.speed_lag_s))
        dg = max(
            -self.steer_rate_rad_s * dt_s,
            min(self.steer_rate_rad_s * dt_s, g_goal - self.gamma_rad),
        )
        self.gamma_rad += dg
        if not self.blocked:
            new = tricycle_step(self.pose, self.v_m_s, self.gamma_rad, self.wheelbase_m, dt_s)
            self.distance_m += math.hypot(new.x_m - self.pose.x_m, new.y_m - self.pose.y_m)
            self.pose = new
        return self.pose


# --- Eq. 4–7 -----------------------------------------------------------------------------


def position_error(wp: Waypoint, pose: BasePose) -> float:
    """Eq. 6."""
    return math.hypot(wp.x_m - pose.x_m, wp.y_m - pose.y_m)


def heading_error(wp: Waypoint, pose: BasePose) -> float:
    """Eq. 7 (with atan2 for the quadrant), wrapped to [-π, π)."""
    return wrap_angle(math.atan2(wp.y_m - pose.y_m, wp.x_m - pose.x_m) - pose.psi_rad)


class WaypointFollower:
    """PI (anti-windup) on speed and P on steering towards a list of waypoints."""

    def __init__(self, gains: BaseGains | None = None) -> None:
        self.gains = gains or BaseGains()
        self.state = FollowerState.IDLE
        self.stop_reason = StopReason.NONE
        self.integral = 0.0
        self.max_integral = 0.0
        self.e_p = 0.0
        self.e_psi = 0.0
        self.array_length_m: float | None = None
        self.joined_ends: tuple[bool, bool] = (False, False)
        """Ends (x_P = 0, x_P = length) joined to another array in Γ: no end stop there."""
        self._path: list[Waypoint] = []
        self._index = 0
        self._reverse = False
        self._prev_wp: tuple[float, float] | None = None

    @property
    def waypoint_index(self) -> int:
        return self._index

    @property
    def path(self) -> list[Waypoint]:
        return list(self._path)

    @property
    def reversing(self) -> bool:
        return self._reverse

    def set_path(
        self,
        waypoints: Sequence[Waypoint],
        *,
        array_length_m: float | None = None,
        joined_ends: tuple[bool, bool] = (False, False),
        start: BasePose | None = None,
    ) -> None:
        """``joined_ends``: which ends of the array the path may roll over, onto the array
        joined there (a Γ crossing); the end stop guards the others."""
        if not waypoints:
            raise ValueError("a path needs at least one waypoint")
        self._path = list(waypoints)
        self._index = 0
        self.array_length_m = array_length_m
        self.joined_ends = joined_ends
        self._prev_wp = (start.x_m, start.y_m) if start is not None else None
        self._reset_integral()
        self.state = FollowerState.TRACKING
        self.stop_reason = StopReason.NONE

    def resume(self) -> None:
        """Carry on after a fault stop (the caller has checked the fault is gone)."""
        if self.state is FollowerState.STOPPED and self._path:
            self.state = FollowerState.TRACKING
            self.stop_reason = StopReason.NONE
            self._reset_integral()

    def stop(self, reason: StopReason = StopReason.COMMANDED) -> BaseCommand:
        self.state = FollowerState.STOPPED
        self.stop_reason = reason
        self._reset_integral()
        return STOP

    def _reset_integral(self) -> None:
        self.integral = 0.0

    def step(
        self,
        pose: BasePose | None,
        dt_s: float,
        *,
        fix_age_s: float = 0.0,
        yaw_age_s: float = 0.0,
        at_array_end: bool = False,
    ) -> BaseCommand:
        """One control period: (v_ref, γ_ref) for the forward and steering servos."""
        g = self.gains
        if self.state is not FollowerState.TRACKING:
            return STOP
        if pose is None or fix_age_s > g.fix_timeout_s:
            return self.stop(StopReason.LOST_FIX)
        if yaw_age_s > g.yaw_timeout_s:
            return self.stop(StopReason.STALE_TELEMETRY)
        if at_array_end:
            return self.stop(StopReason.END_OF_ARRAY)

        wp = self._advance(pose)
        if wp is None:
            goal = self._path[-1]
            within = position_error(goal, pose) <= g.goal_tolerance_m or (
                abs(goal.y_m - pose.y_m) <= g.lateral_tolerance_m
            )
            self.state = FollowerState.ARRIVED
            self.stop_reason = StopReason.GOAL if within else StopReason.GOAL_OFFSET
            self._reset_integral()
            return STOP
        e_p = position_error(wp, pose)
        e_psi = heading_error(wp, pose)
        self.e_p = e_p

        # Forward or backward: keep the current sense unless the waypoint is clearly
        # on the other side (hysteresis against chattering near ±90°).
        switch_at = math.pi / 2 + g.reverse_hysteresis_rad
        rear_error = wrap_angle(e_psi - math.pi)
        if (not self._reverse and abs(e_psi) > switch_at) or (
            self._reverse and abs(rear_error) > switch_at
        ):
            self._reverse = not self._reverse
            self._reset_integral()
        err = rear_error if self._reverse else e_psi
        self.e_psi = err
        sense = -1.0 if self._reverse else 1.0

        # Eq. 4 with conditional integration (anti-windup).
        if e_p > g.e_p_threshold_m:
            speed = g.v_max_m_s
        else:
            trial = self.integral + e_p * dt_s
            trial = min(trial, g.integral_limit)
            unsat = g.kp * e_p + g.ki * trial
            if unsat < g.v_max_m_s:
                self.integral = trial
            speed = min(g.v_max_m_s, g.kp * e_p + g.ki * self.integral)
        self.max_integral = max(self.max_integral, self.integral)
        v_ref = sense * speed

        # Eq. 5, with the steering sign flipped when backing up.
        gamma = 0.0 if e_p < g.steer_deadzone_m else sense * g.kh * err
        gamma = max(-g.gamma_max_rad, min(g.gamma_max_rad, gamma))

        if self.array_length_m is not None:
            heading_x = math.cos(pose.psi_rad) * v_ref
            start_joined, end_joined = self.joined_ends
            if (
                not end_joined
                and pose.x_m >= self.array_length_m - g.end_margin_m
                and heading_x > 0
            ) or (not start_joined and pose.x_m <= g.end_margin_m and heading_x < 0):
                return self.stop(StopReason.END_OF_ARRAY)
        return BaseCommand(v_ref, gamma)

    def _advance(self, pose: BasePose) -> Waypoint | None:
        """The waypoint to steer to, skipping reached/passed intermediate ones."""
        g = self.gains
        while self._index < len(self._path):
            wp = self._path[self._index]
            last = self._index == len(self._path) - 1
            e_p = position_error(wp, pose)
            if last:
                # Abeam of the goal is arrival, whatever the offset across: the tricycle
                # cannot take it out where it stands (steering at the point beside it only
                # rocks it back and forth); the arm's guide absorbs it (Eq. 10), or the
                # inspection says it cannot reach. step() tells the two apart.
                if e_p <= g.goal_tolerance_m or abs(wp.x_m - pose.x_m) <= g.goal_tolerance_m:
                    return None
                return wp
            passed = False
            if self._prev_wp is not None:
                dx, dy = wp.x_m - self._prev_wp[0], wp.y_m - self._prev_wp[1]
                passed = (wp.x_m - pose.x_m) * dx + (wp.y_m - pose.y_m) * dy < 0
            if e_p <= g.waypoint_tolerance_m or passed:
                self._prev_wp = (wp.x_m, wp.y_m)
                self._index += 1
                self._reset_integral()
                continue
            return wp
        return None
