"""What every byte-stream device emulator shares: a write path with fault switches.

An emulator reuses its device's production codec, is fed the bytes the driver
wrote (:meth:`ByteEmulator.feed`) and answers through :meth:`ByteEmulator.send`,
which applies the fault switches: drop a reply, delay it, corrupt one byte,
prepend garbage, split it into pieces, or stay silent. Unplugging and replugging
is the port's business (see ``pipebotd.hil.pty``), not the emulator's.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any


@dataclass
class FaultSwitches:
    """Switches a test or the HIL control socket flips; all off by default."""

    drop_reply_prob: float = 0.0
    """Probability that one reply is silently not sent."""
    delay_s: float = 0.0
    """Extra latency added before every reply."""
    late_next: int = 0
    """Number of upcoming replies held back by ``late_s`` (one late reply, then on time)."""
    late_s: float = 0.0
    """How late each of the ``late_next`` replies is (on top of ``delay_s``)."""
    corrupt_next: int = 0
    """Number of upcoming replies that get one byte flipped (checksum error at the driver)."""
    corrupt_prob: float = 0.0
    """Probability that any reply gets one byte flipped."""
    garbage_next: int = 0
    """Number of upcoming replies preceded by random garbage bytes."""
    split: bool = False
    """Deliver replies in random small pieces with short gaps."""
    silent: bool = False
    """Answer nothing at all (a dead device on a live port)."""

    def update(self, values: dict[str, Any]) -> None:
        names = {f.name: f for f in fields(self)}
        for key, value in values.items():
            if key not in names:
                raise KeyError(f"unknown fault switch {key!r}; known: {sorted(names)}")
            current = getattr(self, key)
            setattr(self, key, type(current)(value))

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class ByteEmulator:
    """Base class: subclasses implement :meth:`feed` and may override :meth:`run`."""

    name: str = "device"

    def __init__(self, rng: random.Random | None = None) -> None:
        self.faults = FaultSwitches()
        self.rng = rng or random.Random()
        self._write: Callable[[bytes], None] | None = None
        self.replies_sent = 0
        self.replies_dropped = 0
        self.bytes_in = 0
        self._pending: set[asyncio.Task[None]] = set()
        self._wire: asyncio.Lock | None = None  # one reply on the wire at a time
        self.line_baud: int | None = None
        """The line speed the host set on its side of the port (bit/s), where the port can
        tell (a pty: the slave's termios, see ``pipebotd.hil.pty``); ``None``: unknown, every
        byte is taken as sent at the device's own speed. An emulator whose device listens at
        another speed treats the bytes as line noise, as a UART at the wrong baud rate does."""

    def attach(self, write: Callable[[bytes], None] | None) -> None:
        """Connect (or with ``None`` disconnect) the emulator to its port's write side."""
        self._write = write

    def feed(self, data: bytes) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    async def run(self) -> None:
        """Periodic behaviour (telemetry, timeouts). Default: nothing, forever."""
        await asyncio.Event().wait()

    def send(self, frame: bytes) -> None:
        """Send one reply through the fault switches."""
        f = self.faults
        if f.silent or (f.drop_reply_prob and self.rng.random() < f.drop_reply_prob):
            self.replies_dropped += 1
            return
        data = bytearray(frame)
        if data and (f.corrupt_next > 0 or (f.corrupt_prob and self.rng.random() < f.corrupt_prob)):
            if f.corrupt_next > 0:
                f.corrupt_next -= 1
            i = self.rng.randrange(len(data))
            data[i] ^= 1 << self.rng.randrange(8)
        if f.garbage_next > 0:
            f.garbage_next -= 1
            data[:0] = bytes(self.rng.randrange(256) for _ in range(self.rng.randint(1, 12)))
        self.replies_sent += 1
        late_s = 0.0
        if f.late_next > 0:
            f.late_next -= 1
            late_s = f.late_s
        if f.delay_s <= 0 and late_s <= 0 and not f.split and not self._pending:
            self._raw_write(bytes(data))
            return
        task = asyncio.get_running_loop().create_task(self._deliver_later(bytes(data), late_s))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    async def _deliver_later(self, data: bytes, late_s: float = 0.0) -> None:
        if self.faults.delay_s + late_s > 0:
            await asyncio.sleep(self.faults.delay_s + late_s)
        if self._wire is None:
            self._wire = asyncio.Lock()
        # A device sends one frame after the other: a split reply is never interleaved
        # with the next one (periodic telemetry sent while an ACK is still going out).
        async with self._wire:
            if not self.faults.split:
                self._raw_write(data)
                return
            # Pieces of 1-4 bytes 0.5 ms apart. A wire does not slow down when the host is
            # busy: once this loop falls 2 ms behind that schedule, the rest of the frame
            # goes out at once, so a split frame never takes longer than its schedule plus
            # one loop turn (pieces paced by loop turns alone let 50 Hz split telemetry
            # queue up behind the wire lock on a loaded machine, and an ACK wait > 1 s).
            loop = asyncio.get_running_loop()
            due = loop.time()
            i = 0
            while i < len(data):
                n = self.rng.randint(1, 4)
                self._raw_write(data[i : i + n])
                i += n
                due += 0.0005
                late = loop.time() - due
                if late > 0.002 and i < len(data):
                    self._raw_write(data[i:])
                    break
                await asyncio.sleep(max(0.0, -late))

    def _raw_write(self, data: bytes) -> None:
        if self._write is not None:
            self._write(data)

    def cancel_pending(self) -> None:
        for task in list(self._pending):
            task.cancel()
