"""Frame conversions: {E}, {B}, {0}, {P_i}, NED/FRD (§III-A, Eq. 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.autopilot import frames as af
from pipebotd import frames as fr
from pipebotd.config.scenario import Scenario
from pipebotd.site import site_geometry

angle = st.floats(-math.pi, math.pi, allow_nan=False)
half_pitch = st.floats(-1.5, 1.5, allow_nan=False)
coord = st.floats(-50.0, 50.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


@given(angle, half_pitch, angle)
def test_rotation_e_b_is_a_rotation_and_its_angles_round_trip(
    roll: float, pitch: float, yaw: float
) -> None:
    r = fr.rotation_e_b([roll, pitch, yaw])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    back = fr.rpy_from_rotation(r)
    np.testing.assert_allclose(fr.rotation_e_b(back), r, atol=1e-9)


def test_yaw_is_counter_clockwise_from_east() -> None:
    # Facing North (yaw 90°): the body's forward axis is {E}'s +y.
    r = fr.rotation_e_b([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # Positive pitch (FLU, about +Y left) tips the nose down.
    r = fr.rotation_e_b([0.0, math.radians(10), 0.0])
    assert (r @ [1.0, 0.0, 0.0])[2] < 0


@given(point, angle, half_pitch, angle, point)
def test_transform_e_b_and_its_inverse(
    p: tuple[float, float, float],
    roll: float,
    pitch: float,
    yaw: float,
    q: tuple[float, float, float],
) -> None:
    e_t_b = fr.transform_e_b(p, [roll, pitch, yaw])
    b_t_e = fr.transform_b_e(p, [roll, pitch, yaw])
    np.testing.assert_allclose(e_t_b @ b_t_e, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(fr.apply(b_t_e, fr.apply(e_t_b, q)), q, atol=1e-9)


def test_eq12_inspection_point_into_the_arm_frame() -> None:
    # Vehicle at (1, 2, 3) facing North, arm base 0.25 m ahead and 0.2 m below {B}.
    arm_base_b = [0.25, 0.0, -0.2]
    pos, rpy = [1.0, 2.0, 3.0], [0.0, 0.0, math.pi / 2]
    # A point 1 m North of and 0.5 m below the body origin is 0.75 m ahead of {0}
    # and 0.3 m below it; 0.1 m West is 0.1 m to the left (+Y0).
    p0 = fr.point_e_to_0([0.9, 3.0, 2.5], pos, rpy, arm_base_b)
    np.testing.assert_allclose(p0, [0.75, 0.1, -0.3], atol=1e-12)
    np.testing.assert_allclose(
        fr.point_0_to_e(p0, pos, rpy, arm_base_b), [0.9, 3.0, 2.5], atol=1e-12
    )


@given(point, angle, half_pitch, angle, point, point)
def test_eq12_is_the_product_of_0_T_B_and_B_T_E(
    p: tuple[float, float, float],
    roll: float,
    pitch: float,
    yaw: float,
    base: tuple[float, float, float],
    q: tuple[float, float, float],
) -> None:
    rpy = [roll, pitch, yaw]
    t = fr.transform_0_b(base) @ fr.transform_b_e(p, rpy)
    np.testing.assert_allclose(fr.transform_0_e(p, rpy, base), t, atol=1e-9)
    p0 = fr.point_e_to_0(q, p, rpy, base)
    np.testing.assert_allclose(fr.point_0_to_e(p0, p, rpy, base), q, atol=1e-8)


def test_enu_ned_positions_and_headings() -> None:
    np.testing.assert_allclose(af.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(af.ned_to_enu(af.enu_to_ned([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])
    assert af.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # North
    assert af.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # East
    assert af.yaw_ned_to_enu(af.yaw_enu_to_ned(0.3)) == pytest.approx(0.3)
    np.testing.assert_allclose(af.body_rates_flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


@given(angle, half_pitch, angle)
def test_px4_euler_angles_describe_the_same_attitude(roll: float, pitch: float, yaw: float) -> None:
    """The driver's attitude conversion is N_R_FRD = M · E_R_B · F in this module's terms."""
    rpy = [roll, pitch, yaw]
    r_enu_flu = fr.rotation_e_b(rpy)
    expected = ENU_TO_NED @ r_enu_flu @ FLU_TO_FRD
    r_ned_frd = fr.rotation_e_b(af.rpy_flu_enu_to_frd_ned(rpy))
    np.testing.assert_allclose(r_ned_frd, expected, atol=1e-9)
    np.testing.assert_allclose(
        fr.rotation_e_b(af.rpy_frd_ned_to_flu_enu(af.rpy_flu_enu_to_frd_ned(rpy))),
        r_enu_flu,
        atol=1e-9,
    )


@settings(max_examples=50)
@given(point, angle)
def test_array_frame_matches_the_world_geometry(p: tuple[float, float, float], yaw: float) -> None:
    origin = [3.0, 4.0, 1.5]
    back = fr.point_p_to_e(fr.point_e_to_p(p, origin, yaw), origin, yaw)
    np.testing.assert_allclose(back, p, atol=1e-9)


def test_array_frame_agrees_with_the_hil_world(paper_scenario: Scenario) -> None:
    for geo, spec in zip(site_geometry(paper_scenario), paper_scenario.arrays, strict=True):
        yaw = math.radians(spec.yaw_deg)
        for q in ([0.5, 0.1, 0.0], [1.9, -0.3, 0.2]):
            q_e = geo.to_e(q)
            np.testing.assert_allclose(fr.point_e_to_p(q_e, spec.origin_e, yaw), q, atol=1e-12)
        # A base facing along the pipes has ψ_B = 0 whatever the array's heading.
        assert fr.yaw_e_to_p(yaw, yaw) == pytest.approx(0.0)
        assert fr.yaw_p_to_e(fr.yaw_e_to_p(0.4, yaw), yaw) == pytest.approx(fr.wrap_angle(0.4))


@given(st.floats(-100.0, 100.0, allow_nan=False))
def test_wrap_angle(a: float) -> None:
    w = fr.wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_vec3_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError):
        fr.vec3([1.0, 2.0])


@given(
    st.floats(-4.0, 4.0) | st.sampled_from([0.0, -0.0, math.pi, -math.pi, math.pi / 2]),
    st.floats(-2.0, 2.0) | st.sampled_from([0.0, -0.0, math.pi / 2, -math.pi / 2]),
    st.floats(-4.0, 4.0) | st.sampled_from([0.0, -0.0, math.pi, -math.pi, math.pi / 2]),
)
def test_closed_form_ned_to_enu_attitude_equals_the_matrix_products(
    roll: float, pitch: float, yaw: float
) -> None:
    """The closed form is the two frame products, to the bit (signs of zero included)."""
    from drivers.autopilot import frames

    r = frames.rotation_from_rpy(roll, pitch, yaw)
    r_e_b = frames._matmul(frames._matmul(frames._ENU_TO_NED, r), frames._FLU_TO_FRD)
    assert frames.rpy_frd_ned_to_flu_enu((roll, pitch, yaw)) == frames.rpy_from_rotation(r_e_b)
