"""The emulated PX4's UDP links: one to where MAVSDK listens, and one for a ground station.

PX4 SITL runs a MAVLink instance for the offboard API (MAVSDK on 14540) and one for a
ground station (QGroundControl or MAVProxy on 14550). Here each link has its own
sequence numbers, parser, parameter server and mission manager (sharing one store); the
streams, HEARTBEAT and STATUSTEXT go out on both, an answer on the link its request came
in on. Simplifications: both links carry the same streams at the same rates (PX4's GCS
link has its own), and a mission transfer on one link does not lock out the other.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from drivers.autopilot.emulator.mission import MissionServer
from drivers.autopilot.emulator.params import ParamServer

if TYPE_CHECKING:
    from drivers.autopilot.emulator.core import Px4Emulator

log = logging.getLogger(__name__)

MAIN = "main"
GCS = "gcs"


@dataclass
class LinkEnd:
    """One MAVLink instance of the emulated PX4."""

    name: str
    mav: Any
    """Packs what goes out (its own sequence numbers) and parses what comes in."""
    params: ParamServer
    mission: MissionServer
    write: Callable[[bytes], None] | None = None
    local_port: int | None = None
    tx_messages: int = 0


async def serve_udp(px4: Px4Emulator, tick_hz: float) -> None:
    """Open the UDP endpoint and tick the emulator until cancelled."""
    loop = asyncio.get_running_loop()
    targets = {MAIN: px4.target}
    if px4.gcs_target is not None:
        targets[GCS] = px4.gcs_target
    transports: list[asyncio.DatagramTransport] = []
    try:
        for name, target in targets.items():
            transport, _ = await loop.create_datagram_endpoint(
                functools.partial(_EmulatorProtocol, px4, name),
                local_addr=(target[0], 0),
            )
            transports.append(transport)
            px4.attach(functools.partial(_send_to, transport, target), name)
        period = 1.0 / tick_hz
        while True:
            px4.tick()
            await asyncio.sleep(period)
    finally:
        for name in targets:
            px4.attach(None, name)
        for transport in transports:
            transport.close()


def _send_to(transport: asyncio.DatagramTransport, to: tuple[str, int], data: bytes) -> None:
    transport.sendto(data, to)


class _EmulatorProtocol(asyncio.DatagramProtocol):
    def __init__(self, emulator: Px4Emulator, link: str) -> None:
        self.emulator = emulator
        self.link = link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        with contextlib.suppress(Exception):
            port = transport.get_extra_info("sockname")[1]
            self.emulator.links[self.link].local_port = port

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.emulator.feed(data, self.link)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while MAVSDK is not (yet) listening: keep sending.
        log.debug("emulator: %s", exc)
