"""The contour of two adjacent pipes as a three-segment curve (Eq. 13–15, Fig. 16).

The curve lies in the plane x = x0 across the pipes. In the gap's own coordinates
(y measured from the gap's centre line, z0 the height of the pipes' axes) it runs
under the first pipe's lower half (Eq. 13), across the gap at axis height (Eq. 14),
and under the second pipe's lower half (Eq. 15). ``gap_y0`` shifts y into {0}: once
the guide is at Eq. 10's d0 the gap's centre line sits at the shoulder's Y0.

Two parameters beyond the paper's, both neutral at their defaults here (0 and 180°):

- ``standoff_m`` runs the curve that far outside the surface: arcs of radius
  A + standoff about the same axes, the gap crossed S − 2·standoff wide. The TCP is the
  wrist centre at the end of a forearm of some thickness, so it cannot lie on the
  surface itself; the probe reads within its contact tolerance (hil/inspection.py).
- ``arc_deg`` is how much of each lower half the arcs sweep, from the gap side (180° at
  the axis height) round past the bottom. The elbow stays in the gap's plane (the upper
  arm pitches in X0Z0), so a forearm reaching from the gap to the far side of a pipe
  (Eq. 13 at t = 0, Eq. 15 at T_C) would cut through it: only a little past the bottom
  (270°) can be reached clear of the pipe (ArmControl.contour_arc_deg).
  The timing is unchanged: each arc takes its T_A or T_C − T_B for the shorter sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipebotd.frames import Vec

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl


@dataclass(frozen=True)
class PipeContour:
    """Eq. 13–15 with the experiment's parameters (§III-C) as defaults."""

    x0: float = 0.15
    z0: float = -0.2
    s_pipe_m: float = 0.1
    amplitude_m: float = 0.1
    t_a_s: float = 3.0
    t_b_s: float = 5.0
    t_c_s: float = 8.0
    gap_y0: float = 0.0
    """Y0 of the gap's centre line."""
    standoff_m: float = 0.0
    """Distance of the curve outside the pipes' surface (0: on it, as Eq. 13–15)."""
    arc_deg: float = 180.0
    """Sweep of each arc from the gap side (180: the whole lower half, as Eq. 13–15)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.t_a_s < self.t_b_s < self.t_c_s:
            raise ValueError("contour times must satisfy 0 < T_A < T_B < T_C")
        if not 0.0 < self.arc_deg <= 180.0:
            raise ValueError(f"arc_deg {self.arc_deg} must lie in (0, 180]")
        if not 0.0 <= 2.0 * self.standoff_m < self.s_pipe_m:
            raise ValueError(f"standoff {self.standoff_m} m must leave the gap open")

    @property
    def radius_m(self) -> float:
        """Radius of the arcs: A + standoff."""
        return self.amplitude_m + self.standoff_m

    @property
    def half_gap_m(self) -> float:
        """Half the gap crossing of Eq. 14: S/2 − standoff."""
        return self.s_pipe_m / 2.0 - self.standoff_m

    @classmethod
    def from_config(cls, cfg: ArmControl, gap_y0: float = 0.0) -> PipeContour:
        return cls(
            x0=cfg.contour_x0_m,
            z0=cfg.contour_z0_m,
            s_pipe_m=cfg.contour_s_pipe_m,
            amplitude_m=cfg.contour_amplitude_m,
            t_a_s=cfg.contour_t_a_s,
            t_b_s=cfg.contour_t_b_s,
            t_c_s=cfg.contour_t_c_s,
            gap_y0=gap_y0,
            standoff_m=cfg.contour_standoff_m,
            arc_deg=cfg.contour_arc_deg,
        )

    @property
    def duration_s(self) -> float:
        return self.t_c_s

    def position(self, t_s: float) -> Vec:
        """⁰r_ref(t); t is held to [0, T_C] (the curve's ends)."""
        t = min(max(t_s, 0.0), self.t_c_s)
        c = self.s_pipe_m / 2.0 + self.amplitude_m  # the axes at ±c from the gap's centre
        r, h = self.radius_m, self.half_gap_m
        arc = math.radians(self.arc_deg)
        if t < self.t_a_s:  # Eq. 13
            phase = math.pi - arc + arc * t / self.t_a_s
            y = c + r * math.cos(phase)
            z = self.z0 - r * math.sin(phase)
        elif t < self.t_b_s:  # Eq. 14
            y = h - 2.0 * h * (t - self.t_a_s) / (self.t_b_s - self.t_a_s)
            z = self.z0
        else:  # Eq. 15
            phase = arc * (t - self.t_b_s) / (self.t_c_s - self.t_b_s)
            y = -c + r * math.cos(phase)
            z = self.z0 - r * math.sin(phase)
        return np.array([self.x0, self.gap_y0 + y, z])

    def surface_normal_inward(self, t_s: float) -> Vec:
        """Unit vector from the contour point towards the surface it follows.

        Towards the pipe's axis on the arcs, straight up (+Z0) across the gap — the
        direction in which a contact tool would point.
        """
        t = min(max(t_s, 0.0), self.t_c_s)
        p = self.position(t)
        s, a = self.s_pipe_m, self.amplitude_m
        if t < self.t_a_s:
            centre = np.array([self.x0, self.gap_y0 + s / 2.0 + a, self.z0])
        elif t < self.t_b_s:
            return np.array([0.0, 0.0, 1.0])
        else:
            centre = np.array([self.x0, self.gap_y0 - s / 2.0 - a, self.z0])
        d = centre - p
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            return np.array([0.0, 0.0, 1.0])
        out: Vec = d / n
        return out

    def samples(self, period_s: float) -> list[tuple[float, Vec]]:
        """(t, ⁰r_ref) at the given period, both ends included."""
        n = round(self.t_c_s / period_s)
        return [(k * period_s, self.position(k * period_s)) for k in range(n + 1)]


@dataclass(frozen=True)
class CircleTrajectory:
    """The circle of the trajectory-accuracy benchmark (Table 4): radius A, period T.

    Lies in the plane spanned by the unit vectors ``u`` and ``v`` through ``centre_0``;
    starts at centre + A·u.
    """

    centre_0: tuple[float, float, float]
    radius_m: float = 0.2
    period_s: float = 6.0
    u: tuple[float, float, float] = (0.0, 1.0, 0.0)
    v: tuple[float, float, float] = (0.0, 0.0, 1.0)
    turns: float = 1.0

    @property
    def duration_s(self) -> float:
        return self.period_s * self.turns

    def position(self, t_s: float) -> Vec:
        t = min(max(t_s, 0.0), self.duration_s)
        phase = 2.0 * math.pi * t / self.period_s
        c = np.asarray(self.centre_0, dtype=float)
        out: Vec = c + self.radius_m * (
            math.cos(phase) * np.asarray(self.u, dtype=float)
            + math.sin(phase) * np.asarray(self.v, dtype=float)
        )
        return out
