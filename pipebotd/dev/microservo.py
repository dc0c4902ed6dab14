"""Micro-servo bring-up (docs/protocols/microservo.md): scan the chain, re-address a board.

Through :class:`drivers.microservo.client.MicroServoBus`. A scan PINGs every assignable
address (0x01–0xEF and the factory address 0xF0) with a short timeout; each board that
answers is described from its PING (protocol, kind, firmware, range) and READ_STATE
(position, status; the probe board has no state).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from drivers.microservo.client import (
    MicroServoBus,
    MicroServoError,
    MicroServoRefused,
    MicroServoTimeout,
)
from drivers.microservo.codec import JointKind, Status

FACTORY_ADDRESS = 0xF0
SCAN_ADDRESSES = (*range(0x01, 0xF0), FACTORY_ADDRESS)


@dataclass(frozen=True)
class BoardInfo:
    addr: int
    protocol: str
    kind: JointKind
    firmware: int
    range_min: int
    range_max: int
    status: int
    position: float | None
    """rad or m (None for the probe board)."""

    @property
    def faults(self) -> list[str]:
        return [f.name or hex(f) for f in Status if self.status & f]


def scan_bus(url: str, baud: int, timeout_s: float) -> MicroServoBus:
    return MicroServoBus(
        url, baud, request_timeout_s=timeout_s, retries=1, reconnect_interval_s=3600.0
    )


async def read_info(bus: MicroServoBus, addr: int) -> BoardInfo:
    ping = await bus.ping(addr)
    position: float | None = None
    status = ping.status
    if ping.kind is not JointKind.PROBE:
        state = await bus.read_state(addr)
        position, status = state.position, state.status
    return BoardInfo(
        addr,
        f"{ping.protocol_major}.{ping.protocol_minor}",
        ping.kind,
        ping.firmware,
        ping.range_min,
        ping.range_max,
        status,
        position,
    )


async def scan(bus: MicroServoBus, addrs: Iterable[int] = SCAN_ADDRESSES) -> list[BoardInfo]:
    found: list[BoardInfo] = []
    for addr in addrs:
        try:
            await bus.ping(addr)
        except MicroServoTimeout:
            continue
        found.append(await read_info(bus, addr))
    return found


def format_scan(boards: list[BoardInfo], expected: Iterable[int] = ()) -> list[str]:
    lines = [f"{len(boards)} board(s) answered"]
    if boards:
        lines.append(
            f"{'addr':>5}  {'kind':<7} {'proto':<5} {'fw':>5}  {'range':<24} "
            f"{'position':>10}  status"
        )
    for b in boards:
        unit = "m" if b.kind is JointKind.LINEAR else "rad"
        scale = 1e-6
        rng = (
            "-"
            if b.kind is JointKind.PROBE
            else f"{b.range_min * scale:+.3f}…{b.range_max * scale:+.3f} {unit}"
        )
        pos = "-" if b.position is None else f"{b.position:+.4f}"
        state = ", ".join(b.faults) if b.faults else "ok"
        factory = (
            "  (factory address: give it its own with set-address)"
            if (b.addr == FACTORY_ADDRESS)
            else ""
        )
        lines.append(
            f"{b.addr:>5}  {b.kind.name.lower():<7} {b.protocol:<5} {b.firmware:>5}  "
            f"{rng:<24} {pos:>10}  {state}{factory}"
        )
    answered = {b.addr for b in boards}
    missing = [a for a in expected if a not in answered]
    if missing:
        lines.append(f"missing: {', '.join(map(str, missing))} (check power and wiring)")
    return lines


async def set_address(bus: MicroServoBus, old: int, new: int) -> str:
    await bus.ping(old)
    try:
        await bus.set_address(old, new)
    except MicroServoRefused as exc:
        raise MicroServoError(f"board {old} refused address {new}: {exc}") from exc
    info = await read_info(bus, new)
    return f"board {old} is now address {new} ({info.kind.name.lower()}, fw {info.firmware})"
