"""Benchmark of the planner on the paper's site (§V-A): exact lattice optimum vs PP-HR.

Prints, for the whole three-sub-path mission (home → IP-1 → IP-2 → home):
the exact mode's time (the baseline, measured in this run), and over ≥ 20 seeds
the PP-HR mode's median/worst time, its cost ratio to the exact optimum and the
time to its first feasible mission; also the plain RRT* (no revisits, no final
exact pass) for comparison. Targets (issue 6): exact ≤ 0.25 s; PP-HR ≤ 1.0 s at
median ≤ 1.03 × (worst ≤ 1.10 ×) the exact cost, first feasible ≤ 0.1 s. The
paper reports 12.9 s on its own machine.

    python tools/bench/planner.py [--seeds 25] [--scenario FILE]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from pipebotd.config import load_scenario  # noqa: E402
from pipebotd.planning import plan_mission  # noqa: E402
from pipebotd.planning.lattice import build_lattice  # noqa: E402
from pipebotd.planning.plan import Plan  # noqa: E402


def lattice_cost(plan: Plan) -> float:
    """The cost of the lattice path before smoothing, as the planner notes it."""
    note = next(n for n in plan.notes if n.startswith("lattice cost before smoothing"))
    return float(note.split()[-2])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=25)
    ap.add_argument(
        "--scenario", type=Path, default=ROOT / "config" / "scenarios" / "paper-two-arrays.toml"
    )
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    plan_mission(sc, "exact")  # warm-up (imports, caches)

    build = []
    for _ in range(7):
        t = time.perf_counter()
        build_lattice(sc)
        build.append(time.perf_counter() - t)
    exact_t = []
    for _ in range(11):
        t = time.perf_counter()
        exact = plan_mission(sc, "exact", compare_never_rolling=False)
        exact_t.append(time.perf_counter() - t)
    t_exact = statistics.median(exact_t)
    full = plan_mission(sc, "exact")
    print(f"scenario {sc.name}: mission of {len(sc.inspection_points) + 1} sub-paths")
    print(f"lattice build            median {statistics.median(build) * 1e3:7.1f} ms")
    print(
        f"exact (baseline)         median {t_exact * 1e3:7.1f} ms   cost {exact.cost:.1f} J   "
        f"target ≤ 250 ms"
    )
    saving = 1 - full.energy_j / full.energy_never_rolling_j
    share = full.distance_rolled_m / (full.distance_rolled_m + full.distance_flown_m)
    total = full.distance_rolled_m + full.distance_flown_m
    print(
        f"  rolled {full.distance_rolled_m:.2f} m of {total:.2f} m ({share:.1%}), "
        f"energy saved against never rolling {saving:.1%}"
    )

    for label, kw in (
        ("PP-HR", {}),
        ("plain RRT* (no revisit, no exact pass)", {"revisit": False, "exact_pass": False}),
    ):
        times, ratios, raw_ratios, first = [], [], [], []
        failures = 0
        for seed in range(args.seeds):
            t = time.perf_counter()
            try:
                plan = plan_mission(sc, "pphr", seed=seed, compare_never_rolling=False, **kw)
            except Exception as exc:  # a plain RRT* may miss a goal; count it
                failures += 1
                print(f"  seed {seed}: {exc}")
                continue
            times.append(time.perf_counter() - t)
            ratios.append(plan.cost / exact.cost)
            raw_ratios.append(lattice_cost(plan) / lattice_cost(exact))
            if plan.first_feasible_s is not None:
                first.append(plan.first_feasible_s)
        if not times:
            print(f"{label}: no successful run")
            continue
        t_med = statistics.median(times)
        print(f"{label} over {len(times)} seeds ({failures} failed):")
        print(
            f"  time           median {t_med * 1e3:7.1f} ms  worst {max(times) * 1e3:7.1f} ms  "
            f"= {t_med / t_exact:5.2f} × exact   target ≤ 1000 ms"
        )
        print(
            f"  cost ratio     median {statistics.median(ratios):.4f}  worst {max(ratios):.4f}  "
            f"best {min(ratios):.4f}   target ≤ 1.03 (worst ≤ 1.10)"
        )
        print(
            f"  before smoothing: lattice cost ratio median {statistics.median(raw_ratios):.4f}  "
            f"worst {max(raw_ratios):.4f}"
        )
        if first:
            print(
                f"  first feasible median {statistics.median(first) * 1e3:7.1f} ms  "
                f"worst {max(first) * 1e3:7.1f} ms   target ≤ 100 ms"
            )
    print(f"paper: 12.9 s (PP-HR on its machine) = {12.9 / t_exact:.0f} × this run's exact mode")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
