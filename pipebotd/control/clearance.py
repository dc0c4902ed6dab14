"""How far the arm's links are from the pipes: capsules against cylinders, in 3-D.

The upper arm (shoulder → elbow) and the forearm (elbow → wrist centre, the TCP of
Eq. 8) are capsules of radius ``link_radius_m`` about their axes; a pipe is a
cylinder about its axis segment. The clearance of a link from a pipe is the distance
between the two axis segments less both radii: negative when they intersect. Used by
the planning checks (deploy / contour / retrieve, tools/bench/arm_accuracy.py) in {0}
and by the HIL's link-contact model (pipebotd/hil/arm_contact.py) in {E}.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipebotd.control.arm import ArmGeometry, ArmJoints, ArmKinematics
from pipebotd.control.contour import PipeContour
from pipebotd.control.deploy import DeployPoses, JointPath, deploy_sequence, retrieve_sequence
from pipebotd.frames import Vec, VecLike, vec3

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl

LINKS = ("upper_arm", "forearm")


@dataclass(frozen=True)
class Pipe:
    """A straight pipe: its axis from ``a`` to ``b`` and its radius (m)."""

    a: Vec
    b: Vec
    radius_m: float


def segment_distance(p0: VecLike, p1: VecLike, q0: VecLike, q1: VecLike) -> float:
    """Smallest distance between the segments p0–p1 and q0–q1 (either may be a point)."""
    p, q = vec3(p0), vec3(q0)
    d1, d2 = vec3(p1) - p, vec3(q1) - q
    r = p - q
    a, e = float(d1 @ d1), float(d2 @ d2)
    f = float(d2 @ r)
    eps = 1e-18
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= eps:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(p + s * d1 - (q + t * d2)))


def arm_links_0(kin: ArmKinematics, q: ArmJoints) -> dict[str, tuple[Vec, Vec]]:
    """The links' axis segments in {0}: upper arm shoulder → elbow, forearm elbow → wrist."""
    s = kin.shoulder_0(q.linear_guide)
    e = kin.elbow_0(q.linear_guide, q.shoulder_pitch)
    w = kin.fk_joints(q)
    return {"upper_arm": (s, e), "forearm": (e, w)}


def link_clearances(
    links: Mapping[str, tuple[Vec, Vec]], pipes: Iterable[Pipe], link_radius_m: float
) -> dict[str, float]:
    """Each link's smallest clearance from any of the pipes (negative: it cuts in)."""
    pipes = list(pipes)
    out: dict[str, float] = {}
    for name, (a, b) in links.items():
        best = math.inf
        for p in pipes:
            best = min(best, segment_distance(a, b, p.a, p.b) - p.radius_m)
        out[name] = best - link_radius_m
    return out


def pipes_beside_gap_0(
    gap_y0: float,
    axis_z0: float,
    pipe_diameter_m: float = 0.2,
    gap_m: float = 0.1,
    per_side: int = 2,
    half_length_m: float = 2.0,
) -> list[Pipe]:
    """Pipes along X0 either side of a gap whose centre line is at Y0 = gap_y0 (X0 ∥ X_P)."""
    pitch = pipe_diameter_m + gap_m
    out = []
    for k in range(per_side):
        for side in (1.0, -1.0):
            y = gap_y0 + side * (pitch / 2 + k * pitch)
            out.append(
                Pipe(
                    np.array([-half_length_m, y, axis_z0]),
                    np.array([half_length_m, y, axis_z0]),
                    pipe_diameter_m / 2,
                )
            )
    return out


@dataclass(frozen=True)
class Clearance:
    """The smallest clearance met along one motion, where and by which link."""

    clearance_m: float
    t_s: float
    link: str

    @property
    def intersects(self) -> bool:
        return self.clearance_m < 0.0


def path_clearance(
    kin: ArmKinematics,
    samples: Sequence[tuple[float, ArmJoints]],
    pipes: Sequence[Pipe],
    link_radius_m: float,
) -> Clearance:
    """The worst link clearance over (t, q) samples of a motion."""
    worst = Clearance(math.inf, 0.0, "")
    for t, q in samples:
        for link, c in link_clearances(arm_links_0(kin, q), pipes, link_radius_m).items():
            if c < worst.clearance_m:
                worst = Clearance(c, t, link)
    return worst


SEGMENTS = ("deploy", "contour", "retrieve")


def inspection_clearances(
    cfg: ArmControl,
    d0: float = 0.15,
    rest_d0: float = 0.0,
    period_s: float = 0.02,
    pipe_diameter_m: float = 0.2,
    gap_m: float = 0.1,
) -> dict[str, Clearance]:
    """Worst link clearance of each segment of one inspection, as the mission runs it.

    Deploy (rest at ``rest_d0`` → lift → guide to ``d0`` → rotate down → unfold), the
    contour (IK at ``period_s``), and the retrieval from the contour's end; the pipes lie
    along X0 beside the gap under the shoulder, their axes at the contour's z0.
    """
    kin = ArmKinematics(ArmGeometry.from_config(cfg))
    gy = float(kin.shoulder_0(d0)[1])
    pipes = pipes_beside_gap_0(gy, cfg.contour_z0_m, pipe_diameter_m, gap_m)
    contour = PipeContour.from_config(cfg, gap_y0=gy)
    op = kin.ik_joints(contour.position(0.0), d0)
    frames = deploy_sequence(DeployPoses.from_config(cfg), d0, op, rest_d0=rest_d0)
    q = op
    contour_q: list[tuple[float, ArmJoints]] = []
    for t, p in contour.samples(period_s):
        q = kin.ik_joints(p, d0, q)
        contour_q.append((t, q))
    retrieve = JointPath(retrieve_sequence(frames, start=q))
    r = cfg.link_radius_m
    return {
        "deploy": path_clearance(kin, _sampled(JointPath(frames), period_s), pipes, r),
        "contour": path_clearance(kin, contour_q, pipes, r),
        "retrieve": path_clearance(kin, _sampled(retrieve, period_s), pipes, r),
    }


def _sampled(path: JointPath, period_s: float) -> list[tuple[float, ArmJoints]]:
    n = max(1, math.ceil(path.duration_s / period_s))
    return [(path.duration_s * k / n, path.at(path.duration_s * k / n)) for k in range(n + 1)]
