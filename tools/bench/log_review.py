"""Benchmark: `pipebot-log info` and `plot` on a synthetic ~1 GB recording.

The recording is the synthetic mission-like run of ``pipebot_log.synthetic``
(the paper's 13 phases, vehicle/base/arm samples, Foxglove transforms and
scene) repeated back to back, with raw device frames interleaved at a steady
rate to fill the file. Every message is serialised with pipebotd's own schemas
(``pipebotd.recorder.schema_info``) and written with the mcap Writer in 1 MiB
zstd chunks, like the recorder. The raw frames carry 1 KiB random payloads so
the file reaches its size in a couple of minutes; a real recording of that size
holds far more, smaller frames (more records per chunk, the same topics).

Each measured step runs in a fresh child process, which reports its wall time,
its peak RSS (``resource.getrusage``) and, in a second run, the peak of Python
allocations (``tracemalloc``). The baseline, in the same run, is a raw mcap
reader pass over every message of the file; an "imports only" child gives the
RSS floor of the interpreter with numpy, matplotlib and mcap loaded.

    python tools/bench/log_review.py [--size-mb 1024] [--keep DIR]

Target (issue 9): info in ≤ 5 s on a 1 GB recording; plot in bounded memory.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]

CHILD = r"""
import json, resource, sys, time, tracemalloc
sys.path[:0] = [sys.argv[3], sys.argv[3] + "/tools"]
import numpy, matplotlib, mcap.reader  # the same floor for every child
mode, path, _, trace = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "1"
from pathlib import Path
if mode != "idle":
    from pipebot_log.info import info
    from pipebot_log.plot import plot
if trace:
    tracemalloc.start()
t0 = time.perf_counter()
extra = {}
if mode == "scan":
    from mcap.reader import make_reader
    n = 0
    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages():
            n += 1
    extra["messages"] = n
elif mode == "info":
    rep = info(Path(path))
    extra["phases"] = len(rep.phases)
    extra["messages"] = rep.messages
elif mode == "plot":
    res = plot(Path(path), Path(path).parent / "png")
    extra["figures"] = sorted(res.files)
    extra["skipped"] = sorted(res.skipped)
wall = time.perf_counter() - t0
peak = tracemalloc.get_traced_memory()[1] if trace else 0
rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"wall_s": wall, "maxrss_mb": rss_kb / 1024, "py_peak_mb": peak / 2**20, **extra}))
"""


def generate(path: Path, target_bytes: int) -> dict[str, float]:
    from mcap.writer import CompressionType, Writer
    from pipebot_log.synthetic import T0_NS, RunOptions, nominal_run

    from drivers.common.sink import RawFrame
    from pipebotd.config import load_scenario
    from pipebotd.recorder import schema_info

    scenario = load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")
    rng = __import__("random").Random(7)
    raw_info = schema_info(RawFrame)
    pool = [
        raw_info.serialize(
            RawFrame("herkulex", "rx", rng.randbytes(1024).hex(), 0, "synthetic filler")
        )
        for _ in range(4096)
    ]
    raw_hz = 2000.0
    t_start = time.perf_counter()
    messages = 0
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        w.start(profile="", library="pipebotd-bench")
        from pipebot_log.synthetic import run_metadata

        from pipebotd.config import load_config

        cfg = load_config(ROOT / "config" / "dry-run.toml")
        w.add_metadata("pipebotd", run_metadata(cfg.model_dump_json(), scenario, "bench"))
        schemas: dict[type, int] = {}
        channels: dict[tuple[str, type], tuple[int, object]] = {}
        raw_sid = w.register_schema(raw_info.name, "jsonschema", raw_info.data)
        schemas[RawFrame] = raw_sid
        raw_cid = w.register_channel("herkulex/raw", "json", raw_sid)
        repeat = 0
        next_raw = T0_NS
        raw_step = int(1e9 / raw_hz)
        k = 0
        while f.tell() < target_bytes:
            t_offset = repeat * 70 * 1_000_000_000
            for topic, msg, t in nominal_run(
                scenario, RunOptions(seed=repeat + 1), T0_NS + t_offset
            ):
                while next_raw <= t:
                    w.add_message(raw_cid, next_raw, pool[k % len(pool)], next_raw, k)
                    k += 1
                    next_raw += raw_step
                    messages += 1
                cls = type(msg)
                entry = channels.get((topic, cls))
                if entry is None:
                    info = schema_info(cls)
                    sid = schemas.get(cls)
                    if sid is None:
                        sid = schemas[cls] = w.register_schema(info.name, "jsonschema", info.data)
                    entry = channels[(topic, cls)] = (
                        w.register_channel(topic, "json", sid),
                        info.serialize,
                    )
                cid, ser = entry
                w.add_message(cid, t, ser(msg), t)  # type: ignore[operator]
                messages += 1
                if f.tell() >= target_bytes:
                    break
            repeat += 1
        w.finish()
    return {
        "gen_s": time.perf_counter() - t_start,
        "messages": messages,
        "missions": repeat,
        "bytes": path.stat().st_size,
    }


def child(mode: str, path: Path, trace: bool = False) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(path), str(ROOT), "1" if trace else "0"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    if out.returncode != 0:
        raise RuntimeError(f"{mode} failed: {out.stderr[-2000:]}")
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size-mb", type=float, default=1024.0)
    ap.add_argument("--keep", type=Path, default=None, help="write the file here and keep it")
    args = ap.parse_args()
    base = args.keep or Path(tempfile.mkdtemp(prefix="pipebot-log-bench-"))
    base.mkdir(parents=True, exist_ok=True)
    target = int(args.size_mb * 2**20)
    free = shutil.disk_usage(base).free
    if free < target * 1.5 + (200 << 20):
        scaled = int(max((free - (200 << 20)) / 1.5, 16 << 20))
        print(
            f"NOTE: only {free >> 20} MiB free in {base}: the recording is scaled down from "
            f"{target >> 20} MiB to {scaled >> 20} MiB"
        )
        target = scaled
    path = base / "bench.mcap"
    try:
        g = generate(path, target)
        size_mb = g["bytes"] / 2**20
        print(
            f"generated {size_mb:.0f} MiB: {g['messages']:.0f} messages, {g['missions']:.0f} "
            f"missions of 13 phases, in {g['gen_s']:.1f} s"
        )
        idle = child("idle", path)
        rows = []
        for mode in ("scan", "info", "plot"):
            timed = child(mode, path)
            traced = child(mode, path, trace=True)
            rows.append((mode, timed, traced))
        scan_s = float(rows[0][1]["wall_s"])  # type: ignore[arg-type]
        print(f"\nimports-only child: peak RSS {idle['maxrss_mb']:.0f} MiB")
        print(
            f"{'step':<34} {'wall [s]':>9} {'× scan':>7} {'peak RSS [MiB]':>15} "
            f"{'py peak [MiB]':>14}"
        )
        names = {
            "scan": "baseline: raw mcap reader, all msgs",
            "info": "pipebot-log info",
            "plot": "pipebot-log plot (5 figures)",
        }
        for mode, timed, traced in rows:
            wall = float(timed["wall_s"])  # type: ignore[arg-type]
            print(
                f"{names[mode]:<34} {wall:>9.2f} {wall / scan_s:>7.3f} "
                f"{float(timed['maxrss_mb']):>15.0f} {float(traced['py_peak_mb']):>14.1f}"  # type: ignore[arg-type]
            )
        info_row, plot_row = rows[1][1], rows[2][1]
        print(
            f"\ninfo: {info_row['phases']} phases, {info_row['messages']} messages; "
            f"plot: figures {plot_row['figures']}, skipped {plot_row['skipped']}"
        )
        info_s = float(info_row["wall_s"])  # type: ignore[arg-type]
        verdict = "PASS" if info_s <= 5.0 else "FAIL"
        print(f"target info ≤ 5 s on {size_mb:.0f} MiB: {info_s:.2f} s -> {verdict}")
        return 0 if verdict == "PASS" else 1
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)
        else:
            os.sync()


if __name__ == "__main__":
    sys.exit(main())
