"""The flight phases: take-off, fly, land (PX4 through the autopilot link).

- take-off — PX4 AUTO.TAKEOFF to the segment's height (relative to home);
- fly — offboard position setpoints from a carrot moving along the plan's
  waypoints at the cruise speed (``PolylineFollower``), heading as planned;
- land — PX4 AUTO.LAND, done when the land detector says ON_GROUND.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Mapping

from drivers.autopilot.client import CommandRejected
from drivers.autopilot.frames import enu_to_ned, yaw_enu_to_ned
from pipebotd.config.scenario import PipeArray
from pipebotd.devices import Devices
from pipebotd.frames import point_e_to_p
from pipebotd.log import get_logger
from pipebotd.mission import task_manager as tm
from pipebotd.mission.errors import OffboardRefused, PhaseError
from pipebotd.mission.executors import EstimateFn, require_estimate
from pipebotd.mission.path import PolylineFollower

log = get_logger("pipebotd.mission")

Vec3 = tuple[float, float, float]

FLY_RATE_HZ = 20.0
FLY_REJOIN_M = 0.25
"""A fly phase starting further than this from its segment's start flies to it first."""
ARRIVAL_TOLERANCE_M = 0.08
"""A fly phase ends this close to its last waypoint (and slower than 0.2 m/s)."""
MIN_TAKEOFF_CLIMB_M = 0.3
"""The least a take-off climbs, as the planner's take-off points (at least 0.3 m up)."""


class FlightExecutor:
    def __init__(
        self,
        devices: Devices,
        arrays: Mapping[str, PipeArray],
        home_e: Vec3,
        cruise_speed_m_s: float,
        estimate: EstimateFn,
        airborne: Callable[[], bool],
    ) -> None:
        self.dev = devices
        self.arrays = arrays
        self.home_e = home_e
        self.cruise_speed_m_s = cruise_speed_m_s
        self.estimate = estimate
        self.airborne = airborne

    def _yaw_ned(self, phase: tm.Phase) -> float:
        yaw_deg = phase.segment.yaw_deg
        if yaw_deg is None:
            est = self.estimate()
            return yaw_enu_to_ned(est.rpy_rad[2] if est else 0.0)
        return yaw_enu_to_ned(math.radians(yaw_deg))

    async def takeoff(self, phase: tm.Phase) -> None:
        ap = self.dev.autopilot
        if ap.armed and self.airborne():
            # The take-off went on while the mission was suspended (a link lost mid-climb):
            # never command another in the air; let a climb under way finish.
            log.info("take-off: already in the air", phase=phase.index, mode=ap.flight_mode)
            if ap.flight_mode == "TAKEOFF":
                await ap.wait_takeoff_complete(phase.timeout_s)
            return
        est = require_estimate(self.estimate)
        wps = phase.segment.waypoints_e
        target_z = wps[-1][2] if wps and not phase.return_home else est.position_e[2] + 0.75
        if phase.return_home and wps:
            target_z = max(target_z, wps[-1][2])
        # PX4 climbs MIS_TAKEOFF_ALT above where it stands when landed (an array top, too).
        altitude = max(target_z - est.position_e[2], MIN_TAKEOFF_CLIMB_M)
        await self.dev.autopilot.takeoff(altitude, timeout_s=phase.timeout_s)

    async def fly(self, phase: tm.Phase) -> None:
        ap = self.dev.autopilot
        est = require_estimate(self.estimate)
        wps = phase.segment.waypoints_e
        pts = [est.position_e, *wps[1:]]
        if phase.return_home and wps:
            # Straight up to the return height first, then level (PX4's RTL shape): a
            # diagonal from an array's take-off point towards home can clip the array.
            x, y, z = est.position_e
            pts = [est.position_e, (x, y, max(z, wps[0][2])), *wps]
        elif len(pts) < 2 or math.dist(est.position_e, wps[0]) > FLY_REJOIN_M:
            # Away from the segment's start (a take-off held low by a failsafe, say): go
            # there first rather than cut the corner below the planned path.
            pts = [est.position_e, *wps]
        follower = PolylineFollower(pts, self.cruise_speed_m_s)
        yaw = self._yaw_ned(phase)
        ap.set_position_setpoint_ned(*enu_to_ned(est.position_e, self.home_e), yaw)
        try:
            await ap.start_offboard()
        except CommandRejected as exc:
            raise OffboardRefused(f"offboard refused: {exc}") from exc
        period = 1.0 / FLY_RATE_HZ
        t0 = time.monotonic()
        end = follower.end
        lost_since: float | None = None
        while True:
            t = time.monotonic() - t0
            carrot = follower.at_time(t)
            ap.set_position_setpoint_ned(*enu_to_ned(carrot, self.home_e), yaw)
            now = self.estimate()
            if t >= follower.duration_s and now is not None:
                d = math.dist(now.position_e, end)
                speed = math.hypot(*now.velocity_e)
                if d < ARRIVAL_TOLERANCE_M and speed < 0.2:
                    return
            if ap.offboard_engaged or t < 0.5:
                lost_since = None
            elif ap.link_ok and not ap.pilot_in_control:
                # Out of offboard with the link up and no pilot: give the monitor a moment to
                # name a cause (link, pilot, watchdog) before failing the phase.
                lost_since = lost_since if lost_since is not None else time.monotonic()
                if time.monotonic() - lost_since > 1.0:
                    raise PhaseError(f"offboard left during the flight (mode {ap.flight_mode})")
            await asyncio.sleep(period)

    async def land(self, phase: tm.Phase) -> None:
        await self.dev.autopilot.land(timeout_s=phase.timeout_s)
        est = require_estimate(self.estimate)
        if phase.array is not None:
            arr = self.arrays[phase.array]
            p = point_e_to_p(est.position_e, arr.origin_e, math.radians(arr.yaw_deg))
            inside = -0.05 <= p[0] <= arr.length_m + 0.05
            if not inside or abs(p[1]) > arr.half_width_m():
                raise PhaseError(f"landed off {phase.array} (x_P {p[0]:.2f}, y_P {p[1]:.2f} m)")
            tel = self.dev.base.telemetry
            if tel is not None and tel.airborne:
                raise PhaseError(f"the rolling base does not sense {phase.array} under it")
