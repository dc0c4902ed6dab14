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
from pipebotd.planning.apex import apex_heights, blocked_heights
from pipebotd.planning.errors import ScenarioError
from pipebotd.planning.joints import Crossing, plan_joints
from pipebotd.planning.nodes import (
    CHUNK,
    grid_axis,
    grid_offsets,
    inspection_station_s,
    lattice_memory_estimate,
    pipe_stations,
    station_position_e,
)
from pipebotd.planning.obstacles import Obstacles, build_obstacles
from pipebotd.site import ArrayGeometry, site_geometry

__all__ = [
    "AIR",
    "EDGE_FLY",
    "EDGE_ROLL",
    "EDGE_TRANSITION",
    "GROUND",
    "NO_ARRAY",
    "PIPE",
    "ROBOT_LANDED_HEIGHT_M",
    "Crossing",
    "HybridLattice",
    "Obstacles",
    "apex_heights",
    "blocked_heights",
    "build_lattice",
    "build_obstacles",
    "inspection_station_s",
    "lattice_memory_estimate",
    "station_position_e",
]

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
    joints = plan_joints(scenario, arrays, obstacles, landed_height_m, too_steep)

    # ---- air grid (§IV-B) ----
    xs = grid_axis(lo[0], hi[0], delta)
    ys = grid_axis(lo[1], hi[1], delta)
    zs = grid_axis(lo[2], hi[2], delta)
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
        st = pipe_stations(g, delta, extra_by_array.get(g.index, []), p.end_margin_m)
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
    offsets = grid_offsets(radius / delta)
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
    for c0 in range(0, m_src_all.size, CHUNK):
        m_src, m_dst = m_src_all[c0 : c0 + CHUNK], m_dst_all[c0 : c0 + CHUNK]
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
