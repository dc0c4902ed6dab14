"""Where the robot is, from the devices' latest samples (pure functions of those samples).

The total station gives the body position in {E} when it has a fresh good fix;
otherwise the autopilot's local position (NED about home) stands in. The yaw is
always the autopilot's (the total station measures no attitude).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from drivers.autopilot.client import AutopilotLink
from drivers.autopilot.frames import ned_to_enu, ned_to_enu_vector, rpy_frd_ned_to_flu_enu
from drivers.leica.client import TotalStationClient

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Estimate:
    position_e: Vec3
    velocity_e: Vec3
    rpy_rad: Vec3
    """Roll, pitch (ENU/FLU) and yaw (CCW from East)."""
    source: str
    """"total_station" or "autopilot"."""
    fix_age_s: float
    """Age of the last good total-station fix (inf: none yet)."""
    attitude_age_s: float


def fix_age_s(station: TotalStationClient, now_ns: int | None = None) -> float:
    fix = station.latest_fix
    if fix is None or fix.quality == "lost":
        return math.inf
    now = time.monotonic_ns() if now_ns is None else now_ns
    return (now - fix.t_rx_mono_ns) * 1e-9


def estimate(
    autopilot: AutopilotLink,
    station: TotalStationClient,
    home_e: Vec3,
    fresh_fix_s: float = 0.5,
) -> Estimate | None:
    """None until the autopilot has sent a position."""
    now = time.monotonic_ns()
    pv = autopilot.position
    att = autopilot.attitude
    if pv is None:
        return None
    rpy: Vec3 = (0.0, 0.0, 0.0)
    att_age = math.inf
    if att is not None:
        rpy = rpy_frd_ned_to_flu_enu((att.roll_rad, att.pitch_rad, att.yaw_rad))
        att_age = (now - att.t_mono_ns) * 1e-9
    vel = ned_to_enu_vector((pv.north_m_s, pv.east_m_s, pv.down_m_s))
    age = fix_age_s(station, now)
    fix = station.latest_fix
    if fix is not None and age <= fresh_fix_s:
        return Estimate(fix.position_e, vel, rpy, "total_station", age, att_age)
    p = ned_to_enu((pv.north_m, pv.east_m, pv.down_m), home_e)
    return Estimate((p[0], p[1], p[2]), vel, rpy, "autopilot", age, att_age)
