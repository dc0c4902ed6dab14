"""``pipebotd plan SCENARIO [--mode exact|pphr] [--seed N] [--json OUT] [--png OUT]``.

Prints a summary of the plan, writes it as JSON (``Plan.model_dump_json``) and,
on request, a picture of the site and the path coloured by mode, top and side
views (like Fig. 27). Exit status: 0 planned, 1 no plan exists, 2 bad input (a
scenario the planner cannot plan as given, or any other planner failure: one line
on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from pipebotd.config.loader import ConfigError, load_scenario
from pipebotd.config.scenario import Scenario
from pipebotd.planning.errors import PlanningError, ScenarioError
from pipebotd.planning.lattice import ROBOT_LANDED_HEIGHT_M
from pipebotd.planning.mission import plan_mission
from pipebotd.planning.plan import Plan, SegmentKind

SEGMENT_COLOURS = {
    SegmentKind.TAKEOFF: "tab:orange",
    SegmentKind.FLY: "tab:blue",
    SegmentKind.LAND: "tab:purple",
    SegmentKind.ROLL: "tab:green",
    SegmentKind.INSPECT: "tab:red",
}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pipebotd plan", description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path, help="scenario TOML (config/scenarios/…)")
    ap.add_argument("--mode", choices=("exact", "pphr"), default="exact")
    ap.add_argument("--seed", type=int, default=None, help="PP-HR random seed")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the plan here")
    ap.add_argument("--png", type=Path, default=None, metavar="OUT", help="draw the plan here")
    ap.add_argument(
        "--landed-height",
        type=float,
        default=ROBOT_LANDED_HEIGHT_M,
        metavar="M",
        help="centre of mass above the surface the robot stands on (m)",
    )
    return ap


def summary(plan: Plan) -> str:
    lines = [
        f"plan for {plan.scenario!r} ({plan.mode}"
        + (f", seed {plan.seed}" if plan.seed is not None else "")
        + f") in {plan.planning_time_s:.3f} s",
        f"  energy {plan.energy_j:.1f} J (never rolling: {plan.energy_never_rolling_j:.1f} J), "
        f"flown {plan.distance_flown_m:.2f} m, rolled {plan.distance_rolled_m:.2f} m",
    ]
    for i, s in enumerate(plan.segments):
        where = f" on {s.array}" if s.array else ""
        serves = f" [{s.inspection_point}]" if s.inspection_point else " [home]"
        end = s.waypoints_e[-1]
        lines.append(
            f"  {i:2d} {s.kind.value:<8}{where:<14}{serves:<10} {len(s.waypoints_e):2d} wp "
            f"{s.length_m:6.2f} m {s.cost:8.1f} J → ({end[0]:.2f}, {end[1]:.2f}, {end[2]:.2f})"
        )
    lines.extend(f"  note: {n}" for n in plan.notes)
    return "\n".join(lines)


def draw_plan(scenario: Scenario, plan: Plan, out: Path) -> None:
    """Top (x–y) and side (x–z) views of pipes, supports, no-fly zones and the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    from pipebotd.site import site_geometry

    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 6))
    lo, hi = scenario.workspace_min_e, scenario.workspace_max_e
    for ax, (i, j), label in ((top, (0, 1), "y North (m)"), (side, (0, 2), "z up (m)")):
        for g in site_geometry(scenario):
            for k in range(g.spec.n_pipes):
                a, b = g.pipe_axis_e(k)
                ax.plot(
                    [a[i], b[i]],
                    [a[j], b[j]],
                    "-o",
                    color="0.35",
                    lw=3,
                    ms=3,
                    solid_capstyle="butt",
                )
            for foot, tip in g.support_legs_e():
                ax.plot([foot[i], tip[i]], [foot[j], tip[j]], color="0.6", lw=1)
            ax.annotate(g.spec.name, (g.origin_e[i], g.origin_e[j]), fontsize=8, color="0.3")
        for z in scenario.no_fly:
            ax.add_patch(
                Rectangle(
                    (z.min_e[i], z.min_e[j]),
                    z.max_e[i] - z.min_e[i],
                    z.max_e[j] - z.min_e[j],
                    color="tab:red",
                    alpha=0.15,
                )
            )
        for s in plan.segments:
            xs = [w[i] for w in s.waypoints_e]
            ys = [w[j] for w in s.waypoints_e]
            colour = SEGMENT_COLOURS[s.kind]
            if s.kind is SegmentKind.INSPECT:
                ax.plot(xs, ys, "*", color=colour, ms=14)
            else:
                ax.plot(xs, ys, "-o", color=colour, ms=2.5, lw=1.8)
        ax.plot(scenario.home_e[i], scenario.home_e[j], "ks", ms=8)
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_xlabel("x East (m)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    top.set_aspect("equal")
    side.set_aspect("equal")
    handles = [
        Line2D([], [], color=c, lw=2, marker="*" if k is SegmentKind.INSPECT else None)
        for k, c in SEGMENT_COLOURS.items()
    ]
    fig.legend(handles, [k.value for k in SEGMENT_COLOURS], loc="upper center", ncol=5)
    fig.suptitle(
        f"{plan.scenario} — {plan.mode}: {plan.energy_j:.0f} J, "
        f"flown {plan.distance_flown_m:.1f} m, rolled {plan.distance_rolled_m:.1f} m",
        y=0.02,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def plan_cli(argv: Sequence[str] | None = None, stdout: TextIO | None = None) -> int:
    """Entry point of ``pipebotd plan``; returns the exit status."""
    out = stdout or sys.stdout
    try:
        args = _parser().parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # --help, or a usage error already printed by argparse
        return exc.code if isinstance(exc.code, int) else 2
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"pipebotd plan: {exc}", file=sys.stderr)
        return 2
    try:
        plan = plan_mission(
            scenario, args.mode, seed=args.seed, robot_landed_height_m=args.landed_height
        )
    except ScenarioError as exc:
        print(f"pipebotd plan: {_one_line(exc)}", file=sys.stderr)
        return 2
    except PlanningError as exc:
        print(f"pipebotd plan: no plan: {_one_line(exc)}", file=sys.stderr)
        return 1
    except (ValueError, ArithmeticError, MemoryError) as exc:
        print(f"pipebotd plan: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a planner bug must still be one line, not a traceback
        print(
            f"pipebotd plan: planner failed: {type(exc).__name__}: {_one_line(exc)}",
            file=sys.stderr,
        )
        return 2
    print(summary(plan), file=out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(plan.model_dump_json(indent=2) + "\n", encoding="utf-8")
        print(f"plan written to {args.json}", file=out)
    if args.png is not None:
        draw_plan(scenario, plan, args.png)
        print(f"picture written to {args.png}", file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(plan_cli())
