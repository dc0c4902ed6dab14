"""Rolling base: tricycle model (Eq. 1–3) and the waypoint follower (Eq. 4–7)."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from pipebotd.config.models import BaseControl, RobotGeometry
from pipebotd.control.base import (
    BaseCommand,
    BaseGains,
    BasePose,
    FollowerState,
    StopReason,
    TricycleModel,
    Waypoint,
    WaypointFollower,
    heading_error,
    position_error,
    tricycle_rates,
    tricycle_step,
)

ROBOT = RobotGeometry()
GAINS = BaseGains.from_config(BaseControl(), ROBOT)
DT = 1.0 / BaseControl().rate_hz
V_MAX = 0.178
GAMMA_MAX = math.radians(30.0)


def model_at(pose: BasePose) -> TricycleModel:
    return TricycleModel(
        pose,
        v_max_m_s=ROBOT.v_max_m_s,
        gamma_max_rad=GAMMA_MAX,
        wheelbase_m=ROBOT.roller_separation_m,
    )


def simulate(
    follower: WaypointFollower, model: TricycleModel, seconds: float, substeps: int = 5
) -> list[tuple[float, BaseCommand, BasePose, float]]:
    """Run the follower at 20 Hz on the model integrated at 100 Hz."""
    log = []
    t = 0.0
    for _ in range(round(seconds / DT)):
        cmd = follower.step(model.pose, DT)
        log.append((t, cmd, model.pose, follower.integral))
        if follower.state is not FollowerState.TRACKING and cmd == BaseCommand(0.0, 0.0):
            break
        for _ in range(substeps):
            model.step(cmd, DT / substeps)
        t += DT
    # Let the rollers run down after the stop command.
    for _ in range(40):
        model.step(BaseCommand(0.0, 0.0), DT / substeps)
    return log


def test_gains_come_from_the_config_and_the_servo_limits() -> None:
    assert GAINS.v_max_m_s == pytest.approx(V_MAX, abs=0.001)  # 71 rpm on Ø 48 mm
    assert GAINS.gamma_max_rad == pytest.approx(GAMMA_MAX)
    assert GAINS.wheelbase_m == 0.22
    # Eq. 4's branches meet at the threshold: Kp·e_th = v_max (within 2 mm/s).
    assert GAINS.kp * GAINS.e_p_threshold_m == pytest.approx(V_MAX, abs=0.003)


# --- Eq. 1–3 ------------------------------------------------------------------------------


@given(st.floats(-math.pi, math.pi), st.floats(-0.2, 0.2), st.floats(-0.5, 0.5))
def test_tricycle_rates_are_eq1_to_eq3(psi: float, v: float, gamma: float) -> None:
    x_dot, y_dot, psi_dot = tricycle_rates(BasePose(0.0, 0.0, psi), v, gamma, 0.22)
    assert psi_dot == pytest.approx(v / 0.22 * math.tan(gamma))
    assert x_dot == pytest.approx(math.cos(gamma) * math.cos(psi) * v)
    assert y_dot == pytest.approx(math.cos(gamma) * math.sin(psi) * v)


def test_tricycle_step_integrates_the_rates() -> None:
    straight = tricycle_step(BasePose(0.0, 0.0, 0.0), 0.1, 0.0, 0.22, 2.0)
    assert (straight.x_m, straight.y_m, straight.psi_rad) == pytest.approx((0.2, 0.0, 0.0))
    # Constant steering: ψ grows at v·tanγ/ℓ; the path is a circle of radius ℓ·cosγ/tanγ.
    pose = BasePose(0.0, 0.0, 0.0)
    gamma, v = math.radians(20), 0.1
    for _ in range(1000):
        pose = tricycle_step(pose, v, gamma, 0.22, 0.01)
    assert pose.psi_rad == pytest.approx(
        ((10.0 * v / 0.22 * math.tan(gamma)) + math.pi) % (2 * math.pi) - math.pi, abs=1e-9
    )
    radius = 0.22 * math.cos(gamma) / math.tan(gamma)
    assert math.hypot(pose.x_m, pose.y_m - radius) == pytest.approx(radius, rel=1e-4)


def test_model_applies_the_servo_limits() -> None:
    m = model_at(BasePose(0.0, 0.0, 0.0))
    for _ in range(200):
        m.step(BaseCommand(5.0, 2.0), 0.01)
    assert m.v_m_s == pytest.approx(ROBOT.v_max_m_s, rel=1e-3)
    assert m.gamma_rad == pytest.approx(GAMMA_MAX)


# --- Eq. 4–7 ------------------------------------------------------------------------------


def test_errors_are_eq6_and_eq7() -> None:
    wp = Waypoint(1.0, 1.0)
    pose = BasePose(0.0, 0.0, math.radians(10))
    assert position_error(wp, pose) == pytest.approx(math.sqrt(2))
    assert heading_error(wp, pose) == pytest.approx(math.radians(35))


def test_eq4_full_speed_beyond_the_threshold_and_pi_below() -> None:
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(1.0, 0.0)])
    v, gamma = f.step(BasePose(0.0, 0.0, 0.0), DT)
    assert v == GAINS.v_max_m_s and gamma == 0.0 and f.integral == 0.0
    v, _ = f.step(BasePose(0.8, 0.0, 0.0), DT)  # e_p = 0.2 < 0.3
    assert v == pytest.approx(GAINS.kp * 0.2 + GAINS.ki * 0.2 * DT)
    # Eq. 5: steering proportional to the heading error, saturated at ±30°.
    _, gamma = f.step(BasePose(0.8, 0.0, math.radians(5)), DT)
    assert gamma == pytest.approx(-GAINS.kh * math.radians(5))
    _, gamma = f.step(BasePose(0.0, 0.0, math.radians(-40)), DT)
    assert gamma == pytest.approx(GAMMA_MAX)


starts = st.builds(
    BasePose,
    x_m=st.floats(0.2, 1.8),
    y_m=st.floats(-0.08, 0.08),
    psi_rad=st.floats(math.radians(-15), math.radians(15)),
)


@settings(max_examples=25, deadline=None)
@given(starts, st.floats(0.2, 1.8))
# Found by `make fuzz`: backing up 12.5 cm at -14° yaw pushed the offset to 5.4 cm, past
# the lateral tolerance, and the follower then rocked at the goal for ever.
@example(BasePose(x_m=1.0, y_m=0.046875, psi_rad=-0.25), 0.875)
def test_converges_from_varied_starts_without_wind_up(start: BasePose, goal_x: float) -> None:
    # Beyond the lateral tolerance the tricycle needs some run to steer the offset out.
    assume(abs(start.y_m) <= GAINS.lateral_tolerance_m or abs(goal_x - start.x_m) >= 0.4)
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(goal_x, 0.0)], array_length_m=2.0, start=start)
    m = model_at(start)
    log = simulate(f, m, 60.0)
    assert f.state is FollowerState.ARRIVED
    # Within tolerance along the pipes (plus the rollers' run-down after the stop) and
    # within the lateral tolerance across them, or said otherwise (the short run could not
    # steer the offset out) with the offset no worse than the run itself can make it.
    assert abs(m.pose.x_m - goal_x) <= GAINS.goal_tolerance_m + 0.006
    if f.stop_reason is StopReason.GOAL:
        assert abs(m.pose.y_m) <= GAINS.lateral_tolerance_m
    else:
        assert f.stop_reason is StopReason.GOAL_OFFSET
        assert abs(m.pose.y_m) <= abs(start.y_m) + abs(goal_x - start.x_m) * math.sin(0.27)
    for _, cmd, pose, integral in log:
        assert abs(cmd.v_ref_m_s) <= GAINS.v_max_m_s + 1e-12
        assert abs(cmd.gamma_ref_rad) <= GAMMA_MAX + 1e-12
        assert 0.0 <= integral <= GAINS.integral_limit
        if position_error(Waypoint(goal_x, 0.0), pose) > GAINS.e_p_threshold_m:
            assert integral == 0.0  # no integration at full speed (anti-windup)
        assert abs(pose.y_m) < 0.2  # stays on the array
    # The time to go is the distance at v_max plus a bounded approach, not a wind-up tail.
    distance = abs(goal_x - start.x_m)
    assert log[-1][0] < distance / GAINS.v_max_m_s + 12.0


def test_a_goal_abeam_within_the_lateral_tolerance_counts_as_reached() -> None:
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(1.0, 0.0)])
    assert f.step(BasePose(1.0, 0.03, 0.0), DT) == (0.0, 0.0)
    assert f.state is FollowerState.ARRIVED


def test_abeam_of_the_goal_beyond_the_lateral_tolerance_stops_rather_than_rocks() -> None:
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(1.0, 0.0)], start=BasePose(0.5, 0.08, 0.0))
    assert f.step(BasePose(0.9, 0.08, 0.0), DT) != (0.0, 0.0)  # still on the way
    assert f.state is FollowerState.TRACKING
    assert f.step(BasePose(0.99, 0.08, 0.0), DT) == (0.0, 0.0)
    assert f.state is FollowerState.ARRIVED and f.stop_reason is StopReason.GOAL_OFFSET


def test_integral_is_bounded_while_the_rollers_are_stuck_and_does_not_overshoot() -> None:
    f = WaypointFollower(GAINS)
    start = BasePose(1.0, 0.0, 0.0)
    f.set_path([Waypoint(1.25, 0.0)], start=start)
    m = model_at(start)
    m.blocked = True
    for _ in range(round(20.0 / DT)):  # 20 s stuck 0.25 m from the goal
        cmd = f.step(m.pose, DT)
        m.step(cmd, DT)
    assert f.integral == pytest.approx(GAINS.integral_limit)
    m.blocked = False
    max_x = 0.0
    for _ in range(round(30.0 / DT)):
        cmd = f.step(m.pose, DT)
        if f.state is FollowerState.ARRIVED:
            break
        for _ in range(5):
            m.step(cmd, DT / 5)
        max_x = max(max_x, m.pose.x_m)
    assert f.state is FollowerState.ARRIVED
    # The clamped integral adds at most Ki·limit = 2 cm/s: a bounded overshoot.
    assert max_x < 1.25 + GAINS.goal_tolerance_m


def test_backs_up_to_a_waypoint_behind() -> None:
    start = BasePose(1.5, 0.02, 0.0)
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(0.6, 0.0)], start=start)
    m = model_at(start)
    log = simulate(f, m, 60.0)
    assert f.state is FollowerState.ARRIVED
    assert all(cmd.v_ref_m_s <= 0.0 for _, cmd, _, _ in log)
    assert abs(m.pose.x_m - 0.6) < GAINS.goal_tolerance_m + 0.006
    assert abs(m.pose.psi_rad) < math.radians(20)  # it did not try to turn round


def test_follows_intermediate_waypoints_then_stops_at_the_last() -> None:
    start = BasePose(0.2, 0.0, 0.0)
    path = [Waypoint(0.6, 0.0), Waypoint(1.0, 0.03), Waypoint(1.4, 0.0)]
    f = WaypointFollower(GAINS)
    f.set_path(path, start=start)
    m = model_at(start)
    log = simulate(f, m, 60.0)
    assert f.waypoint_index == 2 and f.state is FollowerState.ARRIVED
    assert position_error(path[-1], m.pose) < GAINS.goal_tolerance_m + 0.006
    # It kept moving through the intermediate waypoints (Eq. 4 slows it near each one,
    # but it does not stop on the way).
    moving = [cmd.v_ref_m_s for t, cmd, _, _ in log if 1.0 < t < 6.0]
    assert min(moving) > 0.05


@pytest.mark.parametrize(
    ("kwargs", "pose", "reason"),
    [
        ({}, None, StopReason.LOST_FIX),
        ({"fix_age_s": 0.8}, BasePose(0.5, 0.0, 0.0), StopReason.LOST_FIX),
        ({"yaw_age_s": 0.8}, BasePose(0.5, 0.0, 0.0), StopReason.STALE_TELEMETRY),
        ({"at_array_end": True}, BasePose(0.5, 0.0, 0.0), StopReason.END_OF_ARRAY),
    ],
)
def test_stops_at_once_and_stays_stopped(
    kwargs: dict[str, float], pose: BasePose | None, reason: StopReason
) -> None:
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(1.5, 0.0)])
    assert f.step(BasePose(0.4, 0.0, 0.0), DT).v_ref_m_s > 0
    cmd = f.step(pose, DT, **kwargs)  # type: ignore[arg-type]
    assert cmd == (0.0, 0.0)
    assert f.state is FollowerState.STOPPED and f.stop_reason is reason
    # Latched: a good pose alone does not restart the rollers.
    assert f.step(BasePose(0.5, 0.0, 0.0), DT) == (0.0, 0.0)
    f.resume()
    assert f.step(BasePose(0.5, 0.0, 0.0), DT).v_ref_m_s > 0


def test_never_drives_off_the_end_of_the_array() -> None:
    start = BasePose(1.6, 0.0, 0.0)
    f = WaypointFollower(GAINS)
    f.set_path([Waypoint(2.3, 0.0)], array_length_m=2.0, start=start)  # goal past the end
    m = model_at(start)
    simulate(f, m, 30.0)
    assert f.stop_reason is StopReason.END_OF_ARRAY
    assert m.pose.x_m < 2.0 - GAINS.end_margin_m + 0.035  # stop plus the run-down
    # Driving away from the end is allowed.
    f.set_path([Waypoint(1.0, 0.0)], array_length_m=2.0, start=m.pose)
    assert f.step(m.pose, DT).v_ref_m_s < 0


def test_idle_and_commanded_stop() -> None:
    f = WaypointFollower(GAINS)
    assert f.step(BasePose(0.0, 0.0, 0.0), DT) == (0.0, 0.0)
    assert f.state is FollowerState.IDLE
    with pytest.raises(ValueError):
        f.set_path([])
    f.set_path([Waypoint(1.0, 0.0)])
    f.stop()
    assert f.stop_reason is StopReason.COMMANDED
    assert f.step(BasePose(0.0, 0.0, 0.0), DT) == (0.0, 0.0)


def test_pose_from_a_total_station_fix_and_the_autopilot_yaw() -> None:
    from pipebotd.control.base import base_pose_in_array
    from pipebotd.frames import body_position_from_prism

    # Array heading North-East from (5, 3, 1.5); the base 1 m along it, 5 cm to its left,
    # yawed 10° left of the pipes; the prism 12 cm above the body origin.
    yaw_array = math.radians(45)
    along = [math.cos(yaw_array), math.sin(yaw_array), 0.0]
    left = [-math.sin(yaw_array), math.cos(yaw_array), 0.0]
    body_e = [
        5.0 + 1.0 * along[0] + 0.05 * left[0],
        3.0 + 1.0 * along[1] + 0.05 * left[1],
        1.5 + 0.25,
    ]
    rpy = [0.0, 0.0, yaw_array + math.radians(10)]
    prism_e = [body_e[0], body_e[1], body_e[2] + 0.12]
    got_body = body_position_from_prism(prism_e, rpy, [0.0, 0.0, 0.12])
    assert got_body.tolist() == pytest.approx(body_e)
    pose = base_pose_in_array(got_body, rpy[2], [5.0, 3.0, 1.5], yaw_array)
    assert (pose.x_m, pose.y_m, pose.psi_rad) == pytest.approx((1.0, 0.05, math.radians(10)))
