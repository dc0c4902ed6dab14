"""The emulated PX4's commander and navigator, and its message dispatch (see the package doc)."""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator.flight import FlightModel
from drivers.autopilot.emulator.link import GCS, MAIN, LinkEnd, serve_udp
from drivers.autopilot.emulator.mission import FENCE, MissionItem, MissionServer
from drivers.autopilot.emulator.model import (
    ARM_FORCE_MAGIC,
    COMPONENT_ID,
    DEFAULT_INTERVALS_S,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    POSITION_IGNORE,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_UNSUPPORTED,
    SYSTEM_ID,
    VELOCITY_IGNORE,
    YAW_IGNORE,
    Airframe,
    AutoMode,
    EmulatorStats,
    Guidance,
    MainMode,
    SetpointReceipt,
)
from drivers.autopilot.emulator.params import ParamServer, initial_params
from drivers.autopilot.emulator.telemetry import Telemetry
from drivers.autopilot.frames import Vec3

log = logging.getLogger(__name__)


class Px4Emulator(FlightModel):
    """The PX4 side of the link. Sans-IO core (:meth:`feed`, :meth:`tick`) plus :meth:`run`.

    ``target`` is where MAVSDK listens (``udpin://host:port`` on its side).
    """

    def __init__(
        self,
        target: tuple[str, int],
        airframe: Airframe,
        guidance: Guidance,
        home_geodetic: tuple[float, float, float] = (37.4109, -6.0017, 10.0),
        heartbeat_hz: float = 1.0,
        params: dict[str, float] | None = None,
        clock: Callable[[], float] = time.monotonic,
        gcs_target: tuple[str, int] | None = None,
    ) -> None:
        super().__init__(airframe, guidance, initial_params(params), home_geodetic, clock)
        self.target = target
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.stats = EmulatorStats()
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.gcs_target = gcs_target
        self._t_boot = clock()
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self.setpoint_log: deque[SetpointReceipt] = deque(maxlen=4096)
        self.external_positions: deque[tuple[int, Vec3]] = deque(maxlen=1024)
        """(t_mono_ns, NED position) of every mocap/vision fix received."""
        self.on_setpoint: Callable[[SetpointReceipt], None] | None = None
        self.telemetry = Telemetry(self)
        self.links: dict[str, LinkEnd] = {MAIN: self._link_end(MAIN)}
        """The daemon's link (``main``) and, with ``gcs_target``, a ground station's (``gcs``)."""
        if gcs_target is not None:
            gcs = self.links[GCS] = self._link_end(GCS)
            gcs.mission.lists = self.mission.lists  # one store, as PX4's dataman
            gcs.mission.crc32 = self.mission.crc32

    def _link_end(self, name: str) -> LinkEnd:
        mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        mav.robust_parsing = True

        def reply(msg: Any) -> None:
            self.send_to(name, msg)

        return LinkEnd(
            name,
            mav,
            ParamServer(self.params, reply, self.mav),
            MissionServer(self.mav, reply, self._statustext, self.clock),
        )

    def fence_items(self) -> list[MissionItem]:
        return self.mission.lists[FENCE]

    @property
    def param_server(self) -> ParamServer:
        return self.links[MAIN].params

    @property
    def mission(self) -> MissionServer:
        return self.links[MAIN].mission

    @property
    def local_port(self) -> int | None:
        """The UDP port the emulator sends from, once :meth:`run` has opened it."""
        return self.links[MAIN].local_port

    # ---- wire ---------------------------------------------------------------------------

    def attach(self, write: Callable[[bytes], None] | None, link: str = MAIN) -> None:
        self.links[link].write = write

    def send(self, msg: Any, *, heartbeat: bool = False) -> None:
        """To every link: streams, HEARTBEAT, STATUSTEXT."""
        for name in self.links:
            self.send_to(name, msg, heartbeat=heartbeat)

    def send_to(self, link: str, msg: Any, *, heartbeat: bool = False) -> None:
        """To one link: the answer to a request that came in on it."""
        end = self.links[link]
        if end.write is None:
            return
        if link == MAIN and (  # the fault switches model the daemon's link only
            self.faults.link_loss or (heartbeat and self.faults.heartbeat_loss)
        ):
            return
        end.write(msg.pack(end.mav))
        end.tx_messages += 1
        self.stats.tx_messages += 1

    def time_boot_ms(self) -> int:
        return int((self.clock() - self._t_boot) * 1000) & 0xFFFFFFFF

    def feed(self, data: bytes, link: str = MAIN) -> None:
        """Bytes from one datagram a client sent on ``link``."""
        if link == MAIN and self.faults.link_loss:
            return
        try:
            msgs = self.links[link].mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.stats.rx_garbage_bytes += len(data)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.rx_garbage_bytes += len(msg.get_msgbuf())
                continue
            self.stats.rx_messages += 1
            try:
                self._handle(msg, link)
            except (ValueError, TypeError, KeyError, OverflowError) as exc:  # a bad field
                log.warning("emulator: bad %s: %s", msg.get_type(), exc)

    def _handle(self, msg: Any, link: str = MAIN) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._last_gcs_heartbeat = self.clock()
            if self._dl_lost:
                self._dl_lost = False
                self._statustext(6, "Data link regained")
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, SYSTEM_ID) and msg.target_component in (0, COMPONENT_ID):
                self._command(msg, link)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system == SYSTEM_ID and msg.target_component in (0, COMPONENT_ID):
                self._setpoint(msg)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET", "PARAM_REQUEST_LIST"):
            self.links[link].params.handle(msg)
        elif kind.startswith("MISSION_"):
            self.links[link].mission.handle(msg)
        elif kind == "ATT_POS_MOCAP" or kind in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
            self._external_position((msg.x, msg.y, msg.z))
        elif kind == "TIMESYNC":
            self._timesync(msg, link)
        else:
            self.stats.count_unhandled(kind)

    def _timesync(self, msg: Any, link: str) -> None:
        """PX4's MavlinkTimesync: a request (tc1 == 0) gets our time in tc1, its ts1 back."""
        if msg.tc1 == 0:
            now_ns = int((self.clock() - self._t_boot) * 1e9)
            self.send_to(link, self.mav.timesync_encode(now_ns, msg.ts1))

    def _ack(self, msg: Any, result: int, link: str) -> None:
        self.send_to(
            link,
            self.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    # ---- commands -----------------------------------------------------------------------

    def _command(self, msg: Any, link: str) -> None:
        cmd = int(msg.command)
        self._fault_transitions()  # a switch flipped since the last tick applies now
        self.stats.commands[cmd] = self.stats.commands.get(cmd, 0) + 1
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [float(msg.x), float(msg.y), msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        handler = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
        }.get(cmd)
        try:
            result = RESULT_UNSUPPORTED if handler is None else handler(p)
        except (ValueError, OverflowError):  # ±inf or NaN where a number is needed
            self.stats.bad_command_params += 1
            result = RESULT_DENIED
        self._ack(msg, result, link)

    def _cmd_arm(self, p: list[float]) -> int:
        force = p[1] == ARM_FORCE_MAGIC
        if p[0] >= 0.5:
            if self.armed:
                return RESULT_ACCEPTED
            if not force and not self._health_ok():
                self._statustext(3, "Arming denied: preflight checks failed")
                return RESULT_DENIED
            if not force and not self.landed:
                return RESULT_DENIED
            self._arm()
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not force and not self.landed:
            self._statustext(3, "Disarming denied: not landed")
            return RESULT_DENIED
        self._disarm("commanded")
        return RESULT_ACCEPTED

    def _cmd_takeoff(self, p: list[float]) -> int:
        if not self.armed:
            self._statustext(3, "Takeoff denied: disarmed")
            return RESULT_DENIED
        if self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.TAKEOFF:
            return RESULT_ACCEPTED  # a resend
        if self._pilot_took_over:
            return RESULT_DENIED
        k = self.airframe.kinematics()
        if math.isfinite(p[6]):
            # PX4's navigator (takeoff.cpp): at least MIS_TAKEOFF_ALT above where we are.
            minimum_d = k.position_ned[2] - self.params["MIS_TAKEOFF_ALT"]
            target_d = -(p[6] - self.home_geodetic[2])
            if target_d > minimum_d + 0.1:  # PX4 does not complain about less than 10 cm
                self._statustext(
                    2, f"Using minimum takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.2f} m"
                )
            self._takeoff_target_d = min(target_d, minimum_d)
        else:
            # No altitude given (MAVSDK's takeoff), as PX4's navigator (takeoff.cpp): landed,
            # MIS_TAKEOFF_ALT above where the vehicle stands (an array top too); in the
            # air, MIS_TAKEOFF_ALT above home.
            altitude = self.params["MIS_TAKEOFF_ALT"]
            base_d = k.position_ned[2] if k.on_support else 0.0
            self._takeoff_target_d = base_d - altitude
        self._hold_ned = (k.position_ned[0], k.position_ned[1], self._takeoff_target_d)
        self._hold_yaw = k.rpy_rad[2]
        self._set_mode(MainMode.AUTO, AutoMode.TAKEOFF)
        return RESULT_ACCEPTED

    def _cmd_land(self, p: list[float]) -> int:
        if not self.armed:
            return RESULT_DENIED
        if not (self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.LAND):
            if self._pilot_took_over:
                return RESULT_DENIED
            self._capture_hold()
            self._set_mode(MainMode.AUTO, AutoMode.LAND)
        return RESULT_ACCEPTED

    def _cmd_rtl(self, p: list[float]) -> int:
        if not self.armed:
            return RESULT_DENIED
        if self._pilot_took_over:
            return RESULT_DENIED
        self._enter_rtl()
        return RESULT_ACCEPTED

    def _cmd_set_mode(self, p: list[float]) -> int:
        if not int(p[0]) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return RESULT_UNSUPPORTED
        try:
            main = MainMode(int(p[1]))
            sub = AutoMode(int(p[2]) if math.isfinite(p[2]) else 0)
        except ValueError:
            return RESULT_DENIED
        if (main, sub) == (self.main_mode, self.sub_mode):
            return RESULT_ACCEPTED  # idempotent for resends
        if self._pilot_took_over:
            self._statustext(4, "Mode change denied: pilot in control")
            return RESULT_DENIED
        if main == MainMode.OFFBOARD:
            if self.faults.offboard_rejection or not self._offboard_signal_ok():
                self._statustext(3, "Switching to Offboard is currently not available")
                return RESULT_DENIED
            self._offboard_lost_at = None
        elif main == MainMode.AUTO:
            if sub == AutoMode.RTL:
                if not self.armed:
                    return RESULT_DENIED
                self._enter_rtl()
                return RESULT_ACCEPTED
            if sub == AutoMode.TAKEOFF:
                return self._cmd_takeoff([math.nan] * 7)
            if sub == AutoMode.LAND:
                return self._cmd_land([math.nan] * 7)
            if sub not in (AutoMode.LOITER, AutoMode.MISSION):
                return RESULT_DENIED
            self._capture_hold()
        elif main in (MainMode.POSCTL, MainMode.ALTCTL, MainMode.STABILIZED, MainMode.MANUAL):
            self._capture_hold()
        else:
            return RESULT_DENIED
        self._set_mode(main, sub)
        return RESULT_ACCEPTED

    def _cmd_message_interval(self, p: list[float]) -> int:
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return RESULT_DENIED
        if msg_id not in DEFAULT_INTERVALS_S:
            return RESULT_UNSUPPORTED
        if interval_us < 0:
            self.intervals_s[msg_id] = math.inf
        elif interval_us == 0:
            self.intervals_s[msg_id] = DEFAULT_INTERVALS_S[msg_id]
        else:
            self.intervals_s[msg_id] = max(interval_us * 1e-6, 0.005)
        self.telemetry.restart_stream(msg_id, self.clock())
        return RESULT_ACCEPTED

    def _cmd_request_message(self, p: list[float]) -> int:
        msg_id = int(p[0])
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.telemetry.send_autopilot_version()
            return RESULT_ACCEPTED
        if msg_id in DEFAULT_INTERVALS_S:
            self.telemetry.emit(msg_id)
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def _cmd_capabilities(self, p: list[float]) -> int:
        self.telemetry.send_autopilot_version()
        return RESULT_ACCEPTED

    # ---- setpoints and external position ------------------------------------------------

    def _setpoint(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        if msg.coordinate_frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            return
        position: Vec3 = (msg.x, msg.y, msg.z) if not mask & POSITION_IGNORE else (math.nan,) * 3
        velocity: Vec3 = (msg.vx, msg.vy, msg.vz) if not mask & VELOCITY_IGNORE else (0.0,) * 3
        if msg.coordinate_frame == MAV_FRAME_BODY_NED:
            yaw = self.airframe.kinematics().rpy_rad[2]
            c, s = math.cos(yaw), math.sin(yaw)
            velocity = (
                c * velocity[0] - s * velocity[1],
                s * velocity[0] + c * velocity[1],
                velocity[2],
            )
            position = (math.nan,) * 3
        receipt = SetpointReceipt(
            time.monotonic_ns(),
            int(msg.coordinate_frame),
            mask,
            position,
            velocity,
            msg.yaw if not mask & YAW_IGNORE else math.nan,
        )
        self._last_setpoint = receipt
        self.setpoint_log.append(receipt)
        self.stats.setpoints += 1
        if self.on_setpoint is not None:
            self.on_setpoint(receipt)

    def _external_position(self, p_ned: Vec3) -> None:
        self.stats.external_positions += 1
        self.external_positions.append(
            (time.monotonic_ns(), (float(p_ned[0]), float(p_ned[1]), float(p_ned[2])))
        )

    def tick(self) -> None:
        """Advance the commander and the navigator, then emit what is due."""
        now = self.clock()
        self.step_flight(now)
        for end in self.links.values():
            end.mission.tick(now)
        self.telemetry.emit_due(now)

    # ---- I/O ----------------------------------------------------------------------------

    async def run(self, tick_hz: float = 100.0) -> None:
        """Open the UDP endpoint and serve until cancelled."""
        await serve_udp(self, tick_hz)
