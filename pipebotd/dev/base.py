"""Rolling-base bring-up: PING, the telemetry stream, the ESTOP state.

Through :class:`drivers.rolling_base.client.RollingBaseClient`, whose ``run`` keeps the link
and checks the protocol version; nothing here enables or drives the rollers.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

from drivers.rolling_base.client import ProtocolVersion, RollingBaseClient, RollingBaseTelemetry


def format_ping(url: str, v: ProtocolVersion, t: RollingBaseTelemetry | None) -> list[str]:
    lines = [
        f"rolling base on {url}: protocol {v.major}.{v.minor}, firmware build "
        f"{v.firmware_build}, command timeout {v.timeout_ms} ms"
    ]
    if t is not None:
        lines.append(format_estop(t))
    return lines


def format_estop(t: RollingBaseTelemetry) -> str:
    if t.state == "estop":
        return "ESTOP: LATCHED (the board stopped the rollers; ENABLE clears it)"
    return f"ESTOP: clear (state {t.state})"


def format_telemetry(t: RollingBaseTelemetry) -> str:
    flags = [
        name
        for name, on in (
            ("at-array-end", t.at_array_end),
            ("airborne", t.airborne),
            ("steering-fault", t.steering_fault),
        )
        if on
    ]
    return (
        f"{t.board_time_ms:>9} ms  {t.state:<9} speed {t.roller_speed_m_s:+.3f} m/s "
        f"(cmd {t.speed_cmd_m_s:+.3f})  steering {math.degrees(t.steering_rad):+6.1f}° "
        f"(cmd {math.degrees(t.steering_cmd_rad):+6.1f}°)  supply {t.supply_v:5.2f} V"
        + (f"  [{', '.join(flags)}]" if flags else "")
    )


class TelemetryTap:
    """The client's ``publish``: every telemetry frame into a bounded queue (drops counted)."""

    def __init__(self, size: int = 1000) -> None:
        self.queue: asyncio.Queue[RollingBaseTelemetry] = asyncio.Queue(size)
        self.dropped = 0

    def __call__(self, topic: str, message: object) -> None:
        if isinstance(message, RollingBaseTelemetry):
            try:
                self.queue.put_nowait(message)
            except asyncio.QueueFull:
                self.dropped += 1


async def stream(
    client: RollingBaseClient,
    tap: TelemetryTap,
    duration_s: float,
    emit: Callable[[str], None],
    frame_timeout_s: float,
) -> int:
    """Print every telemetry frame for ``duration_s``; the number printed.

    Raises TimeoutError when no frame comes for ``frame_timeout_s``."""
    loop = asyncio.get_running_loop()
    end = loop.time() + duration_s
    n = 0
    while loop.time() < end:
        try:
            async with asyncio.timeout(frame_timeout_s):
                t = await tap.queue.get()
        except TimeoutError:
            raise TimeoutError(f"no telemetry for {frame_timeout_s:g} s") from None
        emit(format_telemetry(t))
        n += 1
    lost = client.telemetry_lost
    tail = f", {lost} lost (sequence gaps)" if lost else ""
    tail += f", {tap.dropped} not printed (queue full)" if tap.dropped else ""
    emit(f"{n} frames in {duration_s:g} s{tail}")
    return n
