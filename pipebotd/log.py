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


_NUMERIC = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "warn": logging.WARNING,
    "error": logging.ERROR,
    "critical": logging.CRITICAL,
    "exception": logging.ERROR,
}


class _EchoFilter:
    """Drop events below ``level`` from the stream (after the tee: the recording keeps them)."""

    def __init__(self, level: int) -> None:
        self.level = level

    def __call__(
        self, logger: Any, method: str, event: MutableMapping[str, Any]
    ) -> MutableMapping[str, Any]:
        if _NUMERIC.get(method, logging.INFO) < self.level:
            raise structlog.DropEvent
        return event


class _StdlibBridge(logging.Handler):
    """The drivers log through the standard library: hand their records to structlog."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            logger = structlog.get_logger(logger_name=record.name)
            method = record.levelname.lower()
            getattr(logger, method if method in _NUMERIC else "info")(record.getMessage())
        except Exception:  # never let logging take the daemon down
            self.handleError(record)


_BRIDGE = _StdlibBridge()


def _mavsdk_log(level: Any, message: str, file: str | None, line: int) -> bool:
    """MAVSDK's C++ core logs through this callback (from its own threads)."""
    method = {0: "debug", 1: "info", 2: "warning", 3: "error"}.get(int(level), "info")
    getattr(structlog.get_logger(logger_name="mavsdk"), method)(message)
    return True  # handled: no raw print to stdout


def route_mavsdk_log() -> None:
    try:
        from mavsdk.logging import log_subscribe
    except ImportError:  # an older mavsdk without the callback: it prints itself
        return
    log_subscribe(_mavsdk_log)


def configure(
    level: str = "info",
    fmt: Literal["auto", "json", "console"] = "auto",
    stream: Any = None,
    echo_level: str | None = None,
) -> None:
    """``echo_level``: print only events at or above it (all still reach the recording)."""
    stream = stream or sys.stdout
    use_json = fmt == "json" or (fmt == "auto" and not stream.isatty())
    renderer: Any = (
        structlog.processors.JSONRenderer() if use_json else structlog.dev.ConsoleRenderer()
    )
    processors: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        TEE,
    ]
    if echo_level is not None:
        processors.append(_EchoFilter(_NUMERIC.get(echo_level, logging.WARNING)))
    processors += [structlog.processors.format_exc_info, renderer]
    numeric = getattr(logging, level.upper(), logging.INFO)
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        logger_factory=structlog.PrintLoggerFactory(stream),
        cache_logger_on_first_use=False,
    )
    root = logging.getLogger()
    if _BRIDGE not in root.handlers:
        root.addHandler(_BRIDGE)
    root.setLevel(numeric)
    route_mavsdk_log()


def get_logger(name: str = "pipebotd") -> Any:
    return structlog.get_logger(logger_name=name)
