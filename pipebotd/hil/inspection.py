"""The emulated inspection sensor: what the probe at the TCP reads near the world's defects.

The probe reads 0 on sound pipe surface and rises towards 1 as it passes over a
configured defect (a Gaussian bump of the defect's size). Readings are only
meaningful in contact, i.e. when the TCP is within a few millimetres of a pipe
surface; off the surface the probe reads 0.
"""

from __future__ import annotations

import math

import numpy as np

from pipebotd.hil.world import ArrayGeometry, Vec

CONTACT_TOLERANCE_M = 0.02


def defect_position_e(g: ArrayGeometry, pipe: int, x_m: float, angle_deg: float) -> Vec:
    """A point on pipe ``pipe``'s surface: ``x_m`` along it, ``angle_deg`` around its axis
    (0 = +Y_P side, 90 = top, 270 = bottom)."""
    a = math.radians(angle_deg)
    r = g.pipe_radius_m
    p = [x_m, g.pipe_offset_y(pipe) + r * math.cos(a), -r + r * math.sin(a)]
    return g.to_e(p)


def distance_to_surface(g: ArrayGeometry, tcp_e: Vec) -> float:
    """Distance from a point to the nearest pipe surface of an array (negative inside a pipe)."""
    best = math.inf
    for k in range(g.spec.n_pipes):
        a, b = g.pipe_axis_e(k)
        ab = b - a
        t = float(np.clip(np.dot(tcp_e - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        d = float(np.linalg.norm(tcp_e - (a + t * ab))) - g.pipe_radius_m
        best = min(best, d)
    return best


def probe_reading(arrays: list[ArrayGeometry], tcp_e: Vec) -> float:
    reading = 0.0
    for g in arrays:
        if distance_to_surface(g, tcp_e) > CONTACT_TOLERANCE_M:
            continue
        for d in g.spec.defects:
            p = defect_position_e(g, d.pipe, d.x_m, d.angle_deg)
            dist = float(np.linalg.norm(tcp_e - p))
            reading = max(reading, math.exp(-((dist / d.size_m) ** 2)))
    return reading
