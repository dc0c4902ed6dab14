"""PX4's geofence check (navigator ``geofence.cpp``) over the FENCE list the emulator holds.

Inside means: inside at least one inclusion polygon or circle (when there is any), inside
no exclusion polygon or circle, no farther from home than GF_MAX_HOR_DIST and no higher
above home than GF_MAX_VER_DIST (each 0 = off). As in PX4, a polygon vertex's altitude
is not used: the ceiling is GF_MAX_VER_DIST. Positions are local NED about home; the
vertices are projected with the same flat-earth model the emulator reports positions in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from drivers.autopilot.emulator.mission import (
    FENCE_CIRCLE_EXCLUSION,
    FENCE_CIRCLE_INCLUSION,
    FENCE_POLYGON_EXCLUSION,
    FENCE_POLYGON_INCLUSION,
    MissionItem,
)
from drivers.autopilot.frames import EARTH_RADIUS_M, Vec3


def geodetic_to_ne(lat_deg: float, lon_deg: float, home: Sequence[float]) -> tuple[float, float]:
    """The inverse of :func:`drivers.autopilot.frames.ned_to_geodetic` (north, east in m)."""
    north = math.radians(lat_deg - home[0]) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home[1]) * EARTH_RADIUS_M * math.cos(math.radians(home[0]))
    return north, east


def _inside_polygon(p: tuple[float, float], vertices: list[tuple[float, float]]) -> bool:
    inside = False
    j = len(vertices) - 1
    for i, (yi, xi) in enumerate(vertices):
        yj, xj = vertices[j]
        if (xi > p[1]) != (xj > p[1]) and p[0] < (yj - yi) * (p[1] - xi) / (xj - xi) + yi:
            inside = not inside
        j = i
    return inside


def fence_violation(
    items: Sequence[MissionItem],
    p_ned: Vec3,
    home: Sequence[float],
    max_hor_dist_m: float,
    max_ver_dist_m: float,
) -> str | None:
    """Why ``p_ned`` is outside the fence, or None when it is inside."""
    here = (p_ned[0], p_ned[1])
    if max_hor_dist_m > 0 and math.hypot(*here) > max_hor_dist_m:
        return f"more than {max_hor_dist_m:g} m from home"
    if max_ver_dist_m > 0 and -p_ned[2] > max_ver_dist_m:
        return f"more than {max_ver_dist_m:g} m above home"
    any_inclusion = inside_inclusion = False
    i = 0
    while i < len(items):
        item = items[i]
        centre = geodetic_to_ne(item.x * 1e-7, item.y * 1e-7, home)
        if item.command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            n = max(int(item.param1 + 0.5), 1)
            vertices = [geodetic_to_ne(v.x * 1e-7, v.y * 1e-7, home) for v in items[i : i + n]]
            inside = len(vertices) >= 3 and _inside_polygon(here, vertices)
            i += n
        elif item.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
            inside = math.dist(here, centre) <= item.param1
            i += 1
        else:  # a return point: not a boundary
            i += 1
            continue
        if item.command in (FENCE_POLYGON_INCLUSION, FENCE_CIRCLE_INCLUSION):
            any_inclusion = True
            inside_inclusion = inside_inclusion or inside
        elif inside:
            return "inside an exclusion zone"
    if any_inclusion and not inside_inclusion:
        return "outside the inclusion fence"
    return None
