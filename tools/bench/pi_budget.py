"""Pi-class CPU budget: the paper dry-run with the daemon held to a CPU quota.

The Raspberry Pi 3B+ of the paper (§II) runs CPython roughly 8–10× slower than one
core here, and the daemon's event loop can use one core of it. This bench asks how
little CPU the daemon can be given and still fly the paper mission:

- Each run is a whole ``pipebotd --dry-run`` (``config/dry-run.toml``, the paper's
  two-array site). The daemon process (all its threads) starts inside a fresh cgroup
  whose CPU quota is Q % of one core per 10 ms period (cgroup v2 ``cpu.max``, or v1
  ``cpu.cfs_quota_us``/``cpu.cfs_period_us``); its ``pipebot-hil`` child stands for the
  hardware, so the bench moves it (and whatever it starts) back out of the cgroup the
  moment it appears (a few ms of its start-up run inside).
- A run succeeds when the daemon exits 0 with the mission a SUCCESS and no fault in
  its summary. A quota passes when every one of its runs succeeds (3 of 3 by default);
  the sweep goes from the largest quota down and stops at the first quota that fails
  (``--full`` tries them all).
- For every run: loop lag of the daemon's 50 Hz tick p50/p99/max (the whole run, from
  its ``--summary-json``), CPU of the process and of its main thread (the event loop)
  from ``/proc/PID/stat`` and ``/proc/PID/task/TID/stat``, how often the cgroup
  throttled it (``cpu.stat``). Same-run baseline: an idle asyncio loop in its own
  process doing the same 50 Hz lag measurement, unconfined, for its lag and its CPU.
- First, unless ``--no-unconfined``, one run without a quota: the daemon's mean CPU
  (whole process, main thread, the busiest threads) against the idle loop's.

Targets (issue 18): unconfined, main thread ≤ 5 % and process ≤ 12 % of one core;
the mission 3/3 at a 20 % quota with loop lag p99 ≤ 10 ms.

Needs root (it writes cgroups). The machine may be shared: loop lag is noisy under
other load, CPU time much less so; the figures say what ran here, not on a Pi.

    python tools/bench/pi_budget.py [--quotas 50,30,20] [--runs 3] [--full]
        [--no-unconfined] [--unconfined-runs 1] [--timeout-s 400] [--keep DIR]

A full sweep is long: each run is ~95 s of mission plus start-up.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _dry_run_common import (
    ROOT,
    Track,
    cmdline,
    dry_run_command,
    pct,
    read_recording,
    sample,
    start_baseline,
    stop_baseline,
    verdict,
)
from proc_cpu import ThreadCpuSampler

PERIOD_US = 10_000
TARGET_MAIN_PCT = 5.0
TARGET_PROCESS_PCT = 12.0
TARGET_QUOTA_PCT = 20.0
TARGET_P99_MS = 10.0


# ---- cgroups ------------------------------------------------------------------------------------


class CpuCgroups:
    """The mounted hierarchy that has the ``cpu`` controller: v2 if it is there, else v1."""

    def __init__(self) -> None:
        self.version, self.mount = self._find()
        self.outer = self.mount / self._own_path()
        """where the bench itself runs in that hierarchy: the HIL goes back there"""

    @staticmethod
    def _find() -> tuple[int, Path]:
        mounts = [line.split() for line in Path("/proc/mounts").read_text().splitlines()]
        for _dev, where, fstype, *_ in mounts:
            ctl = Path(where) / "cgroup.controllers"
            if fstype == "cgroup2" and ctl.exists() and "cpu" in ctl.read_text().split():
                return 2, Path(where)
        for _dev, where, fstype, opts, *_ in mounts:
            if fstype == "cgroup" and "cpu" in opts.split(","):
                return 1, Path(where)
        raise SystemExit("no cgroup hierarchy with the cpu controller is mounted")

    def _own_path(self) -> str:
        for line in Path("/proc/self/cgroup").read_text().splitlines():
            num, ctrls, path = line.split(":", 2)
            if (self.version == 2 and num == "0") or (
                self.version == 1 and "cpu" in ctrls.split(",")
            ):
                return path.lstrip("/")
        return ""

    def describe(self) -> str:
        files = "cpu.max" if self.version == 2 else "cpu.cfs_quota_us / cpu.cfs_period_us"
        return f"cgroup v{self.version} at {self.mount} ({files})"

    def create(self, name: str, quota_pct: float) -> Path:
        if self.version == 2:
            with contextlib.suppress(OSError):  # may already be enabled
                (self.outer / "cgroup.subtree_control").write_text("+cpu")
        cg = self.outer / name
        cg.mkdir()
        quota_us = max(1000, round(PERIOD_US * quota_pct / 100.0))  # the kernel's floor: 1 ms
        if self.version == 2:
            (cg / "cpu.max").write_text(f"{quota_us} {PERIOD_US}")
        else:
            (cg / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (cg / "cpu.cfs_quota_us").write_text(str(quota_us))
        return cg

    def members(self, cg: Path) -> list[int]:
        return [int(p) for p in (cg / "cgroup.procs").read_text().split()]

    def move_out(self, pid: int) -> None:
        """The whole process (every thread) back into the bench's own cgroup."""
        with contextlib.suppress(OSError):  # already gone
            (self.outer / "cgroup.procs").write_text(str(pid))

    def stat(self, cg: Path) -> dict[str, int]:
        out = {}
        for line in (cg / "cpu.stat").read_text().splitlines():
            key, _, val = line.partition(" ")
            out[key] = int(val)
        return out

    def remove(self, cg: Path) -> None:
        for pid in self.members(cg):
            self.move_out(pid)
        deadline = time.monotonic() + 5.0
        while True:
            try:
                cg.rmdir()
                return
            except OSError:
                if time.monotonic() > deadline:
                    print(f"could not remove {cg}", file=sys.stderr)
                    return
                time.sleep(0.05)  # the last members are still exiting


# ---- one run ------------------------------------------------------------------------------------


@dataclass
class Run:
    quota_pct: float | None
    index: int
    exit_code: int | None = None
    success: bool = False
    reason: str = ""
    faults: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    lag_ms: dict[str, float] = field(default_factory=dict)
    baseline_ms: dict[str, float] = field(default_factory=dict)
    cpu: dict[str, float] = field(default_factory=dict)
    threads: dict[str, float] = field(default_factory=dict)
    throttle: dict[str, int] = field(default_factory=dict)
    hil_moved_after_s: float | None = None
    hil_inside_at_end: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        q = "unconfined" if self.quota_pct is None else f"{self.quota_pct:g} %"
        return f"{q} run {self.index}"

    @property
    def ok(self) -> bool:
        return self.success and not self.faults


def one_run(
    cgroups: CpuCgroups, quota_pct: float | None, index: int, work: Path, timeout_s: float
) -> Run:
    run = Run(quota_pct, index)
    work.mkdir(parents=True, exist_ok=True)
    summary_path = work / "s.json"
    baseline_out = work / "baseline.json"
    cg = None
    if quota_pct is not None:
        cg = cgroups.create(f"pipebot-budget-{os.getpid()}-{quota_pct:g}-{index}", quota_pct)
    procs = cg / "cgroup.procs" if cg is not None else None

    def enter_cgroup() -> None:  # in the child, before exec: the daemon starts confined
        if procs is not None:
            procs.write_text(str(os.getpid()))

    tracks = {n: Track(n) for n in ("daemon", "hil", "other", "baseline")}
    stop = threading.Event()
    t_start = time.monotonic()

    def on_hil(tree: list[int]) -> None:
        if cg is None:
            return
        inside = set(cgroups.members(cg))
        for pid in tree:
            if pid in inside:
                cgroups.move_out(pid)
                if run.hil_moved_after_s is None:
                    run.hil_moved_after_s = time.monotonic() - t_start

    baseline = start_baseline(baseline_out)
    try:
        with open(work / "console.txt", "wb") as console:
            daemon = subprocess.Popen(
                dry_run_command(work, summary_path),
                cwd=ROOT,
                stdout=console,
                stderr=subprocess.STDOUT,
                preexec_fn=enter_cgroup,  # the bench's own threads are all joined by now
            )
            sampler = threading.Thread(
                target=sample, args=(daemon, tracks, stop, on_hil), daemon=True
            )
            sampler.start()
            threads = ThreadCpuSampler(daemon.pid).start()
            base_sampler = threading.Thread(
                target=_sample_one, args=(baseline.pid, tracks["baseline"], stop), daemon=True
            )
            base_sampler.start()
            try:
                run.exit_code = daemon.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                run.reason = f"did not finish in {timeout_s:g} s"
                daemon.send_signal(signal.SIGTERM)
                try:
                    run.exit_code = daemon.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    daemon.kill()
                    run.exit_code = daemon.wait()
            if cg is not None:
                run.throttle = cgroups.stat(cg)
                run.hil_inside_at_end = [
                    p for p in cgroups.members(cg) if "pipebotd.hil" in cmdline(p)
                ]
            stop.set()
            sampler.join()
            base_sampler.join()
            thread_report = threads.stop()
    finally:
        stop.set()
        base_samples = stop_baseline(baseline, baseline_out)
        if cg is not None:
            cgroups.remove(cg)
    run.wall_s = time.monotonic() - t_start
    run.baseline_ms = {
        "p50": pct(base_samples, 0.5),
        "p99": pct(base_samples, 0.99),
        "max": max(base_samples, default=float("nan")),
    }
    d = tracks["daemon"].report()
    run.cpu = {
        "process": d.get("cpu_mean_pct", float("nan")),
        "rss_peak_mb": d.get("rss_peak_mb", float("nan")),
        "hil": tracks["hil"].report().get("cpu_mean_pct", float("nan")),
        "baseline": tracks["baseline"].report().get("cpu_mean_pct", float("nan")),
    }
    run.threads = thread_report.pct_by_name()
    run.cpu["main"] = thread_report.main_pct
    # CPU seconds too: on a loaded machine the same work spreads over a longer run
    run.cpu["process_s"] = run.cpu["process"] / 100.0 * d.get("seconds", float("nan"))
    main = thread_report.main
    run.cpu["main_s"] = main.cpu_s if main is not None else float("nan")
    if summary_path.exists():
        summary: dict[str, Any] = json.loads(summary_path.read_text())
        run.lag_ms = summary.get("loop_lag_ms", {})
        mission = summary.get("mission") or {}
        run.success = run.exit_code == 0 and bool(mission.get("success"))
        run.reason = run.reason or str(mission.get("reason") or summary.get("failure") or "")
        run.faults = [f"{f['kind']}: {f['detail']}" for f in mission.get("faults") or []]
        with contextlib.suppress(Exception):  # the recording is context, not the verdict
            lag_msgs, _ = read_recording(list(summary.get("recording") or []))
            run.lag_ms["worst_second_ms"] = max(m["max_ms"] for _, m in lag_msgs)
    else:
        run.reason = run.reason or f"no summary (exit {run.exit_code})"
    if not run.ok:
        tail = (work / "console.txt").read_text(errors="replace").strip().splitlines()[-8:]
        (work / "failure.txt").write_text("\n".join(tail))
    return run


def _sample_one(pid: int, track: Track, stop: threading.Event) -> None:
    while not stop.is_set():
        track.add(time.monotonic(), [pid])
        stop.wait(0.5)


# ---- printing -----------------------------------------------------------------------------------


def fmt_lag(d: dict[str, float]) -> str:
    if not d:
        return "        (no figures)       "
    nan = float("nan")
    return f"{d.get('p50', nan):6.2f} {d.get('p99', nan):7.2f} {d.get('max', nan):8.1f}"


def print_run(run: Run) -> None:
    outcome = "OK  " if run.ok else "FAIL"
    thr = ""
    if run.throttle:
        periods = run.throttle.get("nr_periods", 0)
        n = run.throttle.get("nr_throttled", 0)
        thr = f"  throttled {n}/{periods} periods" if periods else ""
    print(
        f"{run.label:<18} {outcome} exit {run.exit_code}  {run.wall_s:5.0f} s  "
        f"lag p50/p99/max {fmt_lag(run.lag_ms)} ms (idle loop {fmt_lag(run.baseline_ms)})  "
        f"cpu process {run.cpu['process']:5.1f} % main {run.cpu['main']:5.1f} % "
        f"({run.cpu['process_s']:.1f} / {run.cpu['main_s']:.1f} s){thr}",
        flush=True,
    )
    if not run.ok:
        print(f"{'':<18} reason: {run.reason}", flush=True)
        for f in run.faults:
            print(f"{'':<18} fault {f}", flush=True)
    if run.hil_inside_at_end:
        print(f"{'':<18} WARNING: HIL pids still in the cgroup: {run.hil_inside_at_end}")


def mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--quotas",
        default="50,40,30,25,20,15",
        help="CPU quotas to try, %% of one core per 10 ms period, comma-separated (tried "
        "from the largest down)",
    )
    ap.add_argument("--runs", type=int, default=3, help="runs per quota (all must succeed)")
    ap.add_argument("--full", action="store_true", help="try every quota, even below a failure")
    ap.add_argument("--no-unconfined", action="store_true", help="skip the unconfined run")
    ap.add_argument("--unconfined-runs", type=int, default=1)
    ap.add_argument("--timeout-s", type=float, default=400.0, help="per dry-run")
    ap.add_argument("--keep", type=Path, default=None, help="keep every run's files here")
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("pi_budget needs root to write cgroups", file=sys.stderr)
        return 2
    quotas = sorted({float(q) for q in args.quotas.split(",") if q.strip()}, reverse=True)
    cgroups = CpuCgroups()
    tmp = tempfile.TemporaryDirectory(prefix="bench-pi-budget-")
    base = args.keep or Path(tmp.name)
    print(f"pi_budget: {cgroups.describe()}; period {PERIOD_US / 1000:g} ms", flush=True)
    print(
        f"  loadavg at start: {Path('/proc/loadavg').read_text().strip()} on {os.cpu_count()} cores"
    )

    runs: list[Run] = []
    if not args.no_unconfined:
        for i in range(1, args.unconfined_runs + 1):
            r = one_run(cgroups, None, i, base / f"unconfined-{i}", args.timeout_s)
            runs.append(r)
            print_run(r)
    passed: list[float] = []
    failed: list[float] = []
    for q in quotas:
        ok = True
        for i in range(1, args.runs + 1):
            r = one_run(cgroups, q, i, base / f"q{q:g}-{i}", args.timeout_s)
            runs.append(r)
            print_run(r)
            if not r.ok:
                ok = False
                break  # this quota cannot pass any more
        (passed if ok else failed).append(q)
        if not ok and not args.full:
            break

    print(f"\n== Pi budget: {len(runs)} dry-runs, period {PERIOD_US / 1000:g} ms ==")
    print(
        f"loadavg at end: {Path('/proc/loadavg').read_text().strip()} "
        "(a shared machine: lag is noisy)"
    )
    print(
        f"{'quota':<12} {'runs':>5}  {'lag p50':>8} {'p99':>7} {'max':>8} ms "
        f"(worst run)   cpu process   main  (mean of runs)"
    )
    levels: list[float | None] = [None] if not args.no_unconfined else []
    for level in [*levels, *quotas]:
        rs = [r for r in runs if r.quota_pct == level]
        if not rs:
            continue
        n_ok = sum(r.ok for r in rs)
        worst: dict[str, float] = {
            k: max(r.lag_ms.get(k, float("nan")) for r in rs) for k in ("p50", "p99", "max")
        }
        name = "unconfined" if level is None else f"{level:g} %"
        proc_pct = mean([r.cpu["process"] for r in rs])
        main_pct = mean([r.cpu["main"] for r in rs])
        print(
            f"{name:<12} {n_ok:>2}/{len(rs):<2}  {fmt_lag(worst)}              "
            f"{proc_pct:5.1f} %  {main_pct:5.1f} %"
        )
    smallest = min(passed) if passed else None
    print(
        f"\nsmallest quota with {args.runs}/{args.runs} missions and no fault: "
        + (f"{smallest:g} % of one core" if smallest is not None else "none of those tried")
        + (f" (failed at {max(failed):g} %)" if failed else "")
    )

    un_all = [r for r in runs if r.quota_pct is None]
    un = [r for r in un_all if r.ok] or un_all
    print("\n-- targets (issue 18) --")
    if un and not un[0].ok:
        print(
            "  (no unconfined run succeeded: the CPU below is over failed runs of "
            + ", ".join(f"{r.wall_s:.0f} s" for r in un)
            + ", not a whole mission)"
        )
    if un:
        main_pct = mean([r.cpu["main"] for r in un])
        proc_pct = mean([r.cpu["process"] for r in un])
        idle_pct = mean([r.cpu["baseline"] for r in un])
        print(
            f"unconfined main thread ≤ {TARGET_MAIN_PCT:g} %:  {main_pct:5.1f} %  "
            + verdict(main_pct, TARGET_MAIN_PCT)
        )
        print(
            f"unconfined process ≤ {TARGET_PROCESS_PCT:g} %:     {proc_pct:5.1f} %  "
            + verdict(proc_pct, TARGET_PROCESS_PCT)
        )
        ratio = proc_pct / idle_pct if idle_pct > 0 else float("inf")
        print(
            f"  same-run idle 50 Hz loop: {idle_pct:.2f} % of one core "
            f"(daemon process {ratio:.0f}x that); lag p99 "
            f"{mean([r.baseline_ms['p99'] for r in un]):.2f} ms vs daemon "
            f"{mean([r.lag_ms.get('p99', float('nan')) for r in un]):.2f} ms"
        )
        print(
            "  busiest threads (% of one core, first unconfined run): "
            + ", ".join(f"{k} {v:.1f}" for k, v in list(un[0].threads.items())[:6])
        )
        print(f"  RSS peak {mean([r.cpu['rss_peak_mb'] for r in un]):.1f} MB")
    at = [r for r in runs if r.quota_pct == TARGET_QUOTA_PCT]
    if at:
        p99 = max(r.lag_ms.get("p99", float("inf")) for r in at)
        n_ok = sum(r.ok for r in at)
        met = n_ok == args.runs and len(at) == args.runs and p99 <= TARGET_P99_MS
        print(
            f"mission {args.runs}/{args.runs} at {TARGET_QUOTA_PCT:g} % with lag p99 ≤ "
            f"{TARGET_P99_MS:g} ms: {n_ok}/{len(at)} ok, worst p99 {p99:.2f} ms  "
            + ("MET" if met else "NOT MET")
        )
    else:
        print(f"mission at {TARGET_QUOTA_PCT:g} %: not tried")
    (base / "pi_budget.json").write_text(json.dumps([r.__dict__ for r in runs], indent=1))
    if args.keep:
        print(f"files in {base}")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
