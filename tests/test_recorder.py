"""The recorder: complete, schema'd files; rotation; the disk guard; SIGKILL and recovery."""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from pipebot_log.recover import recover
from pydantic import field_serializer

from drivers.common.sink import RawFrame
from pipebotd.bus import Bus, Envelope, Message
from pipebotd.config.models import Recorder as RecorderConfig
from pipebotd.foxglove import Log, LogLevel, Time
from pipebotd.recorder import (
    ERROR_TOPIC,
    MAX_ERROR_RECORDS,
    STATS_TOPIC,
    Recorder,
    RecorderError,
)
from pipebotd.scene import site_frames, site_scene

ROOT = Path(__file__).resolve().parent.parent


class BaseState(Message):
    speed_m_s: float
    steering_rad: float
    note: str = ""


class Blob(Message):
    hex: str


@dataclass(frozen=True)
class Fix:
    position_e: tuple[float, float, float]
    quality: str


def read_all(path: Path) -> tuple[dict[str, str], list[tuple[str, dict[str, object]]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {}
        msgs = []
        validators: dict[int, jsonschema.protocols.Validator] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            schemas[channel.topic] = schema.name
            body = json.loads(message.data)
            v = validators.get(schema.id)
            if v is None:
                sch = json.loads(schema.data)
                v = validators[schema.id] = jsonschema.validators.validator_for(sch)(sch)
            v.validate(body)
            msgs.append((channel.topic, body))
        for ch in summary.channels.values():
            assert ch.schema_id in summary.schemas, f"channel {ch.topic} has no schema"
    return schemas, msgs


def test_everything_published_is_recorded_with_schemas(tmp_path: Path, paper_scenario) -> None:  # type: ignore[no-untyped-def]
    bus = Bus()
    rec = Recorder(
        RecorderConfig(directory=tmp_path),
        metadata={"version": "test"},
        attachments=[("cfg.toml", b"a = 1\n", "application/toml")],
    )
    path = rec.start()
    bus.add_listener(rec.listener)
    for i in range(500):
        bus.publish("base/state", BaseState(speed_m_s=i / 100, steering_rad=0.1))
        bus.publish("herkulex/raw", RawFrame.of("herkulex", "tx", bytes([0xFF, 0xFF, 7, i % 254])))
        bus.publish("ts/fix", Fix((1.0, 2.0, float(i)), "good"))
    t = time.time_ns()
    bus.publish("log", Log(timestamp=Time.from_ns(t), level=LogLevel.INFO, message="hi", name="t"))
    bus.publish("site/scene", site_scene(paper_scenario, t))
    bus.publish("tf", site_frames(paper_scenario, t))
    stats = rec.stop()
    assert stats.written == 1503 and stats.dropped == 0
    schemas, msgs = read_all(path)
    assert schemas["log"] == "foxglove.Log"
    assert schemas["site/scene"] == "foxglove.SceneUpdate"
    assert schemas["tf"] == "foxglove.FrameTransforms"
    assert schemas["base/state"].endswith("BaseState")
    assert [m for t_, m in msgs if t_ == "herkulex/raw"][3]["data_hex"] == "ffff0703"
    scene = next(m for t_, m in msgs if t_ == "site/scene")
    assert len(scene["entities"]) == 2 and len(scene["entities"][0]["cylinders"]) == 3 + 4
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert [a.name for a in reader.iter_attachments()] == ["cfg.toml"]
        meta = next(iter(reader.iter_metadata()))
        assert meta.metadata["version"] == "test"


def test_rotation_by_size(tmp_path: Path) -> None:
    cfg = RecorderConfig(
        directory=tmp_path, rotate_bytes=1 << 20, flush_interval_s=0.05, chunk_size_bytes=64 << 10
    )
    rec = Recorder(cfg, name="rot")
    rec.start()
    bus = Bus()
    bus.add_listener(rec.listener)
    for i in range(6000):
        bus.publish("raw", RawFrame.of("x", "rx", os.urandom(300)))
        if i % 500 == 0:
            time.sleep(0.06)  # the test's timing: bursts 60 ms apart, the writer rotates between
    stats = rec.stop()
    assert len(stats.files) >= 2
    total = sum(1 for f in stats.files for t, _ in read_all(Path(f))[1] if t == "raw")
    assert total == 6000


def test_disk_guard_stops_cleanly_and_raises_an_alarm(tmp_path: Path) -> None:
    alarms: list[str] = []
    cfg = RecorderConfig(directory=tmp_path, min_free_bytes=0, flush_interval_s=0.1)
    rec = Recorder(cfg, on_alarm=alarms.append)
    path = rec.start()
    bus = Bus()
    bus.add_listener(rec.listener)
    bus.publish("s", BaseState(speed_m_s=0.1, steering_rad=0))
    # The disk fills up mid-run: free space is now below what the config asks for.
    rec.config = cfg.model_copy(update={"min_free_bytes": 1 << 60})
    deadline = time.monotonic() + 5
    while not alarms and time.monotonic() < deadline:
        bus.publish("s", BaseState(speed_m_s=0.1, steering_rad=0))
        time.sleep(0.01)
    for _ in range(5):
        bus.publish("s", BaseState(speed_m_s=0.1, steering_rad=0))
    stats = rec.stop()
    assert alarms and "recording stopped" in alarms[0] and "min_free_bytes" in alarms[0]
    assert stats.stopped_reason == alarms[0]
    assert stats.dropped >= 5  # what came after is counted, not silently lost
    assert len(read_all(path)[1]) == stats.written  # finished, readable, all that was written


def test_a_recording_that_cannot_start_says_why_in_one_line(tmp_path: Path) -> None:
    cfg = RecorderConfig(directory=tmp_path, min_free_bytes=1 << 60)
    with pytest.raises(RecorderError) as err:
        Recorder(cfg).start()
    assert "below recorder.min_free_bytes" in str(err.value) and "\n" not in str(err.value)
    (tmp_path / "file").write_text("")
    with pytest.raises(RecorderError, match="cannot record into"):
        Recorder(RecorderConfig(directory=tmp_path / "file" / "sub")).start()


@contextlib.contextmanager
def small_tmpfs(where: Path, size: str) -> Iterator[Path]:
    """A real filesystem of ``size`` (root only): the disk that fills up."""
    where.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_a_disk_that_fills_mid_run_stops_the_recording_not_the_daemon(tmp_path: Path) -> None:
    """min_free_bytes = 0 on a 3 MiB tmpfs: a write fails with ENOSPC. The recorder says so,
    counts what it could not write, keeps its thread alive and stop() returns."""
    with small_tmpfs(tmp_path / "small", "3m") as disk:
        alarms: list[str] = []
        cfg = RecorderConfig(directory=disk, min_free_bytes=0, chunk_size_bytes=4096)
        rec = Recorder(cfg, on_alarm=alarms.append)
        path = rec.start()
        rng = random.Random(1)
        deadline = time.monotonic() + 30
        while not alarms and time.monotonic() < deadline:
            # incompressible payloads fill the disk fast
            rec.listener(Envelope("blob", Blob(hex=rng.randbytes(2048).hex()), time.time_ns(), 1))
            if rec.stats.queued % 200 == 0:
                time.sleep(0.001)
        stats = rec.stop()
        assert alarms, "the full disk was never noticed"
        assert "No space left on device" in alarms[0] and "recording stopped" in alarms[0]
        assert stats.stopped_reason == alarms[0]
        assert stats.dropped > 0 and stats.written > 0
        assert path.stat().st_size > 1 << 20  # what was written is still there


def test_the_default_guard_refuses_a_small_disk_at_start(tmp_path: Path) -> None:
    """The reviewer's 3 MiB tmpfs with the default min_free_bytes: no mission, one line."""
    with small_tmpfs(tmp_path / "small", "3m") as disk:
        with pytest.raises(RecorderError) as err:
            Recorder(RecorderConfig(directory=disk)).start()
        assert f"cannot record into {disk}: 3.0 MiB free" in str(err.value)


def test_bus_drops_counted_when_recorder_queue_is_full(tmp_path: Path) -> None:
    cfg = RecorderConfig(directory=tmp_path, queue_size=1000)
    rec = Recorder(cfg)
    rec.start()
    env = _env()
    for _ in range(200_000):
        rec.listener(env)
    stats = rec.stop()
    assert stats.dropped > 0 and stats.queued + stats.dropped == 200_000
    assert stats.written == stats.queued


def _env():  # type: ignore[no-untyped-def]
    from pipebotd.bus import Envelope

    return Envelope("s", BaseState(speed_m_s=1.0, steering_rad=0.0), time.time_ns(), 1)


WRITER = """
import sys, time
from pathlib import Path
from pipebotd.bus import Bus
from pipebotd.config.models import Recorder as C
from pipebotd.recorder import Recorder, RecorderError
from tests.test_recorder import BaseState
rec = Recorder(C(directory=Path(sys.argv[1]), flush_interval_s=0.5), name="killed")
print(rec.start(), flush=True)
bus = Bus(); bus.add_listener(rec.listener)
i = 0
while True:
    bus.publish("s", BaseState(speed_m_s=i, steering_rad=0.0)); i += 1
    if i == 2000:
        print("2000 published", flush=True)
    time.sleep(0.001)  # a 1 kHz stream
"""


def test_sigkill_loses_at_most_about_a_second(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    path = Path(proc.stdout.readline().strip())
    assert proc.stdout.readline().strip() == "2000 published"
    time.sleep(1.0)  # the test's timing: killed while it writes, a second later
    killed_at = time.time_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    report = recover(path)
    assert report.truncated
    _, msgs = read_all(report.output)
    assert report.messages == len(msgs) > 1000
    values = [m["speed_m_s"] for t, m in msgs if t == "s"]
    assert values == sorted(values) and values[0] == 0  # nothing lost in the middle
    assert report.last_ns is not None
    lost_s = (killed_at - report.last_ns) / 1e9
    assert lost_s <= 1.2, f"{lost_s:.2f} s of messages lost"


class Unserialisable(Message):
    """A message whose serialiser raises (a field that refuses to be dumped)."""

    value: float

    @field_serializer("value")
    def _refuse(self, value: float) -> float:
        raise ValueError("cannot serialise this value")


def test_drops_and_serialisation_errors_are_written_into_the_file(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(directory=tmp_path, queue_size=1000, flush_interval_s=0.05))
    path = rec.start()
    for k in range(MAX_ERROR_RECORDS + 5):
        rec.listener(Envelope("bad/topic", Unserialisable(value=k), time.time_ns(), k))
    env = _env()
    for _ in range(50_000):  # the queue holds 1000: the rest is dropped
        rec.listener(env)
    stats = rec.stop()
    assert stats.dropped > 0 and stats.serialize_errors == MAX_ERROR_RECORDS + 5
    _, msgs = read_all(path)
    reports = [m for t, m in msgs if t == STATS_TOPIC]
    errors = [m for t, m in msgs if t == ERROR_TOPIC]
    assert reports and reports[-1]["final"] is True and not any(r["final"] for r in reports[:-1])
    last = reports[-1]
    assert last["dropped"] == stats.dropped and last["serialize_errors"] == stats.serialize_errors
    assert last["written"] == stats.written == sum(1 for t, _ in msgs if t == "s")
    assert len(errors) == MAX_ERROR_RECORDS  # the first ones named, the rest counted
    assert errors[0]["topic"] == "bad/topic" and "cannot serialise" in errors[0]["error"]
    assert errors[0]["message_type"].endswith("Unserialisable")


def test_a_clean_run_ends_with_one_final_report(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(directory=tmp_path))
    path = rec.start()
    for _ in range(10):
        rec.listener(_env())
    stats = rec.stop()
    _, msgs = read_all(path)
    reports = [m for t, m in msgs if t == STATS_TOPIC]
    assert len(reports) == 1 and reports[0]["final"] and reports[0]["dropped"] == 0
    assert reports[0]["written"] == stats.written == 10
