"""The emulated PX4's outgoing streams: HEARTBEAT and the telemetry MAVSDK subscribes to."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator.model import (
    MAV_AUTOPILOT_PX4,
    MAV_TYPE_HEXAROTOR,
    SENSOR_ACCEL,
    SENSOR_GYRO,
    SENSOR_PREARM_CHECK,
    SENSORS_PRESENT,
    base_mode,
)
from drivers.autopilot.frames import ned_to_geodetic, quaternion_from_rpy

if TYPE_CHECKING:
    from drivers.autopilot.emulator.core import Px4Emulator


class Telemetry:
    """Encodes and sends what PX4's mavlink module streams, read off the emulator's state."""

    def __init__(self, px4: Px4Emulator) -> None:
        self.px4 = px4
        self._next_due: dict[int, float] = {}
        self._next_heartbeat = 0.0

    def restart_stream(self, msg_id: int, now: float) -> None:
        """A new interval applies from now (SET_MESSAGE_INTERVAL)."""
        self._next_due[msg_id] = now

    def emit_due(self, now: float) -> None:
        px4 = self.px4
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + px4.heartbeat_period_s
            self.send_heartbeat()
        for msg_id, interval in px4.intervals_s.items():
            if not math.isfinite(interval):
                continue
            due = self._next_due.get(msg_id, now)
            if now >= due:
                self._next_due[msg_id] = max(due + interval, now)
                self.emit(msg_id)

    def send_heartbeat(self) -> None:
        px4 = self.px4
        base = base_mode(px4.main_mode, px4.armed)
        state = mavlink.MAV_STATE_ACTIVE if px4.armed else mavlink.MAV_STATE_STANDBY
        if px4.faults.health_failure:
            state = mavlink.MAV_STATE_CRITICAL
        px4.send(
            px4.mav.heartbeat_encode(
                MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4, base, px4.heartbeat_custom_mode(), state, 3
            ),
            heartbeat=True,
        )

    def emit(self, msg_id: int) -> None:
        px4 = self.px4
        k = px4.airframe.kinematics()
        t_ms = px4.time_boot_ms()
        m = px4.mav
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = SENSORS_PRESENT | SENSOR_PREARM_CHECK
            if px4.faults.health_failure:
                health &= ~(SENSOR_GYRO | SENSOR_ACCEL | SENSOR_PREARM_CHECK)
            fraction = px4.battery_reading()
            px4.send(
                m.sys_status_encode(
                    SENSORS_PRESENT | SENSOR_PREARM_CHECK,
                    SENSORS_PRESENT | SENSOR_PREARM_CHECK,
                    health,
                    250,
                    int(self._voltage_v(fraction) * 1000),
                    1200 if px4.armed else 50,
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
            px4.send(m.extended_sys_state_encode(0, px4.landed_state()))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = k.position_ned, k.velocity_ned
            px4.send(m.local_position_ned_encode(t_ms, p[0], p[1], p[2], v[0], v[1], v[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ned_to_geodetic(k.position_ned, *px4.home_geodetic)
            v = k.velocity_ned
            hdg = int(math.degrees(k.rpy_rad[2]) % 360 * 100)
            px4.send(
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
            px4.send(m.attitude_encode(t_ms, r[0], r[1], r[2], w[0], w[1], w[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = quaternion_from_rpy(*k.rpy_rad)
            w = k.rates_rad_s
            px4.send(m.attitude_quaternion_encode(t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            fraction = px4.battery_reading()
            cell_mv = int(self._voltage_v(fraction) / 6 * 1000)
            px4.send(
                m.battery_status_encode(
                    0,
                    mavlink.MAV_BATTERY_FUNCTION_ALL,
                    mavlink.MAV_BATTERY_TYPE_LIPO,
                    2500,
                    [cell_mv] * 6 + [65535] * 4,
                    1200 if px4.armed else 50,
                    int((1.0 - fraction) * 10000),
                    -1,
                    int(fraction * 100),
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = px4.home_geodetic
            px4.send(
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
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            px4.send(m.system_time_encode(int(time.time() * 1e6), t_ms))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ALTITUDE:
            above_home_m = -k.position_ned[2]
            amsl_m = px4.home_geodetic[2] + above_home_m
            nan = math.nan
            px4.send(
                m.altitude_encode(
                    int(t_ms * 1000), amsl_m, amsl_m, above_home_m, above_home_m, nan, nan
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = ned_to_geodetic(k.position_ned, *px4.home_geodetic)
            px4.send(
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

    def send_autopilot_version(self) -> None:
        px4 = self.px4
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
        px4.send(
            px4.mav.autopilot_version_encode(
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
