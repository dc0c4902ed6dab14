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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Literal

from drivers.common.errors import CodecError

HEADER = b"\xff\xff"
MIN_SIZE = 7
MAX_SIZE = 223
"""Largest packet the servos accept (manual: 223 bytes)."""
BROADCAST_ID = 0xFE
FACTORY_ID = 0xFD
MAX_ID = 0xFD
TICK_S = 0.0112
"""Playtime and periods are counted in 11.2 ms ticks."""
MAX_PLAYTIME_TICKS = 255
RAM_SIZE = 74
EEP_SIZE = 54
SPEED_NEGATIVE = 0x4000
"""In speed mode the JOG field is a 0–1023 magnitude with this bit for the negative direction."""


class HerkulexCodecError(CodecError):
    """A HerkuleX packet could not be encoded or decoded."""


class Command(IntEnum):
    EEP_WRITE = 0x01
    EEP_READ = 0x02
    RAM_WRITE = 0x03
    RAM_READ = 0x04
    I_JOG = 0x05
    S_JOG = 0x06
    STAT = 0x07
    ROLLBACK = 0x08
    REBOOT = 0x09

    @property
    def ack(self) -> int:
        return int(self) + 0x40


ACK_OFFSET = 0x40


class Ram(IntEnum):
    """RAM register addresses (RAM 0–47 mirror EEP 6–53)."""

    ID = 0
    ACK_POLICY = 1
    ALARM_LED_POLICY = 2
    TORQUE_POLICY = 3
    MAX_TEMPERATURE = 5
    MIN_VOLTAGE = 6
    MAX_VOLTAGE = 7
    ACCELERATION_RATIO = 8
    MAX_ACCELERATION_TIME = 9
    DEAD_ZONE = 10
    SATURATOR_OFFSET = 11
    SATURATOR_SLOPE = 12
    PWM_OFFSET = 14
    MIN_PWM = 15
    MAX_PWM = 16
    OVERLOAD_PWM_THRESHOLD = 18
    MIN_POSITION = 20
    MAX_POSITION = 22
    POSITION_KP = 24
    POSITION_KD = 26
    POSITION_KI = 28
    POSITION_FEEDFORWARD_1ST_GAIN = 30
    POSITION_FEEDFORWARD_2ND_GAIN = 32
    LED_BLINK_PERIOD = 38
    ADC_FAULT_CHECK_PERIOD = 39
    PACKET_GARBAGE_CHECK_PERIOD = 40
    STOP_DETECTION_PERIOD = 41
    OVERLOAD_DETECTION_PERIOD = 42
    STOP_THRESHOLD = 43
    INPOSITION_MARGIN = 44
    CALIBRATION_DIFFERENCE = 47
    STATUS_ERROR = 48
    STATUS_DETAIL = 49
    TORQUE_CONTROL = 52
    LED_CONTROL = 53
    VOLTAGE = 54
    TEMPERATURE = 55
    CONTROL_MODE = 56
    TICK = 57
    CALIBRATED_POSITION = 58
    ABSOLUTE_POSITION = 60
    DIFFERENTIAL_POSITION = 62
    PWM = 64
    ABSOLUTE_GOAL_POSITION = 68
    DESIRED_TRAJECTORY_POSITION = 70


EEP_RAM_OFFSET = 6
"""EEP address = RAM address + 6 for the mirrored registers."""
EEP_READ_ONLY = range(0, 4)
"""EEP 0–3: model number and firmware version, read only."""

EEP_BAUD_RATE = 4
"""EEP 4: the line speed, a code from :data:`BAUD_RATES` (effective at the next REBOOT)."""

BAUD_RATES: dict[int, int] = {
    0x02: 666666,
    0x03: 500000,
    0x04: 400000,
    0x07: 250000,
    0x09: 200000,
    0x10: 115200,
    0x22: 57600,
}
"""EEP 4 code → bit/s, as the DRS-0101/0201 manual lists them (factory: 0x10, 115200)."""
MAX_READ_LENGTH = MAX_SIZE - 11
"""Most register bytes one read ACK can carry (223 − header, addr, len, two status bytes)."""


class AckPolicy(IntEnum):
    NEVER = 0
    """Only STAT answers."""
    READS = 1
    """Reads and STAT answer (factory default)."""
    ALWAYS = 2


class TorqueMode(IntEnum):
    FREE = 0x00
    BRAKE = 0x40
    ON = 0x60


class StatusError(IntFlag):
    INPUT_VOLTAGE = 0x01
    POT_LIMIT = 0x02
    TEMPERATURE = 0x04
    INVALID_PACKET = 0x08
    OVERLOAD = 0x10
    DRIVER_FAULT = 0x20
    EEP_DISTORTED = 0x40


class StatusDetail(IntFlag):
    MOVING = 0x01
    IN_POSITION = 0x02
    CHECKSUM_ERROR = 0x04
    UNKNOWN_COMMAND = 0x08
    REGISTER_RANGE = 0x10
    GARBAGE = 0x20
    MOTOR_ON = 0x40


class JogFlag(IntFlag):
    """The SET byte of each jog entry."""

    NONE = 0x00
    STOP = 0x01
    SPEED_MODE = 0x02
    GREEN = 0x04
    BLUE = 0x08
    RED = 0x10
    INVALID = 0x20


@dataclass(frozen=True, slots=True)
class ServoModel:
    """Position scale of one HerkuleX model."""

    name: str
    deg_per_count: float
    centre_count: int
    max_count: int
    position_mask: int
    """Bits of the position registers that carry the position (the rest are flags)."""
    max_speed_deg_s: float

    def counts_to_rad(self, counts: int | float) -> float:
        return math.radians((counts - self.centre_count) * self.deg_per_count)

    def rad_to_counts(self, angle_rad: float) -> int:
        counts = round(self.centre_count + math.degrees(angle_rad) / self.deg_per_count)
        return max(0, min(self.max_count, counts))

    def rad_per_count(self) -> float:
        return math.radians(self.deg_per_count)


DRS_0101 = ServoModel("DRS-0101", 0.325, 512, 1023, 0x03FF, 360.0)
DRS_0402 = ServoModel("DRS-0402", 0.02778, 16384, 32767, 0x7FFF, 360.0)
MODELS = {m.name: m for m in (DRS_0101, DRS_0402)}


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
