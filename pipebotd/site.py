"""The site's geometry: the pipe arrays in {E}, their frames {P_i} and pipes as axis segments.

Pure (numpy, no I/O): built from the scenario, read by the planner, the scene the
recording shows, and the HIL's world model alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import PipeArray, Scenario
from pipebotd.frames import rot_z

Vec = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ArrayGeometry:
    """One pipe array in {E}: its frame {P_i} and its pipes as axis segments."""

    index: int
    spec: PipeArray
    origin_e: Vec
    rotation_e_p: npt.NDArray[np.float64]

    @property
    def pipe_radius_m(self) -> float:
        return self.spec.pipe_diameter_m / 2

    @property
    def pitch_m(self) -> float:
        """Centre-to-centre distance of adjacent pipes, D_pipe + S_pipe."""
        return self.spec.pitch_m()

    def pipe_offset_y(self, k: int) -> float:
        return self.spec.pipe_offset_y(k)

    def to_e(self, p_p: Vec | list[float]) -> Vec:
        out: Vec = self.origin_e + self.rotation_e_p @ np.asarray(p_p, dtype=float)
        return out

    def to_p(self, p_e: Vec | list[float]) -> Vec:
        out: Vec = self.rotation_e_p.T @ (np.asarray(p_e, dtype=float) - self.origin_e)
        return out

    def pipe_axis_e(self, k: int) -> tuple[Vec, Vec]:
        """Start and end of pipe k's axis in {E}."""
        slope = math.radians(self.spec.slope_deg)
        y = self.pipe_offset_y(k)
        z = -self.pipe_radius_m
        a = self.to_e([0.0, y, z])
        b = self.to_e(
            [self.spec.length_m * math.cos(slope), y, z + self.spec.length_m * math.sin(slope)]
        )
        return a, b

    def top_height_at(self, x_p: float) -> float:
        """Height in {E} of the pipes' top surface at distance x_p along the array."""
        return float(self.origin_e[2] + x_p * math.tan(math.radians(self.spec.slope_deg)))

    def half_width_m(self) -> float:
        return self.spec.half_width_m()

    def support_legs_e(self) -> list[tuple[Vec, Vec]]:
        """The support frames: a leg under each outer pipe at both ends, ground to pipe."""
        legs = []
        for x in (0.0, self.spec.length_m):
            for k in (0, self.spec.n_pipes - 1):
                top = self.to_e([x, self.pipe_offset_y(k), -self.spec.pipe_diameter_m])
                foot = top.copy()
                foot[2] = 0.0
                legs.append((foot, top))
        return legs

    def contains_xy(self, p_e: Vec, margin_m: float = 0.0) -> bool:
        p = self.to_p(p_e)
        return bool(
            -margin_m <= p[0] <= self.spec.length_m + margin_m
            and abs(p[1]) <= self.half_width_m() + margin_m
        )


def site_geometry(scenario: Scenario) -> list[ArrayGeometry]:
    return [
        ArrayGeometry(i, a, np.asarray(a.origin_e, dtype=float), rot_z(math.radians(a.yaw_deg)))
        for i, a in enumerate(scenario.arrays)
    ]
