"""PX4's version and parameters read over MAVLink directly: for bring-up and preflight.

The daemon's :class:`drivers.autopilot.client.AutopilotLink` flies through MAVSDK and reads
no parameters; the bring-up tool and the preflight check need a few of them and
AUTOPILOT_VERSION, nothing else, so this is the parameter microservice's read side on
pymavlink's codec (no MAVSDK, no telemetry streams): ``PARAM_REQUEST_READ`` by name, one
``PARAM_VALUE`` back; ``MAV_CMD_REQUEST_MESSAGE`` for AUTOPILOT_VERSION.

PX4 encodes integer parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
an INT32's four bytes travel in PARAM_VALUE's float field; :func:`decode_param_value` turns
them back into an ``int``. A REAL32 comes back as a ``float``.

URLs as MAVSDK spells them: ``udpin://host:port`` (listen; the autopilot's peer is learnt
from its first datagram), ``udpout://host:port`` / ``udp://host:port`` (send there), and
``serial:///dev/ttyX:baud``. Every wait has a timeout; a parameter the autopilot does not
answer for is reported missing, not an error.
"""

from __future__ import annotations

import asyncio
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.common.errors import DeviceTimeout, DriverError, NotConnected
from drivers.common.transport import SerialLink

GCS_SYSTEM_ID = 254
"""A system id of our own, apart from the daemon's MAVSDK (245) and a ground station (255)."""
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

_INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}


class ParamReaderError(DriverError):
    pass


class ParamReaderTimeout(DeviceTimeout, ParamReaderError):
    pass


def decode_param_value(value: float, param_type: int) -> int | float:
    """PARAM_VALUE's float field as PX4 meant it (bytewise for the integer types)."""
    fmt = _INT_TYPES.get(param_type)
    if fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    size = struct.calcsize(fmt)
    return int(struct.unpack(fmt, raw[:size])[0])


@dataclass(frozen=True)
class AutopilotVersion:
    major: int
    minor: int
    patch: int
    release: str
    git_hash: str
    vendor_id: int
    product_id: int
    system_id: int

    def __str__(self) -> str:
        return f"PX4 v{self.major}.{self.minor}.{self.patch} {self.release} (git {self.git_hash})"

    @classmethod
    def of(cls, msg: Any) -> AutopilotVersion:
        v = int(msg.flight_sw_version)
        custom = bytes(msg.flight_custom_version)
        return cls(
            (v >> 24) & 0xFF,
            (v >> 16) & 0xFF,
            (v >> 8) & 0xFF,
            VERSION_TYPES.get(v & 0xFF, f"type {v & 0xFF}"),
            custom.rstrip(b"\0").hex() or "-",
            int(msg.vendor_id),
            int(msg.product_id),
            int(msg.get_srcSystem()),
        )


class ParamReader:
    """Sans-IO: :meth:`feed` the bytes the autopilot sent; requests come from the methods."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
        self.mav.robust_parsing = True
        self.target: tuple[int, int] | None = None
        """(system, component) of the autopilot, from its first HEARTBEAT."""
        self.params: dict[str, int | float] = {}
        self.version: AutopilotVersion | None = None
        self.bad_bytes = 0

    def feed(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_bytes += len(data)
            return
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.bad_bytes += len(msg.get_msgbuf())
            elif kind == "HEARTBEAT":
                if self.target is None and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    self.target = (msg.get_srcSystem(), msg.get_srcComponent())
            elif kind == "PARAM_VALUE":
                name = (
                    msg.param_id.rstrip("\0")
                    if isinstance(msg.param_id, str)
                    else (msg.param_id.decode("ascii", "replace").rstrip("\0"))
                )
                self.params[name] = decode_param_value(msg.param_value, msg.param_type)
            elif kind == "AUTOPILOT_VERSION":
                self.version = AutopilotVersion.of(msg)

    def request_param(self, name: str) -> bytes:
        sysid, compid = self.target or (1, 1)
        msg = self.mav.param_request_read_encode(sysid, compid, name.encode(), -1)
        return bytes(msg.pack(self.mav))

    def request_version(self) -> bytes:
        sysid, compid = self.target or (1, 1)
        msg = self.mav.command_long_encode(
            sysid,
            compid,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        return bytes(msg.pack(self.mav))

    def heartbeat(self) -> bytes:
        msg = self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        return bytes(msg.pack(self.mav))


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, client: MavlinkParams) -> None:
        self.client = client

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        if self.client._peer is None:
            self.client._peer = addr
        self.client._on_data(data)


class MavlinkParams:
    """One connection for a few reads; ``async with`` opens and closes it."""

    def __init__(self, url: str, *, request_timeout_s: float = 0.5, retries: int = 3) -> None:
        self.url = url
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self.reader = ParamReader()
        self._peer: tuple[str | Any, int] | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._serial: SerialLink | None = None
        self._changed = asyncio.Event()

    def _on_data(self, data: bytes) -> None:
        self.reader.feed(data)
        self._changed.set()

    async def __aenter__(self) -> MavlinkParams:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        scheme, _, rest = self.url.partition("://")
        if scheme == "serial":
            path, _, baud = rest.rpartition(":")
            if not baud.isdigit():
                path, baud = rest, "57600"
            self._serial = SerialLink("autopilot", path, int(baud), self._on_data)
            await self._serial.open()
            return
        host, _, port = rest.rpartition(":")
        if scheme not in ("udpin", "udpout", "udp") or not port.isdigit():
            raise ParamReaderError(f"unsupported MAVLink URL {self.url!r}")
        try:
            if scheme == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Udp(self), local_addr=(host or "0.0.0.0", int(port))
                )
            else:
                self._peer = (host, int(port))
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Udp(self), local_addr=("0.0.0.0", 0)
                )
        except OSError as exc:
            raise NotConnected(f"autopilot: cannot use {self.url}: {exc.strerror or exc}") from exc
        self._udp = transport

    async def close(self) -> None:
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        if self._serial is not None:
            await self._serial.close()
            self._serial = None

    def _send(self, data: bytes) -> None:
        if self._serial is not None:
            self._serial.write(data)
        elif self._udp is not None and self._peer is not None:
            self._udp.sendto(data, self._peer)

    async def _wait(self, what: str, done: Any, timeout_s: float) -> None:
        try:
            async with asyncio.timeout(timeout_s):
                while not done():
                    self._changed.clear()
                    await self._changed.wait()
        except TimeoutError:
            raise ParamReaderTimeout(f"autopilot: {what} within {timeout_s:g} s") from None

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """The autopilot's HEARTBEAT (it names the system to ask, and the UDP peer)."""
        if self._udp is not None and self._peer is not None:
            self._send(self.reader.heartbeat())
        await self._wait(
            f"no HEARTBEAT on {self.url}", lambda: self.reader.target is not None, timeout_s
        )

    async def version(self) -> AutopilotVersion:
        for _ in range(self.retries + 1):
            self._send(self.reader.request_version())
            try:
                await self._wait(
                    "no AUTOPILOT_VERSION",
                    lambda: self.reader.version is not None,
                    self.request_timeout_s,
                )
            except ParamReaderTimeout:
                continue
            assert self.reader.version is not None
            return self.reader.version
        raise ParamReaderTimeout(f"autopilot: no AUTOPILOT_VERSION after {self.retries + 1} asks")

    async def read(self, names: Iterable[str]) -> dict[str, int | float | None]:
        """Each name → its value, or None where the autopilot did not answer for it."""
        out: dict[str, int | float | None] = {}
        for name in names:
            self.reader.params.pop(name, None)
            for _ in range(self.retries + 1):
                self._send(self.reader.request_param(name))
                try:
                    await self._wait(
                        f"no {name}", lambda n=name: n in self.reader.params, self.request_timeout_s
                    )
                    break
                except ParamReaderTimeout:
                    continue
            out[name] = self.reader.params.get(name)
        return out
