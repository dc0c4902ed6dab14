"""Pieces shared by the dry-run benches (``dry_run.py``, ``pi_budget.py``).

Not a bench itself (``make bench`` skips ``_*.py``): /proc sampling of the daemon
and its ``pipebot-hil`` child (whole processes and trees, for the 5 s peaks; the
/proc readers and the per-thread sampler are ``proc_cpu.py``'s), the idle-loop
baseline, and the lag figures read back from a run's summary and recording.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from proc_cpu import TICK, process_ticks, rss_kb

ROOT = Path(__file__).resolve().parents[2]

SAMPLE_S = 0.5
WINDOW_S = 5.0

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


def start_baseline(out: Path) -> subprocess.Popen[bytes]:
    """The idle 50 Hz loop in its own process; stop it with :func:`stop_baseline`."""
    return subprocess.Popen([sys.executable, "-c", BASELINE, str(out)])


def stop_baseline(proc: subprocess.Popen[bytes], out: Path) -> list[float]:
    proc.terminate()
    proc.wait(timeout=10)
    samples: list[float] = json.loads(out.read_text())
    return samples


def dry_run_command(
    work: Path,
    summary_path: Path,
    cprofile: Path | None = None,
    slow_callbacks: Path | None = None,
) -> list[str]:
    """``pipebotd --dry-run``; with ``cprofile``, through ``cprofile_daemon.py`` (the main
    thread under cProfile, in thread CPU time, written to that file); with
    ``slow_callbacks``, through ``slow_callbacks.py`` (every loop callback timed)."""
    runner = ["-m", "pipebotd.cli"]
    if cprofile is not None:
        runner = [str(ROOT / "tools/bench/cprofile_daemon.py"), str(cprofile), "--"]
    elif slow_callbacks is not None:
        runner = [str(ROOT / "tools/bench/slow_callbacks.py"), str(slow_callbacks), "--"]
    return [
        sys.executable,
        *runner,
        "--dry-run",
        "--record-dir",
        str(work),
        "--summary-json",
        str(summary_path),
    ]


# ---- /proc sampling ----------------------------------------------------------------------------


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


def descendants(pid: int) -> list[int]:
    tree = [pid]
    for p in tree:
        tree += [c for c in children(p) if c not in tree]
    return tree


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
            c, m = process_ticks(p), rss_kb(p)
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
    daemon: subprocess.Popen[bytes],
    tracks: dict[str, Track],
    stop: threading.Event,
    on_hil: Callable[[list[int]], None] | None = None,
    period_s: float = SAMPLE_S,
) -> None:
    """Sample the daemon, its HIL child's tree and any other child until
    ``stop``; ``on_hil`` sees the HIL's process tree at every sample (and, until the HIL
    shows up, is polled every 10 ms so it can act on the HIL as soon as it starts).
    The daemon's threads are :class:`proc_cpu.ThreadCpuSampler`'s job."""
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
            hil = descendants(hil[0])
            if on_hil is not None:
                on_hil(hil)
            tracks["hil"].add(t, hil)
        if other:
            tracks["other"].add(t, other)
        wait = period_s if hil or on_hil is None else 0.01
        stop.wait(max(0.0, wait - (time.monotonic() - t)))


# ---- lag figures --------------------------------------------------------------------------------


def pct(s: list[float], q: float) -> float:
    s = sorted(s)
    return s[min(len(s) - 1, int(len(s) * q))] if s else float("nan")


def read_recording(files: list[str]) -> tuple[list[tuple[int, dict[str, Any]]], int | None]:
    """The ``daemon/loop_lag`` messages, and the log time of the mission's first phase."""
    from mcap.reader import make_reader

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
