"""Per-thread CPU of a process from /proc, over a run (reusable by the other benches).

``/proc/PID/task/TID/stat`` gives each thread's utime+stime in clock ticks and
``/proc/PID/task/TID/comm`` its name (Python's ``threading`` names reach the
kernel since 3.11 only for threads that set them; MAVSDK's C++ threads keep the
process name or their own). ``/proc/PID/stat`` counts the whole process,
including threads that have already exited.

    from proc_cpu import ThreadCpuSampler
    with ThreadCpuSampler(pid) as s:
        ...                      # the run
    print(s.report().table())

or from a shell, for a running process:

    python tools/bench/proc_cpu.py PID [--seconds 30]

The main thread is the one whose TID is the PID: in the daemon that is the
asyncio event loop, which holds the GIL while it runs Python.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

TICK = os.sysconf("SC_CLK_TCK")


def _ticks(stat: str) -> int:
    return sum(_split(stat))


def _split(stat: str) -> tuple[int, int]:
    """(utime, stime) in ticks: fields 14 and 15 of a stat line."""
    fields = stat[stat.rindex(")") + 2 :].split()
    return int(fields[11]), int(fields[12])


def main_thread_split(pid: int) -> tuple[int, int] | None:
    """(utime, stime) ticks of the main thread: user (Python) against kernel (syscalls)."""
    try:
        return _split(Path(f"/proc/{pid}/task/{pid}/stat").read_text())
    except (OSError, ValueError, IndexError):
        return None


def process_ticks(pid: int) -> int | None:
    """utime+stime of the whole process (all threads, living and exited), in ticks."""
    try:
        return _ticks(Path(f"/proc/{pid}/stat").read_text())
    except (OSError, ValueError, IndexError):
        return None


def thread_ticks(pid: int) -> dict[int, tuple[str, int]]:
    """``{tid: (name, utime+stime ticks)}`` of the process's living threads."""
    out: dict[int, tuple[str, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        base = f"/proc/{pid}/task/{t}"
        with contextlib.suppress(OSError, ValueError, IndexError):
            name = Path(f"{base}/comm").read_text().strip()
            out[int(t)] = (name, _ticks(Path(f"{base}/stat").read_text()))
    return out


def rss_kb(pid: int) -> tuple[int, int] | None:
    """(VmRSS, VmHWM) in kB."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    vals: dict[str, int] = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            vals[key] = int(rest.split()[0])
    if "VmRSS" not in vals:
        return None
    return vals["VmRSS"], vals.get("VmHWM", vals["VmRSS"])


@dataclass
class ThreadCpu:
    tid: int
    name: str
    cpu_s: float

    def pct(self, wall_s: float) -> float:
        return 100.0 * self.cpu_s / wall_s if wall_s > 0 else 0.0


@dataclass
class CpuReport:
    """CPU over one run: ``wall_s`` seconds, per thread and for the whole process."""

    pid: int
    wall_s: float
    process_cpu_s: float
    threads: list[ThreadCpu]
    rss_peak_mb: float
    rss_mean_mb: float
    main_user_s: float = float("nan")
    main_system_s: float = float("nan")

    @property
    def main(self) -> ThreadCpu | None:
        return next((t for t in self.threads if t.tid == self.pid), None)

    @property
    def main_pct(self) -> float:
        m = self.main
        return m.pct(self.wall_s) if m else float("nan")

    @property
    def process_pct(self) -> float:
        return 100.0 * self.process_cpu_s / self.wall_s if self.wall_s > 0 else 0.0

    def by_name(self) -> dict[str, float]:
        """CPU seconds per thread, keyed ``name [tid]`` (the main thread: ``main (event loop)``)."""
        return {
            "main (event loop)" if t.tid == self.pid else f"{t.name} [{t.tid}]": t.cpu_s
            for t in self.threads
        }

    def pct_by_name(self) -> dict[str, float]:
        """% of one core per thread name (threads of one name summed; the main thread is
        ``"main"``), busiest first."""
        out: dict[str, float] = {}
        for t in self.threads:
            name = "main" if t.tid == self.pid else t.name
            out[name] = out.get(name, 0.0) + t.pct(self.wall_s)
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def table(self, top: int = 12) -> str:
        lines = [
            f"process {self.pid}: {self.process_cpu_s:.2f} CPU s over {self.wall_s:.1f} s wall "
            f"= {self.process_pct:.1f} % of one core; main thread {self.main_pct:.1f} %; "
            f"RSS mean {self.rss_mean_mb:.1f} MB, peak (VmHWM) {self.rss_peak_mb:.1f} MB",
            f"main thread: user {self.main_user_s:.2f} s, system {self.main_system_s:.2f} s",
        ]
        rows = sorted(self.by_name().items(), key=lambda kv: -kv[1])
        for name, cpu in rows[:top]:
            lines.append(f"  {name:<28} {cpu:7.2f} s  {100.0 * cpu / self.wall_s:5.1f} %")
        if len(rows) > top:
            rest = sum(c for _, c in rows[top:])
            lines.append(f"  {'(others)':<28} {rest:7.2f} s  {100.0 * rest / self.wall_s:5.1f} %")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, object]:
        return {
            "pid": self.pid,
            "wall_s": self.wall_s,
            "process_cpu_s": self.process_cpu_s,
            "process_pct": self.process_pct,
            "main_pct": self.main_pct,
            "rss_peak_mb": self.rss_peak_mb,
            "rss_mean_mb": self.rss_mean_mb,
            "threads_cpu_s": self.by_name(),
        }


@dataclass
class ThreadCpuSampler:
    """Samples a process's threads every ``period_s`` on a thread of its own.

    A thread's figure is its last sample minus its first (0 for a thread first
    seen mid-run counts from 0: threads start at 0 ticks). Threads that exit
    between samples lose at most one period; the process figure has no such loss.
    """

    pid: int
    period_s: float = 0.5
    _first: dict[int, int] = field(default_factory=dict)
    _last: dict[int, tuple[str, int]] = field(default_factory=dict)
    _proc0: int | None = None
    _proc1: int | None = None
    _t0: float = 0.0
    _t1: float = 0.0
    _rss: list[int] = field(default_factory=list)
    _main0: tuple[int, int] | None = None
    _main1: tuple[int, int] | None = None
    _hwm: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> ThreadCpuSampler:
        self._t0 = time.monotonic()
        self._proc0 = process_ticks(self.pid)
        self._main0 = main_thread_split(self.pid)
        for tid, (_name, ticks) in thread_ticks(self.pid).items():
            self._first[tid] = ticks
        self._sample()
        self._thread = threading.Thread(target=self._run, name="proc-cpu", daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> bool:
        now = thread_ticks(self.pid)
        p = process_ticks(self.pid)
        if p is None:
            return False
        self._proc1, self._t1 = p, time.monotonic()
        self._main1 = main_thread_split(self.pid) or self._main1
        for tid, entry in now.items():
            self._first.setdefault(tid, 0)
            self._last[tid] = entry
        m = rss_kb(self.pid)
        if m:
            self._rss.append(m[0])
            self._hwm = max(self._hwm, m[1])
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if not self._sample():
                return

    def stop(self) -> CpuReport:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._sample()
        return self.report()

    def report(self) -> CpuReport:
        wall = self._t1 - self._t0
        proc = ((self._proc1 or 0) - (self._proc0 or 0)) / TICK
        threads = [
            ThreadCpu(tid, name, (ticks - self._first.get(tid, 0)) / TICK)
            for tid, (name, ticks) in self._last.items()
        ]
        rss = self._rss or [0]
        m0, m1 = self._main0 or (0, 0), self._main1 or (0, 0)
        return CpuReport(
            pid=self.pid,
            wall_s=wall,
            process_cpu_s=proc,
            threads=threads,
            rss_peak_mb=self._hwm / 1024,
            rss_mean_mb=sum(rss) / len(rss) / 1024,
            main_user_s=(m1[0] - m0[0]) / TICK,
            main_system_s=(m1[1] - m0[1]) / TICK,
        )

    def __enter__(self) -> ThreadCpuSampler:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("pid", type=int)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    s = ThreadCpuSampler(args.pid).start()
    with contextlib.suppress(KeyboardInterrupt):
        deadline = time.monotonic() + args.seconds
        while time.monotonic() < deadline and process_ticks(args.pid) is not None:
            time.sleep(0.2)
    print(s.stop().table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
