"""The emulated PX4's parameters and its side of the MAVLink parameter protocol."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator.model import COMPONENT_ID, SYSTEM_ID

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
}
"""PX4 parameters the model uses, all REAL32.

NAV_DLL_ACT: 0 off, 1 hold, 2 RTL, 3 land."""


class ParamServer:
    """Answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET from ``values``."""

    def __init__(self, values: dict[str, float], send: Callable[[Any], None], mav: Any) -> None:
        self.values = values
        self._send = send
        self.mav = mav

    def handle(self, msg: Any) -> None:
        names = list(self.values)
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
            if name in self.values:
                self._send_param(name)
            return
        name = _param_name(msg.param_id)  # PARAM_SET
        if name in self.values and msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32:
            self.values[name] = float(msg.param_value)
        if name in self.values:
            self._send_param(name)  # the new (or, if refused, the unchanged) value is the ACK

    def _send_param(self, name: str) -> None:
        names = list(self.values)
        self._send(
            self.mav.param_value_encode(
                name.encode(),
                self.values[name],
                mavlink.MAV_PARAM_TYPE_REAL32,
                len(names),
                names.index(name),
            )
        )


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


def int32_as_param_float(value: int) -> float:
    """PX4's bytewise parameter encoding of an INT32 in PARAM_VALUE's float field."""
    result: float = struct.unpack("<f", struct.pack("<i", value))[0]
    return result
