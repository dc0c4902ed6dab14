"""The rolling base's USART protocol (docs/protocols/rolling-base.md): pure codec, no I/O.

Frame::

    A5 5A | len | seq | type | payload (len bytes) | crc16 (LE)

``crc16`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0,
check value 0x29B1 over ``b"123456789"``) computed over ``len seq type payload``.
All multi-byte fields are little-endian. :class:`FrameBuffer` reassembles frames from
a byte stream and hunts for the next sync pair after garbage or a bad checksum.
"""

from __future__ import annotations

import binascii
import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar

from drivers.common.errors import CodecError

SYNC = b"\xa5\x5a"
HEADER_LEN = 5  # sync(2) len seq type
CRC_LEN = 2
MAX_PAYLOAD = 32
PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0


class RollingBaseCodecError(CodecError):
    """A rolling-base frame could not be encoded or decoded."""


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE; ``crc16_ccitt_false(b"123456789") == 0x29B1``."""
    return binascii.crc_hqx(data, 0xFFFF)


class MsgType(enum.IntEnum):
    PING = 0x01
    ENABLE = 0x02
    DISABLE = 0x03
    DRIVE = 0x04
    ESTOP = 0x05
    ACK = 0x80
    PONG = 0x81
    TELEMETRY = 0x90


class Result(enum.IntEnum):
    """The result byte of an ACK: below 0x10 accepted, from 0x10 refused (an error reply)."""

    OK = 0x00
    CLAMPED = 0x01
    """Accepted, but a value was saturated to the servo's limit."""
    UNKNOWN_TYPE = 0x10
    BAD_LENGTH = 0x11
    NOT_ENABLED = 0x12
    ESTOP_LATCHED = 0x13
    BAD_VALUE = 0x14

    @property
    def accepted(self) -> bool:
        return self < 0x10


class BaseState(enum.IntEnum):
    DISABLED = 0
    ENABLED = 1
    TIMED_OUT = 2
    """Enabled, but no DRIVE arrived within the command timeout: rollers stopped."""
    ESTOP = 3
    """Emergency stop latched; only ENABLE clears it."""


class TelemetryFlag(enum.IntFlag, boundary=enum.KEEP):
    """Bits a later minor version adds are kept (and ignored by this host)."""

    NONE = 0
    AT_ARRAY_END = 0x01
    """The base is stopped against an end of the array it rolls on."""
    NO_LOAD = 0x02
    """The rollers turn freely: the robot is not resting on them (airborne)."""
    STEERING_FAULT = 0x04
    """The steering servo reports an error (see its status byte)."""
    SUPPLY_LOW = 0x08


# ---------------------------------------------------------------------- payloads


@dataclass(frozen=True, slots=True)
class Ping:
    TYPE: ClassVar[MsgType] = MsgType.PING

    def payload(self) -> bytes:
        return b""

    @classmethod
    def parse(cls, data: bytes) -> Ping:
        _expect_len(cls.TYPE, data, 0)
        return cls()


@dataclass(frozen=True, slots=True)
class Enable:
    TYPE: ClassVar[MsgType] = MsgType.ENABLE
    timeout_ms: int = 300
    """Firmware command timeout to use from now on (50–2000 ms)."""

    def payload(self) -> bytes:
        return _pack("<H", self.timeout_ms)

    @classmethod
    def parse(cls, data: bytes) -> Enable:
        _expect_len(cls.TYPE, data, 2)
        return cls(*struct.unpack("<H", data))


@dataclass(frozen=True, slots=True)
class Disable:
    TYPE: ClassVar[MsgType] = MsgType.DISABLE

    def payload(self) -> bytes:
        return b""

    @classmethod
    def parse(cls, data: bytes) -> Disable:
        _expect_len(cls.TYPE, data, 0)
        return cls()


@dataclass(frozen=True, slots=True)
class Drive:
    """Forward speed (mm/s) and steering angle (0.01°, positive turns left) set-points."""

    TYPE: ClassVar[MsgType] = MsgType.DRIVE
    speed_mm_s: int
    steering_cdeg: int

    def payload(self) -> bytes:
        return _pack("<hh", self.speed_mm_s, self.steering_cdeg)

    @classmethod
    def parse(cls, data: bytes) -> Drive:
        _expect_len(cls.TYPE, data, 4)
        return cls(*struct.unpack("<hh", data))

    @classmethod
    def of(cls, speed_m_s: float, steering_rad: float) -> Drive:
        if not (math.isfinite(speed_m_s) and math.isfinite(steering_rad)):
            raise RollingBaseCodecError(f"non-finite drive set-point {speed_m_s}, {steering_rad}")
        speed = round(max(-32767.0, min(32767.0, speed_m_s * 1000.0)))
        steer = round(max(-32767.0, min(32767.0, math.degrees(steering_rad) * 100.0)))
        return cls(speed, steer)


@dataclass(frozen=True, slots=True)
class EmergencyStop:
    TYPE: ClassVar[MsgType] = MsgType.ESTOP

    def payload(self) -> bytes:
        return b""

    @classmethod
    def parse(cls, data: bytes) -> EmergencyStop:
        _expect_len(cls.TYPE, data, 0)
        return cls()


@dataclass(frozen=True, slots=True)
class Ack:
    """The answer to every command; its frame carries the command's sequence number."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    acked_type: int
    result: Result

    def payload(self) -> bytes:
        return _pack("<BB", self.acked_type, int(self.result))

    @classmethod
    def parse(cls, data: bytes) -> Ack:
        _expect_len(cls.TYPE, data, 2)
        acked, result = struct.unpack("<BB", data)
        try:
            return cls(acked, Result(result))
        except ValueError as exc:
            raise RollingBaseCodecError(f"unknown ACK result 0x{result:02x}", data) from exc


@dataclass(frozen=True, slots=True)
class Pong:
    TYPE: ClassVar[MsgType] = MsgType.PONG
    protocol_major: int
    protocol_minor: int
    firmware_build: int
    timeout_ms: int

    def payload(self) -> bytes:
        return _pack(
            "<BBHH", self.protocol_major, self.protocol_minor, self.firmware_build, self.timeout_ms
        )

    @classmethod
    def parse(cls, data: bytes) -> Pong:
        _expect_len(cls.TYPE, data, 6)
        return cls(*struct.unpack("<BBHH", data))


_TELEMETRY = struct.Struct("<IhhhhHBBBBB")
TELEMETRY_PAYLOAD_LEN = _TELEMETRY.size
"""19 bytes in v1.0; the whole frame is 5 + 19 + 2 = 26 bytes."""


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Sent by the board at 50 Hz, whatever its state."""

    TYPE: ClassVar[MsgType] = MsgType.TELEMETRY
    board_time_ms: int
    roller_speed_mm_s: int
    """Measured forward roller surface speed."""
    steering_cdeg: int
    """Measured steering angle (0.01°)."""
    speed_cmd_mm_s: int
    """The set-point the board is applying now (0 after a timeout or stop)."""
    steering_cmd_cdeg: int
    supply_mv: int
    state: BaseState
    flags: TelemetryFlag
    steering_status_error: int
    """The steering servo's status-error byte (HerkuleX register 48), 0 when healthy."""
    steering_status_detail: int
    """The steering servo's status-detail byte (HerkuleX register 49)."""
    last_cmd_seq: int
    """Sequence number of the last command the board accepted."""

    def payload(self) -> bytes:
        return _pack_struct(
            _TELEMETRY,
            self.board_time_ms,
            self.roller_speed_mm_s,
            self.steering_cdeg,
            self.speed_cmd_mm_s,
            self.steering_cmd_cdeg,
            self.supply_mv,
            int(self.state),
            int(self.flags),
            self.steering_status_error,
            self.steering_status_detail,
            self.last_cmd_seq,
        )

    @classmethod
    def parse(cls, data: bytes) -> Telemetry:
        """The 19-byte v1.0 payload; a longer one (a later 1.x board) has its tail ignored,
        and flag bits this version does not know are kept, as the spec's versioning says."""
        if len(data) < _TELEMETRY.size:
            raise _BadLength(
                f"TELEMETRY payload is {len(data)} bytes, expected at least {_TELEMETRY.size}",
                data,
            )
        t, v, g, vc, gc, mv, state, flags, se, sd, seq = _TELEMETRY.unpack_from(data)
        try:
            st = BaseState(state)
        except ValueError as exc:
            raise RollingBaseCodecError(f"unknown base state {state}", data) from exc
        return cls(t, v, g, vc, gc, mv, st, TelemetryFlag(flags), se, sd, seq)


Payload = Ping | Enable | Disable | Drive | EmergencyStop | Ack | Pong | Telemetry

_PARSERS: dict[int, type[Payload]] = {
    p.TYPE: p for p in (Ping, Enable, Disable, Drive, EmergencyStop, Ack, Pong, Telemetry)
}


@dataclass(frozen=True, slots=True)
class Frame:
    seq: int
    body: Payload

    def to_bytes(self) -> bytes:
        payload = self.body.payload()
        if not 0 <= self.seq <= 255:
            raise RollingBaseCodecError(f"sequence number {self.seq} out of 0..255")
        inner = bytes((len(payload), self.seq, int(self.body.TYPE))) + payload
        return SYNC + inner + struct.pack("<H", crc16_ccitt_false(inner))

    @classmethod
    def from_bytes(cls, data: bytes) -> Frame:
        """Decode exactly one frame; raise :class:`RollingBaseCodecError` otherwise."""
        if len(data) < HEADER_LEN + CRC_LEN or data[:2] != SYNC:
            raise RollingBaseCodecError("not a frame (short or no sync)", data)
        n = data[2]
        if n > MAX_PAYLOAD:
            raise RollingBaseCodecError(f"payload length {n} > {MAX_PAYLOAD}", data)
        if len(data) != HEADER_LEN + n + CRC_LEN:
            raise RollingBaseCodecError(
                f"frame length {len(data)} != {HEADER_LEN + n + CRC_LEN}", data
            )
        inner = data[2 : HEADER_LEN + n]
        (crc,) = struct.unpack("<H", data[HEADER_LEN + n :])
        if crc != crc16_ccitt_false(inner):
            raise RollingBaseCodecError("bad CRC", data)
        seq, kind = data[3], data[4]
        parser = _PARSERS.get(kind)
        if parser is None:
            raise MalformedMessage(
                f"unknown message type 0x{kind:02x}", data, seq, kind, Result.UNKNOWN_TYPE
            )
        try:
            return cls(seq, parser.parse(data[HEADER_LEN:-CRC_LEN]))
        except MalformedMessage:
            raise
        except RollingBaseCodecError as exc:
            reason = Result.BAD_LENGTH if isinstance(exc, _BadLength) else Result.BAD_VALUE
            raise MalformedMessage(str(exc), data, seq, kind, reason) from exc


class MalformedMessage(RollingBaseCodecError):
    """A well-framed message (good CRC) this side cannot decode: it can be answered with a NAK."""

    def __init__(self, message: str, frame: bytes, seq: int, kind: int, reason: Result) -> None:
        super().__init__(message, frame)
        self.seq = seq
        self.kind = kind
        self.reason = reason


class FrameBuffer:
    """Reassembles frames from a byte stream; skips to the next sync pair after garbage.

    ``feed`` returns the good frames and keeps count of what it discarded;
    :meth:`feed_with_errors` also returns the codec errors met on the way (bad CRC,
    :class:`MalformedMessage`) for callers who report or answer them.
    """

    def __init__(self, max_buffer: int = 1024) -> None:
        self._buf = bytearray()
        self.max_buffer = max_buffer
        self.discarded_bytes = 0
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[Frame]:
        frames, _ = self.feed_with_errors(data)
        return frames

    def feed_with_errors(self, data: bytes) -> tuple[list[Frame], list[RollingBaseCodecError]]:
        buf = self._buf
        buf += data
        frames: list[Frame] = []
        errors: list[RollingBaseCodecError] = []
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # keep a trailing A5: it may be the first half of a sync pair
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.discarded_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.discarded_bytes += start
                del buf[:start]
            if len(buf) < 3:
                break
            n = buf[2]
            if n > MAX_PAYLOAD:
                self.discarded_bytes += 1
                self.bad_frames += 1
                del buf[:1]
                continue
            total = HEADER_LEN + n + CRC_LEN
            if len(buf) < total:
                break
            raw = bytes(buf[:total])
            try:
                frames.append(Frame.from_bytes(raw))
            except MalformedMessage as exc:
                # good CRC, undecodable content: the whole frame is consumed
                self.bad_frames += 1
                self.discarded_bytes += total
                del buf[:total]
                errors.append(exc)
                continue
            except RollingBaseCodecError as exc:
                # a false sync or a damaged frame: resume hunting one byte further on
                self.bad_frames += 1
                self.discarded_bytes += 1
                del buf[:1]
                errors.append(exc)
                continue
            del buf[:total]
        if len(buf) > self.max_buffer:
            self.discarded_bytes += len(buf)
            buf.clear()
        return frames, errors


class _BadLength(RollingBaseCodecError):
    pass


def _expect_len(kind: MsgType, data: bytes, n: int) -> None:
    if len(data) != n:
        raise _BadLength(f"{kind.name} payload is {len(data)} bytes, expected {n}", data)


def _pack(fmt: str, *values: int) -> bytes:
    try:
        return struct.pack(fmt, *values)
    except struct.error as exc:
        raise RollingBaseCodecError(f"cannot encode {values}: {exc}") from exc


def _pack_struct(s: struct.Struct, *values: int) -> bytes:
    try:
        return s.pack(*values)
    except struct.error as exc:
        raise RollingBaseCodecError(f"cannot encode {values}: {exc}") from exc
