"""Benchmark one full ``pipebotd --dry-run``: the daemon's loop lag, CPU and RSS.

The daemon runs as a subprocess (``python -m pipebotd.cli --dry-run``) and starts
``pipebot-hil`` as its own child; the emulators' figures are measured separately
(the HIL is found as the daemon's child by its command line) and are only context.

- Loop lag of the daemon's 50 Hz tick (``Daemon._loop_lag_monitor``): how late it
  wakes against its schedule, p50/p99/max from ``--summary-json``, and the
  distribution of the per-second ``daemon/loop_lag`` messages read back from the
  MCAP with the mcap reader, over the whole run and without the start-up (planning
  and device connection, until the first phase starts).
- CPU as % of one core from ``/proc/<pid>/stat`` utime+stime (all threads: the
  loop, MAVSDK's C++ threads, the recorder thread), mean over the run and peak per
  5 s window; RSS from ``/proc/<pid>/status`` (VmRSS mean, VmHWM peak).
- Baseline in the same run: an idle asyncio loop in its own process running the
  same 50 Hz lag measurement for the same time, so the lag figures have a ratio
  against this machine's own timer and scheduling jitter.

CPU per thread (``tools/bench/proc_cpu.py``): the main thread is the event loop,
which holds the GIL, and is what one slow core must carry.

Targets (issue 18): main thread ≤ 5 % of one core, whole process ≤ 12 %, RSS ≤
100 MB, loop lag p99 ≤ 2 ms and max ≤ 10 ms on a quiet machine. The
Raspberry Pi 3B+ is several times slower than a desktop core, so headroom
(target / measured) is printed: a headroom of 1 here is not enough on the Pi.

    python tools/bench/dry_run.py [--keep DIR] [--timeout-s 300] [--py-spy PROFILE.txt]

``--py-spy`` (root, py-spy installed in the venv) records the daemon with
``py-spy record --threads --format raw`` (no ``--idle``: samples only while a thread
runs, so counts are CPU time) and prints the main thread's top functions
(``tools/bench/pyspy_top.py``). py-spy's sampling costs the daemon a little CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from proc_cpu import CpuReport, ThreadCpuSampler  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
SAMPLE_S = 0.5
WINDOW_S = 5.0
TARGET_P99_MS = 2.0
TARGET_MAX_MS = 10.0
TARGET_CPU_PCT = 12.0
TARGET_MAIN_PCT = 5.0
TARGET_RSS_MB = 100.0

# The same measurement as Daemon._loop_lag_monitor, on an otherwise idle loop.
BASELINE = r"""
import asyncio, json, signal, sys

async def main(out):
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    samples = []
    async def tick(hz=50.0):
        period = 1.0 / hz
        next_t = loop.time() + period
        while True:
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            now = loop.time()
            samples.append(max(0.0, (now - next_t) * 1000.0))
            next_t += period
            if next_t < now:
                next_t = now + period
    task = asyncio.create_task(tick())
    await stop.wait()
    task.cancel()
    with open(out, "w") as f:
        json.dump(samples, f)

asyncio.run(main(sys.argv[1]))
"""


# ---- /proc sampling ----------------------------------------------------------------------------


def cpu_ticks(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()
    return int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)


def mem_kb(pid: int) -> tuple[int, int] | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    vals = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            vals[key] = int(rest.split()[0])
    if "VmRSS" not in vals:
        return None
    return vals["VmRSS"], vals.get("VmHWM", vals["VmRSS"])


def children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        with contextlib.suppress(OSError):
            out += [int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@dataclass
class Track:
    """CPU and memory samples of one process (and, for the HIL, its descendants)."""

    name: str
    samples: list[tuple[float, float, int, int]] = field(default_factory=list)
    """(monotonic s, cpu s, rss kB, hwm kB)"""

    def add(self, t: float, pids: list[int]) -> None:
        cpu = 0
        rss = hwm = 0
        seen = False
        for p in pids:
            c, m = cpu_ticks(p), mem_kb(p)
            if c is None or m is None:
                continue
            seen = True
            cpu += c
            rss += m[0]
            hwm += m[1]
        if seen:
            self.samples.append((t, cpu / TICK, rss, hwm))

    def report(self, t_from: float | None = None) -> dict[str, float]:
        s = [x for x in self.samples if t_from is None or x[0] >= t_from]
        if len(s) < 2:
            return {}
        wall = s[-1][0] - s[0][0]
        mean_pct = 100.0 * (s[-1][1] - s[0][1]) / wall
        # Each window ends at a sample and starts at the latest sample ≥ WINDOW_S before it.
        peaks = []
        j = 0
        for i in range(len(s)):
            while j + 1 < i and s[i][0] - s[j + 1][0] >= WINDOW_S:
                j += 1
            if s[i][0] - s[j][0] >= WINDOW_S:
                peaks.append(100.0 * (s[i][1] - s[j][1]) / (s[i][0] - s[j][0]))
        return {
            "seconds": wall,
            "cpu_mean_pct": mean_pct,
            "cpu_peak5s_pct": max(peaks) if peaks else mean_pct,
            "rss_mean_mb": statistics.fmean(x[2] for x in s) / 1024,
            "rss_peak_mb": max(x[3] for x in s) / 1024,
        }


def sample(
    daemon: subprocess.Popen[bytes], tracks: dict[str, Track], stop: threading.Event
) -> None:
    hil: list[int] = []
    other: list[int] = []
    while not stop.is_set():
        t = time.monotonic()
        if not hil:
            for c in children(daemon.pid):
                if "pipebotd.hil.launcher" in cmdline(c):
                    hil = [c]
                elif c not in other:
                    other.append(c)
        tracks["daemon"].add(t, [daemon.pid])
        if hil:
            # Emulator helpers the HIL starts belong to the HIL.
            tree = list(hil[:1])
            for p in tree:
                tree += [c for c in children(p) if c not in tree]
            hil = tree
            tracks["hil"].add(t, hil)
        if other:
            tracks["other"].add(t, other)
        stop.wait(max(0.0, SAMPLE_S - (time.monotonic() - t)))


# ---- lag figures --------------------------------------------------------------------------------


def pct(s: list[float], q: float) -> float:
    s = sorted(s)
    return s[min(len(s) - 1, int(len(s) * q))] if s else float("nan")


def read_recording(files: list[str]) -> tuple[list[tuple[int, dict[str, Any]]], int | None]:
    """The ``daemon/loop_lag`` messages, and the log time of the mission's first phase."""
    lag: list[tuple[int, dict[str, Any]]] = []
    first_phase: int | None = None
    for name in files:
        with open(name, "rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages(
                topics=["daemon/loop_lag", "mission/phase"], log_time_order=True
            ):
                if channel.topic == "daemon/loop_lag":
                    lag.append((message.log_time, json.loads(message.data)))
                elif first_phase is None:
                    first_phase = message.log_time
    return lag, first_phase


def dist(label: str, values: list[float]) -> str:
    if not values:
        return f"{label:<26} (none)"
    return (
        f"{label:<26} p50 {pct(values, 0.5):6.3f}  p99 {pct(values, 0.99):6.3f}  "
        f"max {max(values):6.3f} ms  (n={len(values)})"
    )


def verdict(measured: float, target: float) -> str:
    ok = "MET" if measured <= target else "NOT MET"
    head = target / measured if measured > 0 else float("inf")
    return f"{ok:<7} headroom {head:5.1f}x"


# ---- the run ------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--keep", type=Path, default=None, help="keep the recording in this directory")
    ap.add_argument("--timeout-s", type=float, default=300.0)
    ap.add_argument(
        "--nice",
        type=int,
        default=0,
        help="run the daemon (and its HIL) at this niceness; negative needs root. On a machine "
        "shared with other work, -10 keeps their load from failing the mission's deadlines; "
        "CPU time figures are unaffected",
    )
    ap.add_argument("--py-spy", type=Path, default=None, help="record a py-spy profile here")
    ap.add_argument(
        "--cprofile",
        type=Path,
        default=None,
        help="run the daemon under tools/bench/cprofile_daemon.py (main thread, CPU time)",
    )
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory(prefix="bench-dry-run-")
    work = args.keep or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    summary_path = work / "s.json"
    baseline_out = work / "baseline.json"

    baseline = subprocess.Popen([sys.executable, "-c", BASELINE, str(baseline_out)])
    runner = ["-m", "pipebotd.cli"]
    if args.cprofile is not None:
        runner = [str(ROOT / "tools/bench/cprofile_daemon.py"), str(args.cprofile), "--"]
    cmd = [
        sys.executable,
        *runner,
        "--dry-run",
        "--record-dir",
        str(work),
        "--summary-json",
        str(summary_path),
    ]
    print("running:", " ".join(cmd), flush=True)
    tracks = {n: Track(n) for n in ("daemon", "hil", "other")}
    stop = threading.Event()
    t_start, wall_start_ns = time.monotonic(), time.time_ns()
    with open(work / "console.txt", "wb") as console:
        daemon = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdout=console,
            stderr=subprocess.STDOUT,
            preexec_fn=(lambda: os.nice(args.nice)) if args.nice else None,
        )
        sampler = threading.Thread(target=sample, args=(daemon, tracks, stop), daemon=True)
        sampler.start()
        threads = ThreadCpuSampler(daemon.pid).start()
        spy = None
        if args.py_spy is not None:
            spy = subprocess.Popen(
                [
                    str(Path(sys.executable).parent / "py-spy"),
                    "record",
                    "--threads",
                    "--nonblocking",
                    "--rate",
                    "200",
                    "--format",
                    "raw",
                    "-o",
                    str(args.py_spy),
                    "-p",
                    str(daemon.pid),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        try:
            rc = daemon.wait(timeout=args.timeout_s)
        except subprocess.TimeoutExpired:
            daemon.send_signal(signal.SIGTERM)
            rc = daemon.wait(timeout=30)
            print(f"dry-run did not finish in {args.timeout_s} s", file=sys.stderr)
        stop.set()
        sampler.join()
        thread_report: CpuReport = threads.stop()
        if spy is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                spy.wait(timeout=30)
    wall = time.monotonic() - t_start
    baseline.send_signal(signal.SIGTERM)
    baseline.wait(timeout=10)
    base_samples: list[float] = json.loads(baseline_out.read_text())

    if rc != 0 or not summary_path.exists():
        print((work / "console.txt").read_text(errors="replace")[-3000:], file=sys.stderr)
        print(f"dry-run failed (exit {rc}); CPU until then:", file=sys.stderr)
        print(thread_report.table(), file=sys.stderr)
        return 1
    summary = json.loads(summary_path.read_text())
    lag_sum = summary["loop_lag_ms"]
    files = summary["recording"]
    lag_msgs, first_phase_ns = read_recording(files)
    mission_s = summary.get("mission", {}).get("duration_s")

    print(f"\n== dry-run benchmark: {wall:.1f} s wall, mission {mission_s} s, exit {rc} ==")
    print(f"recording: {', '.join(files)}")

    print("\n-- event-loop lag of the daemon's 50 Hz tick (actual - scheduled wake-up) --")
    print(
        f"{'daemon, whole run (summary)':<26} p50 {lag_sum['p50']:6.3f}  "
        f"p99 {lag_sum['p99']:6.3f}  max {lag_sum['max']:6.3f} ms"
    )
    print(dist("baseline idle loop", base_samples))
    if "gc_pause_ms" in summary:
        print(f"{'garbage collector pauses':<26} {summary['gc_pause_ms']}")
    b50, b99, bmax = pct(base_samples, 0.5), pct(base_samples, 0.99), max(base_samples)
    r50 = lag_sum["p50"] / b50 if b50 else float("inf")
    print(
        f"{'ratio daemon / baseline':<26} p50 {r50:6.1f}  "
        f"p99 {lag_sum['p99'] / b99:6.1f}  max {lag_sum['max'] / bmax:6.1f} x"
    )
    print(
        f"\nper-second daemon/loop_lag messages from the MCAP ({len(lag_msgs)} s; "
        "a second has 50 ticks, so its p99 is its max):"
    )
    startup = [m for t, m in lag_msgs if first_phase_ns is not None and t < first_phase_ns]
    mission = [m for t, m in lag_msgs if first_phase_ns is None or t >= first_phase_ns]
    for label, msgs in (
        ("whole run", [m for _, m in lag_msgs]),
        ("start-up", startup),
        ("mission (after start-up)", mission),
    ):
        print(f"  {label} ({len(msgs)} s):")
        print("  " + dist("  per-second p50", [m["p50_ms"] for m in msgs]))
        print("  " + dist("  per-second max", [m["max_ms"] for m in msgs]))
    worst = sorted(lag_msgs, key=lambda x: -x[1]["max_ms"])[:5]
    if worst and lag_msgs:
        t0 = lag_msgs[0][0]
        print(
            "  worst seconds (s since start: max ms): "
            + ", ".join(f"{(t - t0) / 1e9:.0f}: {m['max_ms']:.1f}" for t, m in worst)
        )
    mission_p99 = [m["p99_ms"] for m in mission]
    over = sum(1 for v in mission_p99 if v > TARGET_P99_MS)
    print(f"  mission seconds with p99 > {TARGET_P99_MS} ms: {over} of {len(mission_p99)}")

    print("\n-- CPU (% of one core, utime+stime, all threads) and memory --")
    t_mission = None
    if first_phase_ns is not None:
        # The recording's clock is wall time; map the first phase onto the samples' clock.
        t_mission = t_start + (first_phase_ns - wall_start_ns) / 1e9
    reports: dict[str, dict[str, float]] = {}
    for name, tr in tracks.items():
        if not tr.samples:
            continue
        for label, frm in (("whole run", None), ("mission", t_mission)):
            r = tr.report(frm)
            if not r:
                continue
            reports[f"{name} {label}"] = r
            print(
                f"{name + ' ' + label:<22} cpu mean {r['cpu_mean_pct']:5.1f} %  "
                f"peak/5 s {r['cpu_peak5s_pct']:5.1f} %  rss mean {r['rss_mean_mb']:5.1f} MB  "
                f"peak (VmHWM) {r['rss_peak_mb']:5.1f} MB  over {r['seconds']:.0f} s"
            )
    print("(the HIL child is the emulators, shown for context; it is not the daemon's cost)")
    print("\n-- daemon CPU per thread (/proc/PID/task/TID/stat, whole run) --")
    print(thread_report.table())

    d = reports["daemon whole run"]
    print("\n-- targets (issue 18), daemon only, whole run (nothing excluded) --")
    print(
        f"loop lag p99 ≤ {TARGET_P99_MS} ms:    {lag_sum['p99']:6.3f} ms  "
        + verdict(lag_sum["p99"], TARGET_P99_MS)
        + "  (noisy on a shared machine)"
    )
    print(
        f"loop lag max ≤ {TARGET_MAX_MS:.0f} ms:    {lag_sum['max']:6.3f} ms  "
        + verdict(lag_sum["max"], TARGET_MAX_MS)
        + "  (noisy on a shared machine)"
    )
    print(
        f"main thread ≤ {TARGET_MAIN_PCT:.0f} %:       {thread_report.main_pct:6.1f} %   "
        + verdict(thread_report.main_pct, TARGET_MAIN_PCT)
    )
    print(
        f"CPU ≤ {TARGET_CPU_PCT:.0f} % of one core: {d['cpu_mean_pct']:6.1f} %   "
        + verdict(d["cpu_mean_pct"], TARGET_CPU_PCT)
        + f"  (peak 5 s window {d['cpu_peak5s_pct']:.1f} %: "
        + verdict(d["cpu_peak5s_pct"], TARGET_CPU_PCT)
        + ")"
    )
    print(
        f"RSS ≤ {TARGET_RSS_MB:.0f} MB:            {d['rss_peak_mb']:6.1f} MB  "
        + verdict(d["rss_peak_mb"], TARGET_RSS_MB)
    )
    print(
        "note: measured on this machine; a Raspberry Pi 3B+ core is several times slower, "
        "so CPU and lag need a headroom of several x here to hold on the robot."
    )
    (work / "bench.json").write_text(
        json.dumps(
            {
                "loop_lag_ms": lag_sum,
                "baseline_ms": {"p50": b50, "p99": b99, "max": bmax},
                "processes": reports,
                "threads": thread_report.as_dict(),
                "samples": {n: tr.samples for n, tr in tracks.items()},
            }
        )
    )
    if args.py_spy is not None and args.py_spy.exists():
        from pyspy_top import summarise

        print(f"\n-- py-spy, main thread ({args.py_spy}) --")
        print(summarise(args.py_spy.read_text(), thread=daemon.pid))
    if args.cprofile is not None and args.cprofile.exists():
        import pstats

        print(f"\n-- cProfile, main thread CPU time ({args.cprofile}) --")
        st = pstats.Stats(str(args.cprofile))
        st.sort_stats("tottime").print_stats(30)
        st.sort_stats("cumtime").print_stats(40)
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
