"""The hybrid lattice of PP-HR (§IV-B, §IV-C): a 3-D air grid and 1-D pipe elements.

Nodes are positions of the robot's reference point (its centre of mass) in {E}:

- air nodes on a grid of width δ over the workspace (Eq. 20 counts them);
- pipe nodes every δ along each array's top centre-line (plus one at each end and
  at each inspection point), at ``top + robot_landed_height_m``: where the centre
  of mass sits when the rolling base stands on the pipes;
- one ground node at home, ``home_e + robot_landed_height_m``.

Edges join nodes closer than ``neighbour_radius_m``. An edge exists when it is
feasible (§IV-C): no point of it comes closer to a pipe axis than
r_robot + r_pipe + MoS (Eq. 22) or to a support leg than r_robot + r_leg + MoS;
it stays out of every no-fly box (inflated by r_robot + MoS) and inside the
workspace; an air↔pipe (or air↔ground) branch lies inside the cone of
half-angle β whose vertex is the pipe node (Eq. 23) and ignores the obstacles of
the array it lands on (the robot touches that array by design); a pipe↔pipe
branch stays on one array or joins the ends of two arrays connected in Γ (Eq. 24),
and no rolling happens on arrays steeper than ``max_slope_deg``. The cost of an
edge is Eq. 25: d·e_roll when rolling, d·e_fly when flying, take-offs and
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
from pipebotd.hil.world import ArrayGeometry, site_geometry
from pipebotd.planning.errors import PlanningError
from pipebotd.planning.geometry import (
    point_box_distance,
    point_segment_distance,
    segment_hits_box,
    segment_segment_distance,
)

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

MAX_DIRECTED_EDGES = 6_000_000
"""Keeps the graph within the Raspberry Pi's memory (about 100 MB of edge arrays)."""

ROBOT_LANDED_HEIGHT_M = 0.198
"""Default height of the body's reference point above the surface it stands on: the base's
0.174 m above the roller axes plus the Ø 48 mm rollers' radius (RobotGeometry), where the
autopilot, the total station and the emulated airframe put it."""

AIR, PIPE, GROUND = 0, 1, 2
EDGE_FLY, EDGE_TRANSITION, EDGE_ROLL = 0, 1, 2
NO_ARRAY = -1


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
    box_names: tuple[str, ...]
    ignored_when_touching: BoolArray
    """Row i: the obstacles of array i and of the arrays connected to it in Γ (Eq. 24),
    which a robot standing on array i touches by design; the last row (index -1,
    nothing touched) is all False."""

    @property
    def n_seg(self) -> int:
        return int(self.seg_a.shape[0])

    @property
    def n_box(self) -> int:
        return int(self.box_lo.shape[0])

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

    def segments_free(self, p0: Array, p1: Array, touching: IntArray | None = None) -> BoolArray:
        """Whether each segment p0[i]→p1[i] is clear of every obstacle.

        A branch that lands on, takes off from or rolls along array ``touching[i]``
        ignores that array's obstacles and those of the arrays connected to it.
        """
        m = p0.shape[0]
        k = self.n_seg + self.n_box
        if m == 0 or k == 0:
            return np.ones(m, dtype=bool)
        rows = np.repeat(np.arange(m), k)
        obs = np.tile(np.arange(k), m)
        if touching is not None:
            keep = ~self.ignored_when_touching[touching[rows], obs]
            rows, obs = rows[keep], obs[keep]
        ok = self.pair_free(p0[rows], p1[rows], obs)
        free = np.ones(m, dtype=bool)
        np.logical_and.at(free, rows, ok)
        return free


def build_obstacles(scenario: Scenario, arrays: list[ArrayGeometry]) -> Obstacles:
    p = scenario.planner
    a_list: list[Array] = []
    b_list: list[Array] = []
    thr: list[float] = []
    owner: list[int] = []
    for g in arrays:
        for k in range(g.spec.n_pipes):
            a, b = g.pipe_axis_e(k)
            a_list.append(a)
            b_list.append(b)
            thr.append(p.r_robot_m + g.pipe_radius_m + p.mos_m)  # Eq. 22
            owner.append(g.index)
        if g.spec.support_leg_radius_m > 0:
            for foot, top in g.support_legs_e():
                a_list.append(foot)
                b_list.append(top)
                thr.append(p.r_robot_m + g.spec.support_leg_radius_m + p.mos_m)
                owner.append(g.index)
    gamma = np.array(scenario.gamma(), dtype=bool)
    n_obs = len(owner) + len(scenario.no_fly)
    ignored = np.zeros((len(arrays) + 1, n_obs), dtype=bool)
    for i in range(len(arrays)):
        ignored[i, : len(owner)] = gamma[i, np.array(owner, dtype=np.int64)]
    margin = p.r_robot_m + p.mos_m
    lo = np.array([z.min_e for z in scenario.no_fly], dtype=float).reshape(-1, 3) - margin
    hi = np.array([z.max_e for z in scenario.no_fly], dtype=float).reshape(-1, 3) + margin
    return Obstacles(
        seg_a=np.array(a_list, dtype=float).reshape(-1, 3),
        seg_b=np.array(b_list, dtype=float).reshape(-1, 3),
        seg_threshold=np.array(thr, dtype=float),
        seg_array=np.array(owner, dtype=np.int64),
        box_lo=lo,
        box_hi=hi,
        box_names=tuple(z.name for z in scenario.no_fly),
        ignored_when_touching=ignored,
    )


@dataclass
class HybridLattice:
    """The feasible hybrid graph, in CSR form over all nodes (air nodes first)."""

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

    def branch_feasible(self, u: IntArray, v: IntArray) -> BoolArray:
        """Whether a flying branch u→v of any length is feasible (air↔air or a transition).

        Pipe↔pipe and ground↔pipe branches are never created by smoothing and are refused.
        """
        ku, kv = self.kind[u], self.kind[v]
        ok = self.free[u] & self.free[v]
        air_air = (ku == AIR) & (kv == AIR)
        trans_uv = (ku != AIR) & (kv == AIR)
        trans_vu = (ku == AIR) & (kv != AIR)
        ok &= air_air | trans_uv | trans_vu
        special = np.where(trans_uv, u, v)
        airn = np.where(trans_uv, v, u)
        trans = trans_uv | trans_vu
        if np.any(trans):
            cone = self.cone_ok(self.pos[airn[trans]], self.pos[special[trans]])
            ok[np.flatnonzero(trans)[~cone]] = False
        skip = np.where(trans, self.array_of[special], NO_ARRAY)
        idx = np.flatnonzero(ok)
        if idx.size:
            clear = self.obstacles.segments_free(self.pos[u[idx]], self.pos[v[idx]], skip[idx])
            ok[idx[~clear]] = False
        return ok


def _grid_axis(lo: float, hi: float, delta: float) -> Array:
    n = math.floor((hi - lo) / delta + 1e-9) + 1
    out: Array = lo + delta * np.arange(n, dtype=float)
    return out


def _offsets(radius_cells: float) -> IntArray:
    r = math.floor(radius_cells + 1e-9)
    rng = np.arange(-r, r + 1)
    o = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    n2 = (o**2).sum(axis=1)
    keep = (n2 > 0) & (n2 <= radius_cells**2 + 1e-9)
    out: IntArray = o[keep].astype(np.int64)
    return out


def _pipe_stations(
    g: ArrayGeometry, delta: float, extra_s: list[float], end_margin_m: float = 0.0
) -> Array:
    length = g.spec.length_m
    lo, hi = min(end_margin_m, length / 2), max(length - end_margin_m, length / 2)
    # The δ grid (so air nodes stand right above), without the stations near the ends.
    grid = [x for x in np.arange(0.0, length + 1e-9, delta).tolist() if lo - 1e-9 <= x <= hi + 1e-9]
    s = [*(grid or [length / 2]), *extra_s]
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


def build_lattice(
    scenario: Scenario, landed_height_m: float = ROBOT_LANDED_HEIGHT_M
) -> HybridLattice:
    p = scenario.planner
    delta = p.delta_m
    arrays = site_geometry(scenario)
    obstacles = build_obstacles(scenario, arrays)
    e_roll = p.e_roll_j_per_m
    e_fly = e_roll * p.e_fly_over_e_roll
    lo = np.asarray(scenario.workspace_min_e, dtype=float)
    hi = np.asarray(scenario.workspace_max_e, dtype=float)
    notes: list[str] = []

    # ---- air grid (§IV-B) ----
    xs = _grid_axis(lo[0], hi[0], delta)
    ys = _grid_axis(lo[1], hi[1], delta)
    zs = _grid_axis(lo[2], hi[2], delta)
    zs = zs[zs >= lo[2] + landed_height_m - 1e-9]
    shape = (len(xs), len(ys), len(zs))
    n_offsets = len(_offsets(p.neighbour_radius_m / delta))
    if int(np.prod(shape)) * n_offsets > MAX_DIRECTED_EDGES:
        raise PlanningError(
            f"the lattice would hold about {int(np.prod(shape)) * n_offsets:,} branches "
            f"({shape[0]}×{shape[1]}×{shape[2]} air nodes, {n_offsets} neighbours each): "
            "raise planner.delta_m, lower planner.neighbour_radius_m or shrink the workspace"
        )
    if n_offsets == 0:
        raise PlanningError(
            f"planner.neighbour_radius_m {p.neighbour_radius_m} m is below the grid width "
            f"delta_m {delta} m: the air grid has no branches"
        )
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    air_pos = np.stack([gx, gy, gz], axis=-1).reshape(-1, 3)
    n_air = air_pos.shape[0]
    air_clear = obstacles.clearance(air_pos)
    air_free = obstacles.node_free(air_clear)

    # ---- pipe nodes and the ground node ----
    ip_by_array: dict[int, list[float]] = {}
    for ip in scenario.inspection_points:
        gi = next(g for g in arrays if g.spec.name == ip.array)
        ip_by_array.setdefault(gi.index, []).append(inspection_station_s(gi, ip.position_e))
    sp_pos: list[Array] = []
    sp_array: list[int] = []
    sp_s: list[float] = []
    for g in arrays:
        st = _pipe_stations(g, delta, ip_by_array.get(g.index, []), p.end_margin_m)
        sp_pos.append(station_position_e(g, st, landed_height_m))
        sp_array.extend([g.index] * len(st))
        sp_s.extend(st.tolist())
    home_pos = np.asarray(scenario.home_e, dtype=float) + np.array([0.0, 0.0, landed_height_m])
    special_pos = np.concatenate([*sp_pos, home_pos[None, :]], axis=0)
    n_pipe = len(sp_array)
    special_array = np.array([*sp_array, NO_ARRAY], dtype=np.int64)
    special_kind = np.array([PIPE] * n_pipe + [GROUND], dtype=np.int8)
    special_clear = obstacles.clearance(special_pos)
    own = obstacles.ignored_when_touching[special_array]
    special_clear = np.where(own, np.inf, special_clear)
    special_free = obstacles.node_free(special_clear)
    special_free &= np.all((special_pos >= lo - 1e-9) & (special_pos <= hi + 1e-9), axis=1)
    too_steep = {g.index for g in arrays if abs(g.spec.slope_deg) > p.max_slope_deg + 1e-9}
    for steep in too_steep:
        special_free[:n_pipe][np.array(sp_array) == steep] = False
        notes.append(
            f"array {arrays[steep].spec.name!r} is steeper than max_slope_deg "
            f"{p.max_slope_deg:g}°: no landing or rolling on it"
        )

    pos = np.concatenate([air_pos, special_pos], axis=0)
    kind = np.concatenate([np.full(n_air, AIR, dtype=np.int8), special_kind])
    array_of = np.concatenate([np.full(n_air, NO_ARRAY, dtype=np.int64), special_array])
    s_along = np.concatenate([np.zeros(n_air), np.array([*sp_s, 0.0])])
    free = np.concatenate([air_free, special_free])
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
    a_src = np.concatenate(sure_src)
    a_dst = np.concatenate(sure_dst)
    m_src = np.concatenate(maybe_src)
    m_dst = np.concatenate(maybe_dst)
    if m_src.size:
        lengths = np.linalg.norm(air_pos[m_dst] - air_pos[m_src], axis=1)
        # only the obstacles the Lipschitz bound cannot clear need the exact check
        near = air_clear[m_src] + air_clear[m_dst] <= lengths[:, None]
        e_idx, o_idx = np.nonzero(near)
        ok_pair = obstacles.pair_free(air_pos[m_src[e_idx]], air_pos[m_dst[e_idx]], o_idx)
        ok = np.ones(m_src.shape[0], dtype=bool)
        np.logical_and.at(ok, e_idx, ok_pair)
        a_src = np.concatenate([a_src, m_src[ok]])
        a_dst = np.concatenate([a_dst, m_dst[ok]])
    air_len = np.linalg.norm(air_pos[a_dst] - air_pos[a_src], axis=1)

    # ---- transitions: air ↔ pipe / ground, inside the cone (Eq. 23) ----
    tan_beta = math.tan(math.radians(p.beta_deg))
    t_src: list[int] = []
    t_dst: list[int] = []
    for si in range(special_pos.shape[0]):
        node = n_air + si
        if not free[node]:
            continue
        v = special_pos[si]
        d = np.linalg.norm(air_pos - v, axis=1)
        horiz = np.linalg.norm(air_pos[:, :2] - v[:2], axis=1)
        cand = np.flatnonzero(
            air_free & (d <= radius + 1e-9) & (air_pos[:, 2] > v[2] + horiz / tan_beta)
        )
        t_src.extend([node] * len(cand))
        t_dst.extend(cand.tolist())
    t_src_a = np.array(t_src, dtype=np.int64)
    t_dst_a = np.array(t_dst, dtype=np.int64)
    if t_src_a.size:
        ok = obstacles.segments_free(pos[t_src_a], pos[t_dst_a], array_of[t_src_a])
        t_src_a, t_dst_a = t_src_a[ok], t_dst_a[ok]
    t_len = np.linalg.norm(pos[t_dst_a] - pos[t_src_a], axis=1)

    # ---- rolling: along each array, and between the ends of arrays connected in Γ ----
    r_src: list[int] = []
    r_dst: list[int] = []
    pipe_idx = n_air + np.arange(n_pipe)
    sp_array_a = special_array[:n_pipe]
    for g in arrays:
        if g.index in too_steep:
            continue
        nodes = pipe_idx[sp_array_a == g.index]
        r_src.extend(nodes[:-1].tolist())
        r_dst.extend(nodes[1:].tolist())
    gamma = scenario.gamma()
    max_slope = math.tan(math.radians(p.max_slope_deg))
    for gi in arrays:
        for gj in arrays:
            if gj.index <= gi.index or not gamma[gi.index][gj.index]:
                continue
            if gi.index in too_steep or gj.index in too_steep:
                continue
            ends_i = pipe_idx[sp_array_a == gi.index][[0, -1]]
            ends_j = pipe_idx[sp_array_a == gj.index][[0, -1]]
            for a in ends_i:
                for b in ends_j:
                    dv = pos[b] - pos[a]
                    horiz = float(np.hypot(dv[0], dv[1]))
                    if np.linalg.norm(dv) <= radius + 1e-9 and abs(dv[2]) <= max_slope * horiz:
                        r_src.append(int(a))
                        r_dst.append(int(b))
    r_src_a = np.array(r_src, dtype=np.int64)
    r_dst_a = np.array(r_dst, dtype=np.int64)
    if r_src_a.size:
        ok = free[r_src_a] & free[r_dst_a]
        ok &= obstacles.segments_free(pos[r_src_a], pos[r_dst_a], array_of[r_src_a])
        r_src_a, r_dst_a = r_src_a[ok], r_dst_a[ok]
    r_len = np.linalg.norm(pos[r_dst_a] - pos[r_src_a], axis=1)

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
        notes=notes,
    )
