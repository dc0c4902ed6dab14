"""Logging: structlog to stdout (JSON lines for journald, readable on a terminal), teed to the bus.

Every log event also becomes a ``foxglove.Log`` message on the ``log`` topic, so
it lands in the recording next to the data it talks about.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading
import time
from collections.abc import MutableMapping
from typing import Any, Literal

import structlog

from pipebotd.bus import Bus
from pipebotd.foxglove import Log, LogLevel, Time

_LEVELS = {
    "debug": LogLevel.DEBUG,
    "info": LogLevel.INFO,
    "warning": LogLevel.WARNING,
    "warn": LogLevel.WARNING,
    "error": LogLevel.ERROR,
    "critical": LogLevel.FATAL,
    "exception": LogLevel.ERROR,
}


class BusTee:
    """A structlog processor that publishes each event on the bus as foxglove.Log."""

    def __init__(self) -> None:
        self.bus: Bus | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None

    def attach(self, bus: Bus | None, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.bus = bus
        self.loop = loop
        self._loop_thread = threading.get_ident() if loop else None

    def __call__(
        self, logger: Any, method: str, event: MutableMapping[str, Any]
    ) -> MutableMapping[str, Any]:
        bus = self.bus
        if bus is not None:
            extras = " ".join(
                f"{k}={v}"
                for k, v in event.items()
                if k not in ("event", "level", "timestamp", "logger_name")
            )
            text = str(event.get("event", ""))
            msg = Log(
                timestamp=Time.from_ns(time.time_ns()),
                level=_LEVELS.get(method, LogLevel.INFO),
                message=f"{text} {extras}".strip(),
                name=str(event.get("logger_name", "pipebotd")),
            )
            if self.loop is None or threading.get_ident() == self._loop_thread:
                bus.publish("log", msg)
            elif not self.loop.is_closed():
                self.loop.call_soon_threadsafe(bus.publish, "log", msg)
        return event


TEE = BusTee()


def configure(
    level: str = "info", fmt: Literal["auto", "json", "console"] = "auto", stream: Any = None
) -> None:
    stream = stream or sys.stdout
    use_json = fmt == "json" or (fmt == "auto" and not stream.isatty())
    renderer: Any = (
        structlog.processors.JSONRenderer() if use_json else structlog.dev.ConsoleRenderer()
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            TEE,
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            getattr(logging, level.upper(), logging.INFO)
        ),
        logger_factory=structlog.PrintLoggerFactory(stream),
        cache_logger_on_first_use=False,
    )


def get_logger(name: str = "pipebotd") -> Any:
    return structlog.get_logger(logger_name=name)
