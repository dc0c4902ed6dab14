"""The emulated PX4's commander and navigator: modes, land detector, failsafes, setpoints.

A base of :class:`~drivers.autopilot.emulator.core.Px4Emulator`, which adds the wire.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from drivers.autopilot.emulator.geofence import fence_violation
from drivers.autopilot.emulator.mission import MissionItem
from drivers.autopilot.emulator.model import (
    LANDED_STATE_IN_AIR,
    LANDED_STATE_LANDING,
    LANDED_STATE_ON_GROUND,
    LANDED_STATE_TAKEOFF,
    Airframe,
    AutoMode,
    Guidance,
    Kinematics,
    MainMode,
    Px4Faults,
    SetpointReceipt,
    custom_mode,
)
from drivers.autopilot.frames import Vec3

log = logging.getLogger(__name__)


class FlightModel:
    """PX4's commander and navigator state, advanced by :meth:`step_flight`."""

    mav: Any

    def __init__(
        self,
        airframe: Airframe,
        guidance: Guidance,
        params: dict[str, float],
        home_geodetic: tuple[float, float, float],
        clock: Callable[[], float],
    ) -> None:
        self.airframe = airframe
        self.guidance = guidance
        self.params = params
        self.home_geodetic = home_geodetic
        self.clock = clock
        self.faults = Px4Faults()
        self.statustexts: deque[str] = deque(maxlen=64)
        # commander / navigator state
        self.armed = False
        self.main_mode = MainMode.AUTO
        self.sub_mode = AutoMode.LOITER
        self.landed = True
        self.battery_fraction = 1.0
        self._battery_t = clock()
        self._hold_ned: Vec3 = (0.0, 0.0, 0.0)
        self._hold_yaw = math.nan
        self._takeoff_target_d = 0.0
        self._rtl_phase = "climb"
        self._last_setpoint: SetpointReceipt | None = None
        self._offboard_lost_at: float | None = None
        self._on_support_since: float | None = None
        self._landed_since: float | None = clock()
        self._armed_at = 0.0
        self._has_flown = False
        self._last_gcs_heartbeat: float | None = None
        self._dl_lost = False
        self._pilot_took_over = False
        self._low_battery_warned = False
        self._fence_violated = False

    def send(self, msg: Any, *, heartbeat: bool = False) -> None:
        raise NotImplementedError  # the wire is the subclass's

    def step_flight(self, now: float) -> None:
        """Advance the commander and the navigator by one tick."""
        k = self.airframe.kinematics()
        self._fault_transitions()
        self._land_detector(k, now)
        self._failsafes(k, now)
        self._geofence(k)
        self._navigate(k, now)
        self._drain_battery(now)

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def _health_ok(self) -> bool:
        return not self.faults.health_failure

    def _arm(self) -> None:
        self.armed = True
        self._armed_at = self.clock()
        self._has_flown = False
        self._statustext(6, "Armed by external command")
        self._capture_hold()

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._statustext(6, f"Disarmed ({why})")
        if self.main_mode == MainMode.AUTO and self.sub_mode in (
            AutoMode.LAND,
            AutoMode.RTL,
            AutoMode.TAKEOFF,
        ):
            self._set_mode(MainMode.AUTO, AutoMode.LOITER)

    def _enter_rtl(self) -> None:
        if self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.RTL:
            return
        self._rtl_phase = "climb"
        self._capture_hold()
        self._set_mode(MainMode.AUTO, AutoMode.RTL)

    def _offboard_signal_ok(self) -> bool:
        sp = self._last_setpoint
        return sp is not None and time.monotonic_ns() - sp.t_mono_ns < 0.5e9

    def _set_mode(self, main: MainMode, sub: AutoMode = AutoMode.NONE) -> None:
        if (main, sub) != (self.main_mode, self.sub_mode):
            log.info(
                "emulator: mode %s.%s → %s.%s",
                self.main_mode.name,
                self.sub_mode.name,
                main.name,
                sub.name,
            )
        self.main_mode, self.sub_mode = main, sub

    def _capture_hold(self) -> None:
        k = self.airframe.kinematics()
        self._hold_ned = k.position_ned
        self._hold_yaw = k.rpy_rad[2]

    def _fault_transitions(self) -> None:
        if self.faults.pilot_takeover and not self._pilot_took_over:
            self._pilot_took_over = True
            self._capture_hold()
            self._set_mode(MainMode.POSCTL)
            self._statustext(4, "Pilot took over: Position mode")
        elif not self.faults.pilot_takeover and self._pilot_took_over:
            self._pilot_took_over = False

    def _land_detector(self, k: Kinematics, now: float) -> None:
        if k.on_support:
            if self._on_support_since is None:
                self._on_support_since = now
        else:
            self._on_support_since = None
        was_landed = self.landed
        if self.landed:
            if not k.on_support:
                self.landed = False
                self._landed_since = None
        elif self._on_support_since is not None and now - self._on_support_since > 0.3:
            self.landed = True
            self._landed_since = now
        if self.landed and not was_landed:
            self._statustext(6, "Landing detected")
            if self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.RTL:
                self._rtl_phase = "landed"
        if not self.landed and self.armed:
            self._has_flown = True
        if self.armed and self.landed and self._landed_since is not None and not self.guidance.lift:
            if self._has_flown:
                if now - self._landed_since > self.params["COM_DISARM_LAND"]:
                    self._disarm("auto disarm on land")
            elif now - self._armed_at > self.params["COM_DISARM_PRFLT"]:
                self._disarm("auto preflight disarming")

    def _failsafes(self, k: Kinematics, now: float) -> None:
        if self.main_mode == MainMode.OFFBOARD:
            sp = self._last_setpoint
            age_s = math.inf if sp is None else (time.monotonic_ns() - sp.t_mono_ns) * 1e-9
            if age_s > self.params["COM_OF_LOSS_T"]:
                self._statustext(4, "Failsafe: no offboard, hold")
                self._offboard_lost_at = now
                self._capture_hold()
                self._set_mode(MainMode.AUTO, AutoMode.LOITER)
        elif (
            self._offboard_lost_at is not None
            and self.main_mode == MainMode.AUTO
            and self.sub_mode == AutoMode.LOITER
            and now - self._offboard_lost_at > self.params["COM_FAIL_ACT_T"]
        ):
            self._offboard_lost_at = None
            if self.armed and not self.landed:
                self._offboard_loss_action(int(self.params["COM_OBL_RC_ACT"]))
        elif not (self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.LOITER):
            self._offboard_lost_at = None
        heard = self._last_gcs_heartbeat
        if heard is not None and not self._dl_lost and now - heard > self.params["COM_DL_LOSS_T"]:
            self._dl_lost = True
            action = int(self.params["NAV_DLL_ACT"])
            self._statustext(4, "Failsafe: data link lost")
            if self.armed and not self.landed and not self._pilot_took_over and action:
                if action == 1:
                    self._capture_hold()
                    self._set_mode(MainMode.AUTO, AutoMode.LOITER)
                elif action == 2:
                    self._enter_rtl()
                else:
                    self._capture_hold()
                    self._set_mode(MainMode.AUTO, AutoMode.LAND)
        fraction = self.battery_reading()
        if (
            self.armed
            and not self.landed
            and fraction < self.params["BAT_CRIT_THR"]
            and not (
                self.main_mode == MainMode.AUTO and self.sub_mode in (AutoMode.RTL, AutoMode.LAND)
            )
            and not self._pilot_took_over
        ):
            self._statustext(2, "Failsafe: critical battery, return")
            self._enter_rtl()
        if fraction < self.params["BAT_LOW_THR"] and not self._low_battery_warned:
            self._low_battery_warned = True
            self._statustext(4, "Low battery level! Return advised")
        elif fraction >= self.params["BAT_LOW_THR"]:
            self._low_battery_warned = False

    def fence_items(self) -> list[MissionItem]:
        """The geofence as uploaded (the subclass holds the mission store)."""
        return []

    def _geofence(self, k: Kinematics) -> None:
        """PX4's geofence: on entering a violation, armed and flying, GF_ACTION."""
        items = self.fence_items()
        max_hor, max_ver = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        action = int(self.params["GF_ACTION"])
        if not action or not (items or max_hor > 0 or max_ver > 0):
            self._fence_violated = False
            return
        why = fence_violation(items, k.position_ned, self.home_geodetic, max_hor, max_ver)
        if why is None or not self.armed or self.landed:
            self._fence_violated = why is not None and self._fence_violated
            return
        if self._fence_violated:
            return  # acted on entering the violation; the pilot or the GCS decides now
        self._fence_violated = True
        self._statustext(2, f"Geofence violated: {why}")
        if action == 1 or self._pilot_took_over:
            return
        self._capture_hold()
        if action == 2:
            self._set_mode(MainMode.AUTO, AutoMode.LOITER)
        elif action == 3:
            self._enter_rtl()
        else:  # 5 land; 4 (terminate) is not modelled: land
            self._set_mode(MainMode.AUTO, AutoMode.LAND)

    def _offboard_loss_action(self, action: int) -> None:
        """COM_OBL_RC_ACT after the COM_FAIL_ACT_T hold (PX4's failsafe framework)."""
        self._capture_hold()
        if action == 3:
            self._statustext(4, "Failsafe: no offboard, return")
            self._enter_rtl()
        elif action == 4:
            self._statustext(4, "Failsafe: no offboard, land")
            self._set_mode(MainMode.AUTO, AutoMode.LAND)
        elif action in (0, 1, 2):
            # Position / Altitude / Manual: the sticks are centred, so each holds here.
            main = {0: MainMode.POSCTL, 1: MainMode.ALTCTL, 2: MainMode.STABILIZED}[action]
            self._statustext(4, f"Failsafe: no offboard, {main.name.lower()}")
            self._set_mode(main)
        else:  # 5 hold (6 terminate and 7 disarm in the air are not modelled: hold)
            self._statustext(4, "Failsafe: no offboard, hold")

    def _navigate(self, k: Kinematics, now: float) -> None:
        g = self.guidance
        g.armed = self.armed
        if not self.armed:
            g.lift = False
            g.position_ned, g.velocity_ned, g.yaw_rad = k.position_ned, (0.0, 0.0, 0.0), math.nan
            return
        pos: Vec3 = self._hold_ned
        vel: Vec3 = (0.0, 0.0, 0.0)
        yaw = self._hold_yaw
        nan = math.nan
        if self.main_mode == MainMode.OFFBOARD and self._last_setpoint is not None:
            sp = self._last_setpoint
            pos, vel = sp.position_ned, sp.velocity_ned
            yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else self._hold_yaw
        elif self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.TAKEOFF:
            if abs(k.position_ned[2] - self._takeoff_target_d) < 0.15:
                self._statustext(6, "Takeoff complete, hold")
                self._set_mode(MainMode.AUTO, AutoMode.LOITER)
        elif self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.LAND:
            pos = (self._hold_ned[0], self._hold_ned[1], nan)
            vel = (0.0, 0.0, self.params["MPC_LAND_SPEED"])
        elif self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.RTL:
            pos, vel = self._rtl_setpoint(k)
        climb_request = (math.isfinite(pos[2]) and pos[2] < k.position_ned[2] - 0.3) or (
            not math.isfinite(pos[2]) and vel[2] < -0.1
        )
        if self.landed:
            g.lift = climb_request
        else:
            g.lift = True
        if self.landed and not g.lift:
            # Resting: the rolling base may move us; hold wherever we are when we lift again.
            self._hold_ned = (k.position_ned[0], k.position_ned[1], self._hold_ned[2])
        g.position_ned, g.velocity_ned, g.yaw_rad = pos, vel, yaw

    def _rtl_setpoint(self, k: Kinematics) -> tuple[Vec3, Vec3]:
        alt_d = -self.params["RTL_RETURN_ALT"]
        n, e, d = k.position_ned
        if self._rtl_phase == "climb":
            if d > alt_d + 0.2:
                return (self._hold_ned[0], self._hold_ned[1], min(alt_d, self._hold_ned[2])), (
                    0.0,
                    0.0,
                    0.0,
                )
            self._rtl_phase = "return"
            self._hold_ned = (n, e, d)
        if self._rtl_phase == "return":
            if math.hypot(n, e) > 0.3:
                return (0.0, 0.0, self._hold_ned[2]), (0.0, 0.0, 0.0)
            self._rtl_phase = "descend"
        return (0.0, 0.0, math.nan), (0.0, 0.0, self.params["MPC_LAND_SPEED"])

    def _drain_battery(self, now: float) -> None:
        dt = now - self._battery_t
        self._battery_t = now
        if self.armed and not self.landed:
            self.battery_fraction -= dt / 1800.0  # ~30 min hover (§II-C)
        elif self.armed:
            self.battery_fraction -= dt / 20000.0
        self.battery_fraction = max(0.0, self.battery_fraction)

    def battery_reading(self) -> float:
        if self.faults.low_battery:
            return min(self.battery_fraction, 0.10)
        return self.battery_fraction

    def heartbeat_custom_mode(self) -> int:
        return custom_mode(self.main_mode, self.sub_mode)

    def landed_state(self) -> int:
        if self.landed:
            return LANDED_STATE_ON_GROUND
        if self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.TAKEOFF:
            return LANDED_STATE_TAKEOFF
        if self.main_mode == MainMode.AUTO and (
            self.sub_mode == AutoMode.LAND
            or (self.sub_mode == AutoMode.RTL and self._rtl_phase == "descend")
        ):
            return LANDED_STATE_LANDING
        return LANDED_STATE_IN_AIR
