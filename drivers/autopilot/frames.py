"""{E} (x East, y North, z up) ⇄ PX4's local NED (x North, y East, z down), and attitudes.

PX4's local origin is the world's home point, so a position converts by
subtracting (or adding) the home point and swapping axes. Attitudes in {E}
are body FLU (x forward, y left, z up) as roll/pitch/yaw, yaw counter-clockwise
from East; PX4's are body FRD relative to NED, yaw clockwise from North. Every
conversion between the two lives here, named by its frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
"""A unit quaternion as (w, x, y, z), MAVLink's order."""
Mat3 = tuple[Vec3, Vec3, Vec3]
VecLike = Sequence[float] | npt.NDArray[np.float64]


def enu_to_ned(p_e: VecLike, home_e: VecLike = (0.0, 0.0, 0.0)) -> Vec3:
    """A point in {E} as PX4 local NED relative to the home point."""
    return (
        float(p_e[1] - home_e[1]),
        float(p_e[0] - home_e[0]),
        float(-(p_e[2] - home_e[2])),
    )


def ned_to_enu(p_ned: VecLike, home_e: VecLike = (0.0, 0.0, 0.0)) -> Vec3:
    """A PX4 local NED point (relative to home) as a point in {E}."""
    return (
        float(p_ned[1] + home_e[0]),
        float(p_ned[0] + home_e[1]),
        float(-p_ned[2] + home_e[2]),
    )


def enu_to_ned_vector(v_e: VecLike) -> Vec3:
    """A free vector (velocity, acceleration) in {E} as NED."""
    return (float(v_e[1]), float(v_e[0]), float(-v_e[2]))


def ned_to_enu_vector(v_ned: VecLike) -> Vec3:
    return (float(v_ned[1]), float(v_ned[0]), float(-v_ned[2]))


def wrap_pi(angle_rad: float) -> float:
    """The angle in [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_enu_to_ned(yaw_e_rad: float) -> float:
    """Heading: counter-clockwise from East → clockwise from North."""
    return wrap_pi(math.pi / 2.0 - yaw_e_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> Mat3:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll): body axes expressed in the parent frame."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def rpy_from_rotation(r: Mat3) -> Vec3:
    """The ZYX Euler angles of a rotation matrix (pitch clamped at ±90°)."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2][0])))
    roll = math.atan2(r[2][1], r[2][2])
    yaw = math.atan2(r[1][0], r[0][0])
    return (roll, pitch, yaw)


def _matmul(a: Mat3, b: Mat3) -> Mat3:
    return tuple(  # type: ignore[return-value]
        tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3)
    )


_ENU_TO_NED: Mat3 = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
_FLU_TO_FRD: Mat3 = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))
"""Both are their own inverse."""


def rpy_flu_enu_to_frd_ned(rpy_e: VecLike) -> Vec3:
    """Body FLU attitude in {E} → body FRD attitude in NED (PX4's ATTITUDE)."""
    r_e_b = rotation_from_rpy(rpy_e[0], rpy_e[1], rpy_e[2])
    r_ned_frd = _matmul(_matmul(_ENU_TO_NED, r_e_b), _FLU_TO_FRD)
    return rpy_from_rotation(r_ned_frd)


def rpy_frd_ned_to_flu_enu(rpy_ned: VecLike) -> Vec3:
    """Body FRD attitude in NED (PX4's ATTITUDE) → body FLU attitude in {E}.

    ``R_E_B = ENU_TO_NED · R_NED_FRD · FLU_TO_FRD`` (both permutations with signs) in
    closed form: element (i, j) is ``R_NED_FRD[p(i)][j]`` with p = (1, 0, 2), row 2 and
    columns 1, 2 negated; only the five elements the ZYX angles need are formed (the two
    3×3 products in Python were a few % of the event loop at every attitude message).
    ``+ 0.0`` turns a −0.0 into 0.0 as those products' sums do, so ``atan2`` sees the
    same signs and the result is the same to the bit."""
    roll, pitch, yaw = rpy_ned[0], rpy_ned[1], rpy_ned[2]
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r00 = sy * cp + 0.0  # R_E_B[0][0] = R[1][0]
    r10 = cy * cp + 0.0  # R_E_B[1][0] = R[0][0]
    r20 = sp + 0.0  # R_E_B[2][0] = -R[2][0]
    r21 = cp * sr + 0.0  # R_E_B[2][1] = R[2][1] (row and column negated)
    r22 = cp * cr + 0.0  # R_E_B[2][2] = R[2][2]
    return (
        math.atan2(r21, r22),
        math.asin(max(-1.0, min(1.0, -r20))),
        math.atan2(r10, r00),
    )


def body_rates_flu_to_frd(rates_flu: VecLike) -> Vec3:
    return (float(rates_flu[0]), float(-rates_flu[1]), float(-rates_flu[2]))


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Quat:
    """(w, x, y, z) of the ZYX rotation, as ATTITUDE_QUATERNION and ATT_POS_MOCAP want it."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rpy_from_quaternion(q: VecLike) -> Vec3:
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (roll, pitch, yaw)


EARTH_RADIUS_M = 6_378_137.0


def ned_to_geodetic(
    p_ned: VecLike, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """Flat-earth projection of a local NED point around home (for GLOBAL_POSITION_INT)."""
    lat = home_lat_deg + math.degrees(p_ned[0] / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(
        p_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg)))
    )
    return (lat, lon, home_alt_m - float(p_ned[2]))
