"""Arm kinematics (§III-C, Fig. 16): linear guide d0 along Y0, then a 5-DOF arm.

Joint conventions (all angles in rad, d0 in m):

- ``linear_guide`` d0: translation of the shoulder along Y0 (Y0 left).
- zero configuration: upper arm and forearm hanging straight down (−Z0).
- ``shoulder_pitch`` q1: rotation about −Y0; positive swings the arm forward (+X0),
  so q1 = 90° holds the upper arm horizontal, pointing forward. The upper arm
  always lies in the X0Z0 plane through the shoulder — the plane of the gap once
  the guide is at Eq. 10's d0.
- ``shoulder_yaw`` q2: rotation about the upper arm's own axis; positive turns the
  (flexed) forearm towards +Y0.
- ``elbow`` q3: rotation about the rotated −Y axis; positive flexes the forearm
  forward (to +X0 when q1 = q2 = 0).
- ``wrist_roll`` q4 about the forearm axis, ``wrist_pitch`` q5 about the rotated −Y.

The TCP of Eq. 8 is the wrist centre (the wrist only orients the tool); a tool of
length ``tool_length_m`` along the last axis shows up only in the full pose (Eq. 11).
Every failure is a typed error, never a clamp: ``UnreachableError`` when no arm
configuration puts the TCP there, ``JointLimitError`` when the only solutions break a
joint limit.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from pipebotd.frames import Mat, Vec, VecLike, homogeneous, rot_y, rot_z, translation, vec3

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl

ARM_JOINTS = ("shoulder_pitch", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch")
GUIDE = "linear_guide"
ALL_JOINTS = (GUIDE, *ARM_JOINTS)

_EPS = 1e-9
MEASURED_OVER_LIMIT_RAD = math.radians(3.0)
"""How far past its limit a measured joint may read and still be put back on it: a few
steps of the HerkuleX's 0.325° resolution."""
MEASURED_OVER_LIMIT_M = 0.005
"""The same for the linear guide."""


class ArmKinematicsError(ValueError):
    """Root of the arm's kinematic errors."""


class UnreachableError(ArmKinematicsError):
    """No configuration of the arm puts the TCP at the requested point."""

    def __init__(self, message: str, target_0: Vec | None = None) -> None:
        super().__init__(message)
        self.target_0 = target_0


class JointLimitError(ArmKinematicsError):
    """A joint value (or speed) lies outside its limit."""

    def __init__(
        self, joint: str, value: float, lower: float, upper: float, what: str = "position"
    ) -> None:
        super().__init__(f"{joint} {what} {value:.4f} outside [{lower:.4f}, {upper:.4f}]")
        self.joint = joint
        self.value = value
        self.lower = lower
        self.upper = upper
        self.what = what


@dataclass(frozen=True)
class JointLimit:
    lower: float
    upper: float

    def __post_init__(self) -> None:
        if not self.lower < self.upper:
            raise ValueError(f"joint limit lower {self.lower} must be below upper {self.upper}")

    def contains(self, value: float) -> bool:
        return self.lower - _EPS <= value <= self.upper + _EPS

    def check(self, joint: str, value: float) -> None:
        if not self.contains(value):
            raise JointLimitError(joint, value, self.lower, self.upper)


def _deg(lo: float, hi: float) -> JointLimit:
    return JointLimit(math.radians(lo), math.radians(hi))


def default_limits() -> dict[str, JointLimit]:
    """Documented defaults; see ``ArmControl.joint_limits_deg``."""
    return {
        "shoulder_pitch": _deg(-90.0, 190.0),
        "shoulder_yaw": _deg(-150.0, 150.0),
        "elbow": _deg(-150.0, 150.0),
        "wrist_roll": _deg(-150.0, 150.0),
        "wrist_pitch": _deg(-120.0, 120.0),
        GUIDE: JointLimit(-0.28, 0.28),
    }


@dataclass(frozen=True)
class ArmJoints:
    """One configuration of the arm: guide (m) and five joint angles (rad)."""

    linear_guide: float = 0.0
    shoulder_pitch: float = 0.0
    shoulder_yaw: float = 0.0
    elbow: float = 0.0
    wrist_roll: float = 0.0
    wrist_pitch: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in ALL_JOINTS}

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> ArmJoints:
        unknown = set(values) - set(ALL_JOINTS)
        if unknown:
            raise KeyError(f"unknown joints {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in values.items()})

    def with_position_joints(self, q1: float, q2: float, q3: float) -> ArmJoints:
        return replace(self, shoulder_pitch=q1, shoulder_yaw=q2, elbow=q3)

    def items(self) -> Iterator[tuple[str, float]]:
        yield from self.as_dict().items()


@dataclass(frozen=True)
class ArmGeometry:
    """Link lengths (m), the shoulder's place in {0} at d0 = 0, and joint limits."""

    upper_arm_m: float = 0.2
    forearm_m: float = 0.3
    tool_length_m: float = 0.0
    shoulder_offset_0: tuple[float, float, float] = (0.0, 0.0, -0.05)
    limits: Mapping[str, JointLimit] = field(default_factory=default_limits)

    @property
    def length_m(self) -> float:
        """L of Table 4: shoulder to TCP with the arm stretched."""
        return self.upper_arm_m + self.forearm_m + self.tool_length_m

    @classmethod
    def from_config(cls, cfg: ArmControl) -> ArmGeometry:
        limits = {name: _deg(lo, hi) for name, (lo, hi) in cfg.joint_limits_deg.items()}
        limits[GUIDE] = JointLimit(-cfg.guide_travel_m / 2, cfg.guide_travel_m / 2)
        return cls(
            upper_arm_m=cfg.upper_arm_m,
            forearm_m=cfg.forearm_m,
            tool_length_m=cfg.tool_length_m,
            shoulder_offset_0=(
                cfg.shoulder_offset_0_m[0],
                cfg.shoulder_offset_0_m[1],
                cfg.shoulder_offset_0_m[2],
            ),
            limits=limits,
        )


def d0_for_gap(pipe_diameter_m: float, gap_m: float, delta_y_b_m: float) -> float:
    """Eq. 10: the guide travel that puts the shoulder over the gap.

    ``delta_y_b_m`` is Δy_B, the offset of X0 from the midpoint of the closest pipe
    along Y_P (the gap lying on that pipe's +Y side); X0 assumed parallel to X_P.
    """
    return (pipe_diameter_m + gap_m) / 2.0 - delta_y_b_m


def guide_travel_to_gap(
    y_b_p: float,
    psi_b_rad: float,
    gap_centre_y_p: float,
    arm_base_b: VecLike = (0.0, 0.0, 0.0),
    shoulder_offset_0: VecLike = (0.0, 0.0, 0.0),
) -> float:
    """d0 putting the shoulder over a gap's centre line at Y_P = gap_centre_y_p.

    The general form of Eq. 10 for any gap and a base yawed by ψ_B on the pipes: the
    shoulder's Y_P is y_B + (a_x sinψ + a_y cosψ) + d0 cosψ with a = arm_base_b +
    shoulder_offset_0 in {B} ∥ {0}. With ψ_B = 0 and the gap on the +Y side of the
    closest pipe it is exactly Eq. 10.
    """
    a = vec3(arm_base_b) + vec3(shoulder_offset_0)
    c, s = math.cos(psi_b_rad), math.sin(psi_b_rad)
    if c < 0.5:
        raise ValueError(f"base yaw {math.degrees(psi_b_rad):.1f}° too far from the pipes")
    return (gap_centre_y_p - y_b_p - float(a[0]) * s - float(a[1]) * c) / c


def gap_centre_y_0(
    x_0: float,
    y_b_p: float,
    psi_b_rad: float,
    gap_centre_y_p: float,
    arm_base_b: VecLike = (0.0, 0.0, 0.0),
) -> float:
    """Y0 of a gap's centre line at X0 = x_0, for a base at y_B yawed by ψ_B on the pipes.

    With ψ_B ≠ 0 the centre line crosses {0} obliquely: where the contour's plane
    x = x0 lies ahead of the shoulder, the gap is x0·tanψ to the side of where it is
    under the shoulder. {0} ∥ {B}; a point (x_0, y) of {0} has Y_P = y_B + (b_x + x_0)
    sinψ + (b_y + y) cosψ with b = arm_base_b.
    """
    b = vec3(arm_base_b)
    c, s = math.cos(psi_b_rad), math.sin(psi_b_rad)
    if c < 0.5:
        raise ValueError(f"base yaw {math.degrees(psi_b_rad):.1f}° too far from the pipes")
    return (gap_centre_y_p - y_b_p - (float(b[0]) + x_0) * s) / c - float(b[1])


class ArmKinematics:
    """FK (Eq. 8), IK (Eq. 9) and the full pose (Eq. 11) of the arm on its guide."""

    def __init__(self, geometry: ArmGeometry | None = None) -> None:
        self.geometry = geometry or ArmGeometry()
        g = self.geometry
        self._l1 = g.upper_arm_m
        self._l2 = g.forearm_m
        self._offset = np.asarray(g.shoulder_offset_0, dtype=float)

    # -- limits --------------------------------------------------------------------------

    def limit(self, joint: str) -> JointLimit:
        return self.geometry.limits[joint]

    def into_limits(self, joints: ArmJoints) -> ArmJoints:
        """``joints`` with each joint measured just past its limit put back on it.

        A servo reads back a little past a limit it was driven to (its resolution, an
        overshoot, a link pushed by a pipe); a move that starts there must start from the
        limit rather than fail its own check. Farther past (``MEASURED_OVER_LIMIT_*``) is
        not a reading to trust: JointLimitError.
        """
        out = joints.as_dict()
        for name, value in out.items():
            lim = self.geometry.limits.get(name)
            if lim is None or lim.contains(value):
                continue
            tolerance = MEASURED_OVER_LIMIT_M if name == GUIDE else MEASURED_OVER_LIMIT_RAD
            if not lim.lower - tolerance <= value <= lim.upper + tolerance:
                raise JointLimitError(name, value, lim.lower, lim.upper)
            out[name] = min(max(value, lim.lower), lim.upper)
        return ArmJoints.from_mapping(out)

    def check_limits(self, joints: ArmJoints) -> None:
        """Raise JointLimitError for the first joint outside its limit."""
        for name, value in joints.items():
            lim = self.geometry.limits.get(name)
            if lim is not None:
                lim.check(name, value)

    # -- forward kinematics --------------------------------------------------------------

    def shoulder_0(self, d0: float) -> Vec:
        """The shoulder centre in {0} for guide travel d0."""
        out: Vec = self._offset + np.array([0.0, d0, 0.0])
        return out

    def elbow_0(self, d0: float, q1: float) -> Vec:
        s1, c1 = math.sin(q1), math.cos(q1)
        return self.shoulder_0(d0) + self._l1 * np.array([s1, 0.0, -c1])

    def fk(self, d0: float, q1: float, q2: float, q3: float) -> Vec:
        """Eq. 8: ⁰r_TCP = FK(d0, q1, q2, q3)."""
        s1, c1 = math.sin(q1), math.cos(q1)
        s2, c2 = math.sin(q2), math.cos(q2)
        s3, c3 = math.sin(q3), math.cos(q3)
        a = self._l2 * s3 * c2
        b = self._l1 + self._l2 * c3
        local = np.array([c1 * a + s1 * b, self._l2 * s3 * s2, s1 * a - c1 * b])
        out: Vec = self.shoulder_0(d0) + local
        return out

    def fk_joints(self, joints: ArmJoints) -> Vec:
        return self.fk(
            joints.linear_guide, joints.shoulder_pitch, joints.shoulder_yaw, joints.elbow
        )

    def forearm_rotation_0(self, q1: float, q2: float, q3: float) -> Mat:
        """Orientation of the forearm frame (its −Z along the forearm) in {0}."""
        return rot_y(-q1) @ rot_z(q2) @ rot_y(-q3)

    def pose(self, joints: ArmJoints) -> Mat:
        """Eq. 11: ⁰T_TCP as the product of the joint transforms (guide first)."""
        g = self.geometry
        t = translation(self.shoulder_0(joints.linear_guide))
        t = t @ homogeneous(rot_y(-joints.shoulder_pitch), (0.0, 0.0, 0.0))
        t = t @ homogeneous(rot_z(joints.shoulder_yaw), (0.0, 0.0, 0.0))
        t = t @ translation((0.0, 0.0, -g.upper_arm_m))
        t = t @ homogeneous(rot_y(-joints.elbow), (0.0, 0.0, 0.0))
        t = t @ translation((0.0, 0.0, -g.forearm_m))
        t = t @ homogeneous(rot_z(joints.wrist_roll), (0.0, 0.0, 0.0))
        t = t @ homogeneous(rot_y(-joints.wrist_pitch), (0.0, 0.0, 0.0))
        out: Mat = t @ translation((0.0, 0.0, -g.tool_length_m))
        return out

    def tool_direction_0(self, joints: ArmJoints) -> Vec:
        """Unit vector along which the tool points (the last frame's −Z) in {0}."""
        out: Vec = -self.pose(joints)[:3, 2]
        return out

    # -- inverse kinematics --------------------------------------------------------------

    def ik(
        self, r_tcp_0: VecLike, d0: float, seed: ArmJoints | None = None
    ) -> tuple[float, float, float]:
        """Eq. 9: (q1, q2, q3) = IK(⁰r_TCP, d0).

        Of the (up to two) elbow solutions, the one within the joint limits closest to
        ``seed`` (default: the zero configuration) is returned; each angle may be taken
        ±2π to land inside its limit.
        """
        target = vec3(r_tcp_0)
        lims = self.geometry.limits
        lim_d0 = lims.get(GUIDE)
        if lim_d0 is not None:
            lim_d0.check(GUIDE, d0)
        p = target - self.shoulder_0(d0)
        l1, l2 = self._l1, self._l2
        r2 = float(p @ p)
        c3 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if c3 > 1.0 + 1e-12 or c3 < -1.0 - 1e-12:
            raise UnreachableError(
                f"TCP target {target.round(4).tolist()} at {math.sqrt(r2):.4f} m from the "
                f"shoulder is outside the reach [{abs(l1 - l2):.4f}, {l1 + l2:.4f}] m",
                target,
            )
        c3 = max(-1.0, min(1.0, c3))
        s3 = math.sqrt(max(0.0, 1.0 - c3 * c3))
        q3 = math.atan2(s3, c3)
        seed = seed or ArmJoints()
        candidates: list[tuple[float, float, float]] = []
        if l2 * s3 < 1e-9:
            # Arm stretched or folded on itself: yaw is free; keep the seed's.
            if abs(float(p[1])) > 1e-7:
                raise UnreachableError(
                    f"TCP target {target.round(4).tolist()} needs a lateral reach with the "
                    "elbow straight",
                    target,
                )
            yaws = [seed.shoulder_yaw]
        else:
            s2 = float(p[1]) / (l2 * s3)
            # 10 nm of slack: near the stretched arm sin q3 carries float rounding.
            if abs(float(p[1])) > l2 * s3 + 1e-8:
                raise UnreachableError(
                    f"TCP target {target.round(4).tolist()}: lateral offset "
                    f"{float(p[1]):.4f} m exceeds what the forearm gives ({l2 * s3:.4f} m) "
                    "with the elbow in the shoulder's pitch plane",
                    target,
                )
            a2 = math.asin(max(-1.0, min(1.0, s2)))
            yaws = [a2, math.pi - a2]
        for q2 in yaws:
            a = l2 * s3 * math.cos(q2)
            b = l1 + l2 * c3
            # [px, pz] is the vector (a, −b) turned by q1 in the X0Z0 plane.
            q1 = math.atan2(float(p[2]), float(p[0])) - math.atan2(-b, a)
            candidates.append((q1, q2, q3))
            # The same configuration written with the elbow flexed the other way.
            candidates.append((q1, q2 + math.pi, -q3))
        best: tuple[float, float, float] | None = None
        best_cost = math.inf
        violation: JointLimitError | None = None
        seed_q = (seed.shoulder_pitch, seed.shoulder_yaw, seed.elbow)
        for cand in candidates:
            chosen: list[float] = []
            for name, value, ref in zip(ARM_JOINTS[:3], cand, seed_q, strict=True):
                fitted = _fit_into_limit(value, ref, lims.get(name))
                if fitted is None:
                    lim = lims[name]
                    violation = JointLimitError(
                        name,
                        _wrap_near(value, 0.5 * (lim.lower + lim.upper)),
                        lim.lower,
                        lim.upper,
                    )
                    break
                chosen.append(fitted)
            else:
                cost = sum((c - r) ** 2 for c, r in zip(chosen, seed_q, strict=True))
                if cost < best_cost:
                    best_cost = cost
                    best = (chosen[0], chosen[1], chosen[2])
        if best is None:
            assert violation is not None
            raise violation
        return best

    def ik_joints(
        self,
        r_tcp_0: VecLike,
        d0: float,
        seed: ArmJoints | None = None,
        wrist: tuple[float, float] | None = None,
    ) -> ArmJoints:
        """IK as a full configuration; the wrist from ``wrist`` or kept from ``seed``."""
        seed = seed or ArmJoints(linear_guide=d0)
        q1, q2, q3 = self.ik(r_tcp_0, d0, seed)
        q4, q5 = wrist if wrist is not None else (seed.wrist_roll, seed.wrist_pitch)
        out = ArmJoints(d0, q1, q2, q3, q4, q5)
        for name in ("wrist_roll", "wrist_pitch"):
            lim = self.geometry.limits.get(name)
            if lim is not None:
                lim.check(name, getattr(out, name))
        return out

    def wrist_for_tool_direction(
        self, q1: float, q2: float, q3: float, direction_0: VecLike
    ) -> tuple[float, float]:
        """(q4, q5) pointing the tool along ``direction_0`` (a unit vector in {0}).

        With roll q4 then pitch q5 the tool axis in the forearm frame is
        (sin q5 cos q4, sin q5 sin q4, −cos q5); solved with q5 ∈ [0, π].
        """
        d = vec3(direction_0)
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            raise ValueError("tool direction must be non-zero")
        local = self.forearm_rotation_0(q1, q2, q3).T @ (d / n)
        x, y, z = (float(c) for c in local)
        across = math.hypot(x, y)
        # atan2, not acos(−z): acos loses the angle near 0 and π (found by `make fuzz`)
        q5 = math.atan2(across, -z)
        q4 = math.atan2(y, x) if across > 0.0 else 0.0  # straight along: any roll does
        return q4, q5


def _wrap_near(value: float, ref: float) -> float:
    return value + 2.0 * math.pi * round((ref - value) / (2.0 * math.pi))


def _fit_into_limit(value: float, ref: float, lim: JointLimit | None) -> float | None:
    """value + 2πk within the limit and nearest ref, or None."""
    base = _wrap_near(value, ref)
    options = [base + k * 2.0 * math.pi for k in (-1, 0, 1)]
    if lim is None:
        return base
    inside = [v for v in options if lim.contains(v)]
    if not inside:
        return None
    return min(inside, key=lambda v: abs(v - ref))
