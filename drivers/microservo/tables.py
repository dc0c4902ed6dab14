"""The micro-servo bus protocol's numbers (spec: docs/protocols/microservo.md): frame limits,
addresses, the protocol version, command codes, status bits, joint kinds, probe flags and NAK
reasons.

Pure constants; :mod:`drivers.microservo.codec` builds the frames from them and re-exports them.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

SOF = b"\xa5\x5a"
OVERHEAD = 8
MAX_PAYLOAD = 48
MAX_FRAME = OVERHEAD + MAX_PAYLOAD
BROADCAST = 0xFF
FACTORY_ADDRESS = 0xF0
MAX_ADDRESS = 0xEF
REPLY = 0x80
PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 2
MAX_SYNC_SERVOS = (MAX_PAYLOAD - 2) // 5
MAX_SYNC_READ = 9
"""SYNC_READ lists at most this many boards (v1.2, as many as a SYNC_GOAL carries)."""
DEFAULT_PROBE_ADDRESS = 4
"""The inspection probe's board in the pipebot configuration (``[microservo] probe_id``)."""
PROBE_FULL_SCALE = 0xFFFF
"""READ_PROBE's reading on the wire: 0 … 65535 ↔ 0.0 … 1.0."""


class Cmd(IntEnum):
    PING = 0x01
    SET_GOAL = 0x02
    SYNC_GOAL = 0x03
    READ_STATE = 0x04
    TORQUE = 0x05
    CLEAR_FAULTS = 0x06
    STOP = 0x07
    SET_ADDRESS = 0x08
    READ_PROBE = 0x09
    """v1.1: the inspection probe's latest sample (probe boards only)."""
    SYNC_READ = 0x0A
    """v1.2: READ_STATE of several boards, one broadcast request, their replies in turn."""
    NAK = 0x7F
    """Only as a reply: the request was refused."""


class Status(IntFlag):
    NONE = 0
    MOVING = 0x0001
    IN_POSITION = 0x0002
    TORQUE_ON = 0x0004
    BRAKE = 0x0008
    OVERLOAD = 0x0010
    LIMIT = 0x0020
    RX_ERROR = 0x0040
    SENSOR_FAULT = 0x0080
    UNDERVOLTAGE = 0x0100
    OVERTEMP = 0x0200
    RESET = 0x0400


LATCHED = (
    Status.OVERLOAD
    | Status.LIMIT
    | Status.RX_ERROR
    | Status.SENSOR_FAULT
    | Status.UNDERVOLTAGE
    | Status.OVERTEMP
    | Status.RESET
)
"""Flags that stay set until CLEAR_FAULTS."""
TORQUE_FAULTS = Status.OVERLOAD | Status.SENSOR_FAULT | Status.OVERTEMP
"""Latched faults that release the torque and refuse TORQUE on until cleared."""


class TorqueMode(IntEnum):
    FREE = 0
    ON = 1
    BRAKE = 2


class JointKind(IntEnum):
    ROTARY = 0
    """Positions in µrad."""
    LINEAR = 1
    """Positions in µm."""
    PROBE = 2
    """v1.1: the inspection probe board, no actuator; its PING range is 0 … 0."""


class ProbeFlags(IntFlag):
    """READ_PROBE's flags byte."""

    NONE = 0
    CONTACT = 0x01
    """The probe head touches a surface."""
    VALID = 0x02
    """The reading is a real sample (clear while the head is unplugged or faulty)."""


class NakReason(IntEnum):
    BAD_LENGTH = 1
    UNKNOWN_COMMAND = 2
    TORQUE_OFF = 3
    FAULT_LATCHED = 4
    BAD_VALUE = 5
