"""A PX4 autopilot as the real MAVSDK sees it: MAVLink 2 over UDP, sysid 1 / compid 1.

The wire contract (measured against mavsdk 4.1.0) is PX4's: HEARTBEAT with the
hexarotor type and PX4's custom_mode encoding, SYS_STATUS with PREARM_CHECK in
the health bits when armable, EXTENDED_SYS_STATE, the position/attitude/battery
streams at rates MAVSDK may change with SET_MESSAGE_INTERVAL, parameters, and a
COMMAND_ACK addressed to the requester for every COMMAND_LONG/COMMAND_INT.
Handlers are idempotent because MAVSDK resends a command four times when no
ACK arrives.

Behind the wire sits a small model of PX4's commander and navigator: arming
gated on health, AUTO.TAKEOFF → AUTO.LOITER, AUTO.LAND → land detector →
auto-disarm, AUTO.RTL, offboard entry gated on fresh setpoints and the
offboard-loss failsafe (hold, then land), the data-link-loss failsafe, battery
drain. The emulator does not fly anything: it publishes a :class:`Guidance`
(armed, may-lift, position/velocity/yaw setpoint in local NED) that the
physics (``pipebotd.hil.multirotor``) tracks, and reads the body back through
the :class:`Airframe` protocol.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.frames import Vec3, ned_to_geodetic, quaternion_from_rpy

log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = 1
"""MAVSDK's first_autopilot() only finds an autopilot on component 1."""

MAV_TYPE_HEXAROTOR = 13
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

SENSOR_GYRO = 0x1
SENSOR_ACCEL = 0x2
SENSOR_MAG = 0x4
SENSOR_ABS_PRESSURE = 0x8
SENSOR_GPS = 0x20
SENSOR_PREARM_CHECK = 0x10000000
SENSORS_PRESENT = SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_ABS_PRESSURE | SENSOR_GPS

LANDED_STATE_IN_AIR: int = mavlink.MAV_LANDED_STATE_IN_AIR
LANDED_STATE_LANDING: int = mavlink.MAV_LANDED_STATE_LANDING
LANDED_STATE_ON_GROUND: int = mavlink.MAV_LANDED_STATE_ON_GROUND
LANDED_STATE_TAKEOFF: int = mavlink.MAV_LANDED_STATE_TAKEOFF
RESULT_ACCEPTED: int = mavlink.MAV_RESULT_ACCEPTED
RESULT_DENIED: int = mavlink.MAV_RESULT_DENIED
RESULT_UNSUPPORTED: int = mavlink.MAV_RESULT_UNSUPPORTED

ARM_FORCE_MAGIC = 21196
POSITION_IGNORE = 0x7
VELOCITY_IGNORE = 0x38
YAW_IGNORE = 0x400
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8


class MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoMode(IntEnum):
    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def custom_mode(main: MainMode, sub: AutoMode = AutoMode.NONE) -> int:
    """PX4's custom_mode: main mode in byte 2, sub mode in byte 3."""
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(value: int) -> tuple[MainMode, AutoMode]:
    return MainMode((value >> 16) & 0xFF), AutoMode((value >> 24) & 0xFF)


@dataclass(frozen=True)
class Kinematics:
    """The body as PX4's estimator would report it: local NED, body FRD."""

    position_ned: Vec3
    velocity_ned: Vec3
    rpy_rad: Vec3
    rates_rad_s: Vec3
    on_support: bool
    """Resting on the ground or on a pipe array (what PX4's land detector concludes)."""


class Airframe(Protocol):
    """What the emulator reads from the physics."""

    def kinematics(self) -> Kinematics: ...


@dataclass
class Guidance:
    """What PX4's position controller is asked to track; read by the physics each step.

    A NaN position component means "track the velocity component instead".
    """

    armed: bool = False
    lift: bool = False
    """False while landed and not asked to climb: the rotors idle, the body rests."""
    position_ned: Vec3 = (math.nan, math.nan, math.nan)
    velocity_ned: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = math.nan
    """NED yaw (clockwise from North); NaN holds the current heading."""


@dataclass
class Px4Faults:
    """Switches the HIL control socket flips; all off by default."""

    pilot_takeover: bool = False
    """The safety pilot flips the mode switch: POSCTL now, GCS mode changes refused."""
    heartbeat_loss: bool = False
    """No HEARTBEAT goes out (MAVSDK declares the link lost after 3 s); the rest flows."""
    link_loss: bool = False
    """Nothing in, nothing out: the radio is gone."""
    offboard_rejection: bool = False
    """DO_SET_MODE to OFFBOARD is denied."""
    low_battery: bool = False
    """The battery reads below BAT_LOW_THR."""
    health_failure: bool = False
    """Gyro/accel unhealthy and PREARM_CHECK cleared: not armable."""

    def update(self, values: dict[str, Any]) -> None:
        names = {f.name for f in fields(self)}
        for key, value in values.items():
            if key not in names:
                raise KeyError(f"unknown fault switch {key!r}; known: {sorted(names)}")
            setattr(self, key, bool(value))

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


DEFAULT_PARAMS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5,
    "RTL_RETURN_ALT": 3.0,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_HOLD_T": 3.0,
    "COM_DL_LOSS_T": 10.0,
    "NAV_DLL_ACT": 2.0,
    "COM_DISARM_LAND": 2.0,
    "COM_DISARM_PRFLT": 10.0,
    "MPC_LAND_SPEED": 0.7,
    "MPC_TKO_SPEED": 1.5,
    "BAT_LOW_THR": 0.15,
    "BAT_CRIT_THR": 0.07,
    "MPC_XY_CRUISE": 2.0,
    # set as docs/deploy.md asks (pipebotd.preflight.PX4_EXPECTED); not modelled otherwise
    "EKF2_EV_CTRL": 15.0,
    "EKF2_HGT_REF": 3.0,
    "COM_OBL_RC_ACT": 5.0,
    "NAV_RCL_ACT": 2.0,
    "GF_ACTION": 3.0,
    "GF_MAX_HOR_DIST": 80.0,
    "GF_MAX_VER_DIST": 15.0,
}
"""PX4 parameters the model uses, all REAL32.

NAV_DLL_ACT: 0 off, 1 hold, 2 RTL, 3 land."""

DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1 / 30,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 1 / 30,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.1,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
}


@dataclass(frozen=True)
class SetpointReceipt:
    t_mono_ns: int
    frame: int
    type_mask: int
    position_ned: Vec3
    velocity_ned: Vec3
    yaw_rad: float


@dataclass
class EmulatorStats:
    rx_messages: int = 0
    rx_garbage_bytes: int = 0
    tx_messages: int = 0
    commands: dict[int, int] = field(default_factory=dict)
    setpoints: int = 0
    external_positions: int = 0
    unhandled: dict[str, int] = field(default_factory=dict)


class Px4Emulator:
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
    ) -> None:
        self.target = target
        self.airframe = airframe
        self.guidance = guidance
        self.home_geodetic = home_geodetic
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.params = dict(DEFAULT_PARAMS)
        if params:
            self.params.update(params)
        self.faults = Px4Faults()
        self.stats = EmulatorStats()
        self.clock = clock
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self._write: Callable[[bytes], None] | None = None
        self._t_boot = clock()
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self._next_due: dict[int, float] = {}
        self._next_heartbeat = 0.0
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
        self.setpoint_log: deque[SetpointReceipt] = deque(maxlen=4096)
        self.external_positions: deque[tuple[int, Vec3]] = deque(maxlen=1024)
        """(t_mono_ns, NED position) of every mocap/vision fix received."""
        self.on_setpoint: Callable[[SetpointReceipt], None] | None = None
        self.statustexts: deque[str] = deque(maxlen=64)

    # ---- wire ---------------------------------------------------------------------------

    def attach(self, write: Callable[[bytes], None] | None) -> None:
        self._write = write

    def _send(self, msg: Any, *, heartbeat: bool = False) -> None:
        if self._write is None or self.faults.link_loss:
            return
        if heartbeat and self.faults.heartbeat_loss:
            return
        self._write(msg.pack(self.mav))
        self.stats.tx_messages += 1

    def _time_boot_ms(self) -> int:
        return int((self.clock() - self._t_boot) * 1000) & 0xFFFFFFFF

    def feed(self, data: bytes) -> None:
        """Bytes from one datagram the client sent."""
        if self.faults.link_loss:
            return
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.stats.rx_garbage_bytes += len(data)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.rx_garbage_bytes += len(msg.get_msgbuf())
                continue
            self.stats.rx_messages += 1
            try:
                self._handle(msg)
            except (ValueError, TypeError, KeyError) as exc:  # a malformed field, not a crash
                log.warning("emulator: bad %s: %s", msg.get_type(), exc)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._last_gcs_heartbeat = self.clock()
            if self._dl_lost:
                self._dl_lost = False
                self._statustext(6, "Data link regained")
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, SYSTEM_ID) and msg.target_component in (0, COMPONENT_ID):
                self._command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system == SYSTEM_ID and msg.target_component in (0, COMPONENT_ID):
                self._setpoint(msg)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET", "PARAM_REQUEST_LIST"):
            self._param(msg)
        elif kind == "ATT_POS_MOCAP" or kind in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
            self._external_position((msg.x, msg.y, msg.z))
        else:
            self.stats.unhandled[kind] = self.stats.unhandled.get(kind, 0) + 1

    def _ack(self, msg: Any, result: int) -> None:
        self._send(
            self.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # ---- commands -----------------------------------------------------------------------

    def _command(self, msg: Any) -> None:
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
        result = RESULT_UNSUPPORTED if handler is None else handler(p)
        self._ack(msg, result)

    def _health_ok(self) -> bool:
        return not self.faults.health_failure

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
            altitude = p[6] - self.home_geodetic[2]
        else:
            altitude = self.params["MIS_TAKEOFF_ALT"]
        # From an array top the home-relative altitude may be below us: climb at least 0.5 m.
        self._takeoff_target_d = min(-altitude, k.position_ned[2] - 0.5)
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

    def _enter_rtl(self) -> None:
        if self.main_mode == MainMode.AUTO and self.sub_mode == AutoMode.RTL:
            return
        self._rtl_phase = "climb"
        self._capture_hold()
        self._set_mode(MainMode.AUTO, AutoMode.RTL)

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

    def _offboard_signal_ok(self) -> bool:
        sp = self._last_setpoint
        return sp is not None and time.monotonic_ns() - sp.t_mono_ns < 0.5e9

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
        self._next_due[msg_id] = self.clock()
        return RESULT_ACCEPTED

    def _cmd_request_message(self, p: list[float]) -> int:
        msg_id = int(p[0])
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send_autopilot_version()
            return RESULT_ACCEPTED
        if msg_id in DEFAULT_INTERVALS_S:
            self._emit(msg_id)
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def _cmd_capabilities(self, p: list[float]) -> int:
        self._send_autopilot_version()
        return RESULT_ACCEPTED

    def _send_autopilot_version(self) -> None:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # PX4 v1.15.0 official
        self._send(
            self.mav.autopilot_version_encode(
                caps,
                version,
                version,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0x26AC,
                0x0032,
                0x5049504542_4F54,
            )
        )

    # ---- parameters ---------------------------------------------------------------------

    def _param(self, msg: Any) -> None:
        names = list(self.params)
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in names:
                self._send_param(name)
            return
        if msg.target_system != SYSTEM_ID or msg.target_component not in (0, COMPONENT_ID):
            return
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(names):
                    self._send_param(names[msg.param_index])
                return
            name = _param_name(msg.param_id)
            if name in self.params:
                self._send_param(name)
            return
        name = _param_name(msg.param_id)  # PARAM_SET
        if name in self.params and msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32:
            self.params[name] = float(msg.param_value)
        if name in self.params:
            self._send_param(name)  # the new (or, if refused, the unchanged) value is the ACK

    def _send_param(self, name: str) -> None:
        names = list(self.params)
        self._send(
            self.mav.param_value_encode(
                name.encode(),
                self.params[name],
                mavlink.MAV_PARAM_TYPE_REAL32,
                len(names),
                names.index(name),
            )
        )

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

    # ---- commander / navigator ----------------------------------------------------------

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

    def tick(self) -> None:
        """Advance the commander and the navigator, then emit what is due."""
        now = self.clock()
        k = self.airframe.kinematics()
        self._fault_transitions()
        self._land_detector(k, now)
        self._failsafes(k, now)
        self._navigate(k, now)
        self._drain_battery(now)
        self._emit_due(now)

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
            and now - self._offboard_lost_at > self.params["COM_OBL_HOLD_T"]
        ):
            self._offboard_lost_at = None
            if self.armed and not self.landed:
                self._statustext(4, "Failsafe: no offboard, land")
                self._capture_hold()
                self._set_mode(MainMode.AUTO, AutoMode.LAND)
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
        fraction = self._battery_reading()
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

    def _battery_reading(self) -> float:
        if self.faults.low_battery:
            return min(self.battery_fraction, 0.10)
        return self.battery_fraction

    # ---- telemetry ----------------------------------------------------------------------

    def _emit_due(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.heartbeat_period_s
            self._send_heartbeat()
        for msg_id, interval in self.intervals_s.items():
            if not math.isfinite(interval):
                continue
            due = self._next_due.get(msg_id, now)
            if now >= due:
                self._next_due[msg_id] = max(due + interval, now)
                self._emit(msg_id)

    def heartbeat_custom_mode(self) -> int:
        return custom_mode(self.main_mode, self.sub_mode)

    def _send_heartbeat(self) -> None:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.faults.health_failure:
            state = mavlink.MAV_STATE_CRITICAL
        self._send(
            self.mav.heartbeat_encode(
                MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4, base, self.heartbeat_custom_mode(), state, 3
            ),
            heartbeat=True,
        )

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

    def _emit(self, msg_id: int) -> None:
        k = self.airframe.kinematics()
        t_ms = self._time_boot_ms()
        m = self.mav
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = SENSORS_PRESENT | SENSOR_PREARM_CHECK
            if self.faults.health_failure:
                health &= ~(SENSOR_GYRO | SENSOR_ACCEL | SENSOR_PREARM_CHECK)
            fraction = self._battery_reading()
            self._send(
                m.sys_status_encode(
                    SENSORS_PRESENT | SENSOR_PREARM_CHECK,
                    SENSORS_PRESENT | SENSOR_PREARM_CHECK,
                    health,
                    250,
                    int(self._voltage_v(fraction) * 1000),
                    1200 if self.armed else 50,
                    int(fraction * 100),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._send(m.extended_sys_state_encode(0, self.landed_state()))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = k.position_ned, k.velocity_ned
            self._send(m.local_position_ned_encode(t_ms, p[0], p[1], p[2], v[0], v[1], v[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ned_to_geodetic(k.position_ned, *self.home_geodetic)
            v = k.velocity_ned
            hdg = int(math.degrees(k.rpy_rad[2]) % 360 * 100)
            self._send(
                m.global_position_int_encode(
                    t_ms,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    int(alt * 1000),
                    int(-k.position_ned[2] * 1000),
                    int(v[0] * 100),
                    int(v[1] * 100),
                    int(v[2] * 100),
                    hdg,
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            r, w = k.rpy_rad, k.rates_rad_s
            self._send(m.attitude_encode(t_ms, r[0], r[1], r[2], w[0], w[1], w[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = quaternion_from_rpy(*k.rpy_rad)
            w = k.rates_rad_s
            self._send(m.attitude_quaternion_encode(t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            fraction = self._battery_reading()
            cell_mv = int(self._voltage_v(fraction) / 6 * 1000)
            self._send(
                m.battery_status_encode(
                    0,
                    mavlink.MAV_BATTERY_FUNCTION_ALL,
                    mavlink.MAV_BATTERY_TYPE_LIPO,
                    2500,
                    [cell_mv] * 6 + [65535] * 4,
                    1200 if self.armed else 50,
                    int((1.0 - fraction) * 10000),
                    -1,
                    int(fraction * 100),
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.home_geodetic
            self._send(
                m.home_position_encode(
                    int(lat * 1e7),
                    int(lon * 1e7),
                    int(alt * 1000),
                    0.0,
                    0.0,
                    0.0,
                    [1.0, 0.0, 0.0, 0.0],
                    0.0,
                    0.0,
                    0.0,
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = ned_to_geodetic(k.position_ned, *self.home_geodetic)
            self._send(
                m.gps_raw_int_encode(
                    int(time.time() * 1e6),
                    3,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    int(alt * 1000),
                    80,
                    120,
                    0,
                    65535,
                    14,
                )
            )

    @staticmethod
    def _voltage_v(fraction: float) -> float:
        return 6 * (3.5 + 0.7 * fraction)  # 6S LiPo

    # ---- I/O ----------------------------------------------------------------------------

    async def run(self, tick_hz: float = 100.0) -> None:
        """Open the UDP endpoint and serve until cancelled."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _EmulatorProtocol(self), local_addr=("127.0.0.1", 0)
        )
        self.attach(lambda data: transport.sendto(data, self.target))
        try:
            period = 1.0 / tick_hz
            while True:
                self.tick()
                await asyncio.sleep(period)
        finally:
            self.attach(None)
            transport.close()

    @property
    def local_port(self) -> int | None:
        return self._local_port

    _local_port: int | None = None


class _EmulatorProtocol(asyncio.DatagramProtocol):
    def __init__(self, emulator: Px4Emulator) -> None:
        self.emulator = emulator

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        with contextlib.suppress(Exception):
            self.emulator._local_port = transport.get_extra_info("sockname")[1]

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.emulator.feed(data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while MAVSDK is not (yet) listening: keep sending.
        log.debug("emulator: %s", exc)


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


def int32_as_param_float(value: int) -> float:
    """PX4's bytewise parameter encoding of an INT32 in PARAM_VALUE's float field."""
    result: float = struct.unpack("<f", struct.pack("<i", value))[0]
    return result
