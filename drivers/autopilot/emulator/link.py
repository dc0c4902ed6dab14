"""The emulated PX4's UDP link: one socket that sends to where MAVSDK listens."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drivers.autopilot.emulator.core import Px4Emulator

log = logging.getLogger(__name__)


async def serve_udp(px4: Px4Emulator, tick_hz: float) -> None:
    """Open the UDP endpoint and tick the emulator until cancelled."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        lambda: _EmulatorProtocol(px4), local_addr=("127.0.0.1", 0)
    )
    px4.attach(lambda data: transport.sendto(data, px4.target))
    try:
        period = 1.0 / tick_hz
        while True:
            px4.tick()
            await asyncio.sleep(period)
    finally:
        px4.attach(None)
        transport.close()


class _EmulatorProtocol(asyncio.DatagramProtocol):
    def __init__(self, emulator: Px4Emulator) -> None:
        self.emulator = emulator

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        with contextlib.suppress(Exception):
            self.emulator.local_port = transport.get_extra_info("sockname")[1]

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.emulator.feed(data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while MAVSDK is not (yet) listening: keep sending.
        log.debug("emulator: %s", exc)
