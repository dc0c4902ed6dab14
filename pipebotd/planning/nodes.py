"""Where the lattice's nodes lie (§IV-B): the δ air grid and its neighbour offsets, the pipe
stations along each array, and the lattice's memory need from those counts alone (Eq. 20).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import Scenario
from pipebotd.planning.errors import ScenarioError
from pipebotd.site import ArrayGeometry

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

CHUNK = 200_000
"""Candidate air branches checked exactly per batch (bounds the branch × obstacle matrices)."""


def _grid_count(lo: float, hi: float, delta: float) -> int:
    span = (hi - lo) / delta
    if not math.isfinite(span):
        raise ScenarioError(
            f"planner.delta_m {delta:g} m over a workspace span of {hi - lo:g} m gives "
            "too many air nodes: raise planner.delta_m or shrink the workspace"
        )
    return math.floor(span + 1e-9) + 1


def grid_axis(lo: float, hi: float, delta: float) -> Array:
    out: Array = lo + delta * np.arange(_grid_count(lo, hi, delta), dtype=float)
    return out


def _offset_count(radius_cells: float) -> int:
    """How many integer offsets lie within ``radius_cells`` (without enumerating them)."""
    r = math.floor(radius_cells + 1e-9)
    if r > 60:  # the ball's volume is accurate to well under 1 % there
        return int(4 / 3 * math.pi * radius_cells**3)
    r2 = radius_cells**2 + 1e-9
    total = 0
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            rest = r2 - i * i - j * j
            if rest >= 0:
                total += 2 * math.floor(math.sqrt(rest) + 1e-12) + 1
    return total - 1


def grid_offsets(radius_cells: float) -> IntArray:
    r = math.floor(radius_cells + 1e-9)
    rng = np.arange(-r, r + 1)
    o = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    n2 = (o**2).sum(axis=1)
    keep = (n2 > 0) & (n2 <= radius_cells**2 + 1e-9)
    out: IntArray = o[keep].astype(np.int64)
    return out


def lattice_memory_estimate(scenario: Scenario) -> tuple[int, int, float]:
    """(air nodes, directed branches, MiB) the lattice would need, from counts alone.

    Per air node: its position, clearances to every obstacle and the grid's
    temporaries; per branch: source, destination, weight, kind and the sort order,
    twice over while the arrays are concatenated; plus one exact-check batch.
    """
    p = scenario.planner
    lo, hi = scenario.workspace_min_e, scenario.workspace_max_e
    counts = [_grid_count(a, b, p.delta_m) for a, b in zip(lo, hi, strict=True)]
    n_air = counts[0] * counts[1] * counts[2]
    n_off = _offset_count(p.neighbour_radius_m / p.delta_m)
    n_obs = sum(a.n_pipes + 4 for a in scenario.arrays) + len(scenario.no_fly)
    directed = n_air * n_off
    bytes_ = n_air * (96 + 24 * n_obs) + directed * 66 + min(directed, CHUNK) * 40 * n_obs
    bytes_ += n_off * 3 * 8 * 4
    return n_air, directed, bytes_ / 2**20


def pipe_stations(
    g: ArrayGeometry, delta: float, extra_s: list[float], end_margin_m: float = 0.0
) -> Array:
    length = g.spec.length_m
    lo, hi = min(end_margin_m, length / 2), max(length - end_margin_m, length / 2)
    # The δ grid (so air nodes stand right above), both ends of the standing range,
    # the inspection points and the crossings' stations.
    grid = [x for x in np.arange(0.0, length + 1e-9, delta).tolist() if lo + 1e-9 < x < hi - 1e-9]
    s = [lo, hi, *grid, *extra_s]
    s_sorted = np.sort(np.clip(np.array(s, dtype=float), lo, hi))
    keep = np.concatenate([[True], np.diff(s_sorted) > 1e-6])
    out: Array = s_sorted[keep]
    return out


def station_position_e(g: ArrayGeometry, s_m: float | Array, landed_height_m: float) -> Array:
    """Centre of mass in {E} when standing at arc length s on the array's top centre-line."""
    s = np.atleast_1d(np.asarray(s_m, dtype=float))
    slope = math.radians(g.spec.slope_deg)
    p_p = np.stack([s * math.cos(slope), np.zeros_like(s), s * math.sin(slope)], axis=1)
    out: Array = g.origin_e[None, :] + p_p @ g.rotation_e_p.T
    out[:, 2] += landed_height_m
    return out


def inspection_station_s(g: ArrayGeometry, position_e: list[float]) -> float:
    """Arc length along the array of an inspection point given in {E}."""
    x_p = float(g.to_p(position_e)[0])
    return x_p / math.cos(math.radians(g.spec.slope_deg))
