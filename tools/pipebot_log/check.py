"""``pipebot-log check``: is this recording whole and true to its schemas?

One pass over the file, record by record, keeping each record's byte offset so
a problem can be named where it is:

- the file starts with the MCAP magic and a header, and ends with a footer and the magic
  (a killed daemon's file does not: it is reported as unfinished);
- every chunk decompresses and matches its CRC (chunk number, offset, log-time span);
- the data-section and summary CRCs, where the writer stored them;
- every channel has a schema (a channel with schema id 0, or an unknown one, is named);
- every JSON schema is one Foxglove's player can parse (``foxglove_subset``): a schema
  outside that subset makes Foxglove drop the topic, so each is named with the reason;
- every JSON message parses and is valid against its channel's JSON schema
  (the first failures per channel are shown with the failing field). Schemas are
  compiled to Python once (fastjsonschema), so this costs about as much as decoding
  the JSON (``tools/bench/check_speed.py``); jsonschema names the failing field, and
  validates the rare schema outside the subset (older recordings).
- the summary's statistics and chunk indexes agree with what the file holds.
"""

from __future__ import annotations

import contextlib
import io
import json
import struct
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import fastjsonschema
import jsonschema
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Schema, Statistics

from pipebot_log.foxglove_subset import subset_errors

MAGIC = b"\x89MCAP0\r\n"
EXAMPLES_PER_CHANNEL = 3


@dataclass
class CheckReport:
    path: str
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    records: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    messages: int = 0
    invalid_messages: int = 0
    channels: int = 0
    schemas: int = 0
    foxglove_refused: list[str] = field(default_factory=list)
    """Names of the JSON schemas Foxglove's parser would refuse (their topics not shown)."""
    finished: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems

    def lines(self) -> list[str]:
        head = "OK" if self.ok else f"FAILED ({len(self.problems)} problem(s))"
        out = [
            f"{self.path}: {head}",
            f"  {self.messages} messages in {self.chunks} chunks, {self.channels} channels, "
            f"{self.schemas} schemas; {self.invalid_messages} invalid messages, "
            f"{self.bad_chunks} bad chunks",
            f"  Foxglove parses {self.schemas - len(self.foxglove_refused)} of "
            f"{self.schemas} schemas",
        ]
        out.extend(f"  problem: {p}" for p in self.problems)
        out.extend(f"  note: {n}" for n in self.notes)
        return out


_U16 = struct.Struct("<H")
_MESSAGE_HEAD = 2 + 4 + 8 + 8
"""A message record's fixed fields: channel id, sequence, log time, publish time."""


def _located(body: bytes, length: int, where: str) -> Callable[[], tuple[Message, str]]:
    return lambda: (Message.read(ReadDataStream(io.BytesIO(body)), length), where)


def _t(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).strftime("%H:%M:%S.%f")[:-3]


class _Checker:
    def __init__(self, path: Path, max_examples: int) -> None:
        self.path = path
        self.report = CheckReport(str(path))
        self.max_examples = max_examples
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.validators: dict[int, Any] = {}
        self.compiled: dict[int, Any] = {}
        self.bad_schema: dict[int, str] = {}
        self.counts: Counter[int] = Counter()
        self.invalid: Counter[int] = Counter()
        self.unknown_channel: Counter[int] = Counter()
        self.chunk_offsets: set[int] = set()
        self.chunk_indexes: list[ChunkIndex] = []
        self.statistics: Statistics | None = None
        self.crc = 0
        self.dctx = zstandard.ZstdDecompressor()

    def problem(self, text: str) -> None:
        self.report.problems.append(text)

    # -- records ---------------------------------------------------------------------------
    def run(self) -> CheckReport:
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            magic = f.read(8)
            if magic != MAGIC:
                self.problem(f"not an MCAP file: the first 8 bytes are {magic!r}")
                return self.report
            self.crc = zlib.crc32(magic)
            self._walk(f, size)
        self._finish()
        return self.report

    def _walk(self, f: IO[bytes], size: int) -> None:
        offset = 8
        first = True
        while True:
            head = f.read(9)
            if not head:
                self.problem(
                    f"the file ends at byte {offset} without a footer: the recording was not "
                    "finished (killed daemon?) — `pipebot-log recover` salvages its whole chunks"
                )
                return
            if len(head) < 9:
                self.problem(f"truncated record header at offset {offset} (file cut off)")
                return
            opcode, length = struct.unpack("<BQ", head)
            if length > size - offset - 9:
                self.problem(
                    f"record at offset {offset} (opcode 0x{opcode:02x}) claims {length} bytes but "
                    f"only {size - offset - 9} remain: the file is cut off there (not finished)"
                )
                return
            body = f.read(length)
            self.report.records += 1
            if first and opcode != Opcode.HEADER:
                self.problem(f"the first record (offset 8) is opcode 0x{opcode:02x}, not a header")
            first = False
            if opcode == Opcode.DATA_END:
                (stored,) = struct.unpack("<I", body[:4]) if len(body) >= 4 else (0,)
                if stored and stored != self.crc:
                    self.problem(
                        f"data section CRC mismatch: stored 0x{stored:08x}, "
                        f"computed 0x{self.crc:08x}"
                    )
            else:
                self.crc = zlib.crc32(head, self.crc)
                self.crc = zlib.crc32(body, self.crc)
            try:
                self._record(opcode, body, offset)
            except (struct.error, ValueError, UnicodeDecodeError, EOFError) as exc:
                self.problem(
                    f"record at offset {offset} (opcode 0x{opcode:02x}) is malformed: {exc}"
                )
            if opcode == Opcode.FOOTER:
                footer = Footer.read(ReadDataStream(io.BytesIO(body)))
                self._check_footer(f, footer, offset)
                tail = f.read(8)
                if tail != MAGIC:
                    self.problem(f"no closing magic after the footer at offset {offset}")
                self.report.finished = True
                return
            offset += 9 + length

    def _record(self, opcode: int, body: bytes, offset: int) -> None:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            self._chunk(Chunk.read(stream), offset)
        elif opcode == Opcode.SCHEMA:
            self._schema(Schema.read(stream))
        elif opcode == Opcode.CHANNEL:
            self._channel(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            self._message(Message.read(stream, len(body)), f"offset {offset}")
        elif opcode == Opcode.CHUNK_INDEX:
            self.chunk_indexes.append(ChunkIndex.read(stream))
        elif opcode == Opcode.STATISTICS:
            self.statistics = Statistics.read(stream)

    def _chunk(self, chunk: Chunk, offset: int) -> None:
        self.report.chunks += 1
        n = self.report.chunks
        self.chunk_offsets.add(offset)
        where = (
            f"chunk #{n} at offset {offset} (log time {_t(chunk.message_start_time)}–"
            f"{_t(chunk.message_end_time)} UTC, {len(chunk.data)} bytes "
            f"{chunk.compression or 'raw'})"
        )
        try:
            if chunk.compression == "zstd":
                data = self.dctx.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
            elif chunk.compression == "":
                data = chunk.data
            else:
                self.problem(f"{where}: compression {chunk.compression!r} is not supported here")
                self.report.bad_chunks += 1
                return
        except zstandard.ZstdError as exc:
            self.problem(f"{where}: zstd decompression failed ({exc}): the chunk is corrupted")
            self.report.bad_chunks += 1
            return
        if len(data) != chunk.uncompressed_size:
            self.problem(
                f"{where}: decompressed to {len(data)} bytes, "
                f"the chunk says {chunk.uncompressed_size}"
            )
            self.report.bad_chunks += 1
            return
        if chunk.uncompressed_crc:
            crc = zlib.crc32(data)
            if crc != chunk.uncompressed_crc:
                self.problem(
                    f"{where}: CRC mismatch: stored 0x{chunk.uncompressed_crc:08x}, "
                    f"computed 0x{crc:08x}: the chunk is corrupted"
                )
                self.report.bad_chunks += 1
                return
        else:
            self.report.notes.append(f"{where}: no CRC stored")
        pos = 0
        end = len(data)
        while pos < end:
            if end - pos < 9:
                self.problem(f"{where}: {end - pos} stray bytes at its end")
                return
            opcode, length = struct.unpack_from("<BQ", data, pos)
            body = data[pos + 9 : pos + 9 + length]
            if len(body) < length:
                self.problem(f"{where}: inner record at +{pos} overruns the chunk")
                return
            if opcode == Opcode.MESSAGE and length >= _MESSAGE_HEAD:
                # the hot path: the channel id and the body, no record object
                (cid,) = _U16.unpack_from(data, pos + 9)
                self._body(cid, body[_MESSAGE_HEAD:], _located(body, length, f"{where}, +{pos}"))
                pos += 9 + length
                continue
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.MESSAGE:
                    self._message(Message.read(stream, length), f"{where}, +{pos}")
                elif opcode == Opcode.CHANNEL:
                    self._channel(Channel.read(stream))
                elif opcode == Opcode.SCHEMA:
                    self._schema(Schema.read(stream))
            except (struct.error, ValueError, UnicodeDecodeError, EOFError) as exc:
                self.problem(
                    f"{where}: inner record at +{pos} (opcode 0x{opcode:02x}) is malformed: {exc}"
                )
                return
            pos += 9 + length

    def _schema(self, schema: Schema) -> None:
        if schema.id in self.schemas:
            return
        self.schemas[schema.id] = schema
        if schema.encoding == "jsonschema":
            try:
                doc = json.loads(schema.data)
                cls = jsonschema.validators.validator_for(doc)
                cls.check_schema(doc)
                self.validators[schema.id] = cls(doc)
            except (ValueError, jsonschema.exceptions.SchemaError) as exc:
                self.bad_schema[schema.id] = str(exc).splitlines()[0]
                self.problem(
                    f"schema {schema.id} {schema.name!r} is not a valid JSON schema: {exc}"
                )
                return
            refused = subset_errors(doc)
            if refused:
                self.report.foxglove_refused.append(schema.name)
                more = f" (and {len(refused) - 1} more)" if len(refused) > 1 else ""
                self.problem(
                    f"schema {schema.id} {schema.name!r} is outside the subset Foxglove "
                    f"parses, so Foxglove drops its topics: {refused[0]}{more}"
                )
                return  # fastjsonschema does not know 2020-12 (prefixItems): jsonschema
            with contextlib.suppress(fastjsonschema.JsonSchemaDefinitionException):
                self.compiled[schema.id] = fastjsonschema.compile(doc)  # else jsonschema alone

    def _channel(self, channel: Channel) -> None:
        if channel.id not in self.channels:
            self.channels[channel.id] = channel

    def _message(self, message: Message, where: str) -> None:
        self._body(message.channel_id, message.data, lambda: (message, where))

    def _body(self, cid: int, data: bytes, locate: Callable[[], tuple[Message, str]]) -> None:
        """One message body on channel ``cid``; ``locate`` builds its record and where it
        is only when it is reported (most messages are valid: no record object for them)."""
        self.report.messages += 1
        self.counts[cid] += 1
        ch = self.channels.get(cid)
        if ch is None:
            self.unknown_channel[cid] += 1
            return
        if ch.message_encoding != "json":
            return
        try:
            body = json.loads(data)
        except ValueError as exc:
            self._invalid(ch, locate(), f"not JSON: {exc}")
            return
        sid = ch.schema_id
        compiled = self.compiled.get(sid)
        if compiled is not None:
            try:
                compiled(body)
                return
            except fastjsonschema.JsonSchemaValueException:
                pass  # jsonschema below names the field
        validator = self.validators.get(sid)
        if validator is None:
            return
        error = next(iter(validator.iter_errors(body)), None)
        if error is not None:
            path = "/".join(str(p) for p in error.absolute_path) or "(top level)"
            self._invalid(ch, locate(), f"at {path}: {error.message}")

    def _invalid(self, ch: Channel, located: tuple[Message, str], why: str) -> None:
        message, where = located
        self.report.invalid_messages += 1
        self.invalid[ch.id] += 1
        if self.invalid[ch.id] <= self.max_examples:
            schema = self.schemas.get(ch.schema_id)
            name = schema.name if schema else "?"
            self.problem(
                f"message on {ch.topic!r} at {_t(message.log_time)} UTC (seq {message.sequence}, "
                f"{where}) fails its schema {name}: {why}"
            )

    def _check_footer(self, f: IO[bytes], footer: Footer, offset: int) -> None:
        if footer.summary_start == 0:
            self.problem("the footer says the file has no summary section (no indexes)")
            return
        if footer.summary_crc:
            here = f.tell()
            f.seek(footer.summary_start)
            summary = f.read(offset - footer.summary_start)
            f.seek(here)
            crc = zlib.crc32(summary)
            crc = zlib.crc32(
                struct.pack(
                    "<BQQQ", Opcode.FOOTER, 20, footer.summary_start, footer.summary_offset_start
                ),
                crc,
            )
            if crc != footer.summary_crc:
                self.problem(
                    f"summary CRC mismatch: stored 0x{footer.summary_crc:08x}, "
                    f"computed 0x{crc:08x} "
                    f"(summary at offset {footer.summary_start})"
                )

    # -- the whole file ------------------------------------------------------------------------
    def _finish(self) -> None:
        r = self.report
        r.channels = len(self.channels)
        r.schemas = len(self.schemas)
        for ch in sorted(self.channels.values(), key=lambda c: c.id):
            if ch.schema_id == 0:
                self.problem(f"channel {ch.id} {ch.topic!r} has no schema (schema id 0)")
            elif ch.schema_id not in self.schemas:
                self.problem(
                    f"channel {ch.id} {ch.topic!r} refers to schema id {ch.schema_id}, "
                    "which is not in the file"
                )
            else:
                sch = self.schemas[ch.schema_id]
                if ch.message_encoding == "json" and sch.encoding != "jsonschema":
                    self.problem(
                        f"channel {ch.id} {ch.topic!r} carries JSON but its schema "
                        f"{sch.name!r} is encoded as {sch.encoding!r}, not jsonschema"
                    )
            extra = self.invalid[ch.id] - self.max_examples
            if extra > 0:
                self.problem(f"… and {extra} more invalid messages on {ch.topic!r}")
        names = {s.name for s in self.schemas.values()}
        for fg, what in (
            ("foxglove.SceneUpdate", "no 3-D scene (pipes, planned path, track)"),
            ("foxglove.FrameTransforms", "no frame tree"),
        ):
            if fg not in names:
                r.notes.append(f"no {fg} channel: Foxglove shows {what}")
        topics = {ch.topic for ch in self.channels.values()}
        if "mission/plan" in topics and "mission/scene" not in topics:
            r.notes.append(
                "no mission/scene channel: Foxglove shows no planned path or robot track "
                "(the mission contract lists it; the runner does not publish it)"
            )
        for cid, n in sorted(self.unknown_channel.items()):
            self.problem(f"{n} message(s) on channel id {cid}, which the file never defines")
        if not r.finished:
            return
        if self.statistics is None:
            self.problem("the summary has no statistics record")
        else:
            st = self.statistics
            if r.bad_chunks == 0 and st.message_count != r.messages:
                self.problem(
                    f"the statistics count {st.message_count} messages, the file holds {r.messages}"
                )
            for cid, n in st.channel_message_counts.items():
                if r.bad_chunks == 0 and self.counts.get(cid, 0) != n:
                    topic = self.channels[cid].topic if cid in self.channels else f"id {cid}"
                    self.problem(
                        f"the statistics count {n} messages on {topic}, the file holds "
                        f"{self.counts.get(cid, 0)}"
                    )
        missing = [ci.chunk_start_offset for ci in self.chunk_indexes]
        missing = [o for o in missing if o not in self.chunk_offsets]
        if missing:
            self.problem(
                f"{len(missing)} chunk index(es) point at no chunk (offsets {missing[:5]})"
            )
        if len(self.chunk_indexes) != r.chunks:
            self.problem(
                f"{r.chunks} chunks in the file but {len(self.chunk_indexes)} chunk indexes"
            )


def check(path: Path, max_examples: int = EXAMPLES_PER_CHANNEL) -> CheckReport:
    return _Checker(path, max_examples).run()
