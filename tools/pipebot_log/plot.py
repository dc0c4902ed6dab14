"""``pipebot-log plot``: the figures of §V from a recording, as PNG files.

- ``path.png``: planned vs executed path, top and side views, flying and rolling
  coloured (Fig. 27, 29); ``vehicle/state`` (+ ``mission/plan``)
- ``pose.png``: position and attitude against time, phases shaded (Fig. 28);
  ``vehicle/state`` (+ ``mission/phase``)
- ``end_effector.png``: TCP trajectory against its reference in {0} (Fig. 31); ``arm/tcp``
- ``base_path.png``: rolling-base path against its waypoints in {P_i} (Fig. 14);
  ``base/state`` (+ ``mission/plan``)
- ``loop_lag.png``: event-loop lag histogram; ``daemon/loop_lag``

The file is streamed once, for the topics the figures need only; every time
series is held in a :class:`DecimatedSeries` of bounded size and the lag
histogram in fixed bins, so memory does not grow with the length of the run.
Figures are :class:`matplotlib.figure.Figure` objects on the Agg canvas (no
pyplot state); every drawn series carries a ``gid`` naming it
(``planned:fly``, ``executed:roll``, …) so a reader can find it again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipebot_log.reading import Recording, points

Array = npt.NDArray[np.float64]

VEHICLE = "vehicle/state"
PLAN = "mission/plan"
PHASE = "mission/phase"
TCP = "arm/tcp"
BASE = "base/state"
LAG = "daemon/loop_lag"

MODES = {"ground": 0.0, "air": 1.0, "array": 2.0}
COLOURS = {
    "planned:fly": "tab:blue",
    "planned:roll": "tab:green",
    "executed:fly": "tab:red",
    "executed:roll": "darkorange",
    "executed:ground": "0.5",
}
LAG_EDGES_MS = np.geomspace(0.01, 1000.0, 61)
TCP_SEGMENTS = ("positioning", "deploy", "contour", "retrieve", "benchmark")
"""``TcpSample.segment`` values, coded by their position in the series."""
PHASE_COLOURS = {
    "takeoff": "tab:cyan",
    "fly": "tab:blue",
    "land": "tab:olive",
    "roll": "tab:green",
    "inspect": "tab:purple",
}

FIGURES: dict[str, tuple[str, tuple[str, ...]]] = {
    "path": ("Fig. 27/29: planned vs executed path", (VEHICLE,)),
    "pose": ("Fig. 28: position and attitude vs time", (VEHICLE,)),
    "end_effector": ("Fig. 31: end effector vs reference", (TCP,)),
    "base_path": ("Fig. 14: rolling-base path vs waypoints", (BASE,)),
    "loop_lag": ("event-loop lag histogram", (LAG,)),
}


class DecimatedSeries:
    """Rows of floats, at most ``max_points`` kept: when full, every other row goes and the
    stride doubles, so a long run keeps an evenly thinned trace in bounded memory."""

    def __init__(self, width: int, max_points: int = 20_000) -> None:
        self.width = width
        self.max_points = max(max_points, 2)
        self.rows: list[tuple[float, ...]] = []
        self.stride = 1
        self.seen = 0

    def add(self, *row: float) -> None:
        if self.seen % self.stride == 0:
            self.rows.append(row)
            if len(self.rows) >= self.max_points:
                self.rows = self.rows[::2]
                self.stride *= 2
        self.seen += 1

    def array(self) -> Array:
        if not self.rows:
            return np.empty((0, self.width))
        return np.asarray(self.rows, dtype=float)


@dataclass
class Phase:
    index: int
    name: str
    kind: str
    start_s: float
    end_s: float | None = None


@dataclass
class Collected:
    t0_ns: int
    plan: dict[str, Any] | None = None
    plans: int = 0
    phases: list[Phase] = field(default_factory=list)
    vehicle: DecimatedSeries = field(default_factory=lambda: DecimatedSeries(8))
    """t, x, y, z, roll, pitch, yaw, mode."""
    tcp: DecimatedSeries = field(default_factory=lambda: DecimatedSeries(10))
    """t, trajectory number, t_s, ref x y z, measured x y z, segment (index in TCP_SEGMENTS)."""
    tcp_error: DecimatedSeries = field(default_factory=lambda: DecimatedSeries(2))
    base: dict[str, DecimatedSeries] = field(default_factory=dict)
    """per array: t, x_p, y_p, x_ref, y_ref."""
    lag_hist: dict[str, Array] = field(default_factory=dict)
    lag_over: dict[str, int] = field(default_factory=dict)
    lag_reports: int = 0
    counts: dict[str, int] = field(default_factory=dict)


def collect(rec: Recording, max_points: int = 20_000) -> Collected:
    rng = rec.time_range_ns()
    c = Collected(rng[0] if rng else 0)
    c.vehicle = DecimatedSeries(8, max_points)
    c.tcp = DecimatedSeries(10, max_points)
    c.tcp_error = DecimatedSeries(2, max_points)
    for k in ("p50_ms", "p99_ms", "max_ms"):
        c.lag_hist[k] = np.zeros(len(LAG_EDGES_MS) - 1)
        c.lag_over[k] = 0
    open_phases: dict[int, Phase] = {}
    tcp_key: tuple[Any, Any] | None = None
    tcp_traj = 0
    tcp_last_t = math.inf
    first_t: int | None = None
    for m in rec.messages([VEHICLE, PLAN, PHASE, TCP, BASE, LAG]):
        if first_t is None:
            first_t = m.log_time_ns
            if not c.t0_ns:
                c.t0_ns = first_t
        t = (m.log_time_ns - c.t0_ns) / 1e9
        b = m.body
        c.counts[m.topic] = c.counts.get(m.topic, 0) + 1
        if m.topic == VEHICLE:
            x, y, z = b["position_e"]
            r, p, yw = b["rpy_rad"]
            c.vehicle.add(t, x, y, z, r, p, yw, MODES.get(b.get("mode", "air"), 1.0))
        elif m.topic == TCP:
            key = (b.get("segment"), b.get("inspection_point"))
            t_s = float(b.get("t_s", 0.0))
            if key != tcp_key or t_s < tcp_last_t:
                tcp_traj += 1
            tcp_key, tcp_last_t = key, t_s
            rx, ry, rz = b["reference_0"]
            mx, my, mz = b["measured_0"]
            seg_code = TCP_SEGMENTS.index(key[0]) if key[0] in TCP_SEGMENTS else -1
            c.tcp.add(t, float(tcp_traj), t_s, rx, ry, rz, mx, my, mz, float(seg_code))
            c.tcp_error.add(
                t, float(b.get("error_m", math.dist(b["reference_0"], b["measured_0"])))
            )
        elif m.topic == BASE:
            series = c.base.setdefault(str(b.get("array")), DecimatedSeries(5, max_points))
            series.add(t, b["x_p"], b["y_p"], b["x_ref_p"], b["y_ref_p"])
        elif m.topic == LAG:
            c.lag_reports += 1
            for k, hist in c.lag_hist.items():
                v = float(b.get(k, 0.0))
                i = int(np.searchsorted(LAG_EDGES_MS, v, side="right")) - 1
                if 0 <= i < len(hist):
                    hist[i] += 1
                elif i >= len(hist):
                    c.lag_over[k] += 1
                else:
                    hist[0] += 1
        elif m.topic == PHASE:
            idx = int(b.get("index", -1))
            if b.get("state") == "started":
                ph = Phase(idx, str(b.get("name", "")), str(b.get("kind", "")), t)
                c.phases.append(ph)
                open_phases[idx] = ph
            elif idx in open_phases:
                open_phases.pop(idx).end_s = t
        elif m.topic == PLAN:
            c.plan = b
            c.plans += 1
    return c


# -- geometry ------------------------------------------------------------------------------------
def point_to_polyline_m(points: Array, polylines: Sequence[Array]) -> Array:
    """Distance from each point (N×3) to the nearest segment of any polyline (each K×3)."""
    segs_a, segs_b = [], []
    for pl in polylines:
        if len(pl) == 1:
            segs_a.append(pl[0])
            segs_b.append(pl[0])
        for a, b in pairwise(pl):
            segs_a.append(a)
            segs_b.append(b)
    if not segs_a or len(points) == 0:
        return np.full(len(points), np.nan)
    a = np.asarray(segs_a)[None, :, :]
    d = np.asarray(segs_b)[None, :, :] - a
    p = points[:, None, :]
    dd = np.einsum("ijk,ijk->ij", d, d)
    u = np.where(dd > 0, np.einsum("ijk,ijk->ij", p - a, d) / np.where(dd > 0, dd, 1), 0.0)
    u = np.clip(u, 0.0, 1.0)
    nearest = a + u[:, :, None] * d
    dist = np.linalg.norm(p - nearest, axis=2)
    out: Array = dist.min(axis=1)
    return out


def planned_polylines(plan: dict[str, Any] | None) -> list[tuple[str, Array]]:
    """(kind, waypoints in {E}) per plan segment; kind "roll" for roll/inspect, "fly" otherwise."""
    if plan is None:
        return []
    out = []
    for seg in plan.get("segments", []):
        pts = np.asarray(points(seg.get("waypoints_e")), dtype=float).reshape(-1, 3)
        if len(pts) == 0:
            continue
        kind = "roll" if seg.get("kind") in ("roll", "inspect") else "fly"
        out.append((kind, pts))
    return out


def break_gaps(rows: Array, gap_s: float = 1.0) -> Array:
    """Rows (time first) with a NaN row wherever time jumps by more than ``gap_s``,
    so a line is not drawn across the time between two inspections."""
    if len(rows) < 2:
        return rows
    jumps = np.nonzero(np.diff(rows[:, 0]) > gap_s)[0]
    if len(jumps) == 0:
        return rows
    out: Array = np.insert(rows, jumps + 1, np.nan, axis=0)
    return out


def _runs(mask_values: Array) -> list[tuple[int, int, float]]:
    """Runs of equal values: (start, end exclusive, value)."""
    runs = []
    start = 0
    for i in range(1, len(mask_values) + 1):
        if i == len(mask_values) or mask_values[i] != mask_values[start]:
            runs.append((start, i, float(mask_values[start])))
            start = i
    return runs


# -- figures ------------------------------------------------------------------------------------
def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _pipes(rec: Recording) -> list[Array]:
    raw = rec.metadata().get("pipebotd", {}).get("scenario")
    if not raw:
        return []
    try:
        from pipebotd.config.scenario import Scenario
        from pipebotd.site import site_geometry

        sc = Scenario.model_validate_json(raw)
    except Exception:  # a recording from another version: draw without the pipes
        return []
    out = []
    for g in site_geometry(sc):
        for k in range(g.spec.n_pipes):
            a, b = g.pipe_axis_e(k)
            out.append(np.vstack([a, b]))
    return out


@dataclass
class PathDeviation:
    mean_m: float
    max_m: float
    p95_m: float
    samples: int


def figure_path(c: Collected, pipes: list[Array]) -> tuple[Figure, PathDeviation | None]:
    v = c.vehicle.array()
    fig = _figure(12, 5.5)
    top, side = fig.subplots(1, 2)
    planned = planned_polylines(c.plan)
    views = (
        (top, 0, 1, "x East [m]", "y North [m]", "top view"),
        (side, 0, 2, "x East [m]", "z up [m]", "side view"),
    )
    for ax, i, j, xl, yl, title in views:
        for pipe in pipes:
            ax.plot(pipe[:, i], pipe[:, j], color="0.75", lw=4, solid_capstyle="butt", gid="pipe")
        seen: set[str] = set()
        for kind, pts in planned:
            gid = f"planned:{kind}"
            ax.plot(
                pts[:, i],
                pts[:, j],
                ls="--",
                lw=1.5,
                color=COLOURS[gid],
                gid=gid,
                label=None if gid in seen else f"planned ({kind})",
            )
            seen.add(gid)
        for s, e, mode in _runs(v[:, 7]):
            name = {0.0: "ground", 1.0: "fly", 2.0: "roll"}.get(mode, "fly")
            gid = f"executed:{name}"
            seg = v[max(s - 1, 0) : e]
            ax.plot(
                seg[:, 1 + i],
                seg[:, 1 + j],
                lw=1.2,
                color=COLOURS[gid],
                gid=gid,
                label=None if gid in seen else f"executed ({name})",
            )
            seen.add(gid)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if i == 0 and j == 1:
            ax.set_aspect("equal", adjustable="datalim")
    top.legend(loc="best", fontsize=8)
    dev = None
    if planned and len(v):
        d = point_to_polyline_m(v[:, 1:4], [p for _, p in planned])
        dev = PathDeviation(
            float(np.mean(d)), float(np.max(d)), float(np.percentile(d, 95)), len(d)
        )
        fig.suptitle(
            f"Planned vs executed path — deviation mean {dev.mean_m * 100:.1f} cm, "
            f"p95 {dev.p95_m * 100:.1f} cm, max {dev.max_m * 100:.1f} cm"
        )
    else:
        fig.suptitle("Executed path (the recording holds no mission/plan)")
    return fig, dev


def _shade_phases(ax: Any, phases: list[Phase], t_end: float, label: bool) -> None:
    """Each phase shaded in its kind's colour; labelled 1…N as on the daemon's console."""
    for k, ph in enumerate(phases):
        end = ph.end_s if ph.end_s is not None else t_end
        colour = PHASE_COLOURS.get(ph.kind, "0.6")
        ax.axvspan(
            ph.start_s,
            end,
            color=colour,
            alpha=0.10 if k % 2 else 0.18,
            lw=0,
            gid=f"phase:{ph.index}",
        )
        if label:
            ax.text(
                (ph.start_s + end) / 2,
                1.0,
                str(ph.index + 1),
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=7,
            )


def figure_pose(c: Collected) -> Figure:
    v = c.vehicle.array()
    fig = _figure(12, 7)
    pos, att = fig.subplots(2, 1, sharex=True)
    t = v[:, 0]
    t_end = float(t[-1]) if len(t) else 0.0
    _shade_phases(pos, c.phases, t_end, True)
    _shade_phases(att, c.phases, t_end, False)
    for k, name in enumerate(("x", "y", "z")):
        pos.plot(t, v[:, 1 + k], label=f"{name} [m]", gid=f"position:{name}")
    for k, name in enumerate(("roll", "pitch", "yaw")):
        att.plot(t, np.degrees(v[:, 4 + k]), label=f"{name} [deg]", gid=f"attitude:{name}")
    pos.set_ylabel("position in {E} [m]")
    att.set_ylabel("attitude [deg]")
    att.set_xlabel("time [s]")
    pos.legend(loc="upper right", fontsize=8)
    if not c.phases:
        att.legend(loc="upper right", fontsize=8)
    pos.grid(True, alpha=0.3)
    att.grid(True, alpha=0.3)
    if c.phases:
        from matplotlib.patches import Patch

        kinds = [k for k in PHASE_COLOURS if any(p.kind == k for p in c.phases)]
        att.add_artist(att.legend(loc="upper right", fontsize=8))
        att.legend(
            handles=[Patch(color=PHASE_COLOURS[k], alpha=0.3, label=k) for k in kinds],
            loc="lower right",
            fontsize=8,
            ncol=len(kinds),
            title="phases",
            title_fontsize=8,
        )
    note = (
        f", phases 1–{len(c.phases)} shaded by kind" if c.phases else " (no mission/phase messages)"
    )
    fig.suptitle(f"Position and attitude vs time{note}")
    return fig


def _rms_mm(err: Array) -> float:
    return float(np.sqrt(np.mean(err**2)) * 1000) if len(err) else math.nan


def figure_end_effector(c: Collected) -> Figure:
    """Fig. 31: the contour(s) in the Y0–Z0 plane (other arm motions faint), y0 and z0 against
    time with their references, and the TCP error in mm per motion segment."""
    a = c.tcp.array()
    fig = _figure(13, 6.5)
    grid = fig.add_gridspec(2, 2, width_ratios=(1, 1.4), height_ratios=(2, 1))
    path = fig.add_subplot(grid[:, 0])
    time_ax = fig.add_subplot(grid[0, 1])
    err_ax = fig.add_subplot(grid[1, 1], sharex=time_ax)
    contour = TCP_SEGMENTS.index("contour")
    tracked = a[a[:, 9] == contour] if len(a) else a
    shown = tracked if len(tracked) else a  # a run without a contour: show whatever it holds
    others = a[a[:, 9] != contour] if len(tracked) else a[:0]
    first = True
    for n in np.unique(others[:, 1]):
        seg = others[others[:, 1] == n]
        path.plot(
            seg[:, 7],
            seg[:, 8],
            color="0.75",
            lw=0.8,
            gid="other",
            label="deploy / retrieve / other (FK)" if first else None,
        )
        first = False
    for k, n in enumerate(np.unique(shown[:, 1])):
        seg = shown[shown[:, 1] == n]
        path.plot(
            seg[:, 7],
            seg[:, 8],
            color="tab:red",
            lw=1.2,
            alpha=0.9,
            gid="measured",
            label="end effector (FK)" if k == 0 else None,
        )
        path.plot(
            seg[:, 4],
            seg[:, 5],
            "--",
            color="tab:blue",
            lw=1.5,
            zorder=3,
            gid="reference",
            label="reference" if k == 0 else None,
        )
    path.set_xlabel("y0 [m]")
    path.set_ylabel("z0 [m]")
    what = "contour tracking" if len(tracked) else "all arm motions"
    path.set_title(f"TCP in {{0}}, plane Y0–Z0: {what}")
    path.set_aspect("equal", adjustable="datalim")
    path.legend(fontsize=8)
    path.grid(True, alpha=0.3)
    g = break_gaps(a)
    for k, name, colour, ref_colour in (
        (4, "y", "tab:orange", "tab:blue"),
        (5, "z", "tab:red", "tab:purple"),
    ):
        time_ax.plot(
            g[:, 0], g[:, k + 3], color=colour, lw=1, gid=f"measured:{name}", label=f"{name}0 TCP"
        )
        time_ax.plot(
            g[:, 0],
            g[:, k],
            "--",
            color=ref_colour,
            lw=1.2,
            zorder=3,
            gid=f"reference:{name}",
            label=f"{name}0 ref",
        )
    time_ax.set_ylabel("position in {0} [m]")
    time_ax.legend(fontsize=8, ncol=2)
    time_ax.grid(True, alpha=0.3)
    err = c.tcp_error.array()
    eg = break_gaps(err)
    err_ax.plot(eg[:, 0], eg[:, 1] * 1000, color="k", lw=0.8, gid="error", label="|error|")
    e_all = np.linalg.norm(a[:, 3:6] - a[:, 6:9], axis=1) if len(a) else np.empty(0)
    in_contour = a[:, 9] == contour if len(a) else np.zeros(0, dtype=bool)
    if in_contour.any():
        err_ax.plot(
            a[in_contour, 0],
            e_all[in_contour] * 1000,
            ".",
            ms=2,
            color="tab:purple",
            gid="error:contour",
            label="during contour tracking",
        )
    err_ax.set_xlabel("time [s]")
    err_ax.set_ylabel("TCP error [mm]")
    err_ax.legend(fontsize=8)
    err_ax.grid(True, alpha=0.3)
    rms, rms_c = _rms_mm(e_all), _rms_mm(e_all[in_contour])
    fig.suptitle(
        f"End-effector trajectory vs reference (Fig. 31) — RMS error contour {rms_c:.1f} mm, "
        f"all motions {rms:.1f} mm"
    )
    return fig


def figure_base_path(c: Collected) -> Figure:
    arrays = sorted(c.base)
    fig = _figure(6 * len(arrays), 4.5)
    axes = fig.subplots(1, len(arrays), squeeze=False)[0]
    waypoints: dict[str, list[Array]] = {}
    for seg in (c.plan or {}).get("segments", []):
        if seg.get("kind") == "roll" and seg.get("waypoints_p"):
            pts = np.asarray(points(seg["waypoints_p"]), dtype=float).reshape(-1, 3)
            waypoints.setdefault(str(seg.get("array")), []).append(pts)
    for ax, name in zip(axes, arrays, strict=True):
        s = c.base[name].array()
        for pts in waypoints.get(name, []):
            ax.plot(
                pts[:, 0],
                pts[:, 1],
                "o--",
                color="tab:blue",
                ms=6,
                gid="waypoints",
                label="planned waypoints",
            )
        refs = np.unique(s[:, 3:5], axis=0)
        ax.plot(
            refs[:, 0],
            refs[:, 1],
            "x",
            color="tab:green",
            ms=9,
            mew=2,
            gid="reference",
            label="reference (x_ref, y_ref)",
        )
        ax.plot(s[:, 1], s[:, 2], color="tab:red", lw=1.2, gid="base", label="rolling base")
        ax.set_xlabel("x_P [m]")
        ax.set_ylabel("y_P [m]")
        ax.set_title(f"{name}: frame {{P}}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Rolling-base path vs waypoints (Fig. 14)")
    return fig


def figure_loop_lag(c: Collected) -> Figure:
    fig = _figure(8, 4.5)
    ax = fig.subplots()
    for k, colour, ls in (
        ("p50_ms", "tab:green", "-"),
        ("max_ms", "tab:red", "-"),
        ("p99_ms", "tab:orange", "--"),  # drawn last, dashed: equals max below 100 samples/s
    ):
        ax.stairs(
            c.lag_hist[k],
            LAG_EDGES_MS,
            color=colour,
            ls=ls,
            lw=1.5,
            gid=f"lag:{k}",
            label=f"{k.replace('_ms', '')} per second",
        )
    ax.set_xscale("log")
    ax.set_xlabel("loop lag [ms]")
    ax.set_ylabel("seconds of run")
    over = sum(c.lag_over.values())
    extra = f", {over} beyond {LAG_EDGES_MS[-1]:.0f} ms" if over else ""
    ax.set_title(f"Event-loop lag, {c.lag_reports} one-second reports{extra}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


@dataclass
class PlotResult:
    figures: dict[str, Figure] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    deviation: PathDeviation | None = None
    warnings: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"wrote {p} ({FIGURES[n][0]})" for n, p in self.files.items()]
        out += [f"skipped {n}.png ({FIGURES[n][0]}): {why}" for n, why in self.skipped.items()]
        if self.deviation is not None:
            d = self.deviation
            out.append(
                f"executed vs planned path: mean {d.mean_m:.3f} m, p95 {d.p95_m:.3f} m, "
                f"max {d.max_m:.3f} m over {d.samples} samples"
            )
        out += [f"warning: {w}" for w in self.warnings]
        return out


def plot(
    path: Path,
    out_dir: Path | None,
    *,
    only: Sequence[str] | None = None,
    max_points: int = 20_000,
    keep_figures: bool = False,
) -> PlotResult:
    """Draw the figures (those in ``only``, default all); save PNGs when ``out_dir`` is given."""
    result = PlotResult()
    names = list(only or FIGURES)
    with Recording.open(path) as rec:
        c = collect(rec, max_points)
        pipes = _pipes(rec)
        result.warnings = list(rec.warnings)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        _title, topics = FIGURES[name]
        missing = [t for t in topics if not c.counts.get(t)]
        if missing:
            result.skipped[name] = f"the recording has no {', '.join(missing)} messages"
            continue
        if name == "path":
            fig, result.deviation = figure_path(c, pipes)
        elif name == "pose":
            fig = figure_pose(c)
        elif name == "end_effector":
            fig = figure_end_effector(c)
        elif name == "base_path":
            fig = figure_base_path(c)
        else:
            fig = figure_loop_lag(c)
        if out_dir is not None:
            dest = out_dir / f"{name}.png"
            fig.savefig(dest)
            result.files[name] = dest
        if keep_figures or out_dir is None:
            result.figures[name] = fig
    return result
