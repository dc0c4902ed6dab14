"""Dongbu HerkuleX packets (DRS-0101 / DRS-0201 / DRS-0402), pure and without I/O.

A packet is ``FF FF size pID cmd cs1 cs2 data…`` where ``size`` counts the whole
packet (7 with no data), ``cs1 = (size ^ pID ^ cmd ^ data…) & 0xFE`` and
``cs2 = ~cs1 & 0xFE``. Every ACK's command is the request's + 0x40 and ends with
the servo's status error and status detail bytes.

Three layers, each testable alone:

* :class:`Packet` — framing and checksums only (any command byte);
* the typed messages (:class:`RegisterWrite`, :class:`RegisterRead`,
  :class:`IJog`, :class:`SJog`, :class:`Stat`, :class:`Rollback`,
  :class:`Reboot`, :class:`ReadAck`, :class:`Ack`) with :func:`decode`;
* :class:`PacketReader`, the synchronous reassembly buffer that hunts for
  ``FF FF`` after garbage and reports what it skipped, so a recording stays complete.

The numbers (limits, command codes, the register maps, status bits, servo models) are in
:mod:`drivers.herkulex.tables` and re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import CodecError

# The protocol's numbers, re-exported (``X as X``): the codec's users import them from here.
# isort: off
from drivers.herkulex.tables import (
    ACK_OFFSET as ACK_OFFSET,
    BAUD_RATES as BAUD_RATES,
    BROADCAST_ID as BROADCAST_ID,
    DRS_0101 as DRS_0101,
    DRS_0402 as DRS_0402,
    EEP_BAUD_RATE as EEP_BAUD_RATE,
    EEP_RAM_OFFSET as EEP_RAM_OFFSET,
    EEP_READ_ONLY as EEP_READ_ONLY,
    EEP_SIZE as EEP_SIZE,
    FACTORY_ID as FACTORY_ID,
    HEADER as HEADER,
    MAX_ID as MAX_ID,
    MAX_PLAYTIME_TICKS as MAX_PLAYTIME_TICKS,
    MAX_READ_LENGTH as MAX_READ_LENGTH,
    MAX_SIZE as MAX_SIZE,
    MIN_SIZE as MIN_SIZE,
    MODELS as MODELS,
    RAM_SIZE as RAM_SIZE,
    SPEED_NEGATIVE as SPEED_NEGATIVE,
    TICK_S as TICK_S,
    AckPolicy as AckPolicy,
    Command as Command,
    JogFlag as JogFlag,
    Ram as Ram,
    ServoModel as ServoModel,
    StatusDetail as StatusDetail,
    StatusError as StatusError,
    TorqueMode as TorqueMode,
)
# isort: on


class HerkulexCodecError(CodecError):
    """A HerkuleX packet could not be encoded or decoded."""


def playtime_ticks(playtime_s: float) -> int:
    """Seconds → 11.2 ms ticks, clamped to what one byte holds."""
    return max(0, min(MAX_PLAYTIME_TICKS, round(playtime_s / TICK_S)))


def speed_jog(speed: int) -> int:
    """A signed speed (−1023…1023) as the JOG field of a speed-mode entry."""
    if not -1023 <= speed <= 1023:
        raise HerkulexCodecError(f"speed {speed} outside −1023…1023")
    return (-speed | SPEED_NEGATIVE) if speed < 0 else speed


def jog_speed(jog: int) -> int:
    """The JOG field of a speed-mode entry as a signed speed."""
    magnitude = jog & 0x03FF
    return -magnitude if jog & SPEED_NEGATIVE else magnitude


def checksums(size: int, pid: int, cmd: int, data: bytes) -> tuple[int, int]:
    x = size ^ pid ^ cmd
    for b in data:
        x ^= b
    cs1 = x & 0xFE
    return cs1, (~cs1) & 0xFE


def _byte(name: str, value: int) -> None:
    if not 0 <= value <= 0xFF:
        raise HerkulexCodecError(f"{name} {value} does not fit a byte")


@dataclass(frozen=True, slots=True)
class Packet:
    """One framed packet; ``cmd`` may be any byte (the servo reports unknown ones)."""

    pid: int
    cmd: int
    data: bytes = b""

    def __post_init__(self) -> None:
        _byte("pID", self.pid)
        _byte("cmd", self.cmd)
        if MIN_SIZE + len(self.data) > MAX_SIZE:
            raise HerkulexCodecError(f"packet of {MIN_SIZE + len(self.data)} bytes > {MAX_SIZE}")

    @property
    def size(self) -> int:
        return MIN_SIZE + len(self.data)

    def to_bytes(self) -> bytes:
        cs1, cs2 = checksums(self.size, self.pid, self.cmd, self.data)
        return HEADER + bytes((self.size, self.pid, self.cmd, cs1, cs2)) + self.data

    @classmethod
    def from_bytes(cls, frame: bytes) -> Packet:
        if len(frame) < MIN_SIZE:
            raise HerkulexCodecError("packet shorter than 7 bytes", frame)
        if frame[:2] != HEADER:
            raise HerkulexCodecError("packet does not start with FF FF", frame)
        size, pid, cmd, cs1, cs2 = frame[2:7]
        if size != len(frame):
            raise HerkulexCodecError(f"size byte {size} but {len(frame)} bytes", frame)
        if size > MAX_SIZE:
            raise HerkulexCodecError(f"size {size} > {MAX_SIZE}", frame)
        data = bytes(frame[7:])
        if (cs1, cs2) != checksums(size, pid, cmd, data):
            raise HerkulexChecksumError("checksum mismatch", bytes(frame))
        return cls(pid, cmd, data)


class HerkulexChecksumError(HerkulexCodecError):
    """The packet was framed correctly but its checksums do not match."""


# ---------------------------------------------------------------- typed messages

Memory = Literal["ram", "eep"]


@dataclass(frozen=True, slots=True)
class RegisterWrite:
    """EEP_WRITE / RAM_WRITE: ``[addr, len, bytes…]`` (little-endian values)."""

    pid: int
    addr: int
    data: bytes
    memory: Memory = "ram"

    @property
    def command(self) -> Command:
        return Command.RAM_WRITE if self.memory == "ram" else Command.EEP_WRITE

    def to_packet(self) -> Packet:
        _byte("address", self.addr)
        if not self.data:
            raise HerkulexCodecError("a write carries at least one byte")
        return Packet(self.pid, self.command, bytes((self.addr, len(self.data))) + self.data)

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class RegisterRead:
    """EEP_READ / RAM_READ: ``[addr, len]``."""

    pid: int
    addr: int
    length: int
    memory: Memory = "ram"

    @property
    def command(self) -> Command:
        return Command.RAM_READ if self.memory == "ram" else Command.EEP_READ

    def to_packet(self) -> Packet:
        _byte("address", self.addr)
        if not 1 <= self.length <= MAX_READ_LENGTH:
            raise HerkulexCodecError(f"read length {self.length} out of range")
        return Packet(self.pid, self.command, bytes((self.addr, self.length)))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class IJogEntry:
    """One servo of an I_JOG: JOG_LSB, JOG_MSB, SET, ID, PLAYTIME."""

    pid: int
    jog: int
    flags: int
    playtime_ticks: int


@dataclass(frozen=True, slots=True)
class SJogEntry:
    """One servo of an S_JOG: JOG_LSB, JOG_MSB, SET, ID."""

    pid: int
    jog: int
    flags: int


def _check_jog(pid: int, jog: int, flags: int) -> None:
    _byte("servo ID", pid)
    _byte("SET", flags)
    if not 0 <= jog <= 0xFFFF:
        raise HerkulexCodecError(f"JOG {jog} does not fit 16 bits")


@dataclass(frozen=True, slots=True)
class IJog:
    """Independent jog: each servo has its own playtime. Usually sent to the broadcast ID."""

    entries: tuple[IJogEntry, ...]
    pid: int = BROADCAST_ID

    def to_packet(self) -> Packet:
        if not self.entries:
            raise HerkulexCodecError("an I_JOG needs at least one servo")
        out = bytearray()
        for e in self.entries:
            _check_jog(e.pid, e.jog, e.flags)
            _byte("playtime", e.playtime_ticks)
            out += bytes((e.jog & 0xFF, e.jog >> 8, e.flags, e.pid, e.playtime_ticks))
        return Packet(self.pid, Command.I_JOG, bytes(out))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class SJog:
    """Synchronised jog: one playtime for every servo in the packet."""

    playtime_ticks: int
    entries: tuple[SJogEntry, ...]
    pid: int = BROADCAST_ID

    def to_packet(self) -> Packet:
        if not self.entries:
            raise HerkulexCodecError("an S_JOG needs at least one servo")
        _byte("playtime", self.playtime_ticks)
        out = bytearray((self.playtime_ticks,))
        for e in self.entries:
            _check_jog(e.pid, e.jog, e.flags)
            out += bytes((e.jog & 0xFF, e.jog >> 8, e.flags, e.pid))
        return Packet(self.pid, Command.S_JOG, bytes(out))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class Stat:
    pid: int

    def to_packet(self) -> Packet:
        return Packet(self.pid, Command.STAT)

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class Reboot:
    pid: int

    def to_packet(self) -> Packet:
        return Packet(self.pid, Command.REBOOT)

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class Rollback:
    """Factory reset; the skip flags keep the ID and the baud rate."""

    pid: int
    skip_id: bool = True
    skip_baud: bool = True

    def to_packet(self) -> Packet:
        return Packet(self.pid, Command.ROLLBACK, bytes((int(self.skip_id), int(self.skip_baud))))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


@dataclass(frozen=True, slots=True)
class ReadAck:
    """EEP_READ / RAM_READ ACK: ``[addr, len, data…, status error, status detail]``."""

    pid: int
    addr: int
    data: bytes
    status_error: int
    status_detail: int
    memory: Memory = "ram"

    @property
    def command(self) -> int:
        req = Command.RAM_READ if self.memory == "ram" else Command.EEP_READ
        return req + ACK_OFFSET

    def to_packet(self) -> Packet:
        _byte("address", self.addr)
        _byte("status error", self.status_error)
        _byte("status detail", self.status_detail)
        body = bytes((self.addr, len(self.data))) + self.data
        return Packet(self.pid, self.command, body + bytes((self.status_error, self.status_detail)))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()

    def u16(self, offset: int = 0) -> int:
        return int.from_bytes(self.data[offset : offset + 2], "little")

    def i16(self, offset: int = 0) -> int:
        return int.from_bytes(self.data[offset : offset + 2], "little", signed=True)


@dataclass(frozen=True, slots=True)
class Ack:
    """Every other ACK (writes, jogs, STAT, ROLLBACK, REBOOT): ``[status error, status detail]``."""

    pid: int
    request: Command
    status_error: int
    status_detail: int

    @property
    def command(self) -> int:
        return self.request + ACK_OFFSET

    def to_packet(self) -> Packet:
        _byte("status error", self.status_error)
        _byte("status detail", self.status_detail)
        if self.request in (Command.EEP_READ, Command.RAM_READ):
            raise HerkulexCodecError("a read is acknowledged with a ReadAck")
        return Packet(self.pid, self.command, bytes((self.status_error, self.status_detail)))

    def to_bytes(self) -> bytes:
        return self.to_packet().to_bytes()


Request = RegisterWrite | RegisterRead | IJog | SJog | Stat | Reboot | Rollback
Reply = ReadAck | Ack
Message = Request | Reply


class UnknownCommand(HerkulexCodecError):
    """The command byte is not one of the nine requests or their ACKs."""


def decode(packet: Packet) -> Message:
    """A checksummed packet as its typed message; :class:`HerkulexCodecError` if malformed."""
    cmd, d, pid = packet.cmd, packet.data, packet.pid
    raw = packet.to_bytes
    if cmd in (Command.EEP_WRITE, Command.RAM_WRITE):
        if len(d) < 3 or d[1] != len(d) - 2:
            raise HerkulexCodecError("write: length byte does not match the data", raw())
        mem: Memory = "ram" if cmd == Command.RAM_WRITE else "eep"
        return RegisterWrite(pid, d[0], bytes(d[2:]), mem)
    if cmd in (Command.EEP_READ, Command.RAM_READ):
        if len(d) != 2 or d[1] == 0:
            raise HerkulexCodecError("read: expected [addr, len>0]", raw())
        return RegisterRead(pid, d[0], d[1], "ram" if cmd == Command.RAM_READ else "eep")
    if cmd == Command.I_JOG:
        if not d or len(d) % 5:
            raise HerkulexCodecError("I_JOG: data is not a multiple of 5 bytes", raw())
        return IJog(
            tuple(
                IJogEntry(d[i + 3], d[i] | d[i + 1] << 8, d[i + 2], d[i + 4])
                for i in range(0, len(d), 5)
            ),
            pid,
        )
    if cmd == Command.S_JOG:
        if len(d) < 5 or (len(d) - 1) % 4:
            raise HerkulexCodecError("S_JOG: data is not playtime + 4 bytes per servo", raw())
        return SJog(
            d[0],
            tuple(SJogEntry(d[i + 3], d[i] | d[i + 1] << 8, d[i + 2]) for i in range(1, len(d), 4)),
            pid,
        )
    if cmd in (Command.STAT, Command.REBOOT):
        if d:
            raise HerkulexCodecError(f"{Command(cmd).name}: carries no data", raw())
        return Stat(pid) if cmd == Command.STAT else Reboot(pid)
    if cmd == Command.ROLLBACK:
        if len(d) != 2 or d[0] > 1 or d[1] > 1:
            raise HerkulexCodecError("ROLLBACK: expected [id skip, baud skip]", raw())
        return Rollback(pid, bool(d[0]), bool(d[1]))
    if cmd in (Command.EEP_READ + ACK_OFFSET, Command.RAM_READ + ACK_OFFSET):
        if len(d) < 5 or d[1] != len(d) - 4:
            raise HerkulexCodecError("read ACK: length byte does not match the data", raw())
        mem = "ram" if cmd == Command.RAM_READ + ACK_OFFSET else "eep"
        return ReadAck(pid, d[0], bytes(d[2:-2]), d[-2], d[-1], mem)
    if ACK_OFFSET + Command.EEP_WRITE <= cmd <= ACK_OFFSET + Command.REBOOT:
        if len(d) != 2:
            raise HerkulexCodecError("ACK: expected [status error, status detail]", raw())
        return Ack(pid, Command(cmd - ACK_OFFSET), d[0], d[1])
    raise UnknownCommand(f"unknown command 0x{cmd:02x}", raw())


def decode_bytes(frame: bytes) -> Message:
    return decode(Packet.from_bytes(frame))


def encode(message: Message) -> bytes:
    return message.to_bytes()


# ------------------------------------------------------------------- reassembly


@dataclass(frozen=True, slots=True)
class Garbage:
    """Bytes the reader skipped while hunting for a header (kept for the recording)."""

    data: bytes


@dataclass(frozen=True, slots=True)
class BadChecksum:
    """A complete packet whose checksums do not match (the whole claimed packet)."""

    data: bytes

    @property
    def pid(self) -> int:
        return self.data[3]


Item = Packet | Garbage | BadChecksum


class PacketReader:
    """Reassembly: ``feed(bytes) -> [Packet | Garbage | BadChecksum]``, resynchronising on FF FF.

    A header is accepted only when its size is 7–223 and ``cs2 == ~cs1 & 0xFE``
    (checkable before the data arrive), so a stray FF FF in garbage rarely stalls it;
    :meth:`flush` hands back whatever is pending (the client calls it on a timeout).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.bad_checksums = 0
        self.packets = 0

    def __len__(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[Item]:
        self._buf += data
        out: list[Item] = []
        skipped = bytearray()
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a trailing FF: it may be the first half of a header
                keep = 1 if buf.endswith(b"\xff") else 0
                skipped += buf[: len(buf) - keep]
                del buf[: len(buf) - keep]
                break
            if start:
                skipped += buf[:start]
                del buf[:start]
            if len(buf) < MIN_SIZE:
                break
            size, cs1, cs2 = buf[2], buf[5], buf[6]
            if not MIN_SIZE <= size <= MAX_SIZE or (cs1 & 1) or cs2 != (~cs1) & 0xFE:
                skipped += buf[:1]
                del buf[:1]
                continue
            if len(buf) < size:
                # a false header may claim a long packet and hide a complete one after it
                later = self._complete_packet_after_start(buf)
                if later < 0:
                    break
                skipped += buf[:later]
                del buf[:later]
                continue
            frame = bytes(buf[:size])
            del buf[:size]
            if skipped:
                out.append(Garbage(bytes(skipped)))
                self.garbage_bytes += len(skipped)
                skipped = bytearray()
            try:
                out.append(Packet.from_bytes(frame))
                self.packets += 1
            except HerkulexCodecError:
                out.append(BadChecksum(frame))
                self.bad_checksums += 1
        if skipped:
            out.append(Garbage(bytes(skipped)))
            self.garbage_bytes += len(skipped)
        return out

    @staticmethod
    def _complete_packet_after_start(buf: bytearray) -> int:
        i = buf.find(HEADER, 1)
        while i >= 0:
            if len(buf) - i >= MIN_SIZE:
                size = buf[i + 2]
                if MIN_SIZE <= size <= len(buf) - i:
                    try:
                        Packet.from_bytes(bytes(buf[i : i + size]))
                        return i
                    except HerkulexCodecError:
                        pass
            i = buf.find(HEADER, i + 1)
        return -1

    def flush(self) -> bytes:
        """Drop and return the partial packet held back (after a timeout)."""
        data = bytes(self._buf)
        self._buf.clear()
        self.garbage_bytes += len(data)
        return data
