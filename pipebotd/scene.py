"""The site as Foxglove sees it: pipes and supports as cylinders, the {E} → {P_i} frames."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pipebotd.config.scenario import Scenario
from pipebotd.foxglove import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Time,
    Vector3,
)
from pipebotd.planning.plan import Plan
from pipebotd.site import site_geometry

FRAME_E = "E"


def _quat_mul(a: Quaternion, b: Quaternion) -> Quaternion:
    return Quaternion(
        w=a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
        x=a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        y=a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        z=a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
    )


def _axis_pose(a: np.ndarray, b: np.ndarray) -> tuple[Pose, float]:
    """Pose of a cylinder (axis along its local Z) spanning segment a→b."""
    d = b - a
    length = float(np.linalg.norm(d))
    mid = (a + b) / 2
    yaw = math.atan2(d[1], d[0])
    pitch = math.atan2(math.hypot(d[0], d[1]), d[2])  # tilt of Z towards the segment
    q = _quat_mul(Quaternion.from_rpy(0, 0, yaw), Quaternion.from_rpy(0, pitch, 0))
    return Pose(position=Vector3(x=mid[0], y=mid[1], z=mid[2]), orientation=q), length


def site_scene(scenario: Scenario, t_ns: int) -> SceneUpdate:
    ts = Time.from_ns(t_ns)
    entities = []
    for g in site_geometry(scenario):
        cylinders = []
        for k in range(g.spec.n_pipes):
            a, b = g.pipe_axis_e(k)
            pose, length = _axis_pose(a, b)
            d = g.spec.pipe_diameter_m
            cylinders.append(
                CylinderPrimitive(
                    pose=pose,
                    size=Vector3(x=d, y=d, z=length),
                    color=Color(r=0.75, g=0.75, b=0.8, a=1.0),
                )
            )
        for foot, top in g.support_legs_e():
            pose, length = _axis_pose(foot, top)
            r = max(g.spec.support_leg_radius_m, 0.01)
            cylinders.append(
                CylinderPrimitive(
                    pose=pose,
                    size=Vector3(x=2 * r, y=2 * r, z=length),
                    color=Color(r=0.35, g=0.35, b=0.35, a=1.0),
                )
            )
        entities.append(
            SceneEntity(
                timestamp=ts, frame_id=FRAME_E, id=f"array/{g.spec.name}", cylinders=cylinders
            )
        )
    return SceneUpdate(entities=entities)


def site_frames(scenario: Scenario, t_ns: int) -> FrameTransforms:
    ts = Time.from_ns(t_ns)
    out = []
    for g in site_geometry(scenario):
        o = g.origin_e
        out.append(
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME_E,
                child_frame_id=f"P/{g.spec.name}",
                translation=Vector3(x=o[0], y=o[1], z=o[2]),
                rotation=Quaternion.from_rpy(0, 0, math.radians(g.spec.yaw_deg)),
            )
        )
    return FrameTransforms(transforms=out)


def body_pose(t_ns: int, position_e: Sequence[float], rpy_rad: Sequence[float]) -> PoseInFrame:
    """{B} in {E} (``vehicle/pose``)."""
    return PoseInFrame(
        timestamp=Time.from_ns(t_ns),
        frame_id=FRAME_E,
        pose=Pose(
            position=Vector3(x=position_e[0], y=position_e[1], z=position_e[2]),
            orientation=Quaternion.from_rpy(rpy_rad[0], rpy_rad[1], rpy_rad[2]),
        ),
    )


def body_frames(
    t_ns: int,
    position_e: Sequence[float],
    rpy_rad: Sequence[float],
    arm_base_b: Sequence[float],
) -> FrameTransforms:
    """{E}→{B} (the body) and {B}→{0} (the arm's base, axes parallel to {B})."""
    ts = Time.from_ns(t_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME_E,
                child_frame_id="B",
                translation=Vector3(x=position_e[0], y=position_e[1], z=position_e[2]),
                rotation=Quaternion.from_rpy(rpy_rad[0], rpy_rad[1], rpy_rad[2]),
            ),
            FrameTransform(
                timestamp=ts,
                parent_frame_id="B",
                child_frame_id="0",
                translation=Vector3(x=arm_base_b[0], y=arm_base_b[1], z=arm_base_b[2]),
                rotation=Quaternion(),
            ),
        ]
    )


_PLAN_COLOURS = {
    "fly": Color(r=0.2, g=0.45, b=1.0, a=0.8),
    "takeoff": Color(r=0.2, g=0.45, b=1.0, a=0.8),
    "land": Color(r=0.2, g=0.45, b=1.0, a=0.8),
    "roll": Color(r=1.0, g=0.55, b=0.1, a=0.9),
}


_plan_lines_cache: dict[int, tuple[Plan, list[LinePrimitive]]] = {}


def _plan_lines(plan: Plan) -> list[LinePrimitive]:
    """The planned path's lines, built (and validated) once per plan, not once per scene."""
    hit = _plan_lines_cache.get(id(plan))
    if hit is not None and hit[0] is plan:
        return hit[1]
    lines = [
        LinePrimitive(
            points=[Point3(x=p[0], y=p[1], z=p[2]) for p in seg.waypoints_e],
            color=_PLAN_COLOURS[seg.kind.value],
            thickness=0.03,
        )
        for seg in plan.segments
        if seg.kind.value in _PLAN_COLOURS and len(seg.waypoints_e) >= 2
    ]
    if len(_plan_lines_cache) >= 4:  # a run has one plan (a replan or a test: a few)
        _plan_lines_cache.clear()
    _plan_lines_cache[id(plan)] = (plan, lines)
    return lines


_TRACK_COLOUR = Color(r=0.1, g=0.85, b=0.3, a=1.0)
_track_cache: tuple[Sequence[Sequence[float]] | None, list[Point3], list[tuple[float, ...]]] = (
    None,
    [],
    [],
)


def _track_points(track_e: Sequence[Sequence[float]]) -> list[Point3]:
    """The track's points; those of an append-only track built once, the new ones added."""
    global _track_cache
    src, built, seen = _track_cache
    n = len(built)
    if (
        src is not track_e
        or n > len(track_e)
        or any(tuple(track_e[i]) != seen[i] for i in (0, n - 1) if n)
    ):
        built, seen, n = [], [], 0
    for p in track_e[n:]:
        built.append(Point3(x=p[0], y=p[1], z=p[2]))
        seen.append(tuple(p))
    _track_cache = (track_e, built, seen)
    return built


def mission_scene(
    t_ns: int,
    plan: Plan,
    track_e: Sequence[Sequence[float]],
    defects_e: Sequence[Sequence[float]] = (),
) -> SceneUpdate:
    """``mission/scene``: the planned path (blue flying, orange rolling), the robot's track
    (green) and the defects marked so far (red spheres), all in {E}.

    Rebuilt every couple of seconds with a growing track: the plan's lines are built once
    per plan and the track's points once per point (the runner's track only grows), so a
    scene no longer costs the loop a millisecond and more (measured 1.1 ms here with a
    65-point track, about ten times that on the Pi).
    """
    ts = Time.from_ns(t_ns)
    entities = [SceneEntity(timestamp=ts, frame_id=FRAME_E, id="plan", lines=_plan_lines(plan))]
    if len(track_e) >= 2:
        track = LinePrimitive(
            points=_track_points(track_e),
            color=_TRACK_COLOUR,
            thickness=0.02,
        )
        entities.append(SceneEntity(timestamp=ts, frame_id=FRAME_E, id="track", lines=[track]))
    if defects_e:
        spheres = [
            SpherePrimitive(
                pose=Pose(position=Vector3(x=p[0], y=p[1], z=p[2])),
                size=Vector3(x=0.06, y=0.06, z=0.06),
                color=Color(r=1.0, g=0.1, b=0.1, a=1.0),
            )
            for p in defects_e
        ]
        entities.append(SceneEntity(timestamp=ts, frame_id=FRAME_E, id="defects", spheres=spheres))
    return SceneUpdate(entities=entities)
