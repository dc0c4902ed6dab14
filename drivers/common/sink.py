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
