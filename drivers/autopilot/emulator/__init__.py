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

Modules: :mod:`.model` (modes, body, guidance, fault switches), :mod:`.params` (the
parameter table and protocol), :mod:`.telemetry` (the streams), :mod:`.link` (UDP),
:mod:`.core` (commander, navigator, command handling).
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
