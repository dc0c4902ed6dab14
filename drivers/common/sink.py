"""How drivers report what they see without knowing about the daemon's bus.

A driver takes a :data:`Publish` callable and calls it with a topic and a
frozen dataclass (or pydantic model). The daemon binds it to
:meth:`pipebotd.bus.Bus.publish`; tests can bind it to a list's ``append``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

Publish = Callable[[str, object], None]


def discard(topic: str, message: object) -> None:
    """A sink that drops everything (for drivers used alone)."""


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One frame as it crossed a wire, for the recording.

    ``data_hex`` holds the bytes as lowercase hex so the JSON recording keeps them exactly.
    """

    device: str
    direction: Literal["tx", "rx"]
    data_hex: str
    t_mono_ns: int
    note: str = ""

    @classmethod
    def of(
        cls, device: str, direction: Literal["tx", "rx"], data: bytes, note: str = ""
    ) -> RawFrame:
        return cls(device, direction, data.hex(), time.monotonic_ns(), note)


@dataclass(frozen=True, slots=True)
class DeviceEvent:
    """Something a driver wants a human to know: reconnects, retries, garbage, faults."""

    device: str
    kind: str
    detail: str
    severity: Literal["debug", "info", "warning", "error"] = "info"


@dataclass(slots=True)
class _Repeats:
    last_s: float
    suppressed: int = 0


class EventLimiter:
    """A device's events at most once per ``interval_s`` per kind; repeats counted.

    Garbage on a line can raise the same event thousands of times a second. The first
    event of a kind goes out at once; repeats within ``interval_s`` are counted (here
    and in :attr:`suppressed`), and the next one after the interval carries the count
    (``… (+N more in 1.0 s)``). The frames themselves are still recorded one by one on
    the device's ``raw`` topic: only the human-facing events are summarised.
    """

    def __init__(
        self,
        publish: Publish,
        device: str,
        interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.publish = publish
        self.device = device
        self.topic = f"{device}/event"
        self.interval_s = interval_s
        self.clock = clock
        self.suppressed = 0
        self._kinds: dict[str, _Repeats] = {}

    def __call__(
        self,
        kind: str,
        detail: str,
        severity: Literal["debug", "info", "warning", "error"] = "info",
    ) -> None:
        now = self.clock()
        rep = self._kinds.get(kind)
        if rep is not None and now - rep.last_s < self.interval_s:
            rep.suppressed += 1
            self.suppressed += 1
            return
        if rep is not None and rep.suppressed:
            detail = f"{detail} (+{rep.suppressed} more in {now - rep.last_s:.1f} s)"
        self._kinds[kind] = _Repeats(now)
        self.publish(self.topic, DeviceEvent(self.device, kind, detail, severity))
