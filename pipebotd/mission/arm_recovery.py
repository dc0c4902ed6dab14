"""The way back to rest for an arm found away from it: along the deploy path, or none.

The deploy (§III-C, ``pipebotd.control.deploy``) is the one path known to keep the arm
out of the pipes: lift, guide to the gap, rotate down through it, unfold. Going back
the same way is the only safe retract; a straight joint-space move to rest from
between the pipes sweeps the links through them. This module decides, from the
joints alone, where on that path the arm is:

- at rest: nothing to do;
- on one of its folded legs (lifted above the array, the guide anywhere, or rotating
  down through the gap): the rest of the path back from that leg;
- unfolded with a link below the pipe tops: it can only be in a gap, under the
  shoulder; back through the gap pose, then the folded legs;
- anywhere else: no known way back (:class:`NoWayBack`): the daemon holds the arm
  and waits for the operator.

``resume_path`` also lets a retract interrupted halfway (a chain silent mid-move)
continue from the leg it had reached instead of starting over. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import ALL_JOINTS, ArmJoints, ArmKinematics
from pipebotd.control.deploy import DeployPoses, Keyframe
from pipebotd.mission.arm_ops import guide_leg_s

ANGLE_TOLERANCE_RAD = 0.05
"""A joint this close to a path's pose is on it (the servos' lag while moving: ~0.03)."""
GUIDE_TOLERANCE_M = 0.01
MAX_PIPE_RADIUS_M = 0.1
"""The scenarios' pipes are at most 0.2 m across (``PipeArray.pipe_diameter_m``)."""


class NoWayBack(ValueError):
    """The arm is away from rest and not on any deploy path: only the operator can help."""


def _tolerance(joint: str) -> float:
    return GUIDE_TOLERANCE_M if joint == "linear_guide" else ANGLE_TOLERANCE_RAD


def _at_guide(q: ArmJoints, d: float) -> ArmJoints:
    return ArmJoints.from_mapping(dict(q.as_dict(), linear_guide=d))


def leg_fit(a: ArmJoints, b: ArmJoints, q: ArmJoints) -> tuple[float, float]:
    """Where ``q`` is on the straight joint-space leg a → b (JointPath blends every joint
    with the same weight): (w in [0, 1], residual in tolerances; ≤ 1 means on the leg)."""
    da, db, dq = a.as_dict(), b.as_dict(), q.as_dict()
    num = den = 0.0
    for n in ALL_JOINTS:
        t = _tolerance(n)
        step = (db[n] - da[n]) / t
        num += step * (dq[n] - da[n]) / t
        den += step * step
    w = min(max(num / den, 0.0), 1.0) if den > 0 else 0.0
    residual = max(abs(dq[n] - (da[n] + w * (db[n] - da[n]))) / _tolerance(n) for n in ALL_JOINTS)
    return w, residual


def resume_path(frames: Sequence[Keyframe], q: ArmJoints) -> list[Keyframe] | None:
    """The rest of ``frames`` from the leg ``q`` is on (the latest such leg), or None."""
    best: int | None = None
    for i in range(len(frames) - 1):
        _, residual = leg_fit(frames[i].joints, frames[i + 1].joints, q)
        if residual <= 1.0:
            best = i
    if best is None:
        return None
    nxt = frames[best + 1]
    return [Keyframe("start", q, 0.0), nxt, *frames[best + 2 :]]


def at_rest(cfg: ArmControl, q: ArmJoints) -> bool:
    rest = _at_guide(DeployPoses.from_config(cfg).rest, 0.0).as_dict()
    now = q.as_dict()
    return all(abs(now[n] - rest[n]) <= _tolerance(n) for n in ALL_JOINTS)


def links_below_pipe_tops(cfg: ArmControl, kin: ArmKinematics, q: ArmJoints) -> bool:
    """The elbow or the TCP is below the highest pipe top there can be: between pipes."""
    top_z_0 = cfg.contour_z0_m + MAX_PIPE_RADIUS_M
    elbow_z = float(kin.elbow_0(q.linear_guide, q.shoulder_pitch)[2])
    tcp_z = float(kin.fk_joints(q)[2])
    return min(elbow_z, tcp_z) < top_z_0


def way_back(
    cfg: ArmControl, kin: ArmKinematics, q: ArmJoints, leg_s: float
) -> list[Keyframe] | None:
    """The keyframes from ``q`` back to rest along the deploy path; None if at rest.

    Raises NoWayBack when ``q`` is on no deploy path (see the module's docstring).
    """
    if at_rest(cfg, q):
        return None
    poses = DeployPoses.from_config(cfg)
    d = q.linear_guide
    folded = [
        Keyframe("back-rotate", _at_guide(poses.through_gap, d), 0.0),
        Keyframe("back-position", _at_guide(poses.lifted, d), leg_s),
        Keyframe("back-lift", _at_guide(poses.lifted, 0.0), guide_leg_s(cfg, d, leg_s)),
        Keyframe("back-rest", _at_guide(poses.rest, 0.0), leg_s),
    ]
    on_path = resume_path(folded, q)
    if on_path is not None:
        return on_path
    if links_below_pipe_tops(cfg, kin, q):
        # Unfolded in a gap: fold back to the gap pose first, the way the deploy came.
        back_rotate = Keyframe("back-rotate", folded[0].joints, leg_s)
        return [Keyframe("start", q, 0.0), back_rotate, *folded[1:]]
    deg = {n: round(math.degrees(v), 1) for n, v in q.as_dict().items() if n != "linear_guide"}
    raise NoWayBack(
        f"the arm is away from rest (joints {deg} deg, guide {d:+.3f} m) and on no deploy "
        "path: bring it to rest by hand"
    )
