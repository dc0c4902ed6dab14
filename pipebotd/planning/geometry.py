"""Batched distance queries for the feasibility checks of §IV-C (pure numpy).

Every function takes stacks of points or segments and returns one value per
row (or a row × obstacle matrix), so a whole batch of candidate branches is
checked in one call: the per-edge Python call is what makes planners slow.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_EPS = 1e-12


def point_segment_distance(p: Array, a: Array, b: Array) -> Array:
    """Distance from each point p (m×3) to each segment a→b (k×3): an m×k matrix (Eq. 22)."""
    ab = b - a  # k×3
    ab2 = np.maximum(np.einsum("kd,kd->k", ab, ab), _EPS)
    ap = p[:, None, :] - a[None, :, :]  # m×k×3
    t = np.clip(np.einsum("mkd,kd->mk", ap, ab) / ab2, 0.0, 1.0)
    closest = a[None, :, :] + t[:, :, None] * ab[None, :, :]
    d: Array = np.linalg.norm(p[:, None, :] - closest, axis=2)
    return d


def segment_segment_distance(p0: Array, p1: Array, q0: Array, q1: Array) -> Array:
    """Minimum distance between paired segments p0→p1 and q0→q1 (all m×3): m values.

    The clamped closed form for the closest points of two segments; both
    segments are assumed to have a positive length (path edges and pipe axes).
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.maximum(np.einsum("md,md->m", d1, d1), _EPS)
    e = np.maximum(np.einsum("md,md->m", d2, d2), _EPS)
    f = np.einsum("md,md->m", d2, r)
    c = np.einsum("md,md->m", d1, r)
    b = np.einsum("md,md->m", d1, d2)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * a * e
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0, 1))
    t = (b * s + f) / e
    low = t < 0.0
    high = t > 1.0
    s = np.where(low, np.clip(-c / a, 0, 1), np.where(high, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0.0, 1.0)
    cp = p0 + s[:, None] * d1
    cq = q0 + t[:, None] * d2
    out: Array = np.linalg.norm(cp - cq, axis=1)
    if np.any(parallel):
        # (Nearly) parallel segments are closest at an endpoint of one of them;
        # the closed form above picks s = 0, which can miss it by the tilt.
        k = parallel
        ends = np.minimum.reduce(
            [
                _point_segment(p0[k], q0[k], d2[k], e[k]),
                _point_segment(p1[k], q0[k], d2[k], e[k]),
                _point_segment(q0[k], p0[k], d1[k], a[k]),
                _point_segment(q1[k], p0[k], d1[k], a[k]),
            ]
        )
        out[k] = np.minimum(out[k], ends)
    return out


def _point_segment(x: Array, o: Array, d: Array, dd: Array) -> Array:
    u = np.clip(np.einsum("md,md->m", x - o, d) / dd, 0.0, 1.0)
    out: Array = np.linalg.norm(x - (o + u[:, None] * d), axis=1)
    return out


def point_box_distance(p: Array, lo: Array, hi: Array) -> Array:
    """Euclidean distance from points (m×3) to boxes [lo, hi] (k×3), 0 inside: m×k."""
    below = lo[None, :, :] - p[:, None, :]
    above = p[:, None, :] - hi[None, :, :]
    gap = np.maximum(np.maximum(below, above), 0.0)
    out: Array = np.linalg.norm(gap, axis=2)
    return out


def segment_hits_box(p0: Array, p1: Array, lo: Array, hi: Array) -> npt.NDArray[np.bool_]:
    """Whether each segment p0→p1 (m×3) meets its paired closed box [lo, hi] (m×3): slab test."""
    d = p1 - p0
    small = np.abs(d) < 1e-12
    safe_d = np.where(small, 1.0, d)
    t1 = (lo - p0) / safe_d
    t2 = (hi - p0) / safe_d
    t_near = np.where(small, -np.inf, np.minimum(t1, t2))
    t_far = np.where(small, np.inf, np.maximum(t1, t2))
    # a coordinate that does not move must already lie within its slab
    inside_slab = ~small | ((p0 >= lo) & (p0 <= hi))
    t_in = np.max(t_near, axis=1)
    t_out = np.min(t_far, axis=1)
    hit: npt.NDArray[np.bool_] = (
        np.all(inside_slab, axis=1) & (t_in <= t_out) & (t_out >= 0.0) & (t_in <= 1.0)
    )
    return hit
