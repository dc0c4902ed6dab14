"""Opening a pipebotd recording: its summary, metadata, and the messages of chosen topics.

A finished file is read through its summary and chunk indexes: asking for a few
topics decompresses only the chunks that hold them (the chunk indexes say which
channels each chunk has). A file without a summary (a killed daemon) is read as
a stream up to where it was cut off, with a warning; ``pipebot-log recover``
makes it whole.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from zstandard import ZstdError

Json = Any
"""A decoded JSON message body."""


def points(value: Json) -> list[tuple[float, ...]]:
    """A recorded list of points: ``[{x, y, z}, …]`` as the recorder writes lists of
    tuples since Foxglove's subset has no arrays of arrays, or ``[[x, y, z], …]`` as
    older recordings have them."""
    out: list[tuple[float, ...]] = []
    for p in value or []:
        if isinstance(p, dict):
            out.append(tuple(float(p[k]) for k in ("x", "y", "z") if k in p))
        else:
            out.append(tuple(float(v) for v in p))
    return out


def mapping(value: Json) -> dict[str, Any]:
    """A recorded dict: ``[{key, value}, …]`` as the recorder writes dicts (Foxglove's
    subset has no free-form objects), or a JSON object as older recordings have it."""
    if isinstance(value, list):
        return {str(kv["key"]): kv["value"] for kv in value}
    return dict(value or {})


class RecordingError(Exception):
    """The file is not a readable MCAP recording."""


@dataclass(frozen=True)
class DecodedMessage:
    topic: str
    log_time_ns: int
    body: Json


@dataclass
class Recording:
    """An open recording; use as a context manager."""

    path: Path
    stream: IO[bytes]
    reader: SeekingReader
    summary: Summary | None
    summary_problem: str = ""
    warnings: list[str] = field(default_factory=list)
    _metadata: dict[str, dict[str, str]] | None = None

    @classmethod
    def open(cls, path: Path) -> Recording:
        try:
            stream = open(path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise RecordingError(f"{path}: {exc.strerror}") from exc
        try:
            reader = SeekingReader(stream, record_size_limit=1 << 31)
        except (McapError, ValueError, EOFError, struct.error) as exc:
            stream.close()
            raise RecordingError(f"{path}: not an MCAP file ({exc})") from exc
        summary: Summary | None = None
        problem = ""
        try:
            summary = reader.get_summary()
            if summary is None:
                problem = "the file has no summary section"
        except (McapError, ValueError, EOFError, struct.error, OSError, KeyError) as exc:
            problem = f"no readable footer/summary ({type(exc).__name__}: {exc})"
        rec = cls(path, stream, reader, summary, problem)
        if summary is None:
            rec.warnings.append(
                f"{path.name}: {problem}: the recording was not finished (killed daemon?); "
                "read as a stream up to where it stops. `pipebot-log recover` makes it whole."
            )
        return rec

    def close(self) -> None:
        self.stream.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def indexed(self) -> bool:
        return self.summary is not None and bool(self.summary.chunk_indexes)

    # -- what the summary says ---------------------------------------------------------------
    def topic_counts(self) -> dict[str, int]:
        """Messages per topic, from the summary's statistics (or a stream scan when unfinished)."""
        counts: dict[str, int] = {}
        if self.summary is not None and self.summary.statistics is not None:
            stats = self.summary.statistics.channel_message_counts
            for cid, ch in self.summary.channels.items():
                counts[ch.topic] = counts.get(ch.topic, 0) + stats.get(cid, 0)
            return counts
        for msg in self._stream_messages(None, decode=False):
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
        return counts

    def schema_names(self) -> dict[str, str]:
        if self.summary is None:
            return {}
        out = {}
        for ch in self.summary.channels.values():
            sch = self.summary.schemas.get(ch.schema_id)
            out[ch.topic] = sch.name if sch else "(no schema)"
        return out

    def time_range_ns(self) -> tuple[int, int] | None:
        if self.summary is not None and self.summary.statistics is not None:
            st = self.summary.statistics
            if st.message_count:
                return st.message_start_time, st.message_end_time
            return None
        lo = hi = None
        for m in self._stream_messages(None, decode=False):
            lo = m.log_time_ns if lo is None else min(lo, m.log_time_ns)
            hi = m.log_time_ns if hi is None else max(hi, m.log_time_ns)
        return None if lo is None or hi is None else (lo, hi)

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the daemon writes one named "pipebotd")."""
        if self._metadata is None:
            out: dict[str, dict[str, str]] = {}
            try:
                if self.summary is not None:
                    for m in self.reader.iter_metadata():
                        out[m.name] = dict(m.metadata)
                else:
                    for rec in self._stream_records():
                        if isinstance(rec, Metadata):
                            out[rec.name] = dict(rec.metadata)
            except (McapError, ValueError, EOFError, struct.error):
                pass
            self._metadata = out
        return self._metadata

    def pipebotd_config(self) -> dict[str, Any] | None:
        """The daemon's config (JSON in the metadata), if the recording holds it."""
        raw = self.metadata().get("pipebotd", {}).get("config")
        if not raw:
            return None
        try:
            cfg = json.loads(raw)
        except ValueError:
            return None
        return cfg if isinstance(cfg, dict) else None

    # -- messages --------------------------------------------------------------------------------
    def messages(
        self, topics: Iterable[str], *, reverse: bool = False, decode: bool = True
    ) -> Iterator[DecodedMessage]:
        """Messages of these topics in log-time order (only the chunks that hold them are read)."""
        wanted = set(topics)
        if self.summary is not None and self.summary.chunk_indexes:
            present = {c.topic for c in self.summary.channels.values()}
            if not wanted & present:
                return
            try:
                for _schema, channel, message in self.reader.iter_messages(
                    topics=sorted(wanted), reverse=reverse
                ):
                    body = json.loads(message.data) if decode else None
                    yield DecodedMessage(channel.topic, message.log_time, body)
            except (
                McapError,
                ValueError,
                EOFError,
                struct.error,
                zlib.error,
                ZstdError,
                KeyError,
            ) as exc:  # KeyError: a damaged message names a channel the file never had
                raise RecordingError(
                    f"{self.path}: a chunk holding {', '.join(sorted(wanted & present))} is "
                    f"damaged ({type(exc).__name__}: {exc}); `pipebot-log check` names it"
                ) from exc
            return
        if reverse:
            yield from reversed(list(self._stream_messages(wanted, decode=decode)))
        else:
            yield from self._stream_messages(wanted, decode=decode)

    def last(self, topic: str) -> DecodedMessage | None:
        for m in self.messages([topic], reverse=True):
            return m
        return None

    def _stream_records(self) -> Iterator[object]:
        """Every record of a (possibly cut-off) file, chunks opened; stops at the cut."""
        self.stream.seek(0)
        reader = StreamReader(self.stream, emit_chunks=True, record_size_limit=1 << 31)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    try:
                        yield from breakup_chunk(record, validate_crc=True)
                    except (McapError, ValueError, zlib.error, struct.error, Exception) as exc:
                        self.warnings.append(f"skipped a damaged chunk: {exc}")
                else:
                    yield record
        except (McapError, EOFError, struct.error, ValueError, UnicodeDecodeError):
            return

    def _stream_messages(
        self, topics: set[str] | None, *, decode: bool
    ) -> Iterator[DecodedMessage]:
        channels: dict[int, Channel] = {}
        for rec in self._stream_records():
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                try:
                    body = json.loads(rec.data) if decode else None
                except ValueError:
                    continue
                yield DecodedMessage(ch.topic, rec.log_time, body)
            elif isinstance(rec, Schema):
                continue


def fmt_duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(seconds, 60)
    if m < 60:
        return f"{int(m)} min {s:04.1f} s"
    h, m = divmod(m, 60)
    return f"{int(h)} h {int(m):02d} min {s:04.1f} s"
