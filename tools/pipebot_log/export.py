"""``pipebot-log export``: one topic out as a table (CSV) or as JSON lines.

Every row starts with ``log_time_ns`` and ``log_t_s`` (seconds since the
recording's first message); the message's own fields follow, untouched.
CSV flattens nested fields into dotted columns (``position_e.0``,
``pose.position.x``); lists longer than ``max_list`` stay one JSON cell. The
columns are collected in a first pass over the topic, so the file is streamed
twice and never held in memory.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

from pipebot_log.reading import Recording, RecordingError

MAX_LIST = 16
LOG_T_COLUMN = "log_t_s"
"""Seconds since the first message of the recording (log time)."""
_OWN = frozenset({"log_time_ns", LOG_T_COLUMN})


def flatten(value: Any, prefix: str = "", max_list: int = MAX_LIST) -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        if not value and prefix:
            yield prefix, "{}"
        for k, v in value.items():
            yield from flatten(v, f"{prefix}.{k}" if prefix else str(k), max_list)
    elif isinstance(value, list):
        if len(value) > max_list or not value:
            yield prefix, json.dumps(value, separators=(",", ":"))
        else:
            for i, v in enumerate(value):
                yield from flatten(v, f"{prefix}.{i}" if prefix else str(i), max_list)
    else:
        yield prefix or "value", value


def export(path: Path, topic: str, out: TextIO, fmt: str = "csv", max_list: int = MAX_LIST) -> int:
    """Write every message of ``topic``; returns how many were written."""
    with Recording.open(path) as rec:
        counts = rec.topic_counts()
        if topic not in counts:
            known = ", ".join(sorted(counts)) or "none"
            raise RecordingError(f"{path}: no topic {topic!r} (topics: {known})")
        t0 = None
        rng = rec.time_range_ns()
        if rng is not None:
            t0 = rng[0]
        n = 0
        if fmt == "jsonl":
            for m in rec.messages([topic]):
                out.write(json.dumps({"log_time_ns": m.log_time_ns, **_as_dict(m.body)}) + "\n")
                n += 1
            return n
        if fmt != "csv":
            raise ValueError(f"unknown format {fmt!r} (csv or jsonl)")
        columns: dict[str, None] = {}
        for m in rec.messages([topic]):
            for key, _ in flatten(m.body, max_list=max_list):
                columns.setdefault(key, None)
        # the recording's own columns must not shadow a message field (arm/tcp has a t_s)
        fields = ["log_time_ns", LOG_T_COLUMN, *(k for k in columns if k not in _OWN)]
        writer = csv.DictWriter(out, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for m in rec.messages([topic]):
            row: dict[str, Any] = dict(flatten(m.body, max_list=max_list))
            row["log_time_ns"] = m.log_time_ns
            row[LOG_T_COLUMN] = f"{(m.log_time_ns - (t0 or m.log_time_ns)) / 1e9:.6f}"
            writer.writerow(row)
            n += 1
        return n


def _as_dict(body: Any) -> dict[str, Any]:
    return body if isinstance(body, dict) else {"value": body}


def export_to_file(path: Path, topic: str, dest: Path, fmt: str = "csv") -> int:
    with open(dest, "w", newline="") as out:
        return export(path, topic, out, fmt)
