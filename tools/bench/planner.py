"""Benchmark of the planner on every shipped site, against a near-continuous reference.

For each scenario in config/scenarios/ (a site with no plan is reported as such):

- the *reference* (the oracle, built here): the same cost model (Eq. 22–25) on a
  lattice four times finer in volume per axis step (δ = 0.25 m, exact take-off and
  landing apexes, stations every 0.25 m), its exact optimum shortened with 200
  rounds of any-angle smoothing;
- exact mode: CPU time (median of --runs) and its cost ÷ the reference's;
- PP-HR over seeds 1–10: median and worst cost ÷ reference, median CPU time, and the
  CPU time to the first feasible mission (from the start of planning, lattice
  included, and from the start of the search);
- with ``--before DIR`` (a checkout of the planner before issue 14, e.g.
  ``git archive main pipebotd | tar -x -C DIR``), the same exact and PP-HR figures
  of that planner, measured in this run against this run's reference;
- OMPL, if it imports (``pip install ompl``; never a runtime dependency): for every
  flight of the exact plan, BIT* between the same take-off and landing apexes under
  the same obstacles (Eq. 22, no-fly boxes, workspace): time to its first solution
  and its path length after --ompl-time s, beside our flight's length.

Targets (issue 14): exact ≤ 1.02× reference on every site and ≤ 0.3 s on the paper
site; PP-HR median ≤ 1.05× reference in ≤ 1.0 s, first feasible ≤ 0.1 s. Times are
CPU seconds of this process (the machine may be shared: wall-clock figures would
be noisier); the paper reports 12.9 s for PP-HR on its machine.

    python tools/bench/planner.py [--runs 5] [--seeds 10] [--before DIR] [--scenario FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipebotd.config import load_scenario  # noqa: E402
from pipebotd.config.scenario import Scenario  # noqa: E402
from pipebotd.planning import PlanningError, SegmentKind, plan_mission  # noqa: E402
from pipebotd.planning.lattice import HybridLattice, build_lattice  # noqa: E402
from pipebotd.planning.mission import mission_legs  # noqa: E402
from pipebotd.planning.plan import Plan  # noqa: E402
from pipebotd.planning.pphr import run_pphr  # noqa: E402

REFERENCE_DELTA_M = 0.25
REFERENCE_RADIUS_M = 0.8
SEEDS = range(1, 11)


def reference_scenario(sc: Scenario) -> Scenario:
    data = sc.model_dump()
    data["planner"].update(
        delta_m=REFERENCE_DELTA_M, neighbour_radius_m=REFERENCE_RADIUS_M, max_memory_mib=6000.0
    )
    return Scenario.model_validate(data)


def cpu(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    t = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - t


def first_feasible_cpu(sc: Scenario, seed: int) -> tuple[float, float]:
    """CPU time until every sub-path's tree reached its goal: (from the start, search only)."""
    t0 = time.process_time()
    lat = build_lattice(sc)
    legs = [(leg.source, leg.goal) for leg in mission_legs(lat)]
    t1 = time.process_time()
    run = run_pphr(
        lat,
        legs,
        np.random.default_rng(seed),
        sc.planner.max_iterations,
        t0,
        connect_steps=64,
        clock=time.process_time,
    )
    first = run.first_feasible_s if run.first_feasible_s is not None else float("nan")
    return first, first - (t1 - t0)


BEFORE_SCRIPT = r"""
import json, statistics, sys, time
from pipebotd.config import load_scenario
from pipebotd.planning import plan_mission
sc = load_scenario(sys.argv[1])
runs, seeds = int(sys.argv[2]), [int(s) for s in sys.argv[3].split(",")]
plan_mission(sc, "exact", compare_never_rolling=False)
times = []
for _ in range(runs):
    t = time.process_time(); ex = plan_mission(sc, "exact", compare_never_rolling=False)
    times.append(time.process_time() - t)
pp, pt, ff = [], [], []
for seed in seeds:
    t = time.process_time(); p = plan_mission(sc, "pphr", seed=seed, compare_never_rolling=False)
    pt.append(time.process_time() - t); pp.append(p.cost); ff.append(p.first_feasible_s)
print(json.dumps({"exact": ex.cost, "exact_s": statistics.median(times), "pphr": pp,
                  "pphr_s": statistics.median(pt), "first_wall_s": statistics.median(ff)}))
"""


def before_figures(before: Path, path: Path, runs: int) -> dict[str, Any] | None:
    env = {**os.environ, "PYTHONPATH": str(before)}
    seeds = ",".join(str(s) for s in SEEDS)
    proc = subprocess.run(
        [sys.executable, "-c", BEFORE_SCRIPT, str(path), str(runs), seeds],
        capture_output=True,
        text=True,
        env=env,
        cwd=str(before),
        timeout=1800,
    )
    if proc.returncode != 0:
        print(f"  before: failed: {proc.stderr.strip().splitlines()[-1:]}")
        return None
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


# ---------------------------------------------------------------- OMPL as the peer


def ompl_flights(lat: HybridLattice, plan: Plan, budget_s: float) -> None:
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        print("  OMPL: not installed (pip install ompl) — peer skipped")
        return
    ou.setLogLevel(ou.LOG_ERROR)
    sc = lat.scenario
    lo, hi = sc.workspace_min_e, sc.workspace_max_e
    floor = lo[2] + lat.landed_height_m
    obstacles = lat.obstacles

    def valid(s: Any) -> bool:
        p = np.array([[s[0], s[1], s[2]]])
        if p[0, 2] < floor:
            return False
        c = obstacles.clearance(p)[0]  # the apexes sit on the Eq. 22 boundary
        return bool(np.all(c[: obstacles.n_seg] >= -1e-6) and np.all(c[obstacles.n_seg :] > 0))

    flights = []
    for i, s in enumerate(plan.segments):
        if s.kind is SegmentKind.FLY:
            flights.append((i, s))
    firsts, ours, theirs = [], [], []
    for _, s in flights:
        a, b = np.array(s.waypoints_e[0]), np.array(s.waypoints_e[-1])
        if np.linalg.norm(b - a) < 1e-6:
            continue
        space = ob.RealVectorStateSpace(3)
        bounds = ob.RealVectorBounds(3)
        for k in range(3):
            bounds.setLow(k, lo[k] if k < 2 else floor)
            bounds.setHigh(k, hi[k])
        space.setBounds(bounds)
        length = float(np.linalg.norm(np.diff(np.array(s.waypoints_e), axis=0), axis=1).sum())
        row: list[tuple[float, float | None]] = []
        for budget in (None, budget_s):
            ss = og.SimpleSetup(space)
            ss.setStateValidityChecker(valid)
            start, goal = space.allocState(), space.allocState()
            for k in range(3):
                start[k], goal[k] = float(a[k]), float(b[k])
            ss.setStartAndGoalStates(start, goal)
            si = ss.getSpaceInformation()
            si.setStateValidityCheckingResolution(0.02 / space.getMaximumExtent())
            obj = ob.PathLengthOptimizationObjective(si)
            if budget is None:
                obj.setCostThreshold(ob.Cost(1e9))  # stop at the first solution
            ss.setOptimizationObjective(obj)
            ss.setPlanner(og.BITstar(si))
            t = time.process_time()
            ss.solve(20.0 if budget is None else max(budget, 3 * row[0][0]))
            spent = time.process_time() - t
            if not ss.haveExactSolutionPath():
                row.append((spent, None))
                continue
            if budget is not None:
                ss.simplifySolution()  # OMPL's shortcutting, as its shortest path
            row.append((spent, ss.getSolutionPath().length()))
        firsts.append(row[0][0])
        ours.append(length)
        theirs.append(row[1][1])
    if not ours:
        return
    found = [x for x in theirs if x is not None]
    print(
        f"  OMPL BIT* on the {len(ours)} flights between the same apexes: first solution "
        f"{sum(firsts) * 1e3:.0f} ms CPU in all; after ≥ {budget_s:g} s each and "
        f"simplification its paths total "
        f"{sum(found):.2f} m, ours {sum(ours):.2f} m (ours ÷ OMPL = {sum(ours) / sum(found):.3f})"
        if len(found) == len(ours)
        else f"  OMPL BIT*: {len(ours) - len(found)} flights without a solution"
    )


# ---------------------------------------------------------------- one site


def bench_site(path: Path, args: argparse.Namespace) -> dict[str, float] | None:
    sc = load_scenario(path)
    print(f"\n== {sc.name} ({path.name}): {len(sc.inspection_points) + 1} sub-paths")
    try:
        plan_mission(sc, "exact", compare_never_rolling=False)  # warm-up
    except PlanningError as exc:
        print(f"  no plan (as designed): {exc}")
        return None
    ref, t_ref = cpu(
        plan_mission,
        reference_scenario(sc),
        "exact",
        compare_never_rolling=False,
        smoothing_rounds=200,
    )
    print(
        f"  reference (δ {REFERENCE_DELTA_M} m, radius {REFERENCE_RADIUS_M} m, 200 rounds): "
        f"{ref.cost:.1f} J in {t_ref:.1f} s CPU"
    )
    times = []
    for _ in range(args.runs):
        exact, t = cpu(plan_mission, sc, "exact", compare_never_rolling=False)
        times.append(t)
    t_exact = statistics.median(times)
    r_exact = exact.cost / ref.cost
    print(
        f"  exact  {exact.cost:8.1f} J  = {r_exact:.4f} × ref   "
        f"median {t_exact * 1e3:6.0f} ms CPU (target ≤ 1.02 ×; paper site ≤ 300 ms)"
    )
    ratios, ptimes, firsts, firsts_search = [], [], [], []
    for seed in SEEDS:
        p, t = cpu(plan_mission, sc, "pphr", seed=seed, compare_never_rolling=False)
        ratios.append(p.cost / ref.cost)
        ptimes.append(t)
        f_all, f_search = first_feasible_cpu(sc, seed)
        firsts.append(f_all)
        firsts_search.append(f_search)
    r_pphr = statistics.median(ratios)
    print(
        f"  PP-HR  median {r_pphr:.4f} × ref (worst {max(ratios):.4f}) over seeds 1–10, "
        f"median {statistics.median(ptimes) * 1e3:6.0f} ms CPU (target ≤ 1.05 ×, ≤ 1000 ms)"
    )
    print(
        f"         first feasible median {statistics.median(firsts) * 1e3:5.0f} ms CPU from the "
        f"start ({statistics.median(firsts_search) * 1e3:5.0f} ms of search after the lattice) "
        "(target ≤ 100 ms)"
    )
    out = {"exact": r_exact, "exact_s": t_exact, "pphr": r_pphr}
    if args.before is not None:
        old = before_figures(args.before, path, args.runs)
        if old is not None:
            old_r = old["exact"] / ref.cost
            old_p = statistics.median(c / ref.cost for c in old["pphr"])
            print(
                f"  before: exact {old['exact']:8.1f} J = {old_r:.4f} × ref in "
                f"{old['exact_s'] * 1e3:.0f} ms; PP-HR median {old_p:.4f} × ref in "
                f"{old['pphr_s'] * 1e3:.0f} ms CPU "
                f"(first feasible {old['first_wall_s'] * 1e3:.0f} ms wall)"
            )
            out.update(before_exact=old_r, before_pphr=old_p)
    if not args.no_ompl:
        ompl_flights(build_lattice(sc), exact, args.ompl_time)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scenario", type=Path, action="append", default=None)
    ap.add_argument("--before", type=Path, default=None, metavar="DIR")
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--ompl-time", type=float, default=2.0)
    args = ap.parse_args()
    paths = args.scenario or sorted((ROOT / "config" / "scenarios").glob("*.toml"))
    results = {p.stem: bench_site(p, args) for p in paths}
    print("\nsummary (cost ÷ near-continuous reference):")
    for name, r in results.items():
        if r is None:
            print(f"  {name:24s} no plan")
            continue
        before = (
            f"   before: exact {r['before_exact']:.4f}, PP-HR {r['before_pphr']:.4f}"
            if "before_exact" in r
            else ""
        )
        print(
            f"  {name:24s} exact {r['exact']:.4f} ({r['exact_s'] * 1e3:.0f} ms)  "
            f"PP-HR {r['pphr']:.4f}{before}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
