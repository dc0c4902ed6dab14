"""Servo model, the 50 Hz goal generator (midpoint rule) and the collision detector."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import ArmGeometry, ArmJoints, ArmKinematics, JointLimitError
from pipebotd.control.collision import CollisionDetector
from pipebotd.control.contour import CircleTrajectory, PipeContour
from pipebotd.control.deploy import DeployPoses, JointPath, deploy_sequence
from pipebotd.control.servo_model import (
    ArmServos,
    PositionServo,
    ServoParams,
    TrapezoidProfile,
)
from pipebotd.control.sim import run_tracking
from pipebotd.control.trajectory import (
    GoalTiming,
    TrajectoryGenerator,
    max_speeds_from_config,
    playtime_for,
    playtime_ticks,
    timing_from_config,
)

CFG = ArmControl()
KIN = ArmKinematics(ArmGeometry.from_config(CFG))
D0 = 0.15


def contour() -> PipeContour:
    return PipeContour.from_config(CFG, gap_y0=float(KIN.shoulder_0(D0)[1]))


def servos_at(q: ArmJoints, **changes: object) -> ArmServos:
    s = ArmServos.herkulex_arm(q.as_dict())
    if changes:
        for servo in s.servos.values():
            servo.params = replace(servo.params, **changes)  # type: ignore[arg-type]
    return s


# --- servo model --------------------------------------------------------------------------


@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(0.01, 3.0),
    st.floats(0.05, 0.49),
    st.floats(-2, 2),
)
def test_trapezoid_reaches_the_goal_at_rest_at_the_end_of_the_playtime(
    start: float, goal: float, playtime: float, ratio: float, v0: float
) -> None:
    p = TrapezoidProfile(start, goal, 1.0, playtime, ratio, v0)
    assert p.position(1.0) == pytest.approx(start)
    end = 1.0 + playtime
    assert p.position(end) == pytest.approx(goal, abs=1e-9)
    assert p.velocity(end) == pytest.approx(0.0, abs=1e-9)
    assert p.position(end + 1.0) == goal and p.velocity(end + 1.0) == 0.0
    # Integrating the speed gives the position (the profile is self-consistent).
    ts = np.linspace(1.0, 1.0 + playtime, 2001)
    v = np.array([p.velocity(float(t)) for t in ts])
    area = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(ts)))
    assert area == pytest.approx(goal - start, abs=1e-3 * (1 + abs(goal - start) + abs(v0)))


def test_trapezoid_cruises_at_its_midpoint() -> None:
    p = TrapezoidProfile(0.0, 1.0, 0.0, 0.04, 0.25)
    assert p.velocity(0.02) == pytest.approx(p.peak_speed) == pytest.approx(1.0 / 0.03)
    assert p.position(0.02) == pytest.approx(0.5)


def test_servo_follows_a_goal_with_lag_and_settles_on_it() -> None:
    s = PositionServo(ServoParams(resolution=0.0), position=0.0)
    s.command(1.0, 1.0)
    positions = []
    for _ in range(1500):
        s.step(0.001)
        positions.append(s.position)
    assert positions[499] < 0.5  # first-order lag behind the symmetric profile
    assert positions[-1] == pytest.approx(1.0, abs=1e-4)
    assert max(positions) <= 1.0 + 1e-9
    assert s.goal == 1.0 and s.commands == 1


def test_servo_position_is_quantised_and_speed_limited() -> None:
    params = ServoParams()
    s = PositionServo(params, position=0.0)
    s.command(0.01, 0.0)
    for _ in range(200):
        s.step(0.001)
    assert s.position / params.resolution == pytest.approx(round(s.position / params.resolution))
    fast = PositionServo(ServoParams(resolution=0.0, time_constant_s=0.0))
    fast.command(10.0, 0.1)  # asks for ~130 rad/s
    for _ in range(100):
        fast.step(0.001)
    assert fast.velocity == pytest.approx(params.max_speed)
    assert 0.95 * params.max_speed * 0.1 < fast.true_position <= params.max_speed * 0.1 + 1e-12


def test_blocked_servo_does_not_move_and_latches_overload() -> None:
    s = PositionServo(ServoParams(resolution=0.0))
    s.blocked = True
    s.command(1.0, 0.2)
    for _ in range(1000):
        s.step(0.001)
    assert s.true_position == 0.0
    assert s.overload
    s.blocked = False
    s.clear_errors()
    assert not s.overload
    with pytest.raises(ValueError):
        s.command(math.nan, 0.1)


# --- goal timing (§III-C) -----------------------------------------------------------------


def test_playtime_rule() -> None:
    assert playtime_for(GoalTiming.MIDPOINT, 0.02) == pytest.approx(4 * 0.0112)
    assert playtime_for(GoalTiming.END_OF_PROFILE, 0.02) == pytest.approx(0.0112)
    assert playtime_for(GoalTiming.MIDPOINT, 0.02, 0.0) == pytest.approx(0.04)
    assert playtime_ticks(0.0448) == 4
    assert playtime_ticks(10.0) == 255
    assert timing_from_config(CFG) is GoalTiming.MIDPOINT


@pytest.mark.parametrize("timing", list(GoalTiming))
def test_goals_are_ik_of_the_reference_one_playtime_ahead(timing: GoalTiming) -> None:
    c = contour()
    q0 = KIN.ik_joints(c.position(0.0), D0)
    gen = TrajectoryGenerator.cartesian(
        KIN, c, D0, seed=q0, timing=timing, max_speeds=max_speeds_from_config(CFG)
    )
    pt = playtime_for(timing, 0.02)
    goals = gen.goals
    assert len(goals) == 401 and goals[-1].final
    assert gen.duration_s == pytest.approx(8.0)
    for g in goals[::17]:
        assert g.playtime_s == pytest.approx(pt)
        np.testing.assert_allclose(g.r_goal_0, c.position(min(g.t_s + pt, 8.0)), atol=1e-12)
        np.testing.assert_allclose(KIN.fk_joints(g.goals), g.r_goal_0, atol=1e-9)
        np.testing.assert_allclose(g.r_ref_0, c.position(g.t_s), atol=1e-12)
        assert g.goals.linear_guide == D0
    assert gen.at(0.031).index == 1
    n = 0
    while gen.step() is not None:
        n += 1
    assert n == 401 and gen.finished


def test_midpoint_rule_puts_the_next_goal_at_the_profile_midpoint() -> None:
    """Constant-speed joint motion: at each new goal the servo cruises on the reference."""
    from pipebotd.control.deploy import Keyframe

    speed = 1.0  # rad/s on every joint
    frames = [Keyframe("a", ArmJoints(), 0.0), Keyframe("b", ArmJoints(shoulder_pitch=2.0), 2.0)]
    path = JointPath(frames)

    class Ramp:
        duration_s = 2.0

        def at(self, t: float) -> ArmJoints:
            return ArmJoints(shoulder_pitch=speed * min(max(t, 0.0), 2.0))

    gen = TrajectoryGenerator.joint_space(
        KIN, Ramp(), timing=GoalTiming.MIDPOINT, playtime_quantum_s=0.0
    )
    s = PositionServo(ServoParams(resolution=0.0, time_constant_s=0.0))
    speeds_at_commands = []
    for _ in range(60):
        g = gen.step()
        assert g is not None
        speeds_at_commands.append(s.velocity)
        s.command(g.goals.shoulder_pitch, g.playtime_s)
        for _ in range(20):
            s.step(0.001)
    # After the start-up, every re-command finds the servo cruising at the reference speed.
    assert np.allclose(speeds_at_commands[10:], speed, rtol=0.02)
    assert s.true_position == pytest.approx(speed * 60 * 0.02, abs=0.01)
    assert path.duration_s == 2.0


def test_impossible_trajectories_fail_before_the_arm_moves() -> None:
    far = CircleTrajectory(centre_0=(0.5, 0.0, -0.2), radius_m=0.2)
    with pytest.raises(Exception) as e:
        TrajectoryGenerator.cartesian(KIN, far, 0.0)
    assert type(e.value).__name__ in {"UnreachableError", "JointLimitError"}
    quick = CircleTrajectory(centre_0=(0.25, 0.0, -0.2), radius_m=0.2, period_s=0.3)
    q0 = KIN.ik_joints(quick.position(0.0), 0.0)
    with pytest.raises(JointLimitError) as e2:
        TrajectoryGenerator.cartesian(
            KIN, quick, 0.0, seed=q0, max_speeds=max_speeds_from_config(CFG)
        )
    assert e2.value.what == "speed"


# --- tracking with the servo model and the collision detector ----------------------------


@pytest.mark.parametrize("timing", list(GoalTiming))
def test_detector_never_trips_during_normal_contour_tracking(timing: GoalTiming) -> None:
    c = contour()
    q0 = KIN.ik_joints(c.position(0.0), D0)
    gen = TrajectoryGenerator.cartesian(KIN, c, D0, seed=q0, timing=timing)
    det = CollisionDetector(KIN, CFG.collision_threshold_m, CFG.collision_samples)
    run = run_tracking(KIN, gen, servos_at(gen.goals[0].goals), det, settle_s=0.5)
    assert run.trip is None and not det.tripped
    assert len(run.t_s) == 401 + 25
    assert det.max_epsilon_tcp_m < CFG.collision_threshold_m / 3
    assert run.errors()[-1] < 0.002  # settled on the end of the contour


def test_midpoint_rule_tracks_better_than_goals_at_the_end_of_their_profile() -> None:
    circle = CircleTrajectory(centre_0=(0.25, 0.0, -0.2), radius_m=0.2, period_s=6.0, turns=2)
    rms = {}
    jerkiness = {}
    for timing in GoalTiming:
        q0 = KIN.ik_joints(circle.position(0.0), 0.0)
        gen = TrajectoryGenerator.cartesian(KIN, circle, 0.0, seed=q0, timing=timing)
        run = run_tracking(KIN, gen, servos_at(q0), substeps=10, record_fine=True)
        e = run.errors()[300:]  # second turn
        rms[timing] = float(np.sqrt(np.mean(e**2)))
        fj = np.array([d["elbow"] for d in run.fine_joints])
        acc = np.diff(fj, 2) / (0.002**2)
        jerkiness[timing] = float(np.sqrt(np.mean(acc**2)))
    assert rms[GoalTiming.MIDPOINT] < rms[GoalTiming.END_OF_PROFILE]
    assert jerkiness[GoalTiming.MIDPOINT] < 0.5 * jerkiness[GoalTiming.END_OF_PROFILE]


@pytest.mark.parametrize("joint", ["shoulder_pitch", "shoulder_yaw", "elbow"])
def test_detector_trips_when_a_joint_is_blocked(joint: str) -> None:
    c = contour()
    q0 = KIN.ik_joints(c.position(0.0), D0)
    gen = TrajectoryGenerator.cartesian(KIN, c, D0, seed=q0)
    servos = servos_at(gen.goals[0].goals)
    det = CollisionDetector(KIN, CFG.collision_threshold_m, CFG.collision_samples)
    # Track normally for 1 s, then the joint hits an obstacle.
    first = TrajectoryGenerator(KIN, gen.goals[:50], gen.period_s, gen.timing)
    assert run_tracking(KIN, first, servos, det).trip is None
    servos.servos[joint].blocked = True
    rest = TrajectoryGenerator(KIN, gen.goals[50:], gen.period_s, gen.timing)
    run = run_tracking(KIN, rest, servos, det)
    assert run.trip is not None and det.tripped
    assert run.trip.epsilon_tcp_m > CFG.collision_threshold_m or run.trip.reason == "overload"
    # Promptly: within 0.3 s of when holding that joint where it stopped (and the others
    # on plan) takes the TCP further than the threshold from its reference.
    held = gen.goals[49].goals.as_dict()[joint]
    t_expected = next(
        g.t_s
        for g in gen.goals[50:]
        if float(
            np.linalg.norm(
                KIN.fk_joints(ArmJoints.from_mapping({**g.goals.as_dict(), joint: held}))
                - g.r_ref_0
            )
        )
        > CFG.collision_threshold_m
    )
    assert run.trip.t_s < t_expected + 0.3, t_expected
    # The arm holds where it stopped: every servo's goal is its measured position.
    for s in servos.servos.values():
        assert s.goal == pytest.approx(s.position, abs=1e-12)
    assert det.update(run.trip.t_s + 0.02, gen.goals[60].r_ref_0, gen.goals[50].goals) is None


def test_overload_flag_trips_at_once_and_the_trip_latches() -> None:
    det = CollisionDetector(KIN, 0.03, 3)
    q = ArmJoints(shoulder_pitch=0.3)
    r = KIN.fk_joints(q)
    assert det.update(0.0, r, q, {"elbow": False}) is None
    trip = det.update(0.02, r, q, {"elbow": True})
    assert trip is not None and trip.reason == "overload" and trip.overloaded == ("elbow",)
    assert det.update(0.04, r, q, {"elbow": True}) is None and det.tripped
    det.reset()
    assert not det.tripped
    # A single sample above the threshold is not enough with samples_to_trip = 3.
    far = r + np.array([0.05, 0.0, 0.0])
    assert det.update(0.0, far, q) is None
    assert det.update(0.02, r, q) is None
    assert det.update(0.04, far, q) is None
    assert det.update(0.06, far, q) is None
    trip = det.update(0.08, far, q)
    assert trip is not None and trip.reason == "tcp_error"
    assert trip.epsilon_tcp_m == pytest.approx(0.05)


def test_deploy_sequence_streams_within_limits_and_speeds() -> None:
    poses = DeployPoses.from_config(CFG)
    op = KIN.ik_joints(contour().position(0.0), D0)
    path = JointPath(deploy_sequence(poses, D0, op))
    gen = TrajectoryGenerator.joint_space(KIN, path, max_speeds=max_speeds_from_config(CFG))
    det = CollisionDetector(KIN, CFG.collision_threshold_m, CFG.collision_samples)
    run = run_tracking(KIN, gen, servos_at(path.at(0.0)), det, settle_s=0.5)
    assert run.trip is None
    np.testing.assert_allclose(run.r_measured_0[-1], KIN.fk_joints(op), atol=0.005)


def test_arm_motion_sends_goals_then_finishes_or_holds_once_on_a_trip() -> None:
    from pipebotd.control.arm_motion import ArmMotion, MotionState

    c = contour()
    q0 = KIN.ik_joints(c.position(0.0), D0)
    gen = TrajectoryGenerator.cartesian(KIN, c, D0, seed=q0)
    expected = gen.goals
    motion = ArmMotion(
        TrajectoryGenerator(KIN, expected[:3], 0.02, gen.timing), CollisionDetector(KIN, 0.03, 1)
    )
    for g in expected[:3]:
        step = motion.step(ArmJoints.from_mapping(g.goals.as_dict()))
        assert step.goals == g.goals and step.playtime_s == g.playtime_s and not step.done
    step = motion.step(q0)
    assert step.state is MotionState.DONE and step.goals is None

    motion = ArmMotion(
        TrajectoryGenerator(KIN, expected, 0.02, gen.timing), CollisionDetector(KIN, 0.03, 1)
    )
    assert motion.step(q0).goals is not None
    stuck = replace(q0, elbow=q0.elbow + 0.3)  # 9 cm off at the TCP
    step = motion.step(stuck, {"elbow": False})
    assert step.state is MotionState.TRIPPED and step.trip is not None
    assert step.goals == stuck and step.trip.reason == "tcp_error"
    later = motion.step(stuck)
    assert later.goals is None and later.trip is None and later.done
