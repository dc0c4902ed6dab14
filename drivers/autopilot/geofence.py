"""PX4's own geofence uploaded through MAVSDK, read back and compared.

:meth:`drivers.autopilot.client.AutopilotLink.set_geofence` checks the link, then
:func:`upload` does the work through the link's recorded, timed ``_call``.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Protocol, TypeVar

from mavsdk.plugins.mission_raw import MissionItem as RawMissionItem

from drivers.autopilot.blocking import plugin_call
from drivers.autopilot.errors import GeofenceMismatch
from drivers.autopilot.frames import ned_to_geodetic

T = TypeVar("T")

MAV_FRAME_GLOBAL_INT = 5
MAV_CMD_FENCE_POLYGON_INCLUSION = 5001
MAV_MISSION_TYPE_FENCE = 1


class Call(Protocol):
    """The link's ``_call``: one blocking MAVSDK request with a timeout, its result recorded."""

    def __call__(
        self, command: str, blocking: Callable[[], T], args: str = "", quiet: bool = False
    ) -> Awaitable[T]: ...


async def upload(
    call: Call,
    telemetry: Any,
    mission_raw: Any,
    param: Any,
    polygon_ne_m: Sequence[tuple[float, float]],
    max_height_m: float,
    action: int,
) -> str:
    """Upload the inclusion polygon and the GF_* parameters, read them back and compare
    (:class:`GeofenceMismatch` if PX4 holds something else); the event's detail."""
    home = await call("home", plugin_call(telemetry, "home"), quiet=True)
    n = len(polygon_ne_m)
    vertices = []
    for north, east in polygon_ne_m:
        lat, lon, _ = ned_to_geodetic(
            (north, east, 0.0), home.latitude_deg, home.longitude_deg, 0.0
        )
        vertices.append((round(lat * 1e7), round(lon * 1e7)))
    items = [
        RawMissionItem(i, MAV_FRAME_GLOBAL_INT, MAV_CMD_FENCE_POLYGON_INCLUSION, 0, 1,
                       float(n), 0.0, 0.0, 0.0, x, y, 0.0, MAV_MISSION_TYPE_FENCE)
        for i, (x, y) in enumerate(vertices)
    ]  # fmt: skip
    await call("upload_geofence", plugin_call(mission_raw, "upload_geofence", items), f"{n}")
    await call(
        "set_param_float",
        plugin_call(param, "set_param_float", "GF_MAX_VER_DIST", max_height_m),
        f"GF_MAX_VER_DIST={max_height_m:g}",
    )
    radius = max(math.hypot(north, east) for north, east in polygon_ne_m)
    await call(
        "set_param_float",
        plugin_call(param, "set_param_float", "GF_MAX_HOR_DIST", radius),
        f"GF_MAX_HOR_DIST={radius:g}",
    )
    await call(
        "set_param_int",
        plugin_call(param, "set_param_int", "GF_ACTION", action),
        f"GF_ACTION={action}",
    )
    back = await call("download_geofence", plugin_call(mission_raw, "download_geofence"))
    got = [(int(i.command), int(i.x), int(i.y)) for i in back]
    want = [(MAV_CMD_FENCE_POLYGON_INCLUSION, x, y) for x, y in vertices]
    ceiling = await call(
        "get_param_float", plugin_call(param, "get_param_float", "GF_MAX_VER_DIST")
    )
    reach = await call("get_param_float", plugin_call(param, "get_param_float", "GF_MAX_HOR_DIST"))
    act = await call("get_param_int", plugin_call(param, "get_param_int", "GF_ACTION"))
    if (
        got != want
        or abs(ceiling - max_height_m) > 1e-3
        or abs(reach - radius) > 1e-3
        or act != action
    ):
        raise GeofenceMismatch(
            f"PX4 holds {len(got)} fence items (want {n}), GF_MAX_VER_DIST {ceiling:g} "
            f"(want {max_height_m:g}), GF_MAX_HOR_DIST {reach:g} (want {radius:g}), "
            f"GF_ACTION {act} (want {action})"
        )
    return (
        f"PX4 geofence: {n} vertices, ceiling {max_height_m:g} m, "
        f"{radius:.1f} m from home, GF_ACTION {action}"
    )
