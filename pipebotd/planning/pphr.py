"""PP-HR: RRT* over the hybrid lattice (§IV-B – §IV-D).

One tree per sub-path, rooted at the sub-path's start. Each iteration draws a
random state: a pipe state with probability λ = μ·ξ (Eq. 21, ξ from the actual
node counts, Eq. 20), else an air state. The nearest tree node steers one
feasible branch towards it; the new node takes the cheapest parent among its
feasible neighbours in the tree (Eq. 25 costs) and rewires them through itself.

A plain RRT* lets pipe nodes join the tree early with poor parents and then
never revisits them. Here a state that is drawn again (or reached again by the
steer) is *revisited*: it re-chooses its parent and rewires its neighbours,
which lets the tree converge to the optimum over the explored nodes. The
branch feasibility checks are those of the lattice (computed once, batched), so
a branch is never checked twice.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pipebotd.planning.lattice import AIR, HybridLattice

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_EPS = 1e-9


def sampling_threshold(lattice: HybridLattice) -> float:
    """λ = μ·ξ (Eq. 21), kept inside (0, 1)."""
    return float(min(max(lattice.params.mu * lattice.xi(), 1e-6), 0.95))


@dataclass
class RrtStarTree:
    """The RRT* tree of one sub-path; :meth:`step` runs one iteration."""

    lattice: HybridLattice
    root: int
    goal: int
    rng: np.random.Generator
    lam: float
    goal_bias: float = 0.0
    """Probability of drawing the sub-path's goal itself (classic RRT goal bias)."""
    revisit: bool = True
    """Revisit nodes drawn again; False gives the plain RRT* (for comparison)."""
    connect_steps: int = 0
    """When the goal is drawn, extend towards it up to this many branches in a row (the
    RRT-Connect heuristic: a first feasible path in far fewer iterations); 0: one branch."""
    iterations: int = 0
    first_feasible_iteration: int | None = None
    cost: Array = field(init=False)
    parent: IntArray = field(init=False)
    in_tree: npt.NDArray[np.bool_] = field(init=False)
    _children: dict[int, set[int]] = field(init=False, default_factory=dict)
    _tree_nodes: IntArray = field(init=False)
    _tree_pos: Array = field(init=False)
    _n: int = field(init=False, default=0)
    _pipe_states: IntArray = field(init=False)
    _air_states: IntArray = field(init=False)

    def __post_init__(self) -> None:
        lat = self.lattice
        n = lat.n_nodes
        self.cost = np.full(n, np.inf)
        self.parent = np.full(n, -1, dtype=np.int64)
        self.in_tree = np.zeros(n, dtype=bool)
        self._tree_nodes = np.empty(n, dtype=np.int64)
        self._tree_pos = np.empty((n, 3))
        # the states where the robot stands: pipe nodes and the home pad
        self._pipe_states = np.flatnonzero((lat.kind != AIR) & lat.free)
        self._air_states = np.flatnonzero((lat.kind == AIR) & lat.free)
        self._add(self.root, -1, 0.0)

    @property
    def reached(self) -> bool:
        return bool(self.in_tree[self.goal])

    @property
    def size(self) -> int:
        return self._n

    def _add(self, node: int, parent: int, cost: float) -> None:
        self.in_tree[node] = True
        self.parent[node] = parent
        self.cost[node] = cost
        self._tree_nodes[self._n] = node
        self._tree_pos[self._n] = self.lattice.pos[node]
        self._n += 1
        if parent >= 0:
            self._children.setdefault(parent, set()).add(node)

    def _reparent(self, node: int, parent: int, cost: float) -> None:
        old = int(self.parent[node])
        if old >= 0:
            self._children[old].discard(node)
        self.parent[node] = parent
        self._children.setdefault(parent, set()).add(node)
        delta = cost - self.cost[node]
        stack = [node]
        while stack:  # the whole subtree gets cheaper by the same amount
            x = stack.pop()
            self.cost[x] += delta
            stack.extend(self._children.get(x, ()))

    def _sample(self) -> int:
        if self.goal_bias and not self.reached and self.rng.random() < self.goal_bias:
            return self.goal
        if self.rng.random() < self.lam and self._pipe_states.size:
            return int(self._pipe_states[self.rng.integers(self._pipe_states.size)])
        return int(self._air_states[self.rng.integers(self._air_states.size)])

    def step(self) -> None:
        lat = self.lattice
        self.iterations += 1
        sample = self._sample()
        if sample == self.goal and not self.reached and self.connect_steps:
            self._connect()
            return
        if self.in_tree[sample]:
            if not self.revisit:
                return
            new = sample  # revisit: re-choose its parent, re-wire its neighbours
        else:
            target = lat.pos[sample]
            d2 = np.einsum("nd,nd->n", *(2 * [self._tree_pos[: self._n] - target]))
            nearest = int(self._tree_nodes[int(np.argmin(d2))])
            nb, _ = lat.neighbours(nearest)
            if nb.size == 0:
                return
            hit = np.flatnonzero(nb == sample)
            if hit.size:
                new = sample
            else:  # steer: the feasible branch from the nearest node that gets closest
                gap = lat.pos[nb] - target
                new = int(nb[int(np.argmin(np.einsum("nd,nd->n", gap, gap)))])
        if self.in_tree[new] and not self.revisit:
            return
        nb, w = lat.neighbours(new)
        mask = self.in_tree[nb]
        if not mask.any():
            return
        nbt, wt = nb[mask], w[mask]
        via = self.cost[nbt] + wt
        k = int(np.argmin(via))
        best_parent, best_cost = int(nbt[k]), float(via[k])
        if not self.in_tree[new]:
            self._add(new, best_parent, best_cost)
        elif best_cost < self.cost[new] - _EPS and best_parent != new:
            self._reparent(new, best_parent, best_cost)
        better = self.cost[new] + wt < self.cost[nbt] - _EPS
        for u, wu in zip(nbt[better].tolist(), wt[better].tolist(), strict=True):
            if u != self.parent[new]:
                self._reparent(u, new, float(self.cost[new] + wu))
        if self.first_feasible_iteration is None and self.in_tree[self.goal]:
            self.first_feasible_iteration = self.iterations

    def _connect(self) -> None:
        """Greedy extension towards the goal: steer, add with the best parent, repeat."""
        lat = self.lattice
        target = lat.pos[self.goal]
        d2 = np.einsum("nd,nd->n", *(2 * [self._tree_pos[: self._n] - target]))
        u = int(self._tree_nodes[int(np.argmin(d2))])
        for _ in range(self.connect_steps):
            nb, _ = lat.neighbours(u)
            if nb.size == 0:
                return
            if np.any(nb == self.goal):
                v = self.goal
            else:  # the new neighbour nearest the goal, even uphill (a take-off climbs first)
                fresh = nb[~self.in_tree[nb]]
                if fresh.size == 0:
                    return  # boxed in by the tree itself: the random samples take over
                gap = lat.pos[fresh] - target
                v = int(fresh[int(np.argmin(np.einsum("nd,nd->n", gap, gap)))])
            if not self.in_tree[v]:
                nbv, wv = lat.neighbours(v)
                mask = self.in_tree[nbv]
                via = self.cost[nbv[mask]] + wv[mask]
                k = int(np.argmin(via))
                self._add(v, int(nbv[mask][k]), float(via[k]))
            u = v
            if v == self.goal:
                if self.first_feasible_iteration is None:
                    self.first_feasible_iteration = self.iterations
                return

    def path(self) -> list[int]:
        if not self.reached:
            return []
        out = [self.goal]
        while out[-1] != self.root:
            out.append(int(self.parent[out[-1]]))
        out.reverse()
        return out

    def explored(self) -> npt.NDArray[np.bool_]:
        return self.in_tree.copy()


@dataclass
class PphrRun:
    """The interleaved trees of a whole mission and when each became feasible."""

    trees: list[RrtStarTree]
    first_feasible_s: float | None
    elapsed_s: float


def run_pphr(
    lattice: HybridLattice,
    legs: list[tuple[int, int]],
    rng: np.random.Generator,
    max_iterations: int,
    t0: float | None = None,
    goal_bias: float = 0.1,
    revisit: bool = True,
    connect_steps: int = 0,
    clock: Callable[[], float] = time.perf_counter,
) -> PphrRun:
    """Grow one tree per sub-path, one iteration of each in turn.

    Interleaving makes the planner anytime at the mission level: the first
    feasible mission exists as soon as every tree has reached its goal.
    """
    start = clock() if t0 is None else t0
    lam = sampling_threshold(lattice)
    trees = [
        RrtStarTree(lattice, a, b, rng, lam, goal_bias, revisit, connect_steps=connect_steps)
        for a, b in legs
    ]
    first: float | None = None
    for _ in range(max_iterations):
        for t in trees:
            t.step()
        if first is None and all(t.reached for t in trees):
            first = clock() - start
    return PphrRun(trees, first, clock() - start)
