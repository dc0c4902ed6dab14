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

- CPU per thread (``tools/bench/proc_cpu.py``, ``/proc/PID/task/TID/stat`` and
  ``comm``): the main thread is the event loop, which holds the GIL, and is what one
  slow core must carry; its user/system split says Python against syscalls. Printed
  even when the mission fails, for the time it ran.

Targets (issue 18): main thread ≤ 5 % of one core, whole process ≤ 12 %, RSS ≤
100 MB, loop lag p99 ≤ 2 ms and max ≤ 10 ms on a quiet machine (the machine may be
shared: lag is noisy under other load, CPU time much less so). The Raspberry Pi 3B+
is several times slower than a desktop core, so headroom (target / measured) is
printed: a headroom of 1 here is not enough on the Pi.

    python tools/bench/dry_run.py [--keep DIR] [--timeout-s 300] [--nice N]
        [--py-spy PROFILE.txt] [--cprofile OUT.pstats] [--slow-callbacks OUT.json]

``--nice N`` runs the daemon (and its HIL) at that niceness (negative needs root).
``--py-spy`` (root, py-spy installed in the venv) records the daemon with
``py-spy record --threads --format raw`` (no ``--idle``: samples only while a thread
runs, so counts are CPU time) and prints the main thread's top functions
(``tools/bench/pyspy_top.py``); its sampling costs the daemon a little CPU.
``--cprofile`` runs the daemon through ``tools/bench/cprofile_daemon.py`` (the main
thread under cProfile, timed in thread CPU time) and prints the top functions.
``--slow-callbacks`` runs it through ``tools/bench/slow_callbacks.py`` (on asyncio's
own loop, every callback timed in thread CPU time) and lists those over 1 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pstats
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _dry_run_common import (
    ROOT,
    Track,
    dist,
    dry_run_command,
    pct,
    read_recording,
    sample,
    start_baseline,
    stop_baseline,
    verdict,
)
from proc_cpu import CpuReport, ThreadCpuSampler
from pyspy_top import summarise
from slow_callbacks import summarise as slow_summary

TARGET_P99_MS = 2.0
TARGET_MAX_MS = 10.0
TARGET_CPU_PCT = 12.0
TARGET_MAIN_PCT = 5.0
TARGET_RSS_MB = 100.0


def start_py_spy(out: Path, pid: int) -> subprocess.Popen[bytes]:
    """``py-spy record`` of every thread of ``pid`` into ``out`` until the process exits."""
    return subprocess.Popen(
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
            str(out),
            "-p",
            str(pid),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def print_cpu(
    tracks: dict[str, Track], t_mission: float | None, thread_report: CpuReport
) -> dict[str, dict[str, float]]:
    """The processes' CPU and memory (whole run, and from ``t_mission`` on if given) and the
    daemon's per-thread table; returns the process figures by ``"<process> <span>"``."""
    print("\n-- CPU (% of one core, utime+stime, all threads) and memory --")
    reports: dict[str, dict[str, float]] = {}
    for name, tr in tracks.items():
        if not tr.samples:
            continue
        spans: list[tuple[str, float | None]] = [("whole run", None)]
        if t_mission is not None:
            spans.append(("mission", t_mission))
        for label, frm in spans:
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
    return reports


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
    ap.add_argument(
        "--slow-callbacks",
        type=Path,
        default=None,
        help="run the daemon under tools/bench/slow_callbacks.py (asyncio's own loop, every "
        "callback timed in thread CPU time) and list those over 1 ms",
    )
    args = ap.parse_args()
    nice: int = args.nice

    tmp = tempfile.TemporaryDirectory(prefix="bench-dry-run-")
    work = args.keep or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    summary_path = work / "s.json"
    baseline_out = work / "baseline.json"

    baseline = start_baseline(baseline_out)
    cmd = dry_run_command(
        work, summary_path, cprofile=args.cprofile, slow_callbacks=args.slow_callbacks
    )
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
            preexec_fn=(lambda: os.nice(nice)) if nice else None,
        )
        sampler = threading.Thread(target=sample, args=(daemon, tracks, stop), daemon=True)
        sampler.start()
        threads = ThreadCpuSampler(daemon.pid).start()
        spy = start_py_spy(args.py_spy, daemon.pid) if args.py_spy is not None else None
        try:
            rc = daemon.wait(timeout=args.timeout_s)
        except subprocess.TimeoutExpired:
            daemon.send_signal(signal.SIGTERM)
            rc = daemon.wait(timeout=30)
            print(f"dry-run did not finish in {args.timeout_s} s", file=sys.stderr)
        stop.set()
        sampler.join()
        thread_report = threads.stop()
        if spy is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                spy.wait(timeout=30)
    wall = time.monotonic() - t_start
    base_samples = stop_baseline(baseline, baseline_out)

    summary: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if rc != 0 or "loop_lag_ms" not in summary:
        print((work / "console.txt").read_text(errors="replace")[-3000:], file=sys.stderr)
        print(f"dry-run failed (exit {rc})", file=sys.stderr, flush=True)
    if "loop_lag_ms" not in summary:
        print("no loop-lag summary; CPU until the daemon stopped:")
        print_cpu(tracks, None, thread_report)
        return 1
    lag_sum = summary["loop_lag_ms"]
    files = summary["recording"]
    lag_msgs, first_phase_ns = read_recording(files)
    mission_s = (summary.get("mission") or {}).get("duration_s")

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

    t_mission = None
    if first_phase_ns is not None:
        # The recording's clock is wall time; map the first phase onto the samples' clock.
        t_mission = t_start + (first_phase_ns - wall_start_ns) / 1e9
    reports = print_cpu(tracks, t_mission, thread_report)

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
        print(f"\n-- py-spy, main thread ({args.py_spy}) --")
        print(summarise(args.py_spy.read_text(), thread=daemon.pid))
    if args.cprofile is not None and args.cprofile.exists():
        print(f"\n-- cProfile, main thread CPU time ({args.cprofile}) --")
        st = pstats.Stats(str(args.cprofile))
        st.sort_stats("tottime").print_stats(30)
        st.sort_stats("cumtime").print_stats(40)
    if args.slow_callbacks is not None and args.slow_callbacks.exists():
        print(f"\n-- event-loop callbacks, thread CPU time ({args.slow_callbacks}) --")
        slow_summary(json.loads(args.slow_callbacks.read_text()))
    tmp.cleanup()
    if rc != 0:
        print(f"\ndry-run failed (exit {rc}): the figures above are of a failed mission")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
