"""Make a killed recording readable again.

A SIGKILLed daemon leaves an MCAP file without its summary, indexes and footer,
and possibly a half-written chunk at the end: the indexed reader refuses it.
Reading it as a stream, every completed record (schemas, channels, metadata,
attachments, and the messages of every whole chunk) is copied into a new,
properly finished file; the cut-off tail is dropped and reported.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer


@dataclass
class RecoverReport:
    source: Path
    output: Path
    messages: int = 0
    chunks: int = 0
    channels: int = 0
    bad_chunks: int = 0
    truncated: bool = False
    stop_reason: str = ""
    first_ns: int | None = None
    last_ns: int | None = None

    def lines(self) -> list[str]:
        span = ""
        if self.first_ns is not None and self.last_ns is not None:
            span = f", {(self.last_ns - self.first_ns) / 1e9:.2f} s of data"
        out = [
            f"recovered {self.messages} messages in {self.chunks} chunks on "
            f"{self.channels} channels{span} -> {self.output}"
        ]
        if self.bad_chunks:
            out.append(f"skipped {self.bad_chunks} chunk(s) with bad CRC or data")
        if self.truncated:
            out.append(f"the file was cut off: {self.stop_reason}")
        return out


def recover(source: Path, output: Path | None = None) -> RecoverReport:
    output = output or source.with_name(source.stem + ".recovered.mcap")
    if output.resolve() == source.resolve():
        raise ValueError("the recovered file must not overwrite its source")
    report = RecoverReport(source, output)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    with open(source, "rb") as src, open(output, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="", library="pipebotd-recover")

        def channel_for(cid: int) -> int | None:
            if cid in channel_ids:
                return channel_ids[cid]
            ch = pending_channels.get(cid)
            if ch is None:
                return None
            new_sid = schema_ids.get(ch.schema_id, 0)
            channel_ids[cid] = writer.register_channel(
                ch.topic, ch.message_encoding, new_sid, dict(ch.metadata)
            )
            report.channels += 1
            return channel_ids[cid]

        def take(record: object) -> None:
            if isinstance(record, Schema):
                if record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
            elif isinstance(record, Channel):
                pending_channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                new = channel_for(record.channel_id)
                if new is None:
                    return
                writer.add_message(
                    new, record.log_time, record.data, record.publish_time, record.sequence
                )
                report.messages += 1
                if report.first_ns is None or record.log_time < report.first_ns:
                    report.first_ns = record.log_time
                if report.last_ns is None or record.log_time > report.last_ns:
                    report.last_ns = record.log_time
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time,
                    record.log_time,
                    record.name,
                    record.media_type,
                    record.data,
                )

        reader = StreamReader(src, emit_chunks=True, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except (McapError, ValueError, zlib.error, struct.error, Exception):
                        report.bad_chunks += 1
                        continue
                    report.chunks += 1
                    for r in inner:
                        take(r)
                else:
                    take(record)
        except (McapError, EOFError, struct.error, ValueError, UnicodeDecodeError) as exc:
            report.truncated = True
            report.stop_reason = f"{type(exc).__name__}: {exc}".strip()
        writer.finish()
    return report
