"""Arm kinematics (Eq. 8–11), Eq. 10, the contour (Eq. 13–15), deploy keyframes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from pipebotd.config.models import ArmControl
from pipebotd.config.scenario import Scenario
from pipebotd.control.arm import (
    ArmGeometry,
    ArmJoints,
    ArmKinematics,
    JointLimit,
    JointLimitError,
    UnreachableError,
    d0_for_gap,
    default_limits,
)
from pipebotd.control.contour import CircleTrajectory, PipeContour
from pipebotd.control.deploy import (
    DeployPoses,
    JointPath,
    Keyframe,
    check_guide_moves_lifted,
    deploy_sequence,
    positioning,
    retrieve_sequence,
)
from pipebotd.site import site_geometry

CFG = ArmControl()
KIN = ArmKinematics(ArmGeometry.from_config(CFG))
LIM = KIN.geometry.limits


def within(name: str, margin: float = 0.0) -> st.SearchStrategy[float]:
    lim = LIM[name]
    return st.floats(lim.lower + margin, lim.upper - margin, allow_nan=False)


joints_in_limits = st.builds(
    ArmJoints,
    linear_guide=within("linear_guide"),
    shoulder_pitch=within("shoulder_pitch"),
    shoulder_yaw=within("shoulder_yaw"),
    elbow=within("elbow"),
    wrist_roll=within("wrist_roll"),
    wrist_pitch=within("wrist_pitch"),
)


def test_config_gives_the_table4_arm_length() -> None:
    assert KIN.geometry.length_m == pytest.approx(0.5)
    assert KIN.geometry.limits["linear_guide"] == JointLimit(-0.28, 0.28)
    assert set(KIN.geometry.limits) == set(default_limits())


def test_joint_conventions() -> None:
    s = KIN.shoulder_0(0.1)
    # Hanging straight down.
    np.testing.assert_allclose(
        KIN.fk(0.1, 0.0, 0.0, 0.0), s + np.array([0.0, 0.0, -0.5]), atol=1e-12
    )
    # Shoulder pitch 90°: the arm points forward along X0.
    np.testing.assert_allclose(
        KIN.fk(0.1, math.pi / 2, 0.0, 0.0), s + np.array([0.5, 0.0, 0.0]), atol=1e-12
    )
    # Elbow 90°: forearm forward; then yaw 90° turns it to +Y0.
    l1, l2 = CFG.upper_arm_m, CFG.forearm_m
    np.testing.assert_allclose(
        KIN.fk(0.1, 0.0, 0.0, math.pi / 2), s + np.array([l2, 0.0, -l1]), atol=1e-12
    )
    np.testing.assert_allclose(
        KIN.fk(0.1, 0.0, math.pi / 2, math.pi / 2), s + np.array([0.0, l2, -l1]), atol=1e-12
    )
    # The guide moves the shoulder along Y0.
    np.testing.assert_allclose(KIN.shoulder_0(0.2) - KIN.shoulder_0(0.0), [0.0, 0.2, 0.0])


@settings(max_examples=400, deadline=None)
@given(joints_in_limits)
def test_fk_of_ik_is_the_identity_over_the_reachable_workspace(q: ArmJoints) -> None:
    """Every point the arm reaches (FK of joints within limits) is solved back.

    To 0.1 µm: at the stretched-arm singularity sin q3 = √(1 − cos²q3) only has ~1e-8 of
    resolution, so 1e-9 m is beyond float64 there.
    """
    p = KIN.fk_joints(q)
    q1, q2, q3 = KIN.ik(p, q.linear_guide)
    np.testing.assert_allclose(KIN.fk(q.linear_guide, q1, q2, q3), p, atol=1e-7)
    for name, v in zip(("shoulder_pitch", "shoulder_yaw", "elbow"), (q1, q2, q3), strict=True):
        assert LIM[name].contains(v)


@settings(max_examples=300, deadline=None)
@given(joints_in_limits)
def test_ik_seeded_with_the_configuration_returns_it(q: ArmJoints) -> None:
    assume(abs(math.sin(q.elbow)) > 1e-3)  # away from the stretched / folded singularity
    p = KIN.fk_joints(q)
    got = KIN.ik(p, q.linear_guide, seed=q)
    np.testing.assert_allclose(got, (q.shoulder_pitch, q.shoulder_yaw, q.elbow), atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(st.tuples(*(st.floats(-0.7, 0.7, allow_nan=False),) * 3), within("linear_guide"))
def test_ik_either_solves_or_raises_a_typed_error(
    target: tuple[float, float, float], d0: float
) -> None:
    try:
        q1, q2, q3 = KIN.ik(target, d0)
    except UnreachableError:
        # Genuinely out of reach: the distance outside [L1 − L2, L1 + L2], or a lateral
        # offset beyond L2·sin q3 (the elbow stays in the shoulder's pitch plane).
        rel = np.asarray(target) - KIN.shoulder_0(d0)
        r2 = float(rel @ rel)
        l1, l2 = CFG.upper_arm_m, CFG.forearm_m
        c3 = (r2 - l1**2 - l2**2) / (2 * l1 * l2)
        assert abs(c3) > 1.0 or abs(rel[1]) > l2 * math.sqrt(1.0 - c3 * c3) - 1e-9
        return
    except JointLimitError:
        return
    np.testing.assert_allclose(KIN.fk(d0, q1, q2, q3), target, atol=1e-9)


def test_unreachable_and_limit_errors_are_never_silent_clamps() -> None:
    with pytest.raises(UnreachableError):
        KIN.ik([0.0, 0.0, -1.0], 0.0)  # beyond L1 + L2
    with pytest.raises(UnreachableError):
        KIN.ik(KIN.shoulder_0(0.0) + np.array([0.0, 0.0, -0.05]), 0.0)  # inside |L1 − L2|
    with pytest.raises(UnreachableError):
        # Lateral reach beyond the forearm: the elbow stays in the shoulder's pitch plane.
        KIN.ik(KIN.shoulder_0(0.0) + np.array([0.0, 0.32, -0.2]), 0.0)
    with pytest.raises(JointLimitError) as e:
        KIN.ik([0.3, 0.0, -0.3], 0.4)
    assert e.value.joint == "linear_guide"
    narrow = ArmKinematics(
        ArmGeometry(limits={**default_limits(), "shoulder_pitch": JointLimit(-0.1, 0.1)})
    )
    with pytest.raises(JointLimitError) as e:
        narrow.ik(narrow.fk(0.0, 1.0, 0.0, 0.2), 0.0)
    assert e.value.joint == "shoulder_pitch"
    with pytest.raises(JointLimitError):
        KIN.check_limits(ArmJoints(elbow=math.radians(170)))


@settings(max_examples=200, deadline=None)
@given(joints_in_limits, st.floats(0.0, 0.1))
def test_eq11_full_pose_agrees_with_eq8(q: ArmJoints, tool: float) -> None:
    kin = ArmKinematics(ArmGeometry(tool_length_m=tool))
    t = kin.pose(q)
    r = t[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
    wrist = kin.fk_joints(q)
    np.testing.assert_allclose(t[:3, 3], wrist + tool * kin.tool_direction_0(q), atol=1e-9)
    if tool == 0.0:
        np.testing.assert_allclose(t[:3, 3], wrist, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(joints_in_limits, st.tuples(*(st.floats(-1, 1, allow_nan=False),) * 3))
@example(ArmJoints(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0, 1e-8, 1.0))  # 1e-8 rad off the axis
def test_wrist_points_the_tool_where_asked(q: ArmJoints, d: tuple[float, float, float]) -> None:
    v = np.asarray(d)
    assume(np.linalg.norm(v) > 0.1)
    q4, q5 = KIN.wrist_for_tool_direction(q.shoulder_pitch, q.shoulder_yaw, q.elbow, v)
    got = KIN.tool_direction_0(
        ArmJoints(q.linear_guide, q.shoulder_pitch, q.shoulder_yaw, q.elbow, q4, q5)
    )
    np.testing.assert_allclose(got, v / np.linalg.norm(v), atol=1e-9)


# --- Eq. 10 -------------------------------------------------------------------------------


def test_eq10_with_the_paper_pipes() -> None:
    # D_pipe 0.2 m, S_pipe 0.1 m: centre-to-centre 0.3 m, the gap 0.15 m from a pipe axis.
    assert d0_for_gap(0.2, 0.1, 0.0) == pytest.approx(0.15)
    assert d0_for_gap(0.2, 0.1, 0.15) == pytest.approx(0.0)
    assert d0_for_gap(0.2, 0.1, 0.05) == pytest.approx(0.10)
    assert d0_for_gap(0.2, 0.1, -0.04) == pytest.approx(0.19)


@pytest.mark.parametrize("y_b", [-0.19, -0.15, -0.08, 0.0, 0.03, 0.1])
def test_eq10_puts_the_shoulder_over_the_gap_of_the_paper_array(
    paper_scenario: Scenario, y_b: float
) -> None:
    """Against the array geometry: pipe axes at pitch D + S; gap k between pipes k, k+1."""
    geo = site_geometry(paper_scenario)[0]
    spec = geo.spec
    assert (spec.pipe_diameter_m, spec.gap_m) == (0.2, 0.1)
    for gap in range(spec.n_pipes - 1):
        gap_centre = 0.5 * (geo.pipe_offset_y(gap) + geo.pipe_offset_y(gap + 1))
        # Δy_B measured from the midpoint of the pipe on the gap's −Y side (Eq. 10's case).
        delta = y_b - geo.pipe_offset_y(gap)
        d0 = d0_for_gap(spec.pipe_diameter_m, spec.gap_m, delta)
        shoulder_y = y_b + d0  # X0 aligned with X_P, {0} on the base's centre line
        assert shoulder_y == pytest.approx(gap_centre)
        # Half-way between the two pipe surfaces: clear by S/2 on both sides.
        left = geo.pipe_offset_y(gap + 1) - geo.pipe_radius_m - shoulder_y
        right = shoulder_y - (geo.pipe_offset_y(gap) + geo.pipe_radius_m)
        assert left == pytest.approx(spec.gap_m / 2) == pytest.approx(right)


# --- contour (Eq. 13–15) ------------------------------------------------------------------


def test_contour_defaults_are_the_experiments() -> None:
    c = PipeContour.from_config(CFG)
    assert (c.s_pipe_m, c.amplitude_m, c.t_a_s, c.t_b_s, c.t_c_s) == (0.1, 0.1, 3.0, 5.0, 8.0)


def test_contour_segments_join_and_follow_the_pipes() -> None:
    c = PipeContour(x0=0.15, z0=-0.2, gap_y0=0.05)
    eps = 1e-9
    np.testing.assert_allclose(c.position(0.0), [0.15, 0.05 + 0.25, -0.2], atol=1e-12)
    for t in (c.t_a_s, c.t_b_s):
        np.testing.assert_allclose(c.position(t - eps), c.position(t), atol=1e-7)
    np.testing.assert_allclose(c.position(c.t_a_s), [0.15, 0.05 + 0.05, -0.2], atol=1e-12)
    np.testing.assert_allclose(c.position(c.t_b_s), [0.15, 0.05 - 0.05, -0.2], atol=1e-12)
    np.testing.assert_allclose(c.position(c.t_c_s), [0.15, 0.05 - 0.25, -0.2], atol=1e-12)
    # The arcs lie at A from the pipe axes (y = ±(S/2 + A) from the gap centre), below them.
    for t in np.linspace(0, c.t_a_s, 31)[:-1]:
        p = c.position(float(t))
        assert math.hypot(p[1] - 0.05 - 0.15, p[2] + 0.2) == pytest.approx(0.1)
        assert p[2] <= -0.2 + 1e-12
    for t in np.linspace(c.t_b_s, c.t_c_s, 31):
        p = c.position(float(t))
        assert math.hypot(p[1] - 0.05 + 0.15, p[2] + 0.2) == pytest.approx(0.1)
    # The lowest point is under the first pipe's axis at mid-arc.
    np.testing.assert_allclose(c.position(c.t_a_s / 2), [0.15, 0.05 + 0.15, -0.3], atol=1e-12)
    n = c.surface_normal_inward(c.t_a_s / 2)
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError):
        PipeContour(t_a_s=3.0, t_b_s=2.0)


def test_default_contour_is_reachable_within_limits_all_along() -> None:
    d0 = 0.15
    c = PipeContour.from_config(CFG, gap_y0=float(KIN.shoulder_0(d0)[1]))
    q = KIN.ik_joints(c.position(0.0), d0)
    prev = q
    for t, p in c.samples(0.02):
        q = KIN.ik_joints(p, d0, q)
        KIN.check_limits(q)
        np.testing.assert_allclose(KIN.fk_joints(q), p, atol=1e-9)
        # Continuous branch: no jump between 20 ms samples.
        assert (
            max(abs(a - b) for (_, a), (_, b) in zip(q.items(), prev.items(), strict=True)) < 0.1
        ), t
        prev = q


def test_table4_circle_is_reachable() -> None:
    c = CircleTrajectory(centre_0=(0.25, 0.0, -0.2), radius_m=0.2, period_s=6.0)
    q = KIN.ik_joints(c.position(0.0), 0.0)
    for k in range(301):
        q = KIN.ik_joints(c.position(k * 0.02), 0.0, q)
    np.testing.assert_allclose(c.position(0.0), c.position(6.0), atol=1e-12)
    assert np.linalg.norm(c.position(1.5) - np.array(c.centre_0)) == pytest.approx(0.2)


# --- deploy / retrieve --------------------------------------------------------------------


def _operation(d0: float) -> ArmJoints:
    c = PipeContour.from_config(CFG, gap_y0=float(KIN.shoulder_0(d0)[1]))
    return KIN.ik_joints(c.position(0.0), d0)


def test_deploy_sequence_lifts_before_the_guide_moves_and_goes_down_in_the_gap() -> None:
    poses = DeployPoses.from_config(CFG)
    d0 = d0_for_gap(0.2, 0.1, 0.0)
    op = _operation(d0)
    frames = deploy_sequence(poses, d0, op)
    assert [k.name for k in frames] == ["rest", "lift", "position", "rotate", "unfold"]
    path = JointPath(frames)
    for k in frames:
        KIN.check_limits(k.joints)
    clear_z = CFG.contour_z0_m + 0.1 + 0.02  # pipe tops plus 2 cm
    check_guide_moves_lifted(KIN, path, clear_z)
    # While any part of the arm is below the pipe tops the guide sits at the gap's d0,
    # so the upper arm (always in the shoulder's X0Z0 plane) is in the gap's plane.
    for i in range(801):
        q = path.at(path.duration_s * i / 800)
        low = min(
            float(KIN.elbow_0(q.linear_guide, q.shoulder_pitch)[2]), float(KIN.fk_joints(q)[2])
        )
        if low < clear_z:
            assert q.linear_guide == pytest.approx(d0)
    np.testing.assert_allclose(
        KIN.fk_joints(path.at(path.duration_s)), KIN.fk_joints(op), atol=1e-12
    )


def test_a_sequence_moving_the_guide_with_the_arm_down_is_rejected() -> None:
    down = ArmJoints()
    bad = JointPath(
        [Keyframe("down", down, 0.0), Keyframe("slide", ArmJoints(linear_guide=0.15), 2.0)]
    )
    with pytest.raises(ValueError, match="guide moving"):
        check_guide_moves_lifted(KIN, bad, CFG.contour_z0_m + 0.12)


def test_retrieve_runs_the_deploy_backwards() -> None:
    poses = DeployPoses.from_config(CFG)
    d0 = 0.15
    frames = deploy_sequence(poses, d0, _operation(d0))
    end_of_contour = KIN.ik_joints(
        PipeContour.from_config(CFG, gap_y0=float(KIN.shoulder_0(d0)[1])).position(8.0),
        d0,
        _operation(d0),
    )
    back = retrieve_sequence(frames, start=end_of_contour)
    assert [k.name for k in back] == [
        "start",
        "back-rotate",
        "back-position",
        "back-lift",
        "back-rest",
    ]
    assert back[-1].joints == frames[0].joints
    assert [k.duration_s for k in back[1:]] == [k.duration_s for k in reversed(frames[1:])]
    check_guide_moves_lifted(KIN, JointPath(back), CFG.contour_z0_m + 0.12)


def test_joint_path_passes_through_keyframes_at_rest() -> None:
    frames = positioning(ArmJoints(shoulder_pitch=2.0), 0.2, duration_s=2.0)
    path = JointPath(frames)
    assert path.at(0.0) == frames[0].joints
    assert path.at(2.0) == frames[1].joints
    assert path.at(1.0).linear_guide == pytest.approx(0.1)
    # Zero speed at both ends, π/2·Δ/T at mid-leg.
    eps = 1e-4
    assert (path.at(eps).linear_guide - path.at(0.0).linear_guide) / eps < 1e-3
    assert path.max_joint_speed()["linear_guide"] == pytest.approx(math.pi / 2 * 0.2 / 2.0)
    with pytest.raises(ValueError):
        deploy_sequence(DeployPoses.from_config(CFG), 0.15, ArmJoints(linear_guide=0.0))


def test_arm_frame_geometry_is_consistent_with_the_rolling_base() -> None:
    """Pipe axes at z0 in {0}; the shoulder clears the pipe tops the base rolls on."""
    from pipebotd.config.models import RobotGeometry

    robot = RobotGeometry()
    pipe_top_b = -(robot.base_height_m + robot.roller_diameter_m / 2)
    pipe_axis_0 = pipe_top_b - 0.1 - CFG.arm_base_b_m[2]
    assert CFG.contour_z0_m == pytest.approx(pipe_axis_0, abs=0.005)
    shoulder_b = CFG.arm_base_b_m[2] + CFG.shoulder_offset_0_m[2]
    assert shoulder_b - pipe_top_b > 0.04
    # The arm stands ahead of the front roller.
    assert CFG.arm_base_b_m[0] > robot.roller_separation_m / 2


def test_the_arm_goes_down_through_the_gap_clear_of_both_pipes() -> None:
    from pipebotd.control.deploy import pipe_clearance_m

    d0 = 0.15
    gy = float(KIN.shoulder_0(d0)[1])
    pipes = [(gy + 0.15, CFG.contour_z0_m, 0.1), (gy - 0.15, CFG.contour_z0_m, 0.1)]
    frames = deploy_sequence(DeployPoses.from_config(CFG), d0, _operation(d0))
    path = JointPath(frames[:4])  # rest → lift → position → rotate down through the gap
    worst = min(
        pipe_clearance_m(KIN, path.at(path.duration_s * i / 400), pipes) for i in range(401)
    )
    # S/2 each side of the links' axis in the gap; at rest (d0 0, over a pipe) the upper
    # arm lies level with the shoulder, 48 mm over the pipe tops.
    shoulder_over_tops = CFG.shoulder_offset_0_m[2] - (CFG.contour_z0_m + 0.1)
    assert worst == pytest.approx(min(0.05, shoulder_over_tops), abs=1e-9)
    # Had the guide not moved to the gap, rotating down would cut into the pipe.
    wrong = ArmJoints(linear_guide=0.0)
    assert pipe_clearance_m(KIN, wrong, pipes) < 0


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.2, 0.2), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_guide_travel_to_gap_is_eq10_when_aligned_and_exact_when_yawed(
    y_b: float, psi: float, pipe_y: float
) -> None:
    from pipebotd.control.arm import guide_travel_to_gap
    from pipebotd.frames import rot_z

    gap_y = pipe_y + 0.15  # gap on the +Y side of the pipe at pipe_y (D 0.2, S 0.1)
    aligned = guide_travel_to_gap(y_b, 0.0, gap_y)
    assert aligned == pytest.approx(d0_for_gap(0.2, 0.1, y_b - pipe_y))
    base_b, offset = CFG.arm_base_b_m, CFG.shoulder_offset_0_m
    d0 = guide_travel_to_gap(y_b, psi, gap_y, base_b, offset)
    # The shoulder of the yawed base, mapped into {P}, lands on the gap's centre line.
    shoulder_b = np.asarray(base_b) + KIN.shoulder_0(d0)
    shoulder_p = np.array([0.7, y_b, 0.0]) + rot_z(psi) @ shoulder_b
    assert shoulder_p[1] == pytest.approx(gap_y, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.2, 0.2), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.5))
def test_gap_centre_at_the_contour_plane_follows_the_yawed_gap(
    y_b: float, psi: float, gap_y: float, x_0: float
) -> None:
    from pipebotd.control.arm import gap_centre_y_0, guide_travel_to_gap
    from pipebotd.frames import rot_z

    base_b = CFG.arm_base_b_m
    y0 = gap_centre_y_0(x_0, y_b, psi, gap_y, base_b)
    # The point (x_0, y0) of {0}, mapped into {P}, lies on the gap's centre line …
    p = np.array([0.7, y_b, 0.0]) + rot_z(psi) @ (np.asarray(base_b) + np.array([x_0, y0, 0.0]))
    assert p[1] == pytest.approx(gap_y, abs=1e-12)
    # … and under the shoulder (x_0 = its X0) it is where Eq. 10's guide travel puts it.
    d0 = guide_travel_to_gap(y_b, psi, gap_y, base_b, CFG.shoulder_offset_0_m)
    shoulder = KIN.shoulder_0(d0)
    assert gap_centre_y_0(float(shoulder[0]), y_b, psi, gap_y, base_b) == pytest.approx(
        float(shoulder[1]), abs=1e-12
    )
