"""The obstacles of the hybrid lattice (§IV-C): pipe axes and support legs as segments
with their Eq. 22 clearance, and no-fly boxes inflated by r_robot + MoS.

A robot standing on, landing on or rolling along an array touches that array by design,
so each obstacle knows its array and a check can ignore the ones it touches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import Scenario
from pipebotd.planning.geometry import (
    point_box_distance,
    point_segment_distance,
    segment_hits_box,
    segment_segment_distance,
)
from pipebotd.site import ArrayGeometry

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

SLACK_M = 1e-7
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
