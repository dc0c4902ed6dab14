"""GeoCOM ASCII RPC (Leica TPS1200+/MS50) over RS-232: pure codec, no I/O.

Request ``[LF]%R1Q,<rpc>[,<trid>[,<crc>]]:<p1>,<p2>…<CR><LF>``; reply
``%R1P,<com_rc>,<trid>[,<crc>]:<rc>[,<v1>,…]<CR><LF>``. The optional checksum is
CRC-16/ARC (poly 0xA001 reflected, init 0, check value 0xBB3D over ``b"123456789"``)
in decimal, computed over the message text with the ``,<crc>`` field removed and
without the line terminator (as geocompy does). Numbers are ASCII decimals, strings
double-quoted (a string may hold commas; it cannot hold a double quote), bytes as
two hex digits in single quotes (``'0C'``); a leading LF clears the instrument's input
buffer.

:class:`LineBuffer` splits the byte stream into lines, starting each at the last
``%R1`` marker so garbage before a message is skipped, and bounds its memory.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

from drivers.common.errors import CodecError

MAX_LINE = 1024
MAX_TRID = 1 << 15


class GeoComCodecError(CodecError):
    """A GeoCOM line could not be encoded or decoded."""


class GeoComChecksumError(GeoComCodecError):
    """The line carries a CRC that does not match its text."""

    def __init__(self, message: str, frame: bytes, trid: int | None) -> None:
        super().__init__(message, frame)
        self.trid = trid


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _crc_table()


def crc16_arc(data: bytes) -> int:
    """CRC-16/ARC; ``crc16_arc(b"123456789") == 0xBB3D``."""
    crc = 0
    for b in data:
        crc = _TABLE[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc


class Rc(enum.IntEnum):
    """The GeoCOM return codes this driver and its emulator use (GRC_…)."""

    OK = 0
    UNDEFINED = 1
    IVPARAM = 2
    NOT_IMPL = 5
    TMC_NO_FULL_CORRECTION = 1283
    TMC_ACCURACY_GUARANTEE = 1284
    TMC_ANGLE_OK = 1285
    TMC_ANGLE_NO_FULL_CORRECTION = 1288
    TMC_ANGLE_ACCURACY_GUARANTEE = 1289
    TMC_ANGLE_ERROR = 1290
    TMC_DIST_ERROR = 1292
    TMC_BUSY = 1293
    MOT_NOT_LOCK = 1799
    COM_TIMEDOUT = 3077
    COM_WRONG_FORMAT = 3078
    COM_CANT_DECODE_REQ = 3080
    COM_PROC_UNAVAIL = 3081
    COM_SRVR_RX_CHECKSUM_ERROR = 3101
    AUT_NO_TARGET = 8710
    AUT_MULTIPLE_TARGETS = 8711
    AUT_NOT_ENABLED = 8714
    AUT_NO_LOCK = 8725


def rc_name(code: int) -> str:
    try:
        return Rc(code).name
    except ValueError:
        return f"RC_{code}"


class Rpc(enum.IntEnum):
    COM_NullProc = 0
    COM_SetDoublePrecision = 107
    COM_GetDoublePrecision = 108
    COM_GetSWVersion = 110
    TMC_GetAngle1 = 2003
    TMC_DoMeasure = 2008
    TMC_GetStation = 2009
    TMC_SetStation = 2010
    TMC_GetHeight = 2011
    TMC_SetHeight = 2012
    TMC_SetEdmMode = 2020
    TMC_GetEdmMode = 2021
    TMC_GetPrismCorr = 2023
    TMC_SetPrismCorr = 2024
    TMC_GetFace = 2026
    TMC_GetCoordinate = 2082
    TMC_GetAngle5 = 2107
    TMC_GetSimpleMea = 2108
    TMC_SetOrientation = 2113
    TMC_GetSimpleCoord = 2116
    TMC_QuickDist = 2117
    TMC_GetFullMeas = 2167
    CSV_GetInstrumentNo = 5003
    CSV_GetInstrumentName = 5004
    CSV_GetDateTime = 5008
    CSV_GetIntTemp = 5011
    CSV_GetSWVersion = 5034
    CSV_GetDeviceConfig = 5035
    CSV_CheckPower = 5039
    MOT_ReadLockStatus = 6021
    AUT_LockIn = 9013
    AUT_MakePositioning = 9027
    AUT_ChangeFace = 9028
    AUT_Search = 9029
    AUT_FineAdjust = 9037
    BAP_SetPrismType = 17008
    BAP_GetPrismType = 17009
    BAP_MeasDistanceAngle = 17017
    BAP_SetMeasPrg = 17019
    BAP_SearchTarget = 17020
    AUS_SetUserAtrState = 18005
    AUS_GetUserAtrState = 18006
    AUS_SetUserLockState = 18007
    AUS_GetUserLockState = 18008


_REQ = re.compile(r"^%R1Q,(\d+)(?:,(\d+))?(?:,(\d+))?:(.*)$")
_REP = re.compile(r"^%R1P,(\d+),(\d+)(?:,(\d+))?:(\d+)(?:,(.*))?$")
_VALUE = re.compile(r'^(?:-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|"[^"]*"|\'[0-9A-Fa-f]+\')$')
_TOKEN = re.compile(r'"[^"]*"|[^,]*')
_LAX_HEAD = re.compile(rb"^%R1Q,\d+,(\d+)(,\d+)?(?=[,:])")


def format_float(x: float, precision: int = 15) -> str:
    """A double as GeoCOM writes it: fixed point, trailing zeros trimmed, at least one decimal."""
    if not math.isfinite(x):
        raise GeoComCodecError(f"cannot encode non-finite {x}")
    text = f"{round(x, precision):.{precision}f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _split_values(text: str, line: bytes) -> tuple[str, ...]:
    """Values split at the commas that are not inside a double-quoted string."""
    if text == "":
        return ()
    values: list[str] = []
    i = 0
    while True:
        m = _TOKEN.match(text, i)
        assert m is not None  # the pattern matches the empty string
        v = m.group(0)
        if not _VALUE.match(v):
            raise GeoComCodecError(f"bad value {v!r}", line)
        values.append(v)
        i = m.end()
        if i == len(text):
            return tuple(values)
        if text[i] != ",":
            raise GeoComCodecError(f"text after value {v!r}", line)
        i += 1


def request_head(line: bytes) -> tuple[int | None, bool]:
    """The transaction id and CRC flag of a request line that did not decode, where readable.

    An instrument answers an unreadable request with COM_WRONG_FORMAT under the request's
    own transaction id, so the client can match the error to its request.
    """
    m = _LAX_HEAD.match(line)
    if m is None:
        return None, False
    trid = int(m.group(1))
    return (trid if trid < MAX_TRID else None), m.group(2) is not None


def _decode(line: bytes) -> str:
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError as exc:
        raise GeoComCodecError("non-ASCII bytes", line) from exc
    return text.strip("\r\n")


@dataclass(frozen=True, slots=True)
class GeoComRequest:
    rpc: int
    params: tuple[str, ...] = ()
    trid: int | None = None
    use_crc: bool = False

    def text(self) -> str:
        head = f"%R1Q,{self.rpc}" + ("" if self.trid is None else f",{self.trid}")
        body = ":" + ",".join(self.params)
        if not self.use_crc:
            return head + body
        if self.trid is None:
            raise GeoComCodecError("a CRC request needs a transaction id")
        return f"{head},{crc16_arc((head + body).encode('ascii'))}{body}"

    def to_bytes(self, clear_first: bool = True) -> bytes:
        """The request line; with ``clear_first`` a leading LF flushes the instrument's buffer."""
        return (b"\n" if clear_first else b"") + self.text().encode("ascii") + b"\r\n"

    @classmethod
    def from_bytes(cls, line: bytes) -> GeoComRequest:
        text = _decode(line)
        m = _REQ.match(text)
        if not m:
            raise GeoComCodecError("not a GeoCOM request", line)
        rpc_s, trid_s, crc_s, params = m.groups()
        trid = None if trid_s is None else int(trid_s)
        if crc_s is not None:
            unsigned = f"%R1Q,{rpc_s},{trid_s}:{params}"
            if int(crc_s) != crc16_arc(unsigned.encode("ascii")):
                raise GeoComChecksumError("request CRC mismatch", line, trid)
        return cls(int(rpc_s), _split_values(params, line), trid, crc_s is not None)


@dataclass(frozen=True, slots=True)
class GeoComReply:
    rc: int
    values: tuple[str, ...] = ()
    trid: int = 0
    com_rc: int = 0
    use_crc: bool = False

    def text(self) -> str:
        head = f"%R1P,{self.com_rc},{self.trid}"
        body = f":{self.rc}" + "".join("," + v for v in self.values)
        if not self.use_crc:
            return head + body
        return f"{head},{crc16_arc((head + body).encode('ascii'))}{body}"

    def to_bytes(self) -> bytes:
        return self.text().encode("ascii") + b"\r\n"

    @classmethod
    def from_bytes(cls, line: bytes) -> GeoComReply:
        text = _decode(line)
        m = _REP.match(text)
        if not m:
            raise GeoComCodecError("not a GeoCOM reply", line)
        com_s, trid_s, crc_s, rc_s, values = m.groups()
        if crc_s is not None:
            unsigned = f"%R1P,{com_s},{trid_s}:{rc_s}" + ("" if values is None else "," + values)
            if int(crc_s) != crc16_arc(unsigned.encode("ascii")):
                raise GeoComChecksumError("reply CRC mismatch", line, int(trid_s))
        return cls(
            int(rc_s),
            _split_values(values or "", line) if values is not None else (),
            int(trid_s),
            int(com_s),
            crc_s is not None,
        )

    # typed access to the values
    def floats(self, n: int) -> tuple[float, ...]:
        return tuple(self.number(i) for i in range(n))

    def number(self, i: int) -> float:
        try:
            x = float(self.values[i])
        except (IndexError, ValueError) as exc:
            raise GeoComCodecError(f"value {i} of {self.values} is not a number") from exc
        if not math.isfinite(x):
            raise GeoComCodecError(f"value {i} of {self.values} is not finite")
        return x

    def integer(self, i: int) -> int:
        try:
            return int(self.values[i])
        except (IndexError, ValueError) as exc:
            raise GeoComCodecError(f"value {i} of {self.values} is not an integer") from exc

    def string(self, i: int) -> str:
        try:
            v = self.values[i]
        except IndexError as exc:
            raise GeoComCodecError(f"no value {i} in {self.values}") from exc
        if len(v) < 2 or v[0] != '"' or v[-1] != '"':
            raise GeoComCodecError(f"value {i} ({v!r}) is not a string")
        return v[1:-1]


def quote(s: str) -> str:
    if '"' in s or not s.isascii() or not s.isprintable():
        raise GeoComCodecError(f"cannot encode string {s!r}")
    return f'"{s}"'


@dataclass(frozen=True, slots=True)
class Coordinate:
    """TMC_GetCoordinate's eight values: the prism in the instrument's E/N/H (m)."""

    east_m: float
    north_m: float
    height_m: float
    time_ms: int
    east_cont_m: float
    north_cont_m: float
    height_cont_m: float
    time_cont_ms: int

    @classmethod
    def of(cls, reply: GeoComReply) -> Coordinate:
        if len(reply.values) != 8:
            raise GeoComCodecError(f"TMC_GetCoordinate gives 8 values, got {len(reply.values)}")
        e, n, h = reply.floats(3)
        ec, nc, hc = (reply.number(i) for i in (4, 5, 6))
        return cls(e, n, h, reply.integer(3), ec, nc, hc, reply.integer(7))

    def values(self, precision: int = 15) -> tuple[str, ...]:
        f = format_float
        return (
            f(self.east_m, precision),
            f(self.north_m, precision),
            f(self.height_m, precision),
            str(self.time_ms),
            f(self.east_cont_m, precision),
            f(self.north_cont_m, precision),
            f(self.height_cont_m, precision),
            str(self.time_cont_ms),
        )


class LineBuffer:
    """Splits a byte stream into GeoCOM lines; skips garbage; never grows past ``max_line``.

    A line is returned from its last ``%R1`` marker; lines without a marker are counted
    in ``discarded_lines`` (empty lines, such as the LF that clears the buffer, are not).
    """

    def __init__(self, max_line: int = MAX_LINE) -> None:
        self._buf = bytearray()
        self.max_line = max_line
        self.discarded_bytes = 0
        self.discarded_lines = 0
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        lines: list[bytes] = []
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                break
            raw = bytes(self._buf[:i]).rstrip(b"\r")
            del self._buf[: i + 1]
            if not raw.strip():
                continue
            start = raw.rfind(b"%R1")
            if start < 0:
                self.discarded_lines += 1
                self.discarded_bytes += len(raw)
                continue
            self.discarded_bytes += start
            lines.append(raw[start:])
        if len(self._buf) > self.max_line:
            self.overflows += 1
            self.discarded_bytes += len(self._buf)
            self._buf.clear()
        return lines


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vec3 = tuple[float, float, float]


def rotation_e_b(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Matrix3:
    """Rotation of the body frame {B} in the site frame {E} (ENU), Z-Y-X Euler angles.

    R = Rz(yaw)·Ry(pitch)·Rx(roll): the convention of the HIL world's ``rpy_rad``. Shared by
    the client (lever-arm compensation) and the emulator (where the prism is).
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def rotate(r: Matrix3, v: Vec3) -> Vec3:
    return (
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    )
