"""The hybrid lattice of PP-HR (§IV-B, §IV-C): a 3-D air grid and 1-D pipe elements.

Nodes are positions of the robot's reference point (its centre of mass) in {E}:

- air nodes on a grid of width δ over the workspace (Eq. 20 counts them);
- pipe nodes ("stations") every δ along each array's top centre-line between the
  end margins, plus one at each end of that range, one at each inspection point
  and one where each Γ crossing begins, at ``top + robot_landed_height_m``: where
  the centre of mass sits when the rolling base stands on the pipes;
- one ground node at home, ``home_e + robot_landed_height_m``;
- one *apex* air node straight above each standing node: the lowest point, at
  least ``min_climb_m`` up (and not below the cruise height), that clears Eq. 22
  against every obstacle (its own array's pipes included), computed exactly
  rather than snapped to the δ grid. Take-offs and landings climb to it straight
  up and down, as the autopilot flies them; with ``vertical_transitions = false``
  also to any grid node inside the cone.

Edges join nodes closer than ``neighbour_radius_m``. An edge exists when it is
feasible (§IV-C): no point of it comes closer to a pipe axis than
r_robot + r_pipe + MoS (Eq. 22) or to a support leg than r_robot + r_leg + MoS;
it stays out of every no-fly box (inflated by r_robot + MoS) and inside the
workspace; an air↔pipe (or air↔ground) branch lies inside the cone of
half-angle β whose vertex is the pipe node (Eq. 23) and ignores the obstacles of
the array it lands on (the robot touches that array by design); rolling stays
on one array and ignores only that array's obstacles, and no rolling happens on
arrays steeper than ``max_slope_deg``.

Γ (Eq. 24) adds one *crossing* per connected pair, whatever the connector's
length (up to ``max_connector_m``): a rolling branch from the last station of one
array still clear of the other's pipes (Eq. 22), over its end, the connector and
the other's end, to the first station of the other array clear of the first's.
Only that branch ignores both arrays' obstacles; everything else about the two
arrays keeps Eq. 22. A connection that cannot be crossed is a
:class:`ScenarioError` saying why. The cost of an edge is Eq. 25: d·e_roll when
rolling (the crossing's polyline length), d·e_fly when flying, take-offs and
landings counted as flying.

Both planners (exact and PP-HR) search this one graph; the exact search is the
oracle the RRT* is measured against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import PlannerParams, Scenario
from pipebotd.planning.errors import ScenarioError
from pipebotd.planning.geometry import (
    point_box_distance,
    point_segment_distance,
    segment_hits_box,
    segment_segment_distance,
)
from pipebotd.site import ArrayGeometry, site_geometry

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ROBOT_LANDED_HEIGHT_M = 0.198
"""Default height of the body's reference point above the surface it stands on: the base's
0.174 m above the roller axes plus the Ø 48 mm rollers' radius (RobotGeometry), where the
autopilot, the total station and the emulated airframe put it."""

AIR, PIPE, GROUND = 0, 1, 2
EDGE_FLY, EDGE_TRANSITION, EDGE_ROLL = 0, 1, 2
NO_ARRAY = -1

_CHUNK = 200_000
"""Candidate air branches checked exactly per batch (bounds the branch × obstacle matrices)."""

_SLACK_M = 1e-7
"""How far past an exact clearance boundary an apex or crossing station is put."""


@dataclass(frozen=True)
class Obstacles:
    """Pipe axes and support legs as segments with their clearance, and inflated no-fly boxes."""

    seg_a: Array
    seg_b: Array
    seg_threshold: Array
    """r_robot + r_obstacle + MoS (Eq. 22)."""
    seg_array: IntArray
    """Which array each segment belongs to."""
    box_lo: Array
    box_hi: Array
    names: tuple[str, ...]
    """Every obstacle in the robot's terms (segments first, then boxes)."""
    ignored_when_touching: BoolArray
    """Row i: the obstacles of array i, which a robot standing on, landing on or rolling
    along array i touches by design; the last row (index -1, nothing touched) is all False."""

    @property
    def n_seg(self) -> int:
        return int(self.seg_a.shape[0])

    @property
    def n_box(self) -> int:
        return int(self.box_lo.shape[0])

    @property
    def n_obs(self) -> int:
        return self.n_seg + self.n_box

    def clearance(self, p: Array) -> Array:
        """Per point and obstacle: how far the point may move before it collides (m×(k+q))."""
        cols = []
        if self.n_seg:
            cols.append(point_segment_distance(p, self.seg_a, self.seg_b) - self.seg_threshold)
        if self.n_box:
            cols.append(point_box_distance(p, self.box_lo, self.box_hi))
        if not cols:
            return np.full((p.shape[0], 0), np.inf)
        return np.concatenate(cols, axis=1)

    def node_free(self, clearance: Array) -> BoolArray:
        seg_ok = np.all(clearance[:, : self.n_seg] >= 0.0, axis=1)
        box_ok = np.all(clearance[:, self.n_seg :] > 0.0, axis=1)
        out: BoolArray = seg_ok & box_ok
        return out

    def pair_free(self, p0: Array, p1: Array, obstacle: IntArray) -> BoolArray:
        """Exact check of segment p0[i]→p1[i] against obstacle[i] (segments first, then boxes)."""
        free = np.ones(p0.shape[0], dtype=bool)
        is_seg = obstacle < self.n_seg
        if np.any(is_seg):
            o = obstacle[is_seg]
            d = segment_segment_distance(p0[is_seg], p1[is_seg], self.seg_a[o], self.seg_b[o])
            free[is_seg] = d >= self.seg_threshold[o]
        if np.any(~is_seg):
            o = obstacle[~is_seg] - self.n_seg
            hit = segment_hits_box(p0[~is_seg], p1[~is_seg], self.box_lo[o], self.box_hi[o])
            free[~is_seg] = ~hit
        return free

    def segments_free(
        self,
        p0: Array,
        p1: Array,
        touching: IntArray | None = None,
        also_touching: IntArray | None = None,
    ) -> BoolArray:
        """Whether each segment p0[i]→p1[i] is clear of every obstacle.

        A branch that lands on, takes off from or rolls along array ``touching[i]``
        ignores that array's obstacles; a Γ crossing also ignores those of
        ``also_touching[i]``, the array it rolls onto.
        """
        m = p0.shape[0]
        k = self.n_obs
        if m == 0 or k == 0:
            return np.ones(m, dtype=bool)
        # Lipschitz bound: clearance changes no faster than the distance moved, so an
        # obstacle whose clearances at the two ends sum to more than the segment's length
        # cannot be reached; only the others get the exact segment test
        length = np.linalg.norm(p1 - p0, axis=1)
        near = self.clearance(p0) + self.clearance(p1) <= length[:, None]
        if touching is not None:
            skip = self.ignored_when_touching[touching]
            if also_touching is not None:
                skip = skip | self.ignored_when_touching[also_touching]
            near &= ~skip
        rows, obs = np.nonzero(near)
        ok = self.pair_free(p0[rows], p1[rows], obs)
        free = np.ones(m, dtype=bool)
        np.logical_and.at(free, rows, ok)
        return free

    def first_blocker(self, p0: Array, p1: Array, ignore: set[int]) -> str | None:
        """The name of an obstacle (not of the arrays in ``ignore``) that the polyline meets."""
        for k in range(self.n_obs):
            if k < self.n_seg and int(self.seg_array[k]) in ignore:
                continue
            ok = self.pair_free(p0, p1, np.full(p0.shape[0], k, dtype=np.int64))
            if not np.all(ok):
                return self.names[k]
        return None


def build_obstacles(scenario: Scenario, arrays: list[ArrayGeometry]) -> Obstacles:
    p = scenario.planner
    a_list: list[Array] = []
    b_list: list[Array] = []
    thr: list[float] = []
    owner: list[int] = []
    names: list[str] = []
    for g in arrays:
        for k in range(g.spec.n_pipes):
            a, b = g.pipe_axis_e(k)
            a_list.append(a)
            b_list.append(b)
            thr.append(p.r_robot_m + g.pipe_radius_m + p.mos_m)  # Eq. 22
            owner.append(g.index)
            names.append(f"pipe {k} of array {g.spec.name!r}")
        if g.spec.support_leg_radius_m > 0:
            for foot, top in g.support_legs_e():
                a_list.append(foot)
                b_list.append(top)
                thr.append(p.r_robot_m + g.spec.support_leg_radius_m + p.mos_m)
                owner.append(g.index)
                names.append(f"a support leg of array {g.spec.name!r}")
    n_obs = len(owner) + len(scenario.no_fly)
    ignored = np.zeros((len(arrays) + 1, n_obs), dtype=bool)
    owner_a = np.array(owner, dtype=np.int64)
    for i in range(len(arrays)):
        ignored[i, : len(owner)] = owner_a == i
    margin = p.r_robot_m + p.mos_m
    lo = np.array([z.min_e for z in scenario.no_fly], dtype=float).reshape(-1, 3) - margin
    hi = np.array([z.max_e for z in scenario.no_fly], dtype=float).reshape(-1, 3) + margin
    return Obstacles(
        seg_a=np.array(a_list, dtype=float).reshape(-1, 3),
        seg_b=np.array(b_list, dtype=float).reshape(-1, 3),
        seg_threshold=np.array(thr, dtype=float),
        seg_array=owner_a,
        box_lo=lo,
        box_hi=hi,
        names=(*names, *(f"no-fly zone {z.name!r}" for z in scenario.no_fly)),
        ignored_when_touching=ignored,
    )


@dataclass(frozen=True)
class Crossing:
    """A Γ joint as the base rolls it: station on one array → ends and connector → station."""

    array_a: int
    array_b: int
    node_a: int
    node_b: int
    via_e: Array
    """The polyline's inner points in {E} from a to b: a's end, b's end (k×3)."""
    via_array: IntArray
    """The array each inner point stands on."""
    length_m: float


@dataclass
class HybridLattice:
    """The feasible hybrid graph, in CSR form over all nodes (grid air nodes first)."""

    scenario: Scenario
    params: PlannerParams
    landed_height_m: float
    arrays: list[ArrayGeometry]
    obstacles: Obstacles
    grid_shape: tuple[int, int, int]
    pos: Array
    kind: npt.NDArray[np.int8]
    array_of: IntArray
    s_along_m: Array
    """Pipe nodes: arc length from the array's start end."""
    free: BoolArray
    indptr: IntArray
    dst: IntArray
    weight: Array
    edge_kind: npt.NDArray[np.int8]
    home: int
    inspection_nodes: dict[str, int]
    e_roll: float
    e_fly: float
    apex_of: dict[int, int] = field(default_factory=dict)
    """Standing node → its apex air node (the exact lowest take-off point above it)."""
    crossings: dict[tuple[int, int], Crossing] = field(default_factory=dict)
    """(u, v) of each crossing branch, both directions."""
    notes: list[str] = field(default_factory=list)

    @property
    def n_nodes(self) -> int:
        return int(self.pos.shape[0])

    @property
    def n_air(self) -> int:
        return int(np.prod(self.grid_shape))

    @property
    def pipe_nodes(self) -> IntArray:
        out: IntArray = np.flatnonzero(self.kind == PIPE)
        return out

    def xi(self) -> float:
        """Eq. 20: the share of pipe states among all potential states of the lattice."""
        n_pipe = int(np.count_nonzero(self.kind == PIPE))
        n_air = self.n_air
        return n_pipe / (n_pipe + n_air)

    def neighbours(self, u: int) -> tuple[IntArray, Array]:
        lo, hi = self.indptr[u], self.indptr[u + 1]
        return self.dst[lo:hi], self.weight[lo:hi]

    def edge_src(self) -> IntArray:
        out: IntArray = np.repeat(np.arange(self.n_nodes), np.diff(self.indptr))
        return out

    # ---- feasibility of arbitrary branches (used by smoothing and the checks) ----

    def cone_ok(self, air: Array, vertex: Array) -> BoolArray:
        """Eq. 23: the air end lies strictly inside the cone of half-angle β above the vertex."""
        horizontal = np.linalg.norm(air[:, :2] - vertex[:, :2], axis=1)
        tan_beta = math.tan(math.radians(self.params.beta_deg))
        out: BoolArray = air[:, 2] > vertex[:, 2] + horizontal / tan_beta
        return out

    def air_point_ok(self, p: Array) -> BoolArray:
        """Where an air waypoint may be: inside the workspace, above the landed height, and
        above the cruise height unless inside some standing node's cone."""
        lo = np.asarray(self.scenario.workspace_min_e, dtype=float)
        hi = np.asarray(self.scenario.workspace_max_e, dtype=float)
        ok: BoolArray = np.all((p >= lo - 1e-9) & (p <= hi + 1e-9), axis=1)
        ok &= p[:, 2] >= lo[2] + self.landed_height_m - 1e-9
        cruise = self.params.cruise_height_m
        if cruise > 0:
            low = p[:, 2] < lo[2] + cruise - 1e-9
            if np.any(low):
                standing = self.pos[(self.kind != AIR) & self.free]
                tan_b = math.tan(math.radians(self.params.beta_deg))
                q = p[low]
                horiz = np.linalg.norm(q[:, None, :2] - standing[None, :, :2], axis=2)
                inside = np.any(q[:, None, 2] > standing[None, :, 2] + horiz / tan_b, axis=1)
                ok[np.flatnonzero(low)[~inside]] = False
        return ok

    def branches_feasible(
        self,
        p0: Array,
        k0: npt.NDArray[np.int8],
        a0: IntArray,
        p1: Array,
        k1: npt.NDArray[np.int8],
        a1: IntArray,
    ) -> BoolArray:
        """Whether flying branches p0[i]→p1[i] of any length are feasible.

        ``k``/``a`` give each end's kind (AIR, PIPE, GROUND) and array (NO_ARRAY in the
        air or on the ground). Air↔air and standing↔air only (smoothing never makes
        rolling branches): a take-off or landing lies inside the cone above its standing
        end (Eq. 23) and ignores only that array's obstacles; every air end is where an
        air waypoint may be (:meth:`air_point_ok`).
        """
        m = p0.shape[0]
        ok = ~((k0 != AIR) & (k1 != AIR))
        trans01 = (k0 != AIR) & (k1 == AIR)
        trans10 = (k0 == AIR) & (k1 != AIR)
        trans = trans01 | trans10
        air = np.where(trans01[:, None], p1, p0)
        stand = np.where(trans01[:, None], p0, p1)
        if np.any(trans):
            ok[trans] &= self.cone_ok(air[trans], stand[trans])
            ok[trans] &= air[trans, 2] >= stand[trans, 2] + self.params.min_climb_m - 1e-9
        ok &= self.air_point_ok(air)
        if np.any(~trans):
            ok[~trans] &= self.air_point_ok(p1[~trans])
        touching = np.where(trans01, a0, np.where(trans10, a1, NO_ARRAY)).astype(np.int64)
        idx = np.flatnonzero(ok)
        if idx.size:
            clear = self.obstacles.segments_free(p0[idx], p1[idx], touching[idx])
            ok[idx[~clear]] = False
        out: BoolArray = ok & np.ones(m, dtype=bool)
        return out


def _grid_count(lo: float, hi: float, delta: float) -> int:
    span = (hi - lo) / delta
    if not math.isfinite(span):
        raise ScenarioError(
            f"planner.delta_m {delta:g} m over a workspace span of {hi - lo:g} m gives "
            "too many air nodes: raise planner.delta_m or shrink the workspace"
        )
    return math.floor(span + 1e-9) + 1


def _grid_axis(lo: float, hi: float, delta: float) -> Array:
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


def _offsets(radius_cells: float) -> IntArray:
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
    bytes_ = n_air * (96 + 24 * n_obs) + directed * 66 + min(directed, _CHUNK) * 40 * n_obs
    bytes_ += n_off * 3 * 8 * 4
    return n_air, directed, bytes_ / 2**20


def _pipe_stations(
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


# ---- exact heights above a standing node ----


def _quadratic_below_zero(qa: Array, qb: Array, qc: Array) -> tuple[Array, Array]:
    """The open interval where qa·h² + 2·qb·h + qc < 0 (qa ≥ 0); empty as (inf, -inf)."""
    disc = qb * qb - qa * qc
    ok = (qa > 1e-15) & (disc > 0)
    root = np.sqrt(np.where(ok, disc, 0.0))
    safe = np.where(ok, qa, 1.0)
    lo = np.where(ok, (-qb - root) / safe, np.inf)
    hi = np.where(ok, (-qb + root) / safe, -np.inf)
    return lo, hi


def blocked_heights(obstacles: Obstacles, base: Array, top: float) -> tuple[Array, Array]:
    """Per node and obstacle, the open interval of heights h above ``base`` where the point
    base + h·ẑ violates the obstacle's clearance (n×k lows and highs; low > high when it
    never does), in closed form.

    Eq. 22's forbidden set round a segment is a capsule (a cylinder of radius r_robot +
    r_obstacle + MoS with a sphere at each end); it is convex, so a vertical line meets
    it in one interval: the union of where it meets the two spheres and the cylinder
    between the end planes (each a quadratic in h). Boxes are slabs in z.
    """
    n = base.shape[0]
    lo_out = np.full((n, obstacles.n_obs), np.inf)
    hi_out = np.full((n, obstacles.n_obs), -np.inf)
    k = obstacles.n_seg
    if k and n:
        a, b, r = obstacles.seg_a, obstacles.seg_b, obstacles.seg_threshold
        r2 = (r * r)[None, :]
        lows: list[Array] = []
        highs: list[Array] = []
        for end in (a, b):  # the spheres: |w + h·ẑ|² < r²
            w = base[:, None, :] - end[None, :, :]
            lo, hi = _quadratic_below_zero(
                np.ones((n, k)), w[..., 2], np.einsum("nkd,nkd->nk", w, w) - r2
            )
            lows.append(lo)
            highs.append(hi)
        length = np.linalg.norm(b - a, axis=1)
        u = (b - a) / np.maximum(length, 1e-12)[:, None]
        w = base[:, None, :] - a[None, :, :]
        wu = np.einsum("nkd,kd->nk", w, u)
        perp_w = w - wu[..., None] * u[None, :, :]
        perp_z = np.array([0.0, 0.0, 1.0])[None, :] - u[:, 2:3] * u  # k×3
        lo, hi = _quadratic_below_zero(
            np.broadcast_to(np.einsum("kd,kd->k", perp_z, perp_z), (n, k)),
            np.einsum("nkd,kd->nk", perp_w, perp_z),
            np.einsum("nkd,nkd->nk", perp_w, perp_w) - r2,
        )
        # between the end planes: 0 < (w·u + h·u_z) < length
        uz = np.broadcast_to(u[:, 2], (n, k))
        flat = np.abs(uz) < 1e-12
        safe = np.where(flat, 1.0, uz)
        t0, t1 = -wu / safe, (length[None, :] - wu) / safe
        slab_lo = np.where(
            flat, np.where((wu > 0) & (wu < length), -np.inf, np.inf), np.minimum(t0, t1)
        )
        slab_hi = np.where(
            flat, np.where((wu > 0) & (wu < length), np.inf, -np.inf), np.maximum(t0, t1)
        )
        lows.append(np.maximum(lo, slab_lo))
        highs.append(np.minimum(hi, slab_hi))
        lo_all = np.full((n, k), np.inf)
        hi_all = np.full((n, k), -np.inf)
        for lo, hi in zip(lows, highs, strict=True):
            some = lo < hi
            lo_all = np.where(some, np.minimum(lo_all, lo), lo_all)
            hi_all = np.where(some, np.maximum(hi_all, hi), hi_all)
        lo_out[:, :k] = lo_all
        hi_out[:, :k] = hi_all
    if obstacles.n_box and n:
        blo, bhi = obstacles.box_lo, obstacles.box_hi
        over = np.all(
            (base[:, None, :2] > blo[None, :, :2]) & (base[:, None, :2] < bhi[None, :, :2]), axis=2
        )
        lo_out[:, k:] = np.where(over, blo[None, :, 2] - base[:, None, 2], np.inf)
        hi_out[:, k:] = np.where(over, bhi[None, :, 2] - base[:, None, 2], -np.inf)
    return lo_out, hi_out


def apex_heights(
    obstacles: Obstacles, base: Array, own: IntArray, top: float, min_climb_m: Array
) -> Array:
    """The lowest height ≥ ``min_climb_m`` above each standing node that clears Eq. 22 against
    every obstacle, reached by a vertical climb that clears everything but the node's own
    array; NaN where there is none below ``top``."""
    lo, hi = blocked_heights(obstacles, base, top)
    h = np.asarray(min_climb_m, dtype=float).copy()
    for _ in range(obstacles.n_obs + 1):
        # (a height within the slack of an interval's end counts as inside: pushed past it)
        inside = (lo <= h[:, None]) & (h[:, None] < hi + _SLACK_M)
        if not inside.any():
            break
        pushed = np.max(np.where(inside, hi, -np.inf), axis=1) + _SLACK_M
        h = np.where(inside.any(axis=1), pushed, h)
    others = ~obstacles.ignored_when_touching[own]
    climb_blocked = np.any(others & (lo < h[:, None]) & (hi > 0.0) & (lo < hi), axis=1)
    out: Array = np.where(climb_blocked | (h > top), np.nan, h)
    return out


# ---- Γ crossings ----


def _crossing_s(
    g: ArrayGeometry,
    peer: ArrayGeometry,
    obstacles: Obstacles,
    at_end: bool,
    margin: float,
    landed: float,
) -> float | None:
    """Arc length on ``g`` nearest its joint end where the base is clear of ``peer``'s pipes
    and legs (Eq. 22), but inside the standing range; None if no standing point is."""
    length = g.spec.length_m
    lo, hi = min(margin, length / 2), max(length - margin, length / 2)
    cols = np.flatnonzero(obstacles.seg_array == peer.index)

    def clear(s: Array) -> BoolArray:
        c = obstacles.clearance(station_position_e(g, s, landed))[:, cols]
        out: BoolArray = np.all(c >= 0.0, axis=1)
        return out

    n = max(2, math.ceil((hi - lo) / 0.01) + 1)
    # walk from the joint end of the standing range inwards
    s = np.linspace(hi, lo, n) if at_end else np.linspace(lo, hi, n)
    ok = clear(s)
    if not ok.any():
        return None
    first = int(np.argmax(ok))
    if first == 0:
        return float(s[0])
    blocked, free = float(s[first - 1]), float(s[first])
    for _ in range(50):
        mid = (blocked + free) / 2
        if clear(np.array([mid]))[0]:
            free = mid
        else:
            blocked = mid
    inward = -1.0 if at_end else 1.0
    return float(np.clip(free + inward * _SLACK_M, lo, hi))


@dataclass(frozen=True)
class _Joint:
    i: int
    j: int
    end_i: bool
    """True: the joint is at the far end of array i (s = length), False: at its start."""
    end_j: bool
    s_i: float
    s_j: float


def _plan_joints(
    scenario: Scenario,
    arrays: list[ArrayGeometry],
    obstacles: Obstacles,
    landed: float,
    too_steep: set[int],
) -> list[_Joint]:
    """Every Γ connection as a crossing, or a ScenarioError saying why it cannot be crossed."""
    p = scenario.planner
    gamma = scenario.gamma()
    max_slope = math.tan(math.radians(p.max_slope_deg))
    lo = np.asarray(scenario.workspace_min_e, dtype=float)
    hi = np.asarray(scenario.workspace_max_e, dtype=float)
    joints: list[_Joint] = []
    for gi in arrays:
        for gj in arrays:
            if gj.index <= gi.index or not gamma[gi.index][gj.index]:
                continue
            why = f"Γ connects arrays {gi.spec.name!r} and {gj.spec.name!r} but"
            for g in (gi, gj):
                if g.index in too_steep:
                    raise ScenarioError(
                        f"{why} {g.spec.name!r} is steeper than planner.max_slope_deg "
                        f"{p.max_slope_deg:g}°: the base cannot roll on it"
                    )
            ends = [(ei, ej) for ei in (False, True) for ej in (False, True)]

            def end_e(g: ArrayGeometry, at_end: bool) -> Array:
                out: Array = station_position_e(g, g.spec.length_m if at_end else 0.0, landed)[0]
                return out

            ei, ej = min(
                ends, key=lambda e: float(np.linalg.norm(end_e(gi, e[0]) - end_e(gj, e[1])))
            )
            a_end, b_end = end_e(gi, ei), end_e(gj, ej)
            gap = b_end - a_end
            connector = float(np.linalg.norm(gap))
            if connector > p.max_connector_m + 1e-9:
                raise ScenarioError(
                    f"{why} their nearest ends are {connector:.2f} m apart, more than "
                    f"planner.max_connector_m {p.max_connector_m:g} m"
                )
            if abs(gap[2]) > max_slope * math.hypot(gap[0], gap[1]) + 1e-9:
                raise ScenarioError(
                    f"{why} the connector between their ends climbs "
                    f"{math.degrees(math.atan2(abs(gap[2]), math.hypot(gap[0], gap[1]))):.1f}°, "
                    f"steeper than planner.max_slope_deg {p.max_slope_deg:g}°"
                )
            s_i = _crossing_s(gi, gj, obstacles, ei, p.end_margin_m, landed)
            s_j = _crossing_s(gj, gi, obstacles, ej, p.end_margin_m, landed)
            for g, peer, s in ((gi, gj, s_i), (gj, gi, s_j)):
                if s is None:
                    raise ScenarioError(
                        f"{why} no point of {g.spec.name!r} where the base can stand is clear "
                        f"of {peer.spec.name!r}'s pipes and legs (Eq. 22 needs "
                        f"r_robot + r_pipe + MoS = "
                        f"{p.r_robot_m + peer.pipe_radius_m + p.mos_m:.2f} m): "
                        "the arrays are too close side by side to be joined end to end"
                    )
            assert s_i is not None and s_j is not None
            poly = np.stack(
                [
                    station_position_e(gi, s_i, landed)[0],
                    a_end,
                    b_end,
                    station_position_e(gj, s_j, landed)[0],
                ]
            )
            if not np.all((poly >= lo - 1e-9) & (poly <= hi + 1e-9)):
                raise ScenarioError(f"{why} the crossing leaves the workspace")
            blocker = obstacles.first_blocker(poly[:-1], poly[1:], {gi.index, gj.index})
            if blocker is not None:
                raise ScenarioError(f"{why} the crossing between them meets {blocker}")
            joints.append(_Joint(gi.index, gj.index, ei, ej, s_i, s_j))
    return joints


def build_lattice(
    scenario: Scenario, landed_height_m: float = ROBOT_LANDED_HEIGHT_M
) -> HybridLattice:
    p = scenario.planner
    delta = p.delta_m
    lo = np.asarray(scenario.workspace_min_e, dtype=float)
    hi = np.asarray(scenario.workspace_max_e, dtype=float)
    if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
        raise ScenarioError("workspace_min_e and workspace_max_e must be finite")
    # ---- refuse a lattice too big for the robot before allocating any of it ----
    n_air_est, n_edges_est, mib = lattice_memory_estimate(scenario)
    if mib > p.max_memory_mib:
        raise ScenarioError(
            f"the lattice would need about {mib:,.0f} MiB ({n_air_est:,} air nodes, "
            f"{n_edges_est:,} branches), more than planner.max_memory_mib "
            f"{p.max_memory_mib:g}: raise planner.delta_m, lower planner.neighbour_radius_m "
            "or shrink the workspace"
        )
    if p.neighbour_radius_m < delta - 1e-9:
        raise ScenarioError(
            f"planner.neighbour_radius_m {p.neighbour_radius_m} m is below the grid width "
            f"delta_m {delta} m: the air grid has no branches"
        )
    arrays = site_geometry(scenario)
    obstacles = build_obstacles(scenario, arrays)
    e_roll = p.e_roll_j_per_m
    e_fly = e_roll * p.e_fly_over_e_roll
    notes: list[str] = []
    too_steep = {g.index for g in arrays if abs(g.spec.slope_deg) > p.max_slope_deg + 1e-9}
    joints = _plan_joints(scenario, arrays, obstacles, landed_height_m, too_steep)

    # ---- air grid (§IV-B) ----
    xs = _grid_axis(lo[0], hi[0], delta)
    ys = _grid_axis(lo[1], hi[1], delta)
    zs = _grid_axis(lo[2], hi[2], delta)
    zs = zs[zs >= lo[2] + landed_height_m - 1e-9]
    shape = (len(xs), len(ys), len(zs))
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    air_pos = np.stack([gx, gy, gz], axis=-1).reshape(-1, 3)
    del gx, gy, gz
    n_air = air_pos.shape[0]
    air_clear = obstacles.clearance(air_pos)
    air_free = obstacles.node_free(air_clear)

    # ---- pipe nodes and the ground node ----
    extra_by_array: dict[int, list[float]] = {}
    for ip in scenario.inspection_points:
        gi = next(g for g in arrays if g.spec.name == ip.array)
        extra_by_array.setdefault(gi.index, []).append(inspection_station_s(gi, ip.position_e))
    for jt in joints:
        extra_by_array.setdefault(jt.i, []).append(jt.s_i)
        extra_by_array.setdefault(jt.j, []).append(jt.s_j)
    sp_pos: list[Array] = []
    sp_array: list[int] = []
    sp_s: list[float] = []
    for g in arrays:
        st = _pipe_stations(g, delta, extra_by_array.get(g.index, []), p.end_margin_m)
        sp_pos.append(station_position_e(g, st, landed_height_m))
        sp_array.extend([g.index] * len(st))
        sp_s.extend(st.tolist())
    home_pos = np.asarray(scenario.home_e, dtype=float) + np.array([0.0, 0.0, landed_height_m])
    special_pos = np.concatenate([*sp_pos, home_pos[None, :]], axis=0)
    n_pipe = len(sp_array)
    n_special = n_pipe + 1
    special_array = np.array([*sp_array, NO_ARRAY], dtype=np.int64)
    special_kind = np.array([PIPE] * n_pipe + [GROUND], dtype=np.int8)
    special_clear = obstacles.clearance(special_pos)
    own = obstacles.ignored_when_touching[special_array]
    special_clear = np.where(own, np.inf, special_clear)
    special_free = obstacles.node_free(special_clear)
    special_free &= np.all((special_pos >= lo - 1e-9) & (special_pos <= hi + 1e-9), axis=1)
    for steep in too_steep:
        special_free[:n_pipe][np.array(sp_array) == steep] = False
        notes.append(
            f"array {arrays[steep].spec.name!r} is steeper than max_slope_deg "
            f"{p.max_slope_deg:g}°: no landing or rolling on it"
        )

    # ---- apex nodes: the exact lowest take-off point above each standing node ----
    stand_idx = np.flatnonzero(special_free)
    heights = apex_heights(
        obstacles,
        special_pos[stand_idx],
        special_array[stand_idx],
        float(hi[2] - special_pos[stand_idx, 2].min()) if stand_idx.size else 0.0,
        # at least min_climb_m up, and no lower than the cruise height when one is set
        np.maximum(p.min_climb_m, lo[2] + p.cruise_height_m - special_pos[stand_idx, 2]),
    )
    has_apex = np.isfinite(heights)
    apex_base = stand_idx[has_apex]
    apex_pos = special_pos[apex_base] + heights[has_apex][:, None] * np.array([0.0, 0.0, 1.0])
    inside = np.all(apex_pos <= hi + 1e-9, axis=1)
    apex_base, apex_pos = apex_base[inside], apex_pos[inside]
    n_apex = apex_base.size
    apex_first = n_air + n_special

    pos = np.concatenate([air_pos, special_pos, apex_pos], axis=0)
    kind = np.concatenate(
        [np.full(n_air, AIR, dtype=np.int8), special_kind, np.full(n_apex, AIR, dtype=np.int8)]
    )
    array_of = np.concatenate(
        [
            np.full(n_air, NO_ARRAY, dtype=np.int64),
            special_array,
            np.full(n_apex, NO_ARRAY, dtype=np.int64),
        ]
    )
    s_along = np.concatenate([np.zeros(n_air), np.array([*sp_s, 0.0]), np.zeros(n_apex)])
    free = np.concatenate([air_free, special_free, np.ones(n_apex, dtype=bool)])
    home = n_air + n_pipe

    if p.cruise_height_m > 0:
        # below the cruise height the robot only climbs or descends inside a cone
        low = air_pos[:, 2] < lo[2] + p.cruise_height_m - 1e-9
        tan_b = math.tan(math.radians(p.beta_deg))
        in_cone = np.zeros(n_air, dtype=bool)
        for v in special_pos:
            horiz = np.linalg.norm(air_pos[:, :2] - v[:2], axis=1)
            in_cone |= air_pos[:, 2] > v[2] + horiz / tan_b
        air_free &= ~low | in_cone
        free[:n_air] = air_free

    # ---- air ↔ air edges, one grid offset at a time ----
    radius = p.neighbour_radius_m
    offsets = _offsets(radius / delta)
    offsets = offsets[
        (offsets[:, 0] > 0)
        | ((offsets[:, 0] == 0) & (offsets[:, 1] > 0))
        | ((offsets[:, 0] == 0) & (offsets[:, 1] == 0) & (offsets[:, 2] > 0))
    ]
    flat = np.arange(n_air).reshape(shape)
    free3 = air_free.reshape(shape)
    min_clear = air_clear.min(axis=1) if air_clear.shape[1] else np.full(n_air, np.inf)
    clear3 = min_clear.reshape(shape)
    sure_src: list[IntArray] = []
    sure_dst: list[IntArray] = []
    maybe_src: list[IntArray] = []
    maybe_dst: list[IntArray] = []
    for di, dj, dk in offsets:
        length = delta * math.sqrt(di * di + dj * dj + dk * dk)
        s_sl = tuple(
            slice(max(0, -d), n - max(0, d)) for d, n in zip((di, dj, dk), shape, strict=True)
        )
        d_sl = tuple(
            slice(max(0, d), n - max(0, -d)) for d, n in zip((di, dj, dk), shape, strict=True)
        )
        both = free3[s_sl] & free3[d_sl]
        # Lipschitz bound: a segment whose endpoint clearances sum to more than its
        # length cannot reach any obstacle (Eq. 22 on every point of the branch)
        sure = both & (clear3[s_sl] + clear3[d_sl] > length)
        maybe = both & ~sure
        sure_src.append(flat[s_sl][sure])
        sure_dst.append(flat[d_sl][sure])
        maybe_src.append(flat[s_sl][maybe])
        maybe_dst.append(flat[d_sl][maybe])
    a_src = np.concatenate([np.zeros(0, dtype=np.int64), *sure_src])
    a_dst = np.concatenate([np.zeros(0, dtype=np.int64), *sure_dst])
    m_src_all = np.concatenate([np.zeros(0, dtype=np.int64), *maybe_src])
    m_dst_all = np.concatenate([np.zeros(0, dtype=np.int64), *maybe_dst])
    del sure_src, sure_dst, maybe_src, maybe_dst
    kept_src: list[IntArray] = [a_src]
    kept_dst: list[IntArray] = [a_dst]
    for c0 in range(0, m_src_all.size, _CHUNK):
        m_src, m_dst = m_src_all[c0 : c0 + _CHUNK], m_dst_all[c0 : c0 + _CHUNK]
        lengths = np.linalg.norm(air_pos[m_dst] - air_pos[m_src], axis=1)
        # only the obstacles the Lipschitz bound cannot clear need the exact check
        near = air_clear[m_src] + air_clear[m_dst] <= lengths[:, None]
        e_idx, o_idx = np.nonzero(near)
        ok_pair = obstacles.pair_free(air_pos[m_src[e_idx]], air_pos[m_dst[e_idx]], o_idx)
        ok = np.ones(m_src.shape[0], dtype=bool)
        np.logical_and.at(ok, e_idx, ok_pair)
        kept_src.append(m_src[ok])
        kept_dst.append(m_dst[ok])
    a_src = np.concatenate(kept_src)
    a_dst = np.concatenate(kept_dst)
    del m_src_all, m_dst_all, kept_src, kept_dst

    # ---- apex ↔ air and apex ↔ apex (flying, checked against everything) ----
    f_src: list[IntArray] = []
    f_dst: list[IntArray] = []
    for c0 in range(0, n_apex, 64):
        block = apex_pos[c0 : c0 + 64]
        d = np.linalg.norm(block[:, None, :] - air_pos[None, :, :], axis=2)
        bi, ai = np.nonzero(air_free[None, :] & (d <= radius + 1e-9) & (d > 1e-9))
        f_src.append(apex_first + c0 + bi)
        f_dst.append(ai)
    if n_apex:
        d2 = np.linalg.norm(apex_pos[:, None, :] - apex_pos[None, :, :], axis=2)
        i, j = np.nonzero(np.triu((d2 <= radius + 1e-9) & (d2 > 1e-9), k=1))
        f_src.append(apex_first + i)
        f_dst.append(apex_first + j)
    f_src_a = np.concatenate([np.zeros(0, dtype=np.int64), *f_src]).astype(np.int64)
    f_dst_a = np.concatenate([np.zeros(0, dtype=np.int64), *f_dst]).astype(np.int64)
    if f_src_a.size:
        ok = obstacles.segments_free(pos[f_src_a], pos[f_dst_a])
        if p.cruise_height_m > 0:
            ok &= free[f_dst_a]
        f_src_a, f_dst_a = f_src_a[ok], f_dst_a[ok]
    a_src = np.concatenate([a_src, f_src_a])
    a_dst = np.concatenate([a_dst, f_dst_a])
    air_len = np.linalg.norm(pos[a_dst] - pos[a_src], axis=1)

    # ---- transitions: air ↔ pipe / ground, inside the cone (Eq. 23) ----
    tan_beta = math.tan(math.radians(p.beta_deg))
    t_src: list[IntArray] = []
    t_dst: list[IntArray] = []
    usable = np.flatnonzero(free[n_air : n_air + n_special])
    if p.vertical_transitions:
        usable = usable[:0]  # only the vertical climbs to the apexes below
    for c0 in range(0, usable.size, 64):
        si = usable[c0 : c0 + 64]
        v = special_pos[si]
        d = np.linalg.norm(air_pos[None, :, :] - v[:, None, :], axis=2)
        horiz = np.linalg.norm(air_pos[None, :, :2] - v[:, None, :2], axis=2)
        bi, ai = np.nonzero(
            air_free[None, :]
            & (d <= radius + 1e-9)
            & (air_pos[None, :, 2] > v[:, None, 2] + horiz / tan_beta)
            & (air_pos[None, :, 2] >= v[:, None, 2] + p.min_climb_m - 1e-9)
        )
        t_src.append(n_air + si[bi])
        t_dst.append(ai)
    t_src_a = np.concatenate([np.zeros(0, dtype=np.int64), *t_src]).astype(np.int64)
    t_dst_a = np.concatenate([np.zeros(0, dtype=np.int64), *t_dst]).astype(np.int64)
    if t_src_a.size:
        ok = obstacles.segments_free(pos[t_src_a], pos[t_dst_a], array_of[t_src_a])
        t_src_a, t_dst_a = t_src_a[ok], t_dst_a[ok]
    # the vertical climb to each apex was checked when its height was computed
    t_src_a = np.concatenate([t_src_a, n_air + apex_base])
    t_dst_a = np.concatenate([t_dst_a, apex_first + np.arange(n_apex, dtype=np.int64)])
    t_len = np.linalg.norm(pos[t_dst_a] - pos[t_src_a], axis=1)

    # ---- rolling: along each array, and across each Γ joint ----
    r_src: list[int] = []
    r_dst: list[int] = []
    pipe_idx = n_air + np.arange(n_pipe)
    sp_array_a = special_array[:n_pipe]
    sp_s_a = np.array(sp_s, dtype=float)
    for g in arrays:
        if g.index in too_steep:
            continue
        nodes = pipe_idx[sp_array_a == g.index]
        r_src.extend(nodes[:-1].tolist())
        r_dst.extend(nodes[1:].tolist())
    r_src_a = np.array(r_src, dtype=np.int64)
    r_dst_a = np.array(r_dst, dtype=np.int64)
    if r_src_a.size:
        ok = free[r_src_a] & free[r_dst_a]
        ok &= obstacles.segments_free(pos[r_src_a], pos[r_dst_a], array_of[r_src_a])
        r_src_a, r_dst_a = r_src_a[ok], r_dst_a[ok]
    r_len = np.linalg.norm(pos[r_dst_a] - pos[r_src_a], axis=1)
    crossings: dict[tuple[int, int], Crossing] = {}
    c_src: list[int] = []
    c_dst: list[int] = []
    c_len: list[float] = []
    for jt in joints:
        gi, gj = arrays[jt.i], arrays[jt.j]
        na = int(pipe_idx[(sp_array_a == jt.i) & (np.abs(sp_s_a - jt.s_i) < 1e-6)][0])
        nb = int(pipe_idx[(sp_array_a == jt.j) & (np.abs(sp_s_a - jt.s_j) < 1e-6)][0])
        if not (free[na] and free[nb]):
            raise ScenarioError(
                f"Γ connects arrays {gi.spec.name!r} and {gj.spec.name!r} but the base cannot "
                "stand where the crossing begins (another obstacle or a no-fly zone is there)"
            )
        via = np.stack(
            [
                station_position_e(gi, gi.spec.length_m if jt.end_i else 0.0, landed_height_m)[0],
                station_position_e(gj, gj.spec.length_m if jt.end_j else 0.0, landed_height_m)[0],
            ]
        )
        poly = np.concatenate([pos[na][None], via, pos[nb][None]])
        length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
        fwd = Crossing(jt.i, jt.j, na, nb, via, np.array([jt.i, jt.j], dtype=np.int64), length)
        back = Crossing(jt.j, jt.i, nb, na, via[::-1].copy(), fwd.via_array[::-1].copy(), length)
        crossings[(na, nb)] = fwd
        crossings[(nb, na)] = back
        c_src.append(na)
        c_dst.append(nb)
        c_len.append(length)
    r_src_a = np.concatenate([r_src_a, np.array(c_src, dtype=np.int64)])
    r_dst_a = np.concatenate([r_dst_a, np.array(c_dst, dtype=np.int64)])
    r_len = np.concatenate([r_len, np.array(c_len, dtype=float)])

    # ---- CSR over both directions (Eq. 25 weights) ----
    src = np.concatenate([a_src, a_dst, t_src_a, t_dst_a, r_src_a, r_dst_a])
    dst = np.concatenate([a_dst, a_src, t_dst_a, t_src_a, r_dst_a, r_src_a])
    fly_w = np.concatenate([air_len, air_len, t_len, t_len]) * e_fly
    roll_w = np.concatenate([r_len, r_len]) * e_roll
    weight = np.concatenate([fly_w, roll_w])
    ekind = np.concatenate(
        [
            np.full(2 * a_src.size, EDGE_FLY, dtype=np.int8),
            np.full(2 * t_src_a.size, EDGE_TRANSITION, dtype=np.int8),
            np.full(2 * r_src_a.size, EDGE_ROLL, dtype=np.int8),
        ]
    )
    order = np.argsort(src, kind="stable")
    counts = np.bincount(src, minlength=pos.shape[0])
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    inspection_nodes: dict[str, int] = {}
    for ip in scenario.inspection_points:
        gi = next(g for g in arrays if g.spec.name == ip.array)
        s = inspection_station_s(gi, ip.position_e)
        cand = np.flatnonzero((array_of == gi.index) & (kind == PIPE))
        inspection_nodes[ip.name] = int(cand[np.argmin(np.abs(s_along[cand] - s))])

    return HybridLattice(
        scenario=scenario,
        params=p,
        landed_height_m=landed_height_m,
        arrays=arrays,
        obstacles=obstacles,
        grid_shape=shape,
        pos=pos,
        kind=kind,
        array_of=array_of,
        s_along_m=s_along,
        free=free,
        indptr=indptr,
        dst=dst[order],
        weight=weight[order],
        edge_kind=ekind[order],
        home=home,
        inspection_nodes=inspection_nodes,
        e_roll=e_roll,
        e_fly=e_fly,
        apex_of={int(n_air + b): int(apex_first + k) for k, b in enumerate(apex_base)},
        crossings=crossings,
        notes=notes,
    )
