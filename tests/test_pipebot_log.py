"""pipebot-log on recordings the tests make: a nominal mission-like run written through the
real Bus and Recorder, a short real dry-run, a SIGKILLed writer, and corrupted files."""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from matplotlib.image import imread
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from pipebot_log import cli
from pipebot_log.armbench import bench
from pipebot_log.check import check
from pipebot_log.export import export, flatten
from pipebot_log.info import info
from pipebot_log.plot import DecimatedSeries, plot, point_to_polyline_m
from pipebot_log.reading import points
from pipebot_log.recover import recover
from pipebot_log.synthetic import RunOptions, nominal_run, record_run, run_metadata

from pipebotd.config import load_config
from pipebotd.config.scenario import Scenario
from pipebotd.foxglove import Log, LogLevel, Pose, PoseInFrame, Time, Vector3
from pipebotd.mission.messages import VehicleSample
from pipebotd.recorder import schema_info
from pipebotd.scene import site_frames, site_scene
from tests.waiting import wait_until_sync

ROOT = Path(__file__).resolve().parent.parent
FOXGLOVE_SCHEMAS = ROOT / "pipebotd" / "foxglove_schemas"  # @foxglove/schemas 2.1.0
DRY_RUN_CONFIG = ROOT / "config" / "dry-run.toml"
ENV = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tools'}"}


# -- recordings ---------------------------------------------------------------------------------
def _config_json(**arm: float) -> str:
    cfg = load_config(DRY_RUN_CONFIG)
    if arm:
        cfg = cfg.model_copy(update={"arm_control": cfg.arm_control.model_copy(update=arm)})
    return cfg.model_dump_json()


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    from pipebotd.config import load_scenario

    return load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")


@pytest.fixture(scope="module")
def nominal(tmp_path_factory: pytest.TempPathFactory, scenario: Scenario) -> Path:
    d = tmp_path_factory.mktemp("nominal")
    events = nominal_run(scenario, RunOptions(fault=True, drops=3))
    return record_run(events, d, metadata=run_metadata(_config_json(), scenario), name="nominal")


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("dry")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipebotd.cli",
            "--dry-run",
            "--duration",
            "2.5",
            "--record-dir",
            str(d),
        ],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    # cut short before its first phase (bring-up alone takes longer): a clean stop, exit 0
    assert proc.returncode == 0 and "after --duration 2.5 s" in proc.stdout, proc.stderr[-2000:]
    (path,) = d.glob("*.mcap")
    return path


KILLED_WRITER = """
import sys, time
from pathlib import Path
from pipebotd.bus import Bus
from pipebotd.config import load_scenario
from pipebotd.config.models import Recorder as C
from pipebotd.recorder import Recorder
from pipebot_log.synthetic import nominal_run, run_metadata
sc = load_scenario("config/scenarios/paper-two-arrays.toml")
rec = Recorder(C(directory=Path(sys.argv[1]), flush_interval_s=0.1, chunk_size_bytes=16384),
               metadata=run_metadata("{}", sc), name="killed")
print(rec.start(), flush=True)
bus = Bus(); bus.add_listener(rec.listener)
events = list(nominal_run(sc))
for topic, msg, t in events[: len(events) // 2]:  # cut off mid-mission
    bus.publish(topic, msg, log_time_ns=t)
print("half published", flush=True)
time.sleep(60)  # killed while it waits
"""


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("killed")
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(d)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    path = Path(proc.stdout.readline().strip())
    assert proc.stdout.readline().strip() == "half published"

    def phases_on_disk() -> bool:  # the writer flushes its chunks every 0.1 s
        try:
            return len(info(path).phases) > 0
        except Exception:  # a chunk still being written
            return False

    wait_until_sync(phases_on_disk, 30.0, interval_s=0.1, message="phases flushed to disk")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    proc.stdout.close()
    return path


def _chunk_spans(path: Path) -> list[tuple[int, int, set[str]]]:
    """(offset, length, topics) of every chunk, from the summary."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
        assert s is not None
        return [
            (
                ci.chunk_start_offset,
                ci.chunk_length,
                {s.channels[c].topic for c in ci.message_index_offsets},
            )
            for ci in s.chunk_indexes
        ]


def _flip(path: Path, dest: Path, offset: int, n: int = 16) -> None:
    data = bytearray(path.read_bytes())
    for k in range(offset, offset + n):
        data[k] ^= 0x5A
    dest.write_bytes(bytes(data))


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def raw_messages(path: Path, topic: str) -> list[dict[str, Any]]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


# -- info ---------------------------------------------------------------------------------------
def test_info_shows_the_run_at_a_glance(nominal: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rep = info(nominal)
    assert rep.finished and rep.version == "synthetic"
    assert rep.config_digest == hashlib.sha256(_config_json().encode()).hexdigest()[:16]
    assert [p.index for p in rep.phases] == list(range(13))
    assert all(p.state == "done" and p.duration_s and p.duration_s > 0 for p in rep.phases)
    assert rep.phases[4].kind == "inspect" and rep.phases[4].name == "inspect IP-1"
    assert rep.phases[4].duration_s == pytest.approx(12.0, abs=0.1)
    assert sum(p.duration_s or 0 for p in rep.phases) == pytest.approx(rep.duration_s, abs=0.1)
    assert [f["kind"] for f in rep.faults] == ["fix_lost"] and rep.faults[0]["phase"] == 6
    assert rep.defects[0]["array"] == "array-1" and rep.defects[0]["kind"] == "defect"
    assert rep.drops_total == 3 and rep.drops_per_topic == {"vehicle/state": 3}
    assert rep.topics["vehicle/state"] == len(raw_messages(nominal, "vehicle/state"))
    assert rep.run_summary is not None and rep.run_summary["success"] is True
    rc, out, _ = run_cli(capsys, "info", str(nominal))
    assert rc == 0
    assert "phases (13 of 13; numbered as on the console):" in out and "inspect IP-2" in out
    assert "fix_lost in phase 7 -> hold" in out  # index 6 is the console's "phase 7/13"
    assert " 5/13 " in out and "(plan " in out
    assert "drops:     3 (vehicle/state 3)" in out and "defect 30 mm on array-1 pipe 1" in out
    rc, out, _ = run_cli(capsys, "info", str(nominal), "--json")
    assert rc == 0 and json.loads(out)["phases"][12]["name"] == "land at home"


def test_info_reads_only_the_chunks_of_its_topics(nominal: Path, tmp_path: Path) -> None:
    """Chunks without phases, defects, faults, drops or the summary are never opened:
    info is as good as before on a file whose other chunks are garbage (check is not)."""
    sparse = {"mission/phase", "mission/defect", "mission/fault", "mission/summary", "bus/drops"}
    sparse |= {"recorder/stats", "recorder/error"}
    spans = [s for s in _chunk_spans(nominal) if not s[2] & sparse]
    assert len(spans) >= 2
    data = bytearray(nominal.read_bytes())
    for off, length, _ in spans:
        for k in range(off + 60, off + length - 8):
            data[k] = 0xEE
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    good, damaged = info(nominal), info(bad)
    assert [(p.name, p.duration_s) for p in damaged.phases] == [
        (p.name, p.duration_s) for p in good.phases
    ]
    assert damaged.faults == good.faults and damaged.defects == good.defects
    assert not check(bad).ok


@pytest.mark.hil
def test_info_on_dry_run_and_killed(dry_run: Path, killed: Path) -> None:
    rep = info(dry_run)
    assert rep.finished and rep.software == "pipebotd" and len(rep.config_digest) == 16
    assert rep.phases == [] and "daemon/loop_lag" in rep.topics and rep.drops_total == 0
    assert any("phases:    none" in line for line in rep.lines())
    k = info(killed)
    assert not k.finished and k.warnings and "recover" in k.warnings[0]
    assert 0 < len(k.phases) < 13  # cut off mid-mission
    assert any("NOT FINISHED" in line for line in k.lines())


# -- plot ---------------------------------------------------------------------------------------
def _lines(ax: Any, prefix: str) -> list[Any]:
    return [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith(prefix)]


def test_path_figure_planned_and_executed_agree_on_a_nominal_run(
    nominal: Path, tmp_path: Path
) -> None:
    res = plot(nominal, tmp_path, keep_figures=True)
    assert (
        set(res.files) == {"path", "pose", "end_effector", "base_path", "loop_lag"}
        and not res.skipped
    )
    fig = res.figures["path"]
    top, side = fig.axes[:2]
    assert (top.get_xlabel(), top.get_ylabel()) == ("x East [m]", "y North [m]")
    assert (side.get_xlabel(), side.get_ylabel()) == ("x East [m]", "z up [m]")
    for ax, (i, j) in ((top, (0, 1)), (side, (0, 2))):
        gids = {ln.get_gid() for ln in ax.get_lines()}
        assert {"planned:fly", "planned:roll", "executed:fly", "executed:roll", "pipe"} <= gids
        planned = [np.column_stack(ln.get_data()) for ln in _lines(ax, "planned:")]
        executed = np.vstack([np.column_stack(ln.get_data()) for ln in _lines(ax, "executed:")])
        # the tracks as drawn: every executed point within 6 cm of the planned path
        d2 = point_to_polyline_m(
            np.column_stack([executed, np.zeros(len(executed))]),
            [np.column_stack([p, np.zeros(len(p))]) for p in planned],
        )
        assert d2.max() < 0.06, (i, j, d2.max())
    assert res.deviation is not None and res.deviation.max_m < 0.06 and res.deviation.mean_m < 0.02
    png = imread(res.files["path"])
    assert png.shape[:2] == (550, 1200) and png[..., :3].std() > 0.05


def test_path_figure_shows_a_run_that_left_its_plan(scenario: Scenario, tmp_path: Path) -> None:
    path = record_run(nominal_run(scenario, RunOptions(offset_e=(0.5, 0.0, 0.0))), tmp_path)
    res = plot(path, None, only=["path"])
    assert res.deviation is not None and res.deviation.mean_m > 0.3
    assert "deviation mean" in res.figures["path"].get_suptitle()


def test_pose_end_effector_base_and_lag_figures(nominal: Path, tmp_path: Path) -> None:
    res = plot(nominal, tmp_path, keep_figures=True)
    pos, att = res.figures["pose"].axes
    assert pos.get_ylabel() == "position in {E} [m]" and att.get_xlabel() == "time [s]"
    assert {ln.get_gid() for ln in pos.get_lines()} == {"position:x", "position:y", "position:z"}
    assert {ln.get_gid() for ln in att.get_lines()} == {
        "attitude:roll",
        "attitude:pitch",
        "attitude:yaw",
    }
    spans = [p for p in pos.patches if (p.get_gid() or "").startswith("phase:")]
    assert len(spans) == 13
    z = _lines(pos, "position:z")[0].get_ydata()
    assert min(z) < 0.1 and max(z) == pytest.approx(3.0, abs=0.1)  # ground to cruise altitude
    tcp_path, _tcp_time, tcp_err = res.figures["end_effector"].axes
    assert (tcp_path.get_xlabel(), tcp_path.get_ylabel()) == ("y0 [m]", "z0 [m]")
    ref = np.hstack([ln.get_xydata() for ln in _lines(tcp_path, "reference")]).reshape(-1, 2)
    meas = np.hstack([ln.get_xydata() for ln in _lines(tcp_path, "measured")]).reshape(-1, 2)
    assert len(ref) == len(meas) == 800  # the contours (2 × 8 s at 50 Hz); the rest faint
    assert sum(len(ln.get_xdata()) for ln in _lines(tcp_path, "other")) == 400
    assert np.sqrt(np.mean(np.sum((ref - meas) ** 2, axis=1))) < 0.02
    assert {"error", "error:contour"} <= {ln.get_gid() for ln in tcp_err.get_lines()}
    assert tcp_err.get_ylabel() == "TCP error [mm]"
    base_axes = res.figures["base_path"].axes
    assert [ax.get_title() for ax in base_axes] == ["array-1: frame {P}", "array-2: frame {P}"]
    plan = raw_messages(nominal, "mission/plan")[0]
    rolls = [s for s in plan["segments"] if s["kind"] == "roll"]
    for ax, seg in zip(base_axes, rolls, strict=True):
        wp = _lines(ax, "waypoints")[0].get_xydata()
        assert np.allclose(wp, np.asarray(points(seg["waypoints_p"]))[:, :2])
        track = _lines(ax, "base")[0].get_xydata()
        assert np.abs(track[-1] - wp[-1]).max() < 0.02  # the base reached its last waypoint
    (lag_ax,) = res.figures["loop_lag"].axes
    counts = {p.get_gid(): p.get_data().values.sum() for p in lag_ax.patches}
    n_lag = len(raw_messages(nominal, "daemon/loop_lag"))
    assert counts == {"lag:p50_ms": n_lag, "lag:p99_ms": n_lag, "lag:max_ms": n_lag}
    for name in res.files:
        img = imread(res.files[name])
        assert img.shape[0] > 300 and img[..., :3].std() > 0.02, name


def test_plot_skips_figures_a_recording_cannot_draw(
    scenario: Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    keep = {"daemon/loop_lag", "log", "site/scene", "mission/plan"}
    events = (e for e in nominal_run(scenario) if e[0] in keep)
    bare = record_run(events, tmp_path / "rec", name="bare")
    rc, out, _ = run_cli(capsys, "plot", str(bare), "--out", str(tmp_path / "png"))
    assert rc == 0
    assert (
        "skipped path.png (Fig. 27/29: planned vs executed path): "
        "the recording has no vehicle/state messages" in out
    )
    assert "skipped end_effector.png" in out and "skipped base_path.png" in out
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["loop_lag.png"]


def test_plot_memory_is_bounded(nominal: Path) -> None:
    s = DecimatedSeries(2, max_points=1000)
    for i in range(100_000):
        s.add(float(i), 0.0)
    a = s.array()
    assert len(a) < 1000 and a[0, 0] == 0 and len(set(np.diff(a[:, 0]))) == 1  # evenly thinned
    res = plot(nominal, None, only=["pose"], max_points=100)
    assert all(len(ln.get_xdata()) < 100 for ln in res.figures["pose"].axes[0].get_lines())


def test_plot_and_friends_on_a_killed_recording(killed: Path, tmp_path: Path) -> None:
    res = plot(killed, tmp_path)
    assert "path" in res.files and res.warnings and "not finished" in res.warnings[0]


# -- export -------------------------------------------------------------------------------------
def test_export_csv_flattens_and_jsonl_keeps(
    nominal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    buf = io.StringIO()
    n = export(nominal, "vehicle/state", buf, "csv")
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    raw = raw_messages(nominal, "vehicle/state")
    assert n == len(rows) == len(raw)
    assert float(rows[100]["position_e.2"]) == raw[100]["position_e"][2]
    assert rows[100]["mode"] == raw[100]["mode"] and "rpy_rad.1" in rows[0]
    buf = io.StringIO()
    export(nominal, "tf", buf, "csv")
    header = buf.getvalue().splitlines()[0].split(",")
    assert "transforms.0.translation.x" in header and "transforms.1.child_frame_id" in header
    out_file = tmp_path / "phases.jsonl"
    rc, _, err = run_cli(
        capsys,
        "export",
        str(nominal),
        "--topic",
        "mission/phase",
        "--format",
        "jsonl",
        "--out",
        str(out_file),
    )
    assert rc == 0 and "wrote 26" in err
    lines = [json.loads(x) for x in out_file.read_text().splitlines()]
    assert [x["state"] for x in lines[:2]] == ["started", "done"] and lines[0]["log_time_ns"] > 0
    rc, _, err = run_cli(capsys, "export", str(nominal), "--topic", "no/such")
    assert rc == 2 and "no topic 'no/such'" in err and "vehicle/state" in err


def test_flatten_keeps_long_lists_in_one_cell() -> None:
    flat = dict(flatten({"a": {"b": [1, 2]}, "c": list(range(40)), "d": []}))
    assert flat == {
        "a.b.0": 1,
        "a.b.1": 2,
        "c": json.dumps(list(range(40)), separators=(",", ":")),
        "d": "[]",
    }


# -- check ---------------------------------------------------------------------------------------
@pytest.mark.hil
def test_check_passes_whole_recordings(
    nominal: Path, dry_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for path in (nominal, dry_run):
        rep = check(path)
        assert rep.ok, rep.problems
        assert rep.finished and rep.messages > 0 and rep.chunks > 0
    rc, out, _ = run_cli(capsys, "check", str(nominal))
    assert rc == 0 and ": OK" in out


def test_check_fails_a_killed_recording_and_passes_it_recovered(
    killed: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, _ = run_cli(capsys, "check", str(killed))
    assert rc == 1 and "not finished" in out and "recover" in out
    report = recover(killed)
    assert check(report.output).ok
    assert info(report.output).finished


def test_check_names_a_corrupted_chunk(
    nominal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    off, length, _ = _chunk_spans(nominal)[5]
    bad = tmp_path / "corrupt.mcap"
    _flip(nominal, bad, off + length // 2)
    rc, out, _ = run_cli(capsys, "check", str(bad))
    assert rc == 1
    assert f"chunk #6 at offset {off}" in out
    assert "zstd decompression failed" in out or "CRC mismatch" in out


def test_check_reports_a_crc_mismatch(tmp_path: Path) -> None:
    info_ = schema_info(VehicleSample)
    path = tmp_path / "raw.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=4096)
        w.start()
        sid = w.register_schema(info_.name, "jsonschema", info_.data)
        cid = w.register_channel("vehicle/state", "json", sid)
        for i in range(200):
            msg = VehicleSample(
                position_e=(i, 0, 0), velocity_e=(0, 0, 0), rpy_rad=(0, 0, 0), mode="air"
            )
            w.add_message(cid, 1000 + i, info_.serialize(msg), 1000 + i)
        w.finish()
    data = path.read_bytes()
    k = data.index(b'"position_e":[150.0')
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(data[: k + 15] + b"7" + data[k + 16 :])  # 150.0 -> 157.0: still valid JSON
    rep = check(bad)
    crc = [p for p in rep.problems if "CRC mismatch" in p]
    assert len(crc) == 1 and "chunk #" in crc[0] and "at offset" in crc[0]


def test_check_names_a_channel_without_schema_and_an_invalid_message(tmp_path: Path) -> None:
    info_ = schema_info(VehicleSample)
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(info_.name, "jsonschema", info_.data)
        good = w.register_channel("vehicle/state", "json", sid)
        loose = w.register_channel("loose/topic", "json", 0)
        ok = VehicleSample(
            position_e=(1, 2, 3), velocity_e=(0, 0, 0), rpy_rad=(0, 0, 0), mode="air"
        )
        w.add_message(good, 1, info_.serialize(ok), 1)
        body = json.loads(info_.serialize(ok))
        body["mode"] = "underwater"
        w.add_message(good, 2, json.dumps(body).encode(), 2, sequence=7)
        w.add_message(loose, 3, b'{"a": 1}', 3)
        w.finish()
    rep = check(path)
    assert not rep.ok and rep.invalid_messages == 1
    text = "\n".join(rep.problems)
    assert "channel 2 'loose/topic' has no schema (schema id 0)" in text
    assert "message on 'vehicle/state'" in text and "seq 7" in text and "at mode:" in text
    assert "underwater" in text


def test_check_rejects_what_is_not_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not a recording")
    rc, out, _ = run_cli(capsys, "check", str(p))
    assert rc == 1 and "not an MCAP file" in out
    rc, _, err = run_cli(capsys, "info", str(p))
    assert rc == 2 and "not an MCAP file" in err
    rc, _, err = run_cli(capsys, "info", str(tmp_path / "missing.mcap"))
    assert rc == 2 and "no such file" in err


# -- bench ---------------------------------------------------------------------------------------
def test_bench_trajectory_accuracy(nominal: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rep = bench(nominal)
    assert rep.arm_length_m == 0.5 and "config" in rep.arm_length_source
    assert [(t.segment, t.inspection_point) for t in rep.trajectories] == [
        ("contour", "IP-1"),
        ("contour", "IP-2"),
    ]
    samples = [m for m in raw_messages(nominal, "arm/tcp") if m["segment"] == "contour"]
    err = [math.dist(m["reference_0"], m["measured_0"]) for m in samples]
    at = math.sqrt(sum(e * e for e in err) / len(err))
    overall = rep.overall
    assert overall is not None and overall.samples == len(samples)
    assert overall.at_m == pytest.approx(at) and rep.rho_at(overall) == pytest.approx(at / 0.5)
    assert rep.trajectories[0].t_max_s == pytest.approx(8.0, abs=0.05)  # T_C of Eq. 15
    rc, out, _ = run_cli(capsys, "bench", str(nominal))
    assert rc == 0 and "contour@IP-1" in out and f"{at / 0.5:.3f}" in out
    assert "Lift load benchmark (Table 5)\n  not in this run (no arm/lift_load messages)" in out


def test_bench_arm_length_from_config_default_and_lift_load(
    scenario: Scenario, tmp_path: Path
) -> None:
    meta = run_metadata(_config_json(upper_arm_m=0.3, forearm_m=0.25), scenario)
    events = list(nominal_run(scenario))
    from pipebotd.bus import Message

    class LiftLoad(Message):
        dt_s: float
        playtime_s: float
        m_elbow_max_kg: float
        m_shoulder_max_kg: float
        rho_w: float

    t = events[-1][2]
    events.append(
        (
            "arm/lift_load",
            LiftLoad(dt_s=5, playtime_s=1, m_elbow_max_kg=0.2, m_shoulder_max_kg=0.1, rho_w=0.048),
            t,
        )
    )
    p = record_run(iter(events), tmp_path / "a", metadata=meta)
    rep = bench(p)
    assert rep.arm_length_m == pytest.approx(0.55)
    assert rep.lift_load == [
        {
            "dt_s": 5.0,
            "playtime_s": 1.0,
            "m_elbow_max_kg": 0.2,
            "m_shoulder_max_kg": 0.1,
            "rho_w": 0.048,
        }
    ]
    assert "m_elbow_max_kg" in "\n".join(rep.lines())
    bare = record_run(iter(events[:50]), tmp_path / "b")
    rep = bench(bare)
    assert rep.arm_length_m == 0.5 and rep.arm_length_source.startswith("default")
    assert rep.trajectories == [] and "not in this run" in rep.lines()[2]


# -- Foxglove ------------------------------------------------------------------------------------
def _published(name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((FOXGLOVE_SCHEMAS / f"{name}.json").read_text())
    assert doc["title"] == f"foxglove.{name}"
    return doc


def _strict(schema: Any) -> Any:
    """Foxglove's schema with every listed field required and no other allowed (older
    releases of its JSON schemas listed but did not require fields; the viewer expects
    them all)."""
    if isinstance(schema, dict):
        out = {k: _strict(v) for k, v in schema.items()}
        if schema.get("type") == "object" and "properties" in schema:
            out["required"] = sorted(schema["properties"])
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [_strict(v) for v in schema]
    return schema


FOXGLOVE = ("Log", "FrameTransforms", "PoseInFrame", "SceneUpdate")


def _validators() -> dict[str, list[Any]]:
    out = {}
    for name in FOXGLOVE:
        doc = _published(name)
        jsonschema.Draft7Validator.check_schema(doc)
        out[f"foxglove.{name}"] = [
            jsonschema.Draft7Validator(doc),
            jsonschema.Draft7Validator(_strict(doc)),
        ]
    return out


@pytest.mark.hil
def test_recorded_foxglove_messages_match_foxglove_published_schemas(
    nominal: Path, dry_run: Path
) -> None:
    validators = _validators()
    seen: dict[str, int] = {}
    for path in (nominal, dry_run):
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                assert schema is not None
                if not schema.name.startswith("foxglove."):
                    continue
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                body = json.loads(message.data)
                for v in validators[schema.name]:
                    errors = [f"{list(e.absolute_path)}: {e.message}" for e in v.iter_errors(body)]
                    assert not errors, (channel.topic, errors[:3])
                seen[schema.name] = seen.get(schema.name, 0) + 1
    assert set(seen) == set(validators), seen  # every well-known type was exercised


def test_foxglove_models_match_and_the_strict_check_can_fail(scenario: Scenario) -> None:
    validators = _validators()
    t = 1_800_000_000_123_456_789
    samples = {
        "foxglove.Log": Log(
            timestamp=Time.from_ns(t),
            level=LogLevel.ERROR,
            message="m",
            name="n",
            file="f.py",
            line=3,
        ),
        "foxglove.FrameTransforms": site_frames(scenario, t),
        "foxglove.PoseInFrame": PoseInFrame(
            timestamp=Time.from_ns(t), frame_id="E", pose=Pose(position=Vector3(x=1))
        ),
        "foxglove.SceneUpdate": site_scene(scenario, t),
    }
    for name, msg in samples.items():
        assert schema_info(type(msg)).name == name
        body = json.loads(msg.model_dump_json())
        for v in validators[name]:
            assert not list(v.iter_errors(body)), name
    broken = json.loads(samples["foxglove.SceneUpdate"].model_dump_json())
    wrong = copy.deepcopy(broken)
    wrong["entities"][0]["cylinders"][0]["colour"] = wrong["entities"][0]["cylinders"][0].pop(
        "color"
    )
    assert list(validators["foxglove.SceneUpdate"][1].iter_errors(wrong))
    wrong = copy.deepcopy(broken)
    wrong["entities"][0]["timestamp"]["nsec"] = 1_000_000_000
    assert list(validators["foxglove.SceneUpdate"][0].iter_errors(wrong))


def test_recover_sits_beside_the_others(
    killed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "k.mcap"
    shutil.copy(killed, src)
    rc, out, _ = run_cli(capsys, "recover", str(src))
    assert rc == 0 and "recovered" in out
    rec = src.with_name("k.recovered.mcap")
    rc, out, _ = run_cli(capsys, "check", str(rec))
    assert rc == 0, out


def test_commands_on_a_damaged_chunk_say_so(
    nominal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    off, length, _topics = next(s for s in _chunk_spans(nominal) if "vehicle/state" in s[2])
    bad = tmp_path / "bad.mcap"
    _flip(nominal, bad, off + length // 2, n=64)
    rc, _, err = run_cli(capsys, "plot", str(bad), "--out", str(tmp_path / "png"))
    assert rc == 2 and "is damaged" in err and "pipebot-log check" in err
    rc, _, err = run_cli(capsys, "export", str(bad), "--topic", "vehicle/state")
    assert rc == 2 and "is damaged" in err


def test_pipebot_log_runs_as_a_process(nominal: Path, tmp_path: Path) -> None:
    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "pipebot_log.cli", *argv],
            cwd=ROOT,
            env=ENV,
            capture_output=True,
            text=True,
            timeout=60,
        )

    out = run("info", str(nominal))
    assert out.returncode == 0 and "phases (13 of 13;" in out.stdout
    out = run("plot", str(nominal), "--out", str(tmp_path), "--only", "nosuch")
    assert out.returncode == 2 and "unknown figure" in out.stderr
    out = run("export", str(nominal), "--topic", "mission/defect", "--format", "jsonl")
    assert out.returncode == 0 and json.loads(out.stdout.splitlines()[0])["kind"] == "defect"
