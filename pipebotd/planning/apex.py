"""The exact heights above a standing node (§IV-B, Eq. 22): where a vertical take-off or
landing may turn, computed in closed form rather than snapped to the δ grid.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipebotd.planning.obstacles import SLACK_M, Obstacles

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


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
        inside = (lo <= h[:, None]) & (h[:, None] < hi + SLACK_M)
        if not inside.any():
            break
        pushed = np.max(np.where(inside, hi, -np.inf), axis=1) + SLACK_M
        h = np.where(inside.any(axis=1), pushed, h)
    others = ~obstacles.ignored_when_touching[own]
    climb_blocked = np.any(others & (lo < h[:, None]) & (hi > 0.0) & (lo < hi), axis=1)
    out: Array = np.where(climb_blocked | (h > top), np.nan, h)
    return out
