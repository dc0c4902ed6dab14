"""{E} ⇄ NED conversions, attitudes and quaternions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from drivers.autopilot.frames import (
    enu_to_ned,
    enu_to_ned_vector,
    ned_to_enu,
    ned_to_enu_vector,
    ned_to_geodetic,
    quaternion_from_rpy,
    rotation_from_rpy,
    rpy_flu_enu_to_frd_ned,
    rpy_frd_ned_to_flu_enu,
    rpy_from_quaternion,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

coord = st.floats(-1e4, 1e4, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
tilt = st.floats(-1.4, 1.4, allow_nan=False)


def test_axes() -> None:
    home = (2.0, 2.0, 0.0)
    # One metre East of home and one up is (N 0, E 1, D -1).
    assert enu_to_ned([3.0, 2.0, 1.0], home) == (0.0, 1.0, -1.0)
    assert enu_to_ned([2.0, 3.0, 0.0], home) == (1.0, 0.0, 0.0)
    assert enu_to_ned_vector([1.0, 2.0, 3.0]) == (2.0, 1.0, -3.0)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing East
    assert yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing North


@given(coord, coord, coord, coord, coord, coord)
def test_position_round_trip(x: float, y: float, z: float, hx: float, hy: float, hz: float) -> None:
    home = (hx, hy, hz)
    back = ned_to_enu(enu_to_ned([x, y, z], home), home)
    assert back == pytest.approx((x, y, z), abs=1e-6)
    assert ned_to_enu_vector(enu_to_ned_vector([x, y, z])) == (x, y, z)


@given(angle)
def test_yaw_round_trip(yaw: float) -> None:
    assert wrap_pi(yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw) == pytest.approx(0.0, abs=1e-9)


@given(tilt, tilt, angle)
def test_attitude_conversion_maps_body_axes(roll: float, pitch: float, yaw: float) -> None:
    """The FRD body axes in NED are the FLU body axes in {E}, axis-swapped."""
    rpy_ned = rpy_flu_enu_to_frd_ned((roll, pitch, yaw))
    r_e = np.array(rotation_from_rpy(roll, pitch, yaw))
    r_ned = np.array(rotation_from_rpy(*rpy_ned))
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    forward_e, forward_ned = r_e[:, 0], r_ned[:, 0]
    assert swap @ forward_e == pytest.approx(forward_ned, abs=1e-9)
    assert swap @ r_e[:, 2] == pytest.approx(-r_ned[:, 2], abs=1e-9)
    # Small angles: roll keeps its sign, pitch flips, yaw mirrors about North-East.
    back = rpy_frd_ned_to_flu_enu(rpy_ned)
    assert np.array(rotation_from_rpy(*back)) == pytest.approx(r_e, abs=1e-9)


def test_small_attitude_signs() -> None:
    r, p, y = rpy_flu_enu_to_frd_ned((0.1, 0.2, 0.0))
    assert (r, p, y) == pytest.approx((0.1, -0.2, math.pi / 2), abs=1e-9)


@given(tilt, tilt, angle)
@example(0.9375, 1.125, -math.pi)
def test_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_from_rpy(roll, pitch, yaw)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    r, p, y = rpy_from_quaternion(q)
    assert (r, p) == pytest.approx((roll, pitch), abs=1e-7)
    # yaw ±π are the same heading (found by `make fuzz`: -π came back as +π)
    assert math.remainder(y - yaw, math.tau) == pytest.approx(0.0, abs=1e-7)


def test_geodetic_projection() -> None:
    lat, lon, alt = ned_to_geodetic((111.32, 0.0, -2.0), 37.0, -6.0, 10.0)
    assert lat == pytest.approx(37.001, abs=1e-5)
    assert lon == pytest.approx(-6.0)
    assert alt == pytest.approx(12.0)
