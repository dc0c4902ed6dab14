"""Routes (positions with kinds) and their any-angle 3-D smoothing (§IV-D).

A lattice path is a list of node ids; a *route* is what the robot follows: the
same points as positions, each tagged AIR, PIPE or GROUND and with the array it
stands on, with each Γ crossing expanded into its polyline (station, array end,
other array's end, station).

Smoothing leaves every standing point where it is and shortens each flight
between two of them (Eq. 25 only charges length, so shorter is cheaper):

1. a shortest path over the flight's own visibility graph (drops the grid's
   zig-zags);
2. the flight is subdivided and each air waypoint is pulled towards the straight
   line through its neighbours, as far as the branches stay feasible (Eq. 22 on
   every point, Eq. 23 at the take-off and the landing, no-fly boxes, workspace,
   cruise height), until nothing moves: the path tightens round the obstacles
   instead of following the δ grid's directions;
3. the visibility pass again, to drop the waypoints that ended up in line.

Every candidate branch of one step is checked in one batch.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipebotd.planning.lattice import AIR, NO_ARRAY, PIPE, HybridLattice

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
KindArray = npt.NDArray[np.int8]

_PULL = np.array([1.0, 0.5, 0.2, 0.05])
"""How far towards its neighbours' line a waypoint is tried."""
_SLIDE = np.array([0.999, 0.9, 0.5])
"""How far a take-off's or landing's air end slides towards the cone's edge (Eq. 23)."""


@dataclass(frozen=True)
class Route:
    pos: Array
    kind: KindArray
    array: IntArray

    def __len__(self) -> int:
        return int(self.pos.shape[0])

    def standing(self) -> npt.NDArray[np.bool_]:
        out: npt.NDArray[np.bool_] = self.kind != AIR
        return out

    def take(self, idx: IntArray | list[int]) -> Route:
        i = np.asarray(idx, dtype=np.int64)
        return Route(self.pos[i], self.kind[i], self.array[i])

    @staticmethod
    def concat(parts: list[Route]) -> Route:
        return Route(
            np.concatenate([r.pos for r in parts]),
            np.concatenate([r.kind for r in parts]),
            np.concatenate([r.array for r in parts]),
        )


def route_from_nodes(lattice: HybridLattice, nodes: list[int]) -> Route:
    """The lattice path as positions, each Γ crossing expanded into its polyline."""
    pos: list[Array] = []
    kind: list[int] = []
    array: list[int] = []
    for i, u in enumerate(nodes):
        if i > 0:
            c = lattice.crossings.get((nodes[i - 1], u))
            if c is not None:
                for p, a in zip(c.via_e, c.via_array.tolist(), strict=True):
                    pos.append(p)
                    kind.append(PIPE)
                    array.append(a)
        pos.append(lattice.pos[u])
        kind.append(int(lattice.kind[u]))
        array.append(int(lattice.array_of[u]))
    return Route(
        np.array(pos, dtype=float).reshape(-1, 3),
        np.array(kind, dtype=np.int8),
        np.array(array, dtype=np.int64),
    )


def step_costs(lattice: HybridLattice, route: Route) -> Array:
    """Eq. 25 for each step of the route: rolling when both ends stand on pipes."""
    if len(route) < 2:
        return np.zeros(0)
    d = np.linalg.norm(np.diff(route.pos, axis=0), axis=1)
    rolling = (route.kind[:-1] == PIPE) & (route.kind[1:] == PIPE)
    out: Array = d * np.where(rolling, lattice.e_roll, lattice.e_fly)
    return out


def route_cost(lattice: HybridLattice, route: Route) -> float:
    return float(step_costs(lattice, route).sum())


def smooth_route(lattice: HybridLattice, route: Route, max_rounds: int = 16) -> Route:
    """Shorten every flight of the route; standing points and rolls stay as they are."""
    return smooth_routes(lattice, [route], max_rounds)[0]


def smooth_routes(lattice: HybridLattice, routes: list[Route], max_rounds: int = 16) -> list[Route]:
    """:func:`smooth_route` for several routes at once (their flights pulled in one batch)."""
    # cut every route into rolls and flights; flights are smoothed together
    pieces: list[list[Route | int]] = []
    flights: list[Route] = []
    for route in routes:
        standing = np.flatnonzero(route.standing())
        parts: list[Route | int] = [route.take([int(standing[0])])]
        for a, b in itertools.pairwise(standing.tolist()):
            if b == a + 1:
                parts.append(route.take([b]))
            else:
                parts.append(len(flights))
                flights.append(_visibility(lattice, route.take(list(range(a, b + 1)))))
        pieces.append(parts)
    if max_rounds > 0 and flights:
        step = max(0.1, lattice.params.delta_m / 2)
        cruise = lattice.params.cruise_height_m
        floor = lattice.scenario.workspace_min_e[2] + cruise if cruise > 0 else -math.inf
        flights = _pull(lattice, [_subdivide(f, step, floor) for f in flights], max_rounds)
        flights = [_visibility(lattice, f) for f in flights]
    out: list[Route] = []
    for parts in pieces:
        done = [
            p if isinstance(p, Route) else flights[p].take(list(range(1, len(flights[p]))))
            for p in parts
        ]
        out.append(Route.concat(done))
    return out


def _feasible(lattice: HybridLattice, f: Route, i: IntArray, j: IntArray) -> npt.NDArray[np.bool_]:
    return lattice.branches_feasible(
        f.pos[i], f.kind[i], f.array[i], f.pos[j], f.kind[j], f.array[j]
    )


def _visibility(lattice: HybridLattice, f: Route) -> Route:
    """The cheapest sub-sequence of the flight (both ends kept) whose shortcuts are feasible."""
    m = len(f)
    if m < 3:
        return f
    ii, jj = np.triu_indices(m, k=2)
    keep = ~((f.kind[ii] != AIR) & (f.kind[jj] != AIR))
    if lattice.params.vertical_transitions:  # the take-off and landing stay vertical
        keep &= (f.kind[ii] == AIR) & (f.kind[jj] == AIR)
    ii, jj = ii[keep], jj[keep]
    ok = _feasible(lattice, f, ii, jj) if ii.size else np.zeros(0, dtype=bool)
    feasible = np.zeros((m, m), dtype=bool)
    feasible[ii[ok], jj[ok]] = True
    idx = np.arange(m - 1)
    feasible[idx, idx + 1] = True
    dist = np.linalg.norm(f.pos[:, None, :] - f.pos[None, :, :], axis=2)
    best = np.full(m, np.inf)
    prev = np.full(m, -1, dtype=np.int64)
    best[0] = 0.0
    for j in range(1, m):
        cand = np.where(feasible[:j, j], best[:j] + dist[:j, j], np.inf)
        k = int(np.argmin(cand))
        best[j], prev[j] = cand[k], k
    out = [m - 1]
    while out[-1] != 0:
        out.append(int(prev[out[-1]]))
    return f.take(out[::-1])


def _subdivide(f: Route, step_m: float, floor_m: float = -math.inf) -> Route:
    """Split each air↔air step longer than ``step_m`` (take-offs and landings stay whole,
    and so do steps that start or end below the cruise height ``floor_m``)."""
    pos: list[Array] = [f.pos[0]]
    kind: list[int] = [int(f.kind[0])]
    for i in range(1, len(f)):
        a, b = f.pos[i - 1], f.pos[i]
        high = min(a[2], b[2]) >= floor_m - 1e-9
        if f.kind[i - 1] == AIR and f.kind[i] == AIR and high:
            n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step_m))
            for t in np.arange(1, n) / n:
                pos.append(a + t * (b - a))
                kind.append(AIR)
        pos.append(b)
        kind.append(int(f.kind[i]))
    array = np.full(len(pos), NO_ARRAY, dtype=np.int64)
    array[0], array[-1] = f.array[0], f.array[-1]
    return Route(np.array(pos), np.array(kind, dtype=np.int8), array)


def _pull(lattice: HybridLattice, flights: list[Route], max_rounds: int) -> list[Route]:
    """Pull every air waypoint of every flight towards its neighbours' line, in batches.

    Odd and even waypoints of each flight move in turn, so a waypoint's neighbours
    stand still while it moves; each move never lengthens the flight (the sum of
    the distances to two fixed points is convex). Stops when a round shortens the
    flights by less than a millimetre in all.
    """
    if not flights:
        return flights
    whole = Route.concat(flights)
    pos = whole.pos.copy()
    local = np.concatenate([np.arange(len(f)) for f in flights])
    size = np.concatenate([np.full(len(f), len(f)) for f in flights])
    interior = (local > 0) & (local < size - 1)
    if lattice.params.vertical_transitions:  # the apexes stay above their standing points
        interior &= (local > 1) & (local < size - 2)
    cruise = lattice.params.cruise_height_m
    floor = lattice.scenario.workspace_min_e[2] + cruise
    for _ in range(max_rounds):
        gained = 0.0
        for parity in (1, 0):
            k = np.flatnonzero(interior & (local % 2 == parity))
            if not k.size:
                continue
            a, w, c = pos[k - 1], pos[k], pos[k + 1]
            ac = c - a
            t = np.clip(
                np.einsum("nd,nd->n", w - a, ac) / np.maximum(np.einsum("nd,nd->n", ac, ac), 1e-12),
                0.0,
                1.0,
            )
            target = a + t[:, None] * ac
            pulls = w[:, None, :] + _PULL[None, :, None] * (target - w)[:, None, :]
            cand = np.concatenate([pulls, _cone_slides(lattice, whole, pos, k)], axis=1)  # n×L×3
            n_l = cand.shape[1]
            flat = cand.reshape(-1, 3)
            kk = np.repeat(k, n_l)
            # only candidates that move (non-transition points have no slides)
            moves = np.flatnonzero(np.any(flat != pos[kk], axis=1))
            km = kk[moves]
            air = np.full(km.size, AIR, dtype=np.int8)
            none = np.full(km.size, NO_ARRAY, dtype=np.int64)
            ok_in = lattice.branches_feasible(
                pos[km - 1], whole.kind[km - 1], whole.array[km - 1], flat[moves], air, none
            )
            ok_out = lattice.branches_feasible(
                flat[moves], air, none, pos[km + 1], whole.kind[km + 1], whole.array[km + 1]
            )
            ok = np.zeros(kk.size, dtype=bool)
            ok[moves] = ok_in & ok_out
            if cruise > 0:  # a waypoint never sinks below the cruise height
                ok &= flat[:, 2] >= floor - 1e-9
            ok2 = ok.reshape(-1, n_l)
            before = np.linalg.norm(w - a, axis=1) + np.linalg.norm(c - w, axis=1)
            after = np.linalg.norm(cand - a[:, None, :], axis=2) + np.linalg.norm(
                c[:, None, :] - cand, axis=2
            )
            gain = np.where(ok2, before[:, None] - after, -np.inf)
            best = np.argmax(gain, axis=1)
            g_best = gain[np.arange(k.size), best]
            sel = np.flatnonzero(g_best > 1e-12)
            if sel.size:
                pos[k[sel]] = cand[sel, best[sel]]
                gained += float(np.sum(g_best[sel]))
        if gained < 1e-3:
            break
    out: list[Route] = []
    start = 0
    for f in flights:
        out.append(Route(pos[start : start + len(f)], f.kind, f.array))
        start += len(f)
    return out


def _cone_slides(lattice: HybridLattice, whole: Route, pos: Array, k: IntArray) -> Array:
    """For a take-off's or landing's air end: slides at its height towards its other
    neighbour, up to (just inside) the cone of Eq. 23; others get no move (n×S×3)."""
    out = np.repeat(pos[k][:, None, :], _SLIDE.size, axis=1)
    prev_stand = whole.kind[k - 1] != AIR
    next_stand = whole.kind[k + 1] != AIR
    trans = prev_stand ^ next_stand
    if not np.any(trans):
        return out
    kt = k[trans]
    stand = np.where(prev_stand[trans][:, None], pos[kt - 1], pos[kt + 1])
    other = np.where(prev_stand[trans][:, None], pos[kt + 1], pos[kt - 1])
    w = pos[kt]
    d = (other - w)[:, :2]
    norm = np.linalg.norm(d, axis=1)
    d = d / np.maximum(norm, 1e-12)[:, None]
    o = (w - stand)[:, :2]
    radius = (w[:, 2] - stand[:, 2]) * math.tan(math.radians(lattice.params.beta_deg))
    od = np.einsum("nd,nd->n", o, d)
    disc = od * od - np.einsum("nd,nd->n", o, o) + radius * radius
    reach = np.where(disc > 0, -od + np.sqrt(np.maximum(disc, 0.0)), 0.0)
    reach = np.clip(reach, 0.0, norm)
    step = reach[:, None, None] * _SLIDE[None, :, None] * d[:, None, :]
    out[trans, :, :2] = w[:, None, :2] + step
    return out


def _smooth_flight(lattice: HybridLattice, f: Route, max_rounds: int) -> Route:
    """One flight: a standing point, air waypoints, a standing point."""
    return smooth_routes(lattice, [f], max_rounds)[0]
