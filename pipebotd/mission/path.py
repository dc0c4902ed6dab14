"""Turning a plan segment's waypoints into a stream of position setpoints (pure, no I/O).

The autopilot tracks offboard position setpoints; streaming a point that moves
along the polyline at the cruise speed keeps the vehicle on the planned path
(rather than letting PX4 cut corners between far-apart waypoints).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]


class PolylineFollower:
    """A carrot moving along ``waypoints`` at ``speed_m_s``, with yaw held constant."""

    def __init__(self, waypoints: Sequence[Sequence[float]], speed_m_s: float) -> None:
        if speed_m_s <= 0:
            raise ValueError("speed must be positive")
        pts = np.asarray(waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1:
            raise ValueError("waypoints must be a non-empty list of 3-D points")
        self.points = pts
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1) if len(pts) > 1 else np.zeros(0)
        self.cumulative = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self.cumulative[-1])
        self.speed_m_s = speed_m_s

    @property
    def duration_s(self) -> float:
        return self.length_m / self.speed_m_s

    def at_distance(self, s: float) -> Vec:
        s = min(max(s, 0.0), self.length_m)
        if self.length_m == 0.0:
            out: Vec = self.points[-1].copy()
            return out
        i = int(np.searchsorted(self.cumulative, s, side="right") - 1)
        i = min(i, len(self.points) - 2)
        d = self.cumulative[i + 1] - self.cumulative[i]
        f = 0.0 if d == 0 else (s - self.cumulative[i]) / d
        res: Vec = self.points[i] + f * (self.points[i + 1] - self.points[i])
        return res

    def at_time(self, t_s: float) -> Vec:
        return self.at_distance(t_s * self.speed_m_s)

    @property
    def end(self) -> Vec:
        out: Vec = self.points[-1].copy()
        return out


def distance(a: Sequence[float] | Vec, b: Sequence[float] | Vec) -> float:
    return float(math.dist(list(a), list(b)))
