"""Benchmark: the task manager's step() over whole missions, against a bare state copy.

Prints µs per step for a full nominal 13-phase mission driven by a faithful
runner, and for a baseline that only copies the state (dataclasses.replace) per
event: the ratio says what the transition logic costs on top of immutability.
Run from the repo root: python tools/bench/task_manager.py
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from mission_plans import inspection_plan  # noqa: E402

from pipebotd.mission import task_manager as tm  # noqa: E402
from pipebotd.planning.plan import SegmentKind  # noqa: E402


def mission_events(phases: tuple[tm.Phase, ...], cfg: tm.TaskConfig) -> tuple[int, float]:
    state = tm.initial_state(phases, cfg)
    steps = 0
    t0 = time.perf_counter()
    state, todo = tm.step(state, tm.Start())
    steps += 1
    pending = list(todo)
    while pending:
        a = pending.pop(0)
        ev: tm.Event | None = None
        if isinstance(a, tm.StartPhase):
            ev = tm.PhaseDone(a.phase.index, a.epoch)
            if a.phase.kind in (SegmentKind.TAKEOFF, SegmentKind.LAND):
                state, out = tm.step(
                    state, tm.VehicleReport(True, a.phase.kind is SegmentKind.TAKEOFF)
                )
                steps += 1
                pending += out
        elif isinstance(a, tm.Arm | tm.Disarm | tm.RetractArm | tm.LandNow):
            ev = tm.CommandDone(a.command, a.epoch)
        if ev is not None:
            state, out = tm.step(state, ev)
            steps += 1
            pending += out
    assert state.mode is tm.Mode.COMPLETED
    return steps, time.perf_counter() - t0


def baseline(n: int, state: tm.MissionState) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        state = dataclasses.replace(state, epoch=i)
    return time.perf_counter() - t0


def main() -> None:
    cfg = tm.TaskConfig()
    for n_points in (2, 10):
        phases = tm.build_phases(inspection_plan(n_points), cfg)
        best = min((mission_events(phases, cfg) for _ in range(200)), key=lambda r: r[1])
        steps, dt = best
        base = min(baseline(steps, tm.initial_state(phases, cfg)) for _ in range(200))
        print(
            f"{len(phases):3d} phases: {steps} steps, step() {dt / steps * 1e6:6.1f} µs/step, "
            f"baseline replace() {base / steps * 1e6:5.1f} µs/step, ratio {dt / base:4.1f}x"
        )


if __name__ == "__main__":
    main()
