"""Exact shortest paths on the hybrid lattice: the oracle beside PP-HR.

A label-correcting search (Bellman-Ford with a frontier): each round relaxes, in
one batch, every edge leaving the nodes whose cost fell in the round before. It
finds the same optimum Dijkstra does on the same graph, with numpy doing the
inner loop. Nodes that cannot beat the best cost to the goal found so far, even
rolling in a straight line (the cheapest way to move, Eq. 25), are dropped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipebotd.planning.lattice import EDGE_ROLL, HybridLattice

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def shortest_costs(
    lattice: HybridLattice,
    source: int,
    goal: int | None = None,
    node_mask: BoolArray | None = None,
    allow_roll: bool = True,
) -> Array:
    """Cost-to-come from ``source`` over the lattice (inf where unreachable).

    With ``goal`` the search stops refining nodes that cannot improve the goal;
    ``node_mask`` restricts the search to a sub-graph (PP-HR's explored nodes);
    ``allow_roll=False`` removes the rolling branches (the never-rolling baseline).
    """
    n = lattice.n_nodes
    dist = np.full(n, np.inf)
    dist[source] = 0.0
    indptr, dst, weight = lattice.indptr, lattice.dst, lattice.weight
    if not allow_roll:
        weight = np.where(lattice.edge_kind == EDGE_ROLL, np.inf, weight)
    if node_mask is not None:
        blocked = ~node_mask
    lower = None
    if goal is not None:
        # admissible lower bound on the cost-to-go: straight-line rolling (Eq. 25, α = 1)
        lower = np.linalg.norm(lattice.pos - lattice.pos[goal], axis=1) * lattice.e_roll
    active = np.array([source], dtype=np.int64)
    while active.size:
        if goal is not None and lower is not None and np.isfinite(dist[goal]):
            active = active[dist[active] + lower[active] < dist[goal] - 1e-12]
            if not active.size:
                break
        starts = indptr[active]
        counts = indptr[active + 1] - starts
        total = int(counts.sum())
        if total == 0:
            break
        run_start = np.repeat(np.cumsum(counts) - counts, counts)
        edges = np.repeat(starts, counts) + (np.arange(total) - run_start)
        cand = np.repeat(dist[active], counts) + weight[edges]
        tgt = dst[edges]
        better = cand < dist[tgt] - 1e-12
        if node_mask is not None:
            better &= ~blocked[tgt]
        tgt, cand = tgt[better], cand[better]
        if not tgt.size:
            break
        np.minimum.at(dist, tgt, cand)
        active = np.unique(tgt)
    return dist


def backtrack(lattice: HybridLattice, dist: Array, goal: int, allow_roll: bool = True) -> list[int]:
    """The node sequence source → goal that realises ``dist[goal]``."""
    path = [goal]
    v = goal
    guard = lattice.n_nodes
    while dist[v] > 0.0 and guard > 0:
        guard -= 1
        lo, hi = lattice.indptr[v], lattice.indptr[v + 1]
        nb = lattice.dst[lo:hi]
        w = lattice.weight[lo:hi]
        if not allow_roll:
            w = np.where(lattice.edge_kind[lo:hi] == EDGE_ROLL, np.inf, w)
        via = dist[nb] + w
        k = int(np.argmin(via))
        if not via[k] <= dist[v] + 1e-9 * max(1.0, dist[v]) or dist[nb[k]] >= dist[v]:
            raise RuntimeError("inconsistent cost-to-come while backtracking")
        v = int(nb[k])
        path.append(v)
    path.reverse()
    return path


def exact_path(
    lattice: HybridLattice,
    source: int,
    goal: int,
    node_mask: BoolArray | None = None,
    allow_roll: bool = True,
) -> tuple[list[int], float] | None:
    """The lattice optimum from source to goal, or None when the goal is unreachable."""
    dist = shortest_costs(lattice, source, goal, node_mask, allow_roll)
    if not np.isfinite(dist[goal]):
        return None
    return backtrack(lattice, dist, goal, allow_roll), float(dist[goal])
