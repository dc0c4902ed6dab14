"""Every frame conversion of the robot, each named by its frames (§III-A, Eq. 12).

Frames:

- {E}  site frame of the total station: x East, y North, z up (m).
- {B}  multirotor body at the IMU: x forward, y left, z up (FLU). Its attitude in {E}
       is roll φ, pitch θ, yaw ψ (Z-Y-X order, yaw counter-clockwise from East).
- {0}  arm base at the midpoint of the support structure: axes parallel to {B}
       (X0 forward), origin at ``arm_base_b`` in {B}; the linear guide moves along Y0.
- {P_i} pipe array i: origin at its landing point, X along the pipes, Z up; a pure
       yaw ``array_yaw`` about {E}'s Z.
- NED / FRD: what PX4 speaks. NED = North, East, Down; FRD = forward, right, down.
       Those conversions (positions, headings, attitudes) are the autopilot driver's:
       ``drivers.autopilot.frames``, the one copy the daemon and the emulator fly on.

A name ``a_T_b`` is the homogeneous transform that maps coordinates in {b} to {a}
(p_a = a_T_b · p_b), the paper's notation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]
Mat = npt.NDArray[np.float64]
VecLike = Vec | Sequence[float]


def wrap_angle(angle_rad: float) -> float:
    """The angle in [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def vec3(v: VecLike) -> Vec:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"expected a 3-vector, got shape {a.shape}")
    return a


def rot_x(angle_rad: float) -> Mat:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> Mat:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> Mat:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(rotation: Mat, translation: VecLike) -> Mat:
    """The 4×4 transform [[R, p], [0, 1]]."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = vec3(translation)
    return t


def translation(p: VecLike) -> Mat:
    return homogeneous(np.eye(3), p)


def invert_transform(a_t_b: Mat) -> Mat:
    """b_T_a from a_T_b, using Rᵀ rather than a general inverse."""
    r = a_t_b[:3, :3]
    p = a_t_b[:3, 3]
    return homogeneous(r.T, -r.T @ p)


def apply(a_t_b: Mat, p_b: VecLike) -> Vec:
    """p_a = a_T_b · [p_b; 1]."""
    p = vec3(p_b)
    out: Vec = a_t_b[:3, :3] @ p + a_t_b[:3, 3]
    return out


# --- {E} ⇄ {B} --------------------------------------------------------------------------


def rotation_e_b(rpy_rad: VecLike) -> Mat:
    """E_R_B from roll, pitch, yaw (Z-Y-X: R = Rz(ψ)·Ry(θ)·Rx(φ)), {E} ENU, {B} FLU."""
    roll, pitch, yaw = vec3(rpy_rad)
    return rot_z(float(yaw)) @ rot_y(float(pitch)) @ rot_x(float(roll))


def rpy_from_rotation(r: Mat) -> Vec:
    """Roll, pitch, yaw (Z-Y-X) of a rotation matrix; pitch in [-π/2, π/2]."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return np.array([roll, pitch, yaw])


def transform_e_b(position_e: VecLike, rpy_rad: VecLike) -> Mat:
    """E_T_B: the body pose in {E} from its position (total station) and attitude (IMU)."""
    return homogeneous(rotation_e_b(rpy_rad), position_e)


def transform_b_e(position_e: VecLike, rpy_rad: VecLike) -> Mat:
    """B_T_E = (E_T_B)⁻¹."""
    return invert_transform(transform_e_b(position_e, rpy_rad))


# --- {B} ⇄ {0} --------------------------------------------------------------------------


def transform_b_0(arm_base_b: VecLike) -> Mat:
    """B_T_0: {0} has {B}'s axes (X0 forward), its origin at arm_base_b in {B}."""
    return translation(arm_base_b)


def transform_0_b(arm_base_b: VecLike) -> Mat:
    return invert_transform(transform_b_0(arm_base_b))


def transform_0_e(position_e: VecLike, rpy_rad: VecLike, arm_base_b: VecLike) -> Mat:
    """0_T_E = 0_T_B · B_T_E (Eq. 12)."""
    return transform_0_b(arm_base_b) @ transform_b_e(position_e, rpy_rad)


def point_e_to_0(p_e: VecLike, position_e: VecLike, rpy_rad: VecLike, arm_base_b: VecLike) -> Vec:
    """An inspection point E_P^IP in the arm frame {0} (Eq. 12)."""
    return apply(transform_0_e(position_e, rpy_rad, arm_base_b), p_e)


def point_0_to_e(p_0: VecLike, position_e: VecLike, rpy_rad: VecLike, arm_base_b: VecLike) -> Vec:
    """A point of the arm's frame (e.g. the TCP at a defect) back in {E}."""
    e_t_0 = transform_e_b(position_e, rpy_rad) @ transform_b_0(arm_base_b)
    return apply(e_t_0, p_0)


# --- {E} ⇄ {P_i} ------------------------------------------------------------------------


def transform_e_p(origin_e: VecLike, array_yaw_rad: float) -> Mat:
    """E_T_P: array frame {P_i} in {E} (origin at the landing point, X along the pipes)."""
    return homogeneous(rot_z(array_yaw_rad), origin_e)


def point_e_to_p(p_e: VecLike, origin_e: VecLike, array_yaw_rad: float) -> Vec:
    return apply(invert_transform(transform_e_p(origin_e, array_yaw_rad)), p_e)


def point_p_to_e(p_p: VecLike, origin_e: VecLike, array_yaw_rad: float) -> Vec:
    return apply(transform_e_p(origin_e, array_yaw_rad), p_p)


def yaw_e_to_p(yaw_e_rad: float, array_yaw_rad: float) -> float:
    """ψ_B relative to the pipes (Eq. 1–3, 7) from the yaw in {E}."""
    return wrap_angle(yaw_e_rad - array_yaw_rad)


def yaw_p_to_e(yaw_p_rad: float, array_yaw_rad: float) -> float:
    return wrap_angle(yaw_p_rad + array_yaw_rad)


# --- total-station fix → body ------------------------------------------------------------


def body_position_from_prism(prism_e: VecLike, rpy_rad: VecLike, prism_lever_arm_b: VecLike) -> Vec:
    """E_r_B from the prism's fix: the prism sits at ``prism_lever_arm_b`` in {B}."""
    out: Vec = vec3(prism_e) - rotation_e_b(rpy_rad) @ vec3(prism_lever_arm_b)
    return out
