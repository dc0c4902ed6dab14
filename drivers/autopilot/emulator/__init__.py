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
offboard-loss failsafe (hold COM_FAIL_ACT_T, then COM_OBL_RC_ACT), the data-link-loss
failsafe, battery drain. The emulator does not fly anything: it publishes a :class:`Guidance`
(armed, may-lift, position/velocity/yaw setpoint in local NED) that the
physics (``pipebotd.hil.multirotor``) tracks, and reads the body back through
the :class:`Airframe` protocol.

Also as PX4 does: TIMESYNC requests (tc1 = 0) are answered with the emulator's time;
SYSTEM_TIME and ALTITUDE stream at 1 Hz; HEARTBEAT.base_mode carries the AUTO / GUIDED /
STABILIZE / MANUAL_INPUT flags PX4's ``get_mavlink_navigation_mode`` sets per mode; a
take-off with an altitude below MIS_TAKEOFF_ALT above the vehicle climbs to that minimum
with "Using minimum takeoff altitude"; a command whose parameter is ±inf or NaN where a
number is needed is DENIED (never dropped); typed parameters (:mod:`.params`) and the
mission protocol (:mod:`.mission`).

Deliberate simplifications, each because the daemon does not use the feature (it flies
take-off, offboard position setpoints and land, and uploads only a geofence), so emulating
it would test nothing of ours: no FLIGHT_INFORMATION stream; DO_REPOSITION, DO_CHANGE_SPEED
and GET_MESSAGE_INTERVAL answer UNSUPPORTED, as an unknown command does in PX4; an uploaded
mission is stored and served back but AUTO.MISSION is not flown.

Modules: :mod:`.model` (modes, body, guidance, fault switches), :mod:`.params` (the
parameter table and protocol), :mod:`.telemetry` (the streams), :mod:`.link` (UDP),
:mod:`.mission` (the mission protocol), :mod:`.flight` (commander and navigator),
:mod:`.core` (message dispatch and commands).
"""

from drivers.autopilot.emulator.core import Px4Emulator
from drivers.autopilot.emulator.model import (
    COMPONENT_ID,
    DEFAULT_INTERVALS_S,
    SYSTEM_ID,
    Airframe,
    AutoMode,
    EmulatorStats,
    Guidance,
    Kinematics,
    MainMode,
    Px4Faults,
    SetpointReceipt,
    custom_mode,
    decode_custom_mode,
)
from drivers.autopilot.emulator.params import DEFAULT_PARAMS, int32_as_param_float

__all__ = [
    "COMPONENT_ID",
    "DEFAULT_INTERVALS_S",
    "DEFAULT_PARAMS",
    "SYSTEM_ID",
    "Airframe",
    "AutoMode",
    "EmulatorStats",
    "Guidance",
    "Kinematics",
    "MainMode",
    "Px4Emulator",
    "Px4Faults",
    "SetpointReceipt",
    "custom_mode",
    "decode_custom_mode",
    "int32_as_param_float",
]
