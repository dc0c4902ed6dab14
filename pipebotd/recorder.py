"""The MCAP recorder: a bus listener whose file writing happens on its own thread.

Every envelope the bus carries is queued (bounded; drops are counted) and a
writer thread serialises it to JSON and appends it to the run's MCAP file. Each
message type gets a JSON-schema channel generated from its pydantic model or
dataclass; Foxglove well-known types are registered under their Foxglove names.
A chunk is closed at least every ``flush_interval_s`` (≤ 1 s), so a killed
daemon loses at most about a second: ``pipebot-log recover`` salvages the
completed chunks of such a file. Files rotate by size.

A recording that cannot start (directory unusable, free space already below
``min_free_bytes``) raises :class:`RecorderError` from :meth:`Recorder.start`: the
mission does not start. A recording that fails later — free space falls below
``min_free_bytes``, or a write fails (ENOSPC, EIO) — stops: what was written is
finished if it can be (else ``pipebot-log recover`` salvages it), the reason goes
to ``on_alarm`` and :attr:`RecorderStats.stopped_reason`, and every message after
it is counted in ``dropped``. The robot flies on: a recording failure is not a
flight failure, and the recorder thread never takes the daemon down with it.

What the recorder lost is in the file too: ``recorder/stats`` (:class:`RecorderReport`)
whenever its drop or serialisation-error count has changed (checked at each flush) and
once at the end, and ``recorder/error`` (:class:`SerialisationFailure`) for each of the
first ``MAX_ERROR_RECORDS`` messages that could not be serialised.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ConfigDict, TypeAdapter
from pydantic_core import to_json

from pipebotd.bus import Envelope
from pipebotd.config.models import Recorder as RecorderConfig
from pipebotd.foxglove import foxglove_schema_text
from pipebotd.wire_schema import wire_schema

Serializer = Callable[[Any], bytes]


def name_native_thread(name: str) -> None:
    """Give the calling thread a kernel name (``/proc/PID/task/TID/comm``, top, py-spy).

    Python 3.11 names threads for itself only; per-thread CPU figures need the kernel's.
    """
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


@dataclass(frozen=True)
class SchemaInfo:
    name: str
    data: bytes
    serialize: Serializer


_schema_cache: dict[type, SchemaInfo] = {}
_cache_lock = threading.Lock()


def schema_info(cls: type) -> SchemaInfo:
    """JSON schema and serializer for a message type (pydantic model or dataclass).

    Foxglove's well-known types carry Foxglove's own published schema; every other type
    a schema in the subset Foxglove parses (:mod:`pipebotd.wire_schema`), its ``None``
    fields left out and its data reshaped where that schema needs it.
    """
    with _cache_lock:
        info = _schema_cache.get(cls)
        if info is not None:
            return info
        fg_name = getattr(cls, "__foxglove_schema__", None)
        name = fg_name or f"{cls.__module__}.{cls.__qualname__}"
        if fg_name is not None and isinstance(cls, type) and issubclass(cls, BaseModel):
            fg_cls = cls

            def ser_foxglove(obj: Any) -> bytes:
                return fg_cls.model_dump_json(obj).encode()

            info = SchemaInfo(name, foxglove_schema_text(fg_name), ser_foxglove)
            _schema_cache[cls] = info
            return info
        if isinstance(cls, type) and issubclass(cls, BaseModel):
            schema, reshape = wire_schema(cls.model_json_schema())
            model_cls = cls
            if reshape is None:

                def ser_model(obj: Any) -> bytes:
                    return model_cls.model_dump_json(obj, exclude_none=True).encode()

            else:
                fn = reshape

                def ser_model(obj: Any) -> bytes:
                    return to_json(fn(model_cls.model_dump(obj, mode="json", exclude_none=True)))

            serialize: Serializer = ser_model
        elif dataclasses.is_dataclass(cls):
            adapter: TypeAdapter[Any] = TypeAdapter(cls)
            schema, reshape = wire_schema(adapter.json_schema())
            if reshape is None:

                def ser_dataclass(obj: Any) -> bytes:
                    return adapter.dump_json(obj, exclude_none=True)

            else:
                dfn = reshape

                def ser_dataclass(obj: Any) -> bytes:
                    return to_json(dfn(adapter.dump_python(obj, mode="json", exclude_none=True)))

            serialize = ser_dataclass
        else:
            raise TypeError(f"{cls!r} is neither a pydantic model nor a dataclass")
        schema.setdefault("title", name)
        info = SchemaInfo(name, json.dumps(schema, sort_keys=True).encode(), serialize)
        _schema_cache[cls] = info
        return info


@dataclass
class RecorderStats:
    queued: int = 0
    written: int = 0
    dropped: int = 0
    serialize_errors: int = 0
    bytes_written: int = 0
    files: list[str] = field(default_factory=list)
    stopped_reason: str | None = None


_STOP = object()
STATS_TOPIC = "recorder/stats"
ERROR_TOPIC = "recorder/error"
MAX_ERROR_RECORDS = 20
"""Serialisation failures written out one by one; the rest are only counted."""


class RecorderReport(BaseModel):
    """The recorder's counts so far (``recorder/stats``): what reached the file, what not."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    queued: int
    written: int
    dropped: int
    """Lost before the writer: the queue was full, or the recording had stopped."""
    serialize_errors: int
    bytes_written: int
    final: bool
    """The last report, written as the file is finished."""


class SerialisationFailure(BaseModel):
    """A message the recorder could not serialise (``recorder/error``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    topic: str
    message_type: str
    error: str
    log_time_ns: int


class RecorderError(Exception):
    """The recording cannot start; the message is one line for the operator."""


class Recorder:
    """One MCAP file per run (plus rotated parts), written by a thread off the event loop."""

    def __init__(
        self,
        config: RecorderConfig,
        *,
        metadata: dict[str, str] | None = None,
        attachments: list[tuple[str, bytes, str]] | None = None,
        on_alarm: Callable[[str], None] | None = None,
        name: str | None = None,
    ) -> None:
        self.config = config
        self.metadata = metadata or {}
        self.attachments = attachments or []
        self.on_alarm = on_alarm or (lambda reason: None)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        self.base_name = name or f"pipebotd-{stamp}"
        self.stats = RecorderStats()
        # A deque's append and popleft are atomic: no lock on the event loop's side.
        self._queue: deque[Any] = deque()
        self._queue_size = config.queue_size
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: Writer | None = None
        self._file: Any = None
        self._channels: dict[tuple[str, type], tuple[int, Serializer]] = {}
        self._schemas: dict[type, int] = {}
        self._part = 0
        self._reported: tuple[int, int] = (0, 0)
        self._last_log_ns: int | None = None
        self._recording = False
        self.path: Path | None = None
        self._stop_seen = False

    # -- called on the event loop -------------------------------------------
    def start(self) -> Path:
        directory = self.config.directory
        try:
            directory.mkdir(parents=True, exist_ok=True)
            free = shutil.disk_usage(directory).free
        except OSError as exc:
            raise RecorderError(f"cannot record into {directory}: {exc.strerror or exc}") from exc
        if free < self.config.min_free_bytes:
            raise RecorderError(
                f"cannot record into {directory}: {_mib(free)} free, below "
                f"recorder.min_free_bytes ({_mib(self.config.min_free_bytes)})"
            )
        try:
            self._open_part()
        except OSError as exc:
            self._close_quietly()
            raise RecorderError(f"cannot record into {directory}: {exc.strerror or exc}") from exc
        self._recording = True
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        assert self.path is not None
        return self.path

    def listener(self, env: Envelope) -> None:
        """The bus listener: never blocks; a full queue drops and counts."""
        if not self._recording:
            if self.stats.stopped_reason is not None:
                self.stats.dropped += 1  # lost to a recording that stopped
            return
        if len(self._queue) >= self._queue_size:
            self.stats.dropped += 1
            return
        self._queue.append(env)
        self.stats.queued += 1

    def stop(self, timeout_s: float = 10.0) -> RecorderStats:
        """Drain the queue, finish the file (summary, indexes) and join the thread."""
        if self._thread is None:
            return self.stats
        self._recording = False
        self._queue.append(_STOP)
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.stats.stopped_reason = self.stats.stopped_reason or (
                f"the writer did not finish within {timeout_s:g} s"
            )
        self._thread = None
        return self.stats

    # -- writer thread --------------------------------------------------------
    def _open_part(self) -> None:
        suffix = "" if self._part == 0 else f".part{self._part}"
        self.path = self.config.directory / f"{self.base_name}{suffix}.mcap"
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in _finish_part
        w = Writer(
            self._file,
            chunk_size=self.config.chunk_size_bytes,
            compression=CompressionType.ZSTD,
        )
        w.start(profile="", library="pipebotd")
        meta = dict(self.metadata)
        meta["part"] = str(self._part)
        w.add_metadata("pipebotd", meta)
        for att_name, data, media in self.attachments:
            now = time.time_ns()
            w.add_attachment(now, now, att_name, media, data)
        w.flush()
        self._writer = w
        self._channels.clear()
        self._schemas.clear()
        self.stats.files.append(str(self.path))

    def _finish_part(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
        if self._file is not None:
            self._file.close()
            self._file = None

    def _channel(self, topic: str, cls: type) -> tuple[int, Serializer]:
        info = schema_info(cls)
        assert self._writer is not None
        sid = self._schemas.get(cls)
        if sid is None:
            sid = self._writer.register_schema(info.name, "jsonschema", info.data)
            self._schemas[cls] = sid
        entry = (self._writer.register_channel(topic, "json", sid), info.serialize)
        self._channels[(topic, cls)] = entry
        return entry

    def _write(self, env: Envelope, *, own: bool = False) -> None:
        """One envelope into the file; ``own``: the recorder's own record, not counted."""
        try:
            entry = self._channels.get((env.topic, type(env.message)))
            cid, serialize = entry or self._channel(env.topic, type(env.message))
            data = serialize(env.message)
        except Exception as exc:  # an unserialisable message must not stop the recording
            self.stats.serialize_errors += 1
            if self.stats.serialize_errors <= MAX_ERROR_RECORDS and env.topic != ERROR_TOPIC:
                failure = SerialisationFailure(
                    topic=env.topic,
                    message_type=f"{type(env.message).__module__}.{type(env.message).__qualname__}",
                    error=f"{type(exc).__name__}: {exc}"[:500],
                    log_time_ns=env.log_time_ns,
                )
                self._write(Envelope(ERROR_TOPIC, failure, env.log_time_ns, 0), own=True)
            return
        assert self._writer is not None
        self._writer.add_message(cid, env.log_time_ns, data, env.log_time_ns, sequence=env.seq)
        if not own:
            self.stats.written += 1
            self.stats.bytes_written += len(data)
            self._last_log_ns = env.log_time_ns

    def _report(self, *, final: bool = False) -> None:
        """``recorder/stats`` into the file, so a reader sees what the recording lacks."""
        st = self.stats
        self._reported = (st.dropped, st.serialize_errors)
        report = RecorderReport(
            queued=st.queued,
            written=st.written,
            dropped=st.dropped,
            serialize_errors=st.serialize_errors,
            bytes_written=st.bytes_written,
            final=final,
        )
        # stamped with the bus's clock (the last message's), not the wall clock: the two
        # differ in a replayed or simulated run, and the file's time range must not stretch
        t_ns = self._last_log_ns if self._last_log_ns is not None else time.time_ns()
        self._write(Envelope(STATS_TOPIC, report, t_ns, 0), own=True)

    def _run(self) -> None:
        name_native_thread("recorder")
        try:
            self._loop()
            if self._writer is not None:
                self._report(final=True)
            self._finish_part()
        except Exception as exc:  # a write failed (ENOSPC, EIO…), or a bug: stop, say why
            self._close_quietly()
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else repr(exc)
            self._stop_recording(f"write failed: {why}: recording stopped")
            self._discard_until_stop()

    def _stop_recording(self, reason: str) -> None:
        self.stats.stopped_reason = self.stats.stopped_reason or reason
        self._recording = False
        self.on_alarm(reason)

    def _discard_until_stop(self) -> None:
        """After a failure: count what is still queued as dropped, until stop()."""
        q = self._queue
        while not self._stop_seen:
            while q:
                if q.popleft() is _STOP:
                    self._stop_seen = True
                    return
                self.stats.dropped += 1
            self._wake.wait(0.1)
            self._wake.clear()

    def _close_quietly(self) -> None:
        """Close the file without finishing it (the disk refused): recover salvages it."""
        self._writer = None
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None

    def _loop(self) -> None:
        interval = self.config.flush_interval_s
        last_flush = last_disk = time.monotonic()
        q = self._queue
        while True:
            if not q:
                self._wake.wait(min(0.02, interval / 4))
                self._wake.clear()
            for _ in range(min(len(q), 20_000)):
                item = q.popleft()
                if item is _STOP:
                    self._stop_seen = True
                    return
                if self._writer is not None:
                    self._write(item)
            now = time.monotonic()
            if self._writer is not None and now - last_flush >= interval:
                if (self.stats.dropped, self.stats.serialize_errors) != self._reported:
                    self._report()
                self._writer.flush()
                last_flush = now
                if self._file is not None and self._file.tell() >= self.config.rotate_bytes:
                    self._finish_part()
                    self._part += 1
                    self._open_part()
            if self._writer is not None and now - last_disk >= 1.0:
                last_disk = now
                free = shutil.disk_usage(self.config.directory).free
                if free < self.config.min_free_bytes:
                    self._finish_part()
                    self._stop_recording(
                        f"free disk space {_mib(free)} is below recorder.min_free_bytes "
                        f"({_mib(self.config.min_free_bytes)}): recording stopped"
                    )
                    self._discard_until_stop()
                    return


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB"
