"""Positioning and the rotation sequence that deploys / retrieves the arm (§III-C, §V-C).

The arm rests folded above the base while flying and rolling. To deploy it:

1. lift    — the shoulder raises the arm above the array (elbow straight);
2. position — the linear guide drives the shoulder over the gap (Eq. 10's d0);
3. rotate  — the shoulder pitches the straight arm down through the gap: the upper
             arm stays in the X0Z0 plane through the shoulder, which is the gap's plane;
4. unfold  — shoulder yaw and elbow bring the TCP to the operation pose under the pipes.

Retrieval runs the same keyframes backwards. Keyframes are joint-space targets with
a duration; ``JointPath`` interpolates them smoothly (cosine blend, zero speed at each
keyframe) so the 50 Hz generator can stream them with the same playtime rule as the
contour, and ``check_guide_moves_lifted`` verifies the one rule that keeps the arm out
of the pipes: the guide moves only while the arm is above the array.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from pipebotd.control.arm import ALL_JOINTS, ArmJoints, ArmKinematics

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl


@dataclass(frozen=True)
class Keyframe:
    name: str
    joints: ArmJoints
    duration_s: float
    """Time to reach this keyframe from the previous one."""


@dataclass(frozen=True)
class DeployPoses:
    """Joint-space poses of the sequence (defaults in ``ArmControl``)."""

    rest: ArmJoints
    lifted: ArmJoints
    """Arm pose while the guide moves; its d0 is ignored (each keyframe sets it)."""
    through_gap: ArmJoints
    """The straight arm pointing down through the gap; d0 ignored."""

    @classmethod
    def from_config(cls, cfg: ArmControl) -> DeployPoses:
        def pose(deg: dict[str, float]) -> ArmJoints:
            return ArmJoints.from_mapping({k: math.radians(v) for k, v in deg.items()})

        return cls(
            rest=pose(cfg.rest_pose_deg), lifted=pose(cfg.lifted_pose_deg), through_gap=ArmJoints()
        )


def _at_guide(q: ArmJoints, d0: float) -> ArmJoints:
    d = q.as_dict()
    d["linear_guide"] = d0
    return ArmJoints.from_mapping(d)


def deploy_sequence(
    poses: DeployPoses,
    gap_d0: float,
    operation: ArmJoints,
    *,
    rest_d0: float = 0.0,
    lift_s: float = 2.0,
    position_s: float = 3.0,
    rotate_s: float = 3.0,
    unfold_s: float = 3.0,
) -> list[Keyframe]:
    """Rest → lift → guide to the gap → rotate down through it → operation pose."""
    if abs(operation.linear_guide - gap_d0) > 1e-9:
        raise ValueError("the operation pose must be at the gap's guide travel")
    return [
        Keyframe("rest", _at_guide(poses.rest, rest_d0), 0.0),
        Keyframe("lift", _at_guide(poses.lifted, rest_d0), lift_s),
        Keyframe("position", _at_guide(poses.lifted, gap_d0), position_s),
        Keyframe("rotate", _at_guide(poses.through_gap, gap_d0), rotate_s),
        Keyframe("unfold", operation, unfold_s),
    ]


def retrieve_sequence(
    deployed: Sequence[Keyframe], start: ArmJoints | None = None
) -> list[Keyframe]:
    """The deploy keyframes backwards, each leg taking the time it took going out.

    ``start`` replaces the first keyframe (where the arm actually is, e.g. at the end
    of the contour); the sequence then goes back through the gap pose.
    """
    frames = list(deployed)
    out: list[Keyframe] = []
    first = start if start is not None else frames[-1].joints
    out.append(Keyframe("start", first, 0.0))
    for i in range(len(frames) - 2, -1, -1):
        out.append(Keyframe("back-" + frames[i].name, frames[i].joints, frames[i + 1].duration_s))
    return out


def positioning(current: ArmJoints, gap_d0: float, duration_s: float = 3.0) -> list[Keyframe]:
    """The positioning mode alone: the guide to the gap, the arm as it is."""
    return [
        Keyframe("current", current, 0.0),
        Keyframe("position", _at_guide(current, gap_d0), duration_s),
    ]


class JointPath:
    """Smooth joint-space interpolation through keyframes (zero speed at each one)."""

    def __init__(self, keyframes: Sequence[Keyframe]) -> None:
        if not keyframes:
            raise ValueError("no keyframes")
        if any(k.duration_s < 0 for k in keyframes):
            raise ValueError("keyframe durations must be non-negative")
        self.keyframes = list(keyframes)
        self._starts: list[float] = []
        t = 0.0
        for k in self.keyframes[1:]:
            self._starts.append(t)
            t += k.duration_s
        self._duration = t

    @property
    def duration_s(self) -> float:
        return self._duration

    def at(self, t_s: float) -> ArmJoints:
        frames = self.keyframes
        if t_s <= 0 or len(frames) == 1:
            return frames[0].joints
        for i, start in enumerate(self._starts):
            leg = frames[i + 1]
            if t_s < start + leg.duration_s:
                s = (t_s - start) / leg.duration_s
                w = 0.5 - 0.5 * math.cos(math.pi * s)
                a, b = frames[i].joints.as_dict(), leg.joints.as_dict()
                return ArmJoints.from_mapping({n: a[n] + w * (b[n] - a[n]) for n in ALL_JOINTS})
        return frames[-1].joints

    def max_joint_speed(self) -> dict[str, float]:
        """Peak speed of every joint (the cosine blend peaks at π/2 · Δq / T)."""
        return self._peaks(lambda dq, t: math.pi / 2 * dq / t)

    def max_joint_accel(self) -> dict[str, float]:
        """Peak acceleration of every joint (the cosine blend peaks at π²/2 · Δq / T²)."""
        return self._peaks(lambda dq, t: math.pi**2 / 2 * dq / t**2)

    def _peaks(self, peak: Callable[[float, float], float]) -> dict[str, float]:
        out = dict.fromkeys(ALL_JOINTS, 0.0)
        for a, b in zip(self.keyframes, self.keyframes[1:], strict=False):
            if b.duration_s <= 0:
                continue
            da, db = a.joints.as_dict(), b.joints.as_dict()
            for n in ALL_JOINTS:
                out[n] = max(out[n], peak(abs(db[n] - da[n]), b.duration_s))
        return out

    def fitted_to(
        self, max_speed: Mapping[str, float], max_accel: Mapping[str, float]
    ) -> JointPath:
        """This path with every leg at least as long as its joints' peaks allow.

        A leg of duration T moving a joint by Δq peaks at π/2·Δq/T and π²/2·Δq/T², so it
        needs T ≥ π/2·Δq / v_max and T ≥ π·√(Δq / (2·a_max)); legs already slower keep
        their time. A leg of zero duration (an instant jump) is stretched like any other.
        """
        frames = [self.keyframes[0]]
        for a, b in zip(self.keyframes, self.keyframes[1:], strict=False):
            da, db = a.joints.as_dict(), b.joints.as_dict()
            need = b.duration_s
            for n in ALL_JOINTS:
                dq = abs(db[n] - da[n])
                if dq == 0.0:
                    continue
                v = max_speed.get(n)
                if v is not None:
                    need = max(need, math.pi / 2 * dq / v)
                acc = max_accel.get(n)
                if acc is not None:
                    need = max(need, math.pi * math.sqrt(dq / (2.0 * acc)))
            frames.append(b if need == b.duration_s else replace(b, duration_s=need))
        return JointPath(frames)


def arm_clear_above(kinematics: ArmKinematics, q: ArmJoints, clear_z_0: float) -> bool:
    """Whether the elbow and the TCP are both above ``clear_z_0`` (clear of the array)."""
    elbow_z = float(kinematics.elbow_0(q.linear_guide, q.shoulder_pitch)[2])
    tcp_z = float(kinematics.fk_joints(q)[2])
    return min(elbow_z, tcp_z) >= clear_z_0


def check_guide_moves_lifted(
    kinematics: ArmKinematics, path: JointPath, clear_z_0: float, samples: int = 400
) -> None:
    """Raise ValueError if the guide moves while the elbow or TCP is below clear_z_0."""
    prev = path.at(0.0)
    for i in range(1, samples + 1):
        t = path.duration_s * i / samples
        q = path.at(t)
        if abs(q.linear_guide - prev.linear_guide) > 1e-12:
            elbow_z = float(kinematics.elbow_0(q.linear_guide, q.shoulder_pitch)[2])
            tcp_z = float(kinematics.fk_joints(q)[2])
            if min(elbow_z, tcp_z) < clear_z_0:
                raise ValueError(
                    f"guide moving at t={t:.2f} s with the arm down to z={min(elbow_z, tcp_z):.3f}"
                    f" m (clearance {clear_z_0:.3f} m)"
                )
        prev = q


def pipe_clearance_m(
    kinematics: ArmKinematics,
    q: ArmJoints,
    pipes_yz: Sequence[tuple[float, float, float]],
    link_radius_m: float = 0.0,
) -> float:
    """Smallest distance between the arm's links and the pipes (negative: they cut in).

    Pipes run along X0 (X0 ∥ X_P), so each is a circle (y, z, radius) in the Y0Z0
    projection; the links are the shoulder→elbow and elbow→wrist segments.
    """
    s = kinematics.shoulder_0(q.linear_guide)
    e = kinematics.elbow_0(q.linear_guide, q.shoulder_pitch)
    w = kinematics.fk_joints(q)
    best = math.inf
    for y, z, r in pipes_yz:
        for a, b in ((s, e), (e, w)):
            best = min(
                best,
                _segment_point_distance(
                    (float(a[1]), float(a[2])), (float(b[1]), float(b[2])), (y, z)
                )
                - r,
            )
    return best - link_radius_m


def _segment_point_distance(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]
) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    n2 = abx * abx + aby * aby
    t = 0.0 if n2 < 1e-18 else max(0.0, min(1.0, ((c[0] - a[0]) * abx + (c[1] - a[1]) * aby) / n2))
    return math.hypot(a[0] + t * abx - c[0], a[1] + t * aby - c[1])
