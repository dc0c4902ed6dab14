"""The emulated PX4's parameters and its side of the MAVLink parameter protocol.

Names, types and meanings are PX4's own (``commander_params.c``, ``geofence_params.c``,
``mission_params.yaml``, the ekf2 and mc_pos_control yaml files). PX4 stores a parameter
as INT32 or FLOAT, and PARAM_VALUE carries an INT32 *bytewise* in the float field
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), which is why MAVSDK's ``get_param_int``
needs the type to be INT32 on the wire.

As PX4's ``MavlinkParametersManager`` does:
- a PARAM_SET whose param_type is not the parameter's type is refused in silence (PX4
  logs "param types mismatch" on its console and sends nothing), as is one for an unknown
  name; a PARAM_SET that is accepted is answered with the new PARAM_VALUE;
- requests addressed to another system or component are ignored.

Deliberate simplifications: PARAM_REQUEST_LIST is answered at once, without PX4's
leading ``_HASH_CHECK`` value; only the parameters the emulator's model uses exist.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator.model import COMPONENT_ID, SYSTEM_ID

INT32: int = mavlink.MAV_PARAM_TYPE_INT32
REAL32: int = mavlink.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamSpec:
    """A PX4 parameter: its MAV_PARAM_TYPE and the value this airframe boots with."""

    param_type: int
    default: float


PARAM_SPECS: dict[str, ParamSpec] = {
    # navigator: take-off, return, geofence
    "MIS_TAKEOFF_ALT": ParamSpec(REAL32, 2.5),
    "RTL_RETURN_ALT": ParamSpec(REAL32, 3.0),  # PX4's default is 60 m; this airframe's 3 m
    "GF_ACTION": ParamSpec(INT32, 2),  # 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land
    "GF_MAX_HOR_DIST": ParamSpec(REAL32, 0.0),  # from home; 0 disables
    "GF_MAX_VER_DIST": ParamSpec(REAL32, 0.0),
    # commander: failsafes and auto-disarm
    "COM_OF_LOSS_T": ParamSpec(REAL32, 1.0),
    # 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold (PX4's default is 0)
    "COM_OBL_RC_ACT": ParamSpec(INT32, 4),
    "COM_FAIL_ACT_T": ParamSpec(REAL32, 3.0),  # hold before a failsafe action (PX4: 5 s)
    "COM_DL_LOSS_T": ParamSpec(INT32, 10),
    "NAV_DLL_ACT": ParamSpec(INT32, 2),  # 0 off, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm
    # RC loss (no RC is emulated: it is read back by the preflight, not acted on)
    "NAV_RCL_ACT": ParamSpec(INT32, 2),  # 0 off, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm
    "COM_DISARM_LAND": ParamSpec(REAL32, 2.0),
    "COM_DISARM_PRFLT": ParamSpec(REAL32, 10.0),
    "BAT_LOW_THR": ParamSpec(REAL32, 0.15),
    "BAT_CRIT_THR": ParamSpec(REAL32, 0.07),
    # multicopter position control
    "MPC_LAND_SPEED": ParamSpec(REAL32, 0.7),
    "MPC_TKO_SPEED": ParamSpec(REAL32, 1.5),
    "MPC_XY_CRUISE": ParamSpec(REAL32, 2.0),
    # estimator: the total station's fixes arrive as vision (ATT_POS_MOCAP / VISION_POSITION)
    "EKF2_EV_CTRL": ParamSpec(INT32, 3),  # bits: 0 horizontal, 1 vertical position, 2 vel, 3 yaw
    "EKF2_HGT_REF": ParamSpec(INT32, 3),  # 0 baro, 1 GNSS, 2 range, 3 vision
}
"""The parameters the emulator's model reads. Defaults are PX4's except where noted."""

DEFAULT_PARAMS: dict[str, float] = {name: spec.default for name, spec in PARAM_SPECS.items()}


def coerce_param(name: str, value: float) -> float:
    """The value as PX4 would store it: an int for INT32 parameters, a float32 otherwise."""
    spec = PARAM_SPECS.get(name)
    if spec is None:
        raise KeyError(f"{name!r} is not a parameter of the emulated PX4")
    if spec.param_type == INT32:
        if not math.isfinite(value) or value != int(value):
            raise ValueError(f"{name} is INT32; {value!r} is not an integer")
        return int(value)
    result: float = struct.unpack("<f", struct.pack("<f", float(value)))[0]
    return result


def initial_params(overrides: Mapping[str, float] | None) -> dict[str, float]:
    values = dict(DEFAULT_PARAMS)
    for name, value in (overrides or {}).items():
        values[name] = coerce_param(name, value)
    return values


def int32_as_param_float(value: int) -> float:
    """PX4's bytewise parameter encoding of an INT32 in PARAM_VALUE's float field."""
    result: float = struct.unpack("<f", struct.pack("<i", value))[0]
    return result


def param_float_as_int32(value: float) -> int:
    """The INT32 a bytewise-encoded float field carries."""
    result: int = struct.unpack("<i", struct.pack("<f", value))[0]
    return result


class ParamServer:
    """Answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET from ``values``."""

    def __init__(self, values: dict[str, float], send: Callable[[Any], None], mav: Any) -> None:
        self.values = values
        self._send = send
        self.mav = mav
        self.refused_sets: dict[str, int] = {}
        """PARAM_SETs refused, by reason ("unknown", "type_mismatch", "bad_value")."""

    def handle(self, msg: Any) -> None:
        if msg.target_system != SYSTEM_ID or msg.target_component not in (0, COMPONENT_ID):
            return
        names = list(self.values)
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in names:
                self.send_param(name)
            return
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(names):
                    self.send_param(names[msg.param_index])
                return
            name = _param_name(msg.param_id)
            if name in self.values:
                self.send_param(name)
            return
        self._set(_param_name(msg.param_id), int(msg.param_type), float(msg.param_value))

    def _set(self, name: str, param_type: int, raw: float) -> None:
        spec = PARAM_SPECS.get(name)
        if spec is None or name not in self.values:
            self._refuse("unknown")
            return
        if param_type != spec.param_type:
            self._refuse("type_mismatch")
            return
        if spec.param_type == INT32:
            value: float = param_float_as_int32(raw)
        elif math.isfinite(raw):
            value = raw
        else:
            self._refuse("bad_value")  # PX4 stores it; no model here can use a NaN limit
            return
        self.values[name] = value
        self.send_param(name)

    def _refuse(self, reason: str) -> None:
        self.refused_sets[reason] = self.refused_sets.get(reason, 0) + 1

    def send_param(self, name: str) -> None:
        names = list(self.values)
        spec = PARAM_SPECS[name]
        value = self.values[name]
        wire = int32_as_param_float(int(value)) if spec.param_type == INT32 else float(value)
        self._send(
            self.mav.param_value_encode(
                name.encode(), wire, spec.param_type, len(names), names.index(name)
            )
        )


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")
