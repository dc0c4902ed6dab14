"""The pipebot micro-servo bus protocol v1.1 (spec: docs/protocols/microservo.md), pure.

Frame: ``A5 5A addr ctrl seq len payload… crc_lo crc_hi``. ``ctrl`` bit 7 marks a
reply, bits 0–6 the command; ``seq`` is the host's request number, echoed; ``len``
≤ 48; the CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over
``addr … payload``, sent low byte first. Integers are little-endian. Positions are
µrad (rotary joints) or µm (the linear guide), speeds the same per second,
playtimes ms, currents mA. Every reply payload starts with the 16-bit status.
v1.1 adds the inspection probe board (joint kind PROBE) and its READ_PROBE command:
a reading 0…65535 ↔ 0.0…1.0, contact/valid flags and a free-running sample counter.

The numbers (limits, addresses, command codes, status bits, joint kinds, NAK reasons) are in
:mod:`drivers.microservo.tables` and re-exported here.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from drivers.common.errors import CodecError

# The protocol's numbers, re-exported (``X as X``): the codec's users import them from here.
# isort: off
from drivers.microservo.tables import (
    BROADCAST as BROADCAST,
    DEFAULT_PROBE_ADDRESS as DEFAULT_PROBE_ADDRESS,
    FACTORY_ADDRESS as FACTORY_ADDRESS,
    LATCHED as LATCHED,
    MAX_ADDRESS as MAX_ADDRESS,
    MAX_FRAME as MAX_FRAME,
    MAX_PAYLOAD as MAX_PAYLOAD,
    MAX_SYNC_READ as MAX_SYNC_READ,
    MAX_SYNC_SERVOS as MAX_SYNC_SERVOS,
    OVERHEAD as OVERHEAD,
    PROBE_FULL_SCALE as PROBE_FULL_SCALE,
    PROTOCOL_MAJOR as PROTOCOL_MAJOR,
    PROTOCOL_MINOR as PROTOCOL_MINOR,
    REPLY as REPLY,
    SOF as SOF,
    TORQUE_FAULTS as TORQUE_FAULTS,
    Cmd as Cmd,
    JointKind as JointKind,
    NakReason as NakReason,
    ProbeFlags as ProbeFlags,
    Status as Status,
    TorqueMode as TorqueMode,
)
# isort: on


class MicroServoCodecError(CodecError):
    """A micro-servo frame could not be encoded or decoded."""


class MicroServoCrcError(MicroServoCodecError):
    """The frame was delimited correctly but its CRC does not match."""


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (check value 0x29B1 for b"123456789").

    ``binascii.crc_hqx`` is this CRC (poly 0x1021, no reflection, no final XOR) in C:
    a table loop in Python cost a measurable share of the event loop at the arm's
    rate (two CRCs per received frame, one per sent frame)."""
    return binascii.crc_hqx(data, crc)


@dataclass(frozen=True, slots=True)
class Frame:
    """One delimited, CRC-checked frame; the payload is not interpreted here."""

    addr: int
    ctrl: int
    seq: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        for name, v in (("addr", self.addr), ("ctrl", self.ctrl), ("seq", self.seq)):
            if not 0 <= v <= 0xFF:
                raise MicroServoCodecError(f"{name} {v} does not fit a byte")
        if len(self.payload) > MAX_PAYLOAD:
            raise MicroServoCodecError(f"payload of {len(self.payload)} bytes > {MAX_PAYLOAD}")

    @property
    def is_reply(self) -> bool:
        return bool(self.ctrl & REPLY)

    @property
    def command(self) -> int:
        return self.ctrl & 0x7F

    def to_bytes(self) -> bytes:
        body = bytes((self.addr, self.ctrl, self.seq, len(self.payload))) + self.payload
        return SOF + body + crc16(body).to_bytes(2, "little")

    @classmethod
    def from_bytes(cls, data: bytes) -> Frame:
        if len(data) < OVERHEAD or data[:2] != SOF:
            raise MicroServoCodecError("not a frame (short or no A5 5A)", data)
        n = data[5]
        if n > MAX_PAYLOAD or len(data) != OVERHEAD + n:
            raise MicroServoCodecError(f"length byte {n} but {len(data)} bytes", data)
        body = bytes(data[2 : 6 + n])
        if int.from_bytes(data[6 + n :], "little") != crc16(body):
            raise MicroServoCrcError("CRC mismatch", bytes(data))
        return cls(body[0], body[1], body[2], body[4:])


# ----------------------------------------------------------------- typed messages
def _pack(fmt: str, *values: int) -> bytes:
    try:
        return struct.pack("<" + fmt, *values)
    except struct.error as exc:
        raise MicroServoCodecError(f"value out of range: {exc}") from exc


def _addr(addr: int, broadcast_ok: bool = False) -> None:
    if not (
        1 <= addr <= MAX_ADDRESS or addr == FACTORY_ADDRESS or (broadcast_ok and addr == BROADCAST)
    ):
        raise MicroServoCodecError(f"address 0x{addr:02x} not a servo address")


@dataclass(frozen=True, slots=True)
class Ping:
    addr: int
    seq: int = 0
    command = Cmd.PING

    def to_frame(self) -> Frame:
        _addr(self.addr)
        return Frame(self.addr, self.command, self.seq)


@dataclass(frozen=True, slots=True)
class SetGoal:
    addr: int
    goal: int
    """µrad or µm."""
    playtime_ms: int
    seq: int = 0
    command = Cmd.SET_GOAL

    def to_frame(self) -> Frame:
        _addr(self.addr)
        return Frame(self.addr, self.command, self.seq, _pack("iH", self.goal, self.playtime_ms))


@dataclass(frozen=True, slots=True)
class SyncGoal:
    """Broadcast: one playtime, a goal per servo; nobody answers."""

    playtime_ms: int
    goals: tuple[tuple[int, int], ...]
    """(address, goal) pairs."""
    seq: int = 0
    command = Cmd.SYNC_GOAL

    def to_frame(self) -> Frame:
        if not 1 <= len(self.goals) <= MAX_SYNC_SERVOS:
            raise MicroServoCodecError(f"SYNC_GOAL carries 1–{MAX_SYNC_SERVOS} goals")
        body = bytearray(_pack("H", self.playtime_ms))
        for addr, goal in self.goals:
            _addr(addr)
            body += _pack("Bi", addr, goal)
        return Frame(BROADCAST, self.command, self.seq, bytes(body))


@dataclass(frozen=True, slots=True)
class ReadState:
    addr: int
    seq: int = 0
    command = Cmd.READ_STATE

    def to_frame(self) -> Frame:
        _addr(self.addr)
        return Frame(self.addr, self.command, self.seq)


@dataclass(frozen=True, slots=True)
class SyncRead:
    """v1.2, broadcast: the listed boards answer READ_STATE replies in the order listed."""

    addrs: tuple[int, ...]
    seq: int = 0
    command = Cmd.SYNC_READ

    def to_frame(self) -> Frame:
        if not 1 <= len(self.addrs) <= MAX_SYNC_READ:
            raise MicroServoCodecError(f"SYNC_READ lists 1–{MAX_SYNC_READ} boards")
        if len(set(self.addrs)) != len(self.addrs):
            raise MicroServoCodecError("SYNC_READ lists a board twice")
        for addr in self.addrs:
            _addr(addr)
        return Frame(BROADCAST, self.command, self.seq, bytes(self.addrs))


@dataclass(frozen=True, slots=True)
class SetTorque:
    addr: int
    mode: TorqueMode
    seq: int = 0
    command = Cmd.TORQUE

    def to_frame(self) -> Frame:
        _addr(self.addr, broadcast_ok=True)
        return Frame(self.addr, self.command, self.seq, _pack("B", self.mode))


@dataclass(frozen=True, slots=True)
class ClearFaults:
    addr: int
    seq: int = 0
    command = Cmd.CLEAR_FAULTS

    def to_frame(self) -> Frame:
        _addr(self.addr, broadcast_ok=True)
        return Frame(self.addr, self.command, self.seq)


@dataclass(frozen=True, slots=True)
class Stop:
    addr: int
    seq: int = 0
    command = Cmd.STOP

    def to_frame(self) -> Frame:
        _addr(self.addr, broadcast_ok=True)
        return Frame(self.addr, self.command, self.seq)


@dataclass(frozen=True, slots=True)
class SetAddress:
    addr: int
    new_addr: int
    seq: int = 0
    command = Cmd.SET_ADDRESS

    def to_frame(self) -> Frame:
        _addr(self.addr)
        _addr(self.new_addr)
        return Frame(self.addr, self.command, self.seq, _pack("B", self.new_addr))


@dataclass(frozen=True, slots=True)
class ReadProbe:
    """v1.1: the probe board's latest sample."""

    addr: int
    seq: int = 0
    command = Cmd.READ_PROBE

    def to_frame(self) -> Frame:
        _addr(self.addr)
        return Frame(self.addr, self.command, self.seq)


def probe_reading_to_wire(reading: float) -> int:
    """0.0 … 1.0 → 0 … 65535 (clipped; NaN reads 0)."""
    if not reading > 0.0:
        return 0
    return round(min(1.0, reading) * PROBE_FULL_SCALE)


def probe_reading_from_wire(raw: int) -> float:
    return raw / PROBE_FULL_SCALE


# replies ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class StatusReply:
    """Reply to SET_GOAL, TORQUE, CLEAR_FAULTS, STOP, SET_ADDRESS: just the status."""

    addr: int
    request: Cmd
    status: int
    seq: int = 0

    @property
    def command(self) -> Cmd:
        return self.request

    def to_frame(self) -> Frame:
        return Frame(self.addr, REPLY | self.request, self.seq, _pack("H", self.status))


@dataclass(frozen=True, slots=True)
class PingReply:
    addr: int
    status: int
    protocol_major: int
    protocol_minor: int
    kind: JointKind
    firmware: int
    range_min: int
    range_max: int
    seq: int = 0
    command = Cmd.PING

    def to_frame(self) -> Frame:
        payload = _pack(
            "HBBBHii",
            self.status,
            self.protocol_major,
            self.protocol_minor,
            self.kind,
            self.firmware,
            self.range_min,
            self.range_max,
        )
        return Frame(self.addr, REPLY | Cmd.PING, self.seq, payload)


@dataclass(frozen=True, slots=True)
class StateReply:
    addr: int
    status: int
    position: int
    velocity: int
    current_ma: int
    seq: int = 0
    command = Cmd.READ_STATE

    def to_frame(self) -> Frame:
        payload = _pack("Hiih", self.status, self.position, self.velocity, self.current_ma)
        return Frame(self.addr, REPLY | Cmd.READ_STATE, self.seq, payload)


@dataclass(frozen=True, slots=True)
class ProbeReply:
    """v1.1: status u16, reading u16 (0 … 65535 ↔ 0 … 1), flags u8, counter u32."""

    addr: int
    status: int
    reading: int
    flags: int
    """:class:`ProbeFlags`; reserved bits are kept as received."""
    counter: int
    """Samples taken since power-up, wrapping at 2³²; unchanged means no new sample."""
    seq: int = 0
    command = Cmd.READ_PROBE

    def to_frame(self) -> Frame:
        payload = _pack("HHBI", self.status, self.reading, self.flags, self.counter)
        return Frame(self.addr, REPLY | Cmd.READ_PROBE, self.seq, payload)


@dataclass(frozen=True, slots=True)
class Nak:
    addr: int
    status: int
    rejected: int
    reason: NakReason
    seq: int = 0
    command = Cmd.NAK

    def to_frame(self) -> Frame:
        payload = _pack("HBB", self.status, self.rejected, self.reason)
        return Frame(self.addr, REPLY | Cmd.NAK, self.seq, payload)


Request = (
    Ping
    | SetGoal
    | SyncGoal
    | ReadState
    | SetTorque
    | ClearFaults
    | Stop
    | SetAddress
    | ReadProbe
    | SyncRead
)
Reply = StatusReply | PingReply | StateReply | ProbeReply | Nak
Message = Request | Reply


def to_bytes(message: Message) -> bytes:
    return message.to_frame().to_bytes()


class UnknownCommand(MicroServoCodecError):
    """The command code is not defined in this protocol version."""


class BadLength(MicroServoCodecError):
    """The payload length does not fit the command."""


_STATUS_ONLY = (Cmd.SET_GOAL, Cmd.TORQUE, Cmd.CLEAR_FAULTS, Cmd.STOP, Cmd.SET_ADDRESS)


def decode(frame: Frame) -> Message:
    """A frame as its typed message. Replies may carry extra trailing bytes (a newer
    minor version); they are ignored. Requests must have their exact length."""
    p, a, s, cmd = frame.payload, frame.addr, frame.seq, frame.command
    raw = frame.to_bytes

    def need(n: int, exact: bool) -> None:
        if len(p) < n or (exact and len(p) != n):
            raise BadLength(f"command 0x{cmd:02x} wants {n} payload bytes, got {len(p)}", raw())

    try:
        c = Cmd(cmd)
    except ValueError:
        raise UnknownCommand(f"unknown command 0x{cmd:02x}", raw()) from None
    if not frame.is_reply:
        if c == Cmd.PING:
            need(0, True)
            return Ping(a, s)
        if c == Cmd.SET_GOAL:
            need(6, True)
            goal, playtime = struct.unpack("<iH", p)
            return SetGoal(a, goal, playtime, s)
        if c == Cmd.SYNC_GOAL:
            if len(p) < 7 or (len(p) - 2) % 5:
                raise BadLength("SYNC_GOAL: playtime + 5 bytes per servo", raw())
            (playtime,) = struct.unpack_from("<H", p)
            goals = tuple(struct.unpack_from("<Bi", p, i) for i in range(2, len(p), 5))
            return SyncGoal(playtime, goals, s)
        if c == Cmd.READ_STATE:
            need(0, True)
            return ReadState(a, s)
        if c == Cmd.TORQUE:
            need(1, True)
            try:
                return SetTorque(a, TorqueMode(p[0]), s)
            except ValueError:
                raise MicroServoCodecError(f"torque mode {p[0]}", raw()) from None
        if c == Cmd.CLEAR_FAULTS:
            need(0, True)
            return ClearFaults(a, s)
        if c == Cmd.STOP:
            need(0, True)
            return Stop(a, s)
        if c == Cmd.SET_ADDRESS:
            need(1, True)
            return SetAddress(a, p[0], s)
        if c == Cmd.READ_PROBE:
            need(0, True)
            return ReadProbe(a, s)
        if c == Cmd.SYNC_READ:
            if not 1 <= len(p) <= MAX_SYNC_READ:
                raise BadLength(f"SYNC_READ: 1–{MAX_SYNC_READ} addresses", raw())
            return SyncRead(tuple(p), s)
        raise UnknownCommand("NAK is not a request", raw())
    if c in _STATUS_ONLY:
        need(2, False)
        return StatusReply(a, c, struct.unpack_from("<H", p)[0], s)
    if c == Cmd.PING:
        need(15, False)
        st, major, minor, kind, fw, lo, hi = struct.unpack_from("<HBBBHii", p)
        try:
            return PingReply(a, st, major, minor, JointKind(kind), fw, lo, hi, s)
        except ValueError:
            raise MicroServoCodecError(f"joint kind {kind}", raw()) from None
    if c == Cmd.READ_STATE:
        need(12, False)
        st, pos, vel, cur = struct.unpack_from("<Hiih", p)
        return StateReply(a, st, pos, vel, cur, s)
    if c == Cmd.READ_PROBE:
        need(9, False)
        st, reading, flags, counter = struct.unpack_from("<HHBI", p)
        return ProbeReply(a, st, reading, flags, counter, s)
    if c == Cmd.NAK:
        need(4, False)
        st, rejected, reason = struct.unpack_from("<HBB", p)
        try:
            return Nak(a, st, rejected, NakReason(reason), s)
        except ValueError:
            raise MicroServoCodecError(f"NAK reason {reason}", raw()) from None
    raise UnknownCommand(f"no reply defined for 0x{cmd:02x}", raw())


def decode_bytes(data: bytes) -> Message:
    return decode(Frame.from_bytes(data))


# ------------------------------------------------------------------- reassembly
@dataclass(frozen=True, slots=True)
class Garbage:
    data: bytes


@dataclass(frozen=True, slots=True)
class BadCrc:
    """A supposed frame failed its CRC: ``data`` are the two SOF bytes consumed."""

    data: bytes
    claimed_addr: int


Item = Frame | Garbage | BadCrc


class FrameReader:
    """Reassembly: ``feed(bytes) -> [Frame | Garbage | BadCrc]``, hunting for A5 5A.

    A bad CRC skips only the two start bytes of the supposed frame (a real frame
    may start inside it) and is reported once as :class:`BadCrc`; the bytes after
    that are hunted through again and end up in a frame or in :class:`Garbage`.
    While a supposed frame is incomplete, a complete CRC-valid frame already
    buffered after it wins (the start was false); otherwise the reader waits, and
    the client's timeout :meth:`flush` es it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.bad_crcs = 0
        self.frames = 0

    def __len__(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[Item]:
        self._buf += data
        buf = self._buf
        out: list[Item] = []
        skipped = bytearray()

        def flush_skipped() -> None:
            nonlocal skipped
            if skipped:
                out.append(Garbage(bytes(skipped)))
                self.garbage_bytes += len(skipped)
                skipped = bytearray()

        while True:
            start = buf.find(SOF)
            if start < 0:
                keep = 1 if buf.endswith(SOF[:1]) else 0
                skipped += buf[: len(buf) - keep]
                del buf[: len(buf) - keep]
                break
            skipped += buf[:start]
            del buf[:start]
            if len(buf) < 6:
                break
            n = buf[5]
            if n > MAX_PAYLOAD:
                skipped += buf[:1]
                del buf[:1]
                continue
            if len(buf) < OVERHEAD + n:
                # A false start (A5 5A in garbage) may claim a long frame and hide a
                # real one that is already complete further on: take that one.
                later = self._complete_frame_after_start(buf)
                if later < 0:
                    break
                skipped += buf[:later]
                del buf[:later]
                continue
            candidate = bytes(buf[: OVERHEAD + n])
            try:
                frame = Frame.from_bytes(candidate)
            except MicroServoCodecError:
                flush_skipped()
                out.append(BadCrc(candidate[:2], candidate[2]))
                self.bad_crcs += 1
                # report the two SOF bytes as the bad frame's start; rescan the rest
                del buf[:2]
                continue
            flush_skipped()
            del buf[: OVERHEAD + n]
            out.append(frame)
            self.frames += 1
        flush_skipped()
        return out

    @staticmethod
    def _complete_frame_after_start(buf: bytearray) -> int:
        i = buf.find(SOF, 1)
        while i >= 0:
            if len(buf) - i >= OVERHEAD and buf[i + 5] <= MAX_PAYLOAD:
                end = i + OVERHEAD + buf[i + 5]
                if end <= len(buf):
                    body = bytes(buf[i + 2 : end - 2])
                    if int.from_bytes(buf[end - 2 : end], "little") == crc16(body):
                        return i
            i = buf.find(SOF, i + 1)
        return -1

    def flush(self) -> bytes:
        data = bytes(self._buf)
        self._buf.clear()
        self.garbage_bytes += len(data)
        return data
