"""The emulated PX4's vocabulary: modes, the body it reads, the guidance it writes, switches."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.frames import Vec3

SYSTEM_ID = 1
COMPONENT_ID = 1
"""MAVSDK's first_autopilot() only finds an autopilot on component 1."""

MAV_TYPE_HEXAROTOR = 13
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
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


def base_mode(main: MainMode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4's get_mavlink_navigation_mode sets it for a multicopter."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    manual, stab = MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, MAV_MODE_FLAG_STABILIZE_ENABLED
    if main in (MainMode.AUTO, MainMode.OFFBOARD):
        return flags | MAV_MODE_FLAG_AUTO_ENABLED | stab | MAV_MODE_FLAG_GUIDED_ENABLED
    if main == MainMode.POSCTL:
        return flags | manual | stab | MAV_MODE_FLAG_GUIDED_ENABLED
    if main == MainMode.ACRO:
        return flags | manual
    return flags | manual | stab  # MANUAL (rotary wing), STABILIZED, ALTCTL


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
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 1.0,
}


@dataclass(frozen=True)
class SetpointReceipt:
    t_mono_ns: int
    frame: int
    type_mask: int
    position_ned: Vec3
    velocity_ned: Vec3
    yaw_rad: float


MAX_UNHANDLED_KINDS = 32


@dataclass
class EmulatorStats:
    rx_messages: int = 0
    rx_garbage_bytes: int = 0
    tx_messages: int = 0
    commands: dict[int, int] = field(default_factory=dict)
    setpoints: int = 0
    external_positions: int = 0
    unhandled: dict[str, int] = field(default_factory=dict)
    """By message type, at most MAX_UNHANDLED_KINDS keys; the rest add up under "other"."""
    bad_command_params: int = 0
    """Commands denied because a parameter was ±inf or NaN where a number was needed."""

    def count_unhandled(self, kind: str) -> None:
        if kind not in self.unhandled and len(self.unhandled) >= MAX_UNHANDLED_KINDS:
            kind = "other"  # random input names hundreds of UNKNOWN_<id> types: bound them
        self.unhandled[kind] = self.unhandled.get(kind, 0) + 1
