"""Arm moves that cannot trip their own limits (issue 18 item 2).

Every trajectory the mission streams — deploy, contour, retrieve, a retract from any
pose, the rest move at start-up — is fitted to the joint speed and acceleration limits
when it is built, and the check allows one servo count per period.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from drivers.herkulex.codec import DRS_0101
from pipebotd.config.models import ArmControl
from pipebotd.control.arm import ALL_JOINTS, ArmJoints, JointLimitError
from pipebotd.control.contour import CircleTrajectory
from pipebotd.control.deploy import (
    JointPath,
    Keyframe,
    arm_clear_above,
)
from pipebotd.control.trajectory import (
    GoalTiming,
    JointRateLimits,
    TrajectoryGenerator,
    check_goal_stream,
    limits_from_config,
    max_speeds_from_config,
    playtime_for,
    profile_speed_factor,
)
from pipebotd.mission.arm_ops import (
    ArmError,
    InspectionMotions,
    clear_z_0,
    inspection_motions,
    joint_trajectory,
    kinematics,
    rest_frames,
)

CFG = ArmControl()
KIN = kinematics(CFG)
LIMITS = limits_from_config(CFG)
PERIOD = 1.0 / CFG.rate_hz
LEG_S = 2.0
"""The runner's deploy_leg_s."""
REST = ArmJoints(0.0, math.radians(90.0), 0.0, math.radians(150.0), 0.0, 0.0)
CLEAR_Z = clear_z_0(CFG)


def stream_peaks(gen: TrajectoryGenerator) -> tuple[dict[str, float], dict[str, float]]:
    """Peak |Δgoal|/period and |Δ²goal|/period² of every joint, measured independently."""
    q = np.array([[g.goals.as_dict()[n] for n in ALL_JOINTS] for g in gen.goals])
    v = np.abs(np.diff(q, axis=0)).max(axis=0) / gen.period_s
    a = np.abs(np.diff(q, 2, axis=0)).max(axis=0) / gen.period_s**2 if len(q) > 2 else 0 * v
    return dict(zip(ALL_JOINTS, v.tolist(), strict=True)), dict(
        zip(ALL_JOINTS, a.tolist(), strict=True)
    )


def assert_within_limits(gen: TrajectoryGenerator) -> None:
    """Sampled speeds and accelerations within the limits themselves (no allowance)."""
    v, a = stream_peaks(gen)
    for n in ALL_JOINTS:
        assert v[n] <= LIMITS.speed[n], (n, v[n], LIMITS.speed[n])
        assert a[n] <= LIMITS.accel[n], (n, a[n], LIMITS.accel[n])
    for g in gen.goals:
        KIN.check_limits(g.goals)


def assert_guide_moves_lifted(gen: TrajectoryGenerator) -> None:
    """Wherever two consecutive goals differ in guide travel, the arm is clear at both."""
    goals = gen.goals
    for a, b in itertools.pairwise(goals):
        if abs(b.goals.linear_guide - a.goals.linear_guide) > 1e-12:
            for q in (a.goals, b.goals):
                assert arm_clear_above(KIN, q, CLEAR_Z), (b.t_s, q)


# --- the limits and their check ---------------------------------------------------------


def test_limits_come_from_the_config_in_si_units() -> None:
    assert LIMITS.speed["shoulder_pitch"] == pytest.approx(math.radians(360.0))
    assert LIMITS.speed["linear_guide"] == 0.1
    assert LIMITS.accel["shoulder_pitch"] == pytest.approx(math.radians(1000.0))
    assert LIMITS.accel["linear_guide"] == 0.2
    assert set(LIMITS.speed) == set(LIMITS.accel) == set(LIMITS.count) == set(ALL_JOINTS)
    # One count of the servo that drives each joint: the HerkuleX codec's scale, and the
    # micro-servo protocol's µrad / µm.
    for n in ("shoulder_pitch", "shoulder_yaw", "elbow"):
        assert LIMITS.count[n] == pytest.approx(DRS_0101.rad_per_count())
    assert LIMITS.count["wrist_roll"] == pytest.approx(1e-6)
    assert LIMITS.count["linear_guide"] == 1e-6
    with pytest.raises(ValueError):
        JointRateLimits({"elbow": 1.0}, {}, margin=0.0)
    with pytest.raises(ValueError):
        JointRateLimits({"elbow": -1.0}, {})


class Ramp:
    """The guide at constant speed: what a stream planned exactly at its limit looks like."""

    def __init__(self, speed: float, duration_s: float = 1.0) -> None:
        self.speed = speed
        self.duration_s = duration_s

    def at(self, t: float) -> ArmJoints:
        return ArmJoints(linear_guide=-0.2 + self.speed * min(max(t, 0.0), self.duration_s))


def test_a_stream_at_the_limit_passes_the_check_within_one_servo_count() -> None:
    limit = CFG.guide_max_speed_m_s
    count = CFG.guide_count_m
    checked = JointRateLimits({"linear_guide": limit}, {}, {"linear_guide": count})
    # Exactly at the limit, and half a count per period beyond it: both pass.
    for speed in (limit, limit + 0.5 * count / PERIOD):
        gen = TrajectoryGenerator.joint_space(KIN, Ramp(speed))
        check_goal_stream(gen.goals, PERIOD, checked)
    # Two counts per period beyond it is a real excess.
    gen = TrajectoryGenerator.joint_space(KIN, Ramp(limit + 2 * count / PERIOD))
    with pytest.raises(JointLimitError) as e:
        check_goal_stream(gen.goals, PERIOD, checked)
    assert e.value.joint == "linear_guide" and e.value.what == "speed"
    # Without the allowance a stream a hair above the limit fails: the bug's shape.
    with pytest.raises(JointLimitError):
        TrajectoryGenerator.joint_space(
            KIN, Ramp(limit * (1 + 1e-9)), max_speeds={"linear_guide": limit}
        )
    # A DRS-0101 joint resolves 0.325° a count: 16 °/s over one 20 ms period.
    assert LIMITS.speed_allowed("elbow", PERIOD) - LIMITS.speed["elbow"] == pytest.approx(
        math.radians(0.325) / PERIOD
    )


def test_end_of_profile_counts_the_servo_covering_a_period_in_its_shorter_playtime() -> None:
    p = playtime_for(GoalTiming.END_OF_PROFILE, PERIOD)  # one 11.2 ms tick
    assert profile_speed_factor(GoalTiming.END_OF_PROFILE, PERIOD, p) == pytest.approx(
        0.02 / (0.75 * 0.0112)
    )
    assert profile_speed_factor(GoalTiming.MIDPOINT, PERIOD, 0.0448) == 1.0
    frames = [
        Keyframe("a", ArmJoints(), 0.0),
        Keyframe("b", ArmJoints(elbow=math.radians(100)), 0.5),
    ]
    for timing in GoalTiming:
        gen = TrajectoryGenerator.joint_space(KIN, JointPath(frames), timing=timing, limits=LIMITS)
        v, _ = stream_peaks(gen)
        factor = profile_speed_factor(timing, PERIOD, gen.goals[0].playtime_s)
        assert v["elbow"] * factor <= LIMITS.margin * LIMITS.speed["elbow"] * 1.0001
    # END_OF_PROFILE's leg is stretched by the factor.
    slow = TrajectoryGenerator.joint_space(
        KIN, JointPath(frames), timing=GoalTiming.END_OF_PROFILE, limits=LIMITS
    )
    fast = TrajectoryGenerator.joint_space(KIN, JointPath(frames), limits=LIMITS)
    assert slow.duration_s > 2 * fast.duration_s


def test_joint_path_legs_are_stretched_in_closed_form() -> None:
    d = math.radians(120.0)
    frames = [
        Keyframe("a", ArmJoints(), 0.0),
        Keyframe("speed-bound", ArmJoints(linear_guide=0.25), 0.5),
        Keyframe("accel-bound", ArmJoints(linear_guide=0.25, shoulder_pitch=d), 0.1),
        Keyframe("slow already", ArmJoints(linear_guide=0.25), 10.0),
    ]
    v = {"linear_guide": 0.09, "shoulder_pitch": math.radians(324.0)}
    a = {"linear_guide": 0.18, "shoulder_pitch": math.radians(900.0)}
    fitted = JointPath(frames).fitted_to(v, a)
    t = [k.duration_s for k in fitted.keyframes]
    assert t[1] == pytest.approx(max(math.pi / 2 * 0.25 / 0.09, math.pi * math.sqrt(0.25 / 0.36)))
    assert t[2] == pytest.approx(
        max(
            math.pi / 2 * d / v["shoulder_pitch"],
            math.pi * math.sqrt(d / (2 * a["shoulder_pitch"])),
        )
    )
    assert t[3] == 10.0
    for n, peak in fitted.max_joint_speed().items():
        assert peak <= v.get(n, math.inf) * (1 + 1e-12)
    for n, peak in fitted.max_joint_accel().items():
        assert peak <= a.get(n, math.inf) * (1 + 1e-12)


def test_a_cartesian_path_too_quick_for_the_joints_is_slowed_uniformly() -> None:
    quick = CircleTrajectory(centre_0=(0.25, 0.0, -0.2), radius_m=0.2, period_s=0.3)
    q0 = KIN.ik_joints(quick.position(0.0), 0.0)
    with pytest.raises(JointLimitError):  # checked only: fails before the arm moves
        TrajectoryGenerator.cartesian(
            KIN, quick, 0.0, seed=q0, max_speeds=max_speeds_from_config(CFG)
        )
    gen = TrajectoryGenerator.cartesian(KIN, quick, 0.0, seed=q0, limits=LIMITS)
    assert_within_limits(gen)
    assert gen.duration_s > 1.0
    # The same circle, only slower: every goal still on it, in the same order.
    centre = np.array(quick.centre_0)
    phase = [math.atan2(g.r_goal_0[2] - centre[2], g.r_goal_0[1] - centre[1]) for g in gen.goals]
    for g in gen.goals:
        assert np.linalg.norm(g.r_goal_0 - centre) == pytest.approx(0.2, abs=1e-9)
    assert np.all(np.diff(np.unwrap(phase)) >= -1e-12)
    assert np.unwrap(phase)[-1] == pytest.approx(2 * math.pi, abs=1e-6)  # starts at 0


def test_the_paper_inspection_keeps_its_timing() -> None:
    """Fitting changes nothing the paper's mission does (8 s legs, 8 s contour)."""
    m = inspection_motions(CFG, KIN, REST, 0.1, 0.0, 0.0, LEG_S)
    assert m.deploy.duration_s == pytest.approx(8.0, abs=0.03)
    assert m.contour.duration_s == pytest.approx(CFG.contour_t_c_s, abs=0.03)
    back = m.retrieve(KIN, CFG, m.contour.goals[-1].goals)
    assert back.duration_s == pytest.approx(8.0, abs=0.03)
    for gen in (m.deploy, m.contour, back):
        assert_within_limits(gen)


# --- retract from anywhere ----------------------------------------------------------------


def test_a_retract_cut_short_mid_positioning_neither_trips_nor_drops_the_arm() -> None:
    """The dry-run's `linear_guide speed 0.1017 outside [-0.1000, 0.1000]`: the retract
    retraced the deploy from the guide half-way to the gap, driving it the rest of the way
    in one 2 s leg while rotating the arm down through the array."""
    m = inspection_motions(CFG, KIN, REST, 0.28, 0.0, 0.0, LEG_S)  # the guide goes to −0.28
    path = JointPath(m.deploy_frames)
    mid_position = path.at(2.0 + m.deploy_frames[2].duration_s * 0.35)
    assert abs(mid_position.linear_guide - m.d0) > 0.12
    back = m.retrieve(KIN, CFG, mid_position)
    assert_within_limits(back)
    assert_guide_moves_lifted(back)
    assert back.goals[-1].goals.linear_guide == pytest.approx(0.0)


def test_rest_from_a_hanging_arm_adds_no_leg_and_from_under_the_pipes_hangs_first() -> None:
    hanging = ArmJoints(linear_guide=0.1)
    names = [k.name for k in rest_frames(CFG, hanging, LEG_S) or []]
    assert names == ["current", "lift", "centre", "rest"]
    m = inspection_motions(CFG, KIN, REST, 0.1, 0.0, 0.0, LEG_S)
    under = m.contour.goals[200].goals
    frames = rest_frames(CFG, under, LEG_S)
    assert frames is not None and [k.name for k in frames][:2] == ["current", "down"]
    assert_guide_moves_lifted(joint_trajectory(KIN, CFG, frames))
    assert rest_frames(CFG, REST, LEG_S) is None


joint_fraction = st.floats(0.0, 1.0)


def _in_limits(name: str, f: float) -> float:
    lim = KIN.geometry.limits[name]
    return lim.lower + f * (lim.upper - lim.lower)


@st.composite
def deployed_and_pose(draw: st.DrawFn) -> tuple[InspectionMotions, ArmJoints]:
    """An inspection and a pose the arm can be in while it runs: anywhere along the
    deploy, the contour or the retrieve, or (after a push or a reset) any lifted pose."""
    # Inspections on a grid (cached: building one takes ~0.1 s), poses anywhere on them.
    y_b = draw(st.sampled_from([-0.25, -0.1, 0.0, 0.15, 0.28]))
    rest_d0 = draw(st.sampled_from([-0.2, 0.0, 0.25]))
    start = ArmJoints(rest_d0, REST.shoulder_pitch, 0.0, REST.elbow, 0.0, 0.0)
    m = _motions(y_b, rest_d0, start)
    where = draw(st.sampled_from(["deploy", "contour", "retrieve", "anywhere"]))
    f = draw(joint_fraction)
    if where == "deploy":
        path = JointPath(m.deploy_frames)
        return m, path.at(f * path.duration_s)
    if where == "contour":
        goals = m.contour.goals
        return m, goals[round(f * (len(goals) - 1))].goals
    if where == "retrieve":
        back = m.retrieve(KIN, CFG, m.contour.goals[-1].goals)
        goals = back.goals
        return m, goals[round(f * (len(goals) - 1))].goals
    q = ArmJoints.from_mapping({n: _in_limits(n, draw(joint_fraction)) for n in ALL_JOINTS})
    return m, q


_MOTIONS: dict[tuple[float, float], InspectionMotions] = {}


def _motions(y_b: float, rest_d0: float, start: ArmJoints) -> InspectionMotions:
    key = (y_b, rest_d0)
    if key not in _MOTIONS:
        _MOTIONS[key] = inspection_motions(CFG, KIN, start, y_b, 0.0, 0.0, LEG_S)
    return _MOTIONS[key]


@settings(max_examples=40, deadline=None)
@given(deployed_and_pose())
@example(
    (
        inspection_motions(CFG, KIN, REST, 0.28, 0.0, 0.0, LEG_S),
        ArmJoints(-0.1, math.radians(120.0), 0.0, 0.0, 0.0, 0.0),
    )
)
def test_retract_from_any_reachable_pose_stays_within_the_limits(
    case: tuple[InspectionMotions, ArmJoints],
) -> None:
    """The runner's retract (runner._retract): the deployed inspection's retrieve while one
    is deployed, rest_frames otherwise. Neither raises, and both stream within the limits;
    from a pose on the mission's own paths the guide moves only with the arm lifted."""
    m, q = case
    back = m.retrieve(KIN, CFG, q)
    assert_within_limits(back)
    np.testing.assert_allclose(back.goals[-1].goals.shoulder_pitch, REST.shoulder_pitch, atol=0.05)
    on_paths = arm_clear_above(KIN, q, CLEAR_Z) or abs(q.linear_guide - m.d0) < 1e-3
    if on_paths:
        assert_guide_moves_lifted(back)
    # Nothing deployed (a start-up after a reset mid-inspection): rest_frames alone.
    frames = rest_frames(CFG, q, LEG_S)
    if frames is not None:
        home = joint_trajectory(KIN, CFG, frames)
        assert_within_limits(home)
        assert home.goals[-1].goals.linear_guide == pytest.approx(0.0)
        if on_paths:
            assert_guide_moves_lifted(home)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-0.3, 0.3),
    st.floats(-0.15, 0.15),
    st.floats(-0.25, 0.25),
    st.integers(0, 2),
)
def test_deploy_and_contour_from_any_base_offset_stay_within_the_limits(
    y_b: float, psi: float, rest_d0: float, gap: int
) -> None:
    """Any base pose on the array: the inspection either cannot reach the gap (an error
    before the arm moves) or every one of its trajectories is within the limits."""
    start = ArmJoints(rest_d0, REST.shoulder_pitch, 0.0, REST.elbow, 0.0, 0.0)
    gap_y = 0.3 * (gap - 1)
    try:
        m = inspection_motions(CFG, KIN, start, y_b, psi, gap_y, LEG_S)
    except (ArmError, ValueError):
        return
    back = m.retrieve(KIN, CFG, m.contour.goals[-1].goals)
    for gen in (m.deploy, m.contour, back):
        assert_within_limits(gen)
    assert_guide_moves_lifted(m.deploy)
    assert_guide_moves_lifted(back)


@pytest.mark.parametrize("over", [0.0026, math.radians(2.9)])
def test_a_retract_from_a_joint_read_just_past_its_limit_starts_from_the_limit(
    over: float,
) -> None:
    """The yard dry-run's IP-D1: the elbow read 2.6206 rad against its 2.6180 limit, and the
    retract failed its own limit check ("internal error", the arm left out)."""
    upper = KIN.limit("elbow").upper
    q = replace(REST, elbow=upper + over)
    frames = rest_frames(CFG, q, LEG_S) or [Keyframe("start", q, 0.0)]
    back = joint_trajectory(KIN, CFG, frames)
    assert_within_limits(back)
    assert back.goals[0].goals.elbow <= upper


def test_a_joint_read_far_past_its_limit_is_not_trusted() -> None:
    q = replace(REST, elbow=KIN.limit("elbow").upper + math.radians(10.0))
    with pytest.raises(JointLimitError, match="elbow"):
        joint_trajectory(KIN, CFG, [Keyframe("start", q, 0.0), Keyframe("rest", REST, 2.0)])
