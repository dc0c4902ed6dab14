"""What the rolling base rolls on: the arrays' tops and the Γ connectors between them.

Each surface is a strip with its own frame: x along it from its start, y across, z up;
its top rises linearly along x (an array's slope, or a connector's climb). An array's
surface has the array's frame {P_i}. Γ (Eq. 24) joins two arrays at their nearest ends
(``Scenario.joints``, the planner's rule): the connector is a straight strip
from the top centre of one end to the top centre of the other, as wide as the narrower
array. At a joined end the base rolls on onto the next surface; at any other end it
stops ``end_margin`` short, as before. Arrays that abut (a connector shorter than a
millimetre) are joined to each other directly.

Deliberate simplification: the base's heading does not follow a bend by itself. Where
the next surface turns, the base enters it at its old heading and the base's own
steering (the path follower) has to turn it, which is the harder case for the follower.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import PipeArray, Scenario

Vec = npt.NDArray[np.float64]

ABUTTING_M = 1e-3
"""Ends closer than this are joined directly, with no connector between them."""


class ArrayGeometryLike(Protocol):
    """What a surface needs of an array's geometry (``pipebotd.hil.world.ArrayGeometry``)."""

    @property
    def spec(self) -> PipeArray: ...

    @property
    def rotation_e_p(self) -> npt.NDArray[np.float64]: ...

    def half_width_m(self) -> float: ...


@dataclass(frozen=True)
class Surface:
    """One strip the base can roll on, in {E}."""

    name: str
    origin_e: Vec
    """Top centre of the strip's start (x = 0)."""
    yaw_rad: float
    length_m: float
    """Horizontal length along x."""
    slope: float
    """dz/dx of the top."""
    half_width_m: float
    array_index: int | None
    """The array this is the top of; None for a connector."""
    links: tuple[int | None, int | None]
    """The surface (index in the world's list) joined at x = 0 and at x = length."""

    def to_p(self, p_e: Vec | Sequence[float]) -> Vec:
        d = np.asarray(p_e, dtype=float) - self.origin_e
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])

    def to_e(self, p_p: Vec | Sequence[float]) -> Vec:
        p = np.asarray(p_p, dtype=float)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out: Vec = self.origin_e + np.array([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])
        return out

    def top_height_at(self, x_p: float) -> float:
        return float(self.origin_e[2] + x_p * self.slope)

    def contains_xy(self, p_e: Vec | Sequence[float]) -> bool:
        dx, dy = float(p_e[0]) - float(self.origin_e[0]), float(p_e[1]) - float(self.origin_e[1])
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        x, y = c * dx + s * dy, -s * dx + c * dy
        return 0.0 <= x <= self.length_m and abs(y) <= self.half_width_m


def _end_e(a: ArrayGeometryLike, at_end: bool) -> Vec:
    return np.asarray(a.spec.end_top_e(at_end), dtype=float)


def site_surfaces(scenario: Scenario, arrays: Sequence[ArrayGeometryLike]) -> list[Surface]:
    """The arrays' tops (index i for array i), then one connector per joint in Γ."""
    links: list[list[int | None]] = [[None, None] for _ in arrays]
    connectors: list[tuple[str, Vec, Vec, float, int, int]] = []
    for i, ei, j, ej in scenario.joints():
        a, b = arrays[i], arrays[j]
        pa, pb = _end_e(a, ei), _end_e(b, ej)
        if math.hypot(*(pb - pa)[:2]) < ABUTTING_M:
            links[i][int(ei)], links[j][int(ej)] = j, i
            continue
        k = len(arrays) + len(connectors)
        links[i][int(ei)], links[j][int(ej)] = k, k
        width = min(a.half_width_m(), b.half_width_m())
        connectors.append((f"{a.spec.name}–{b.spec.name}", pa, pb, width, i, j))
    out = [
        Surface(
            name=a.spec.name,
            origin_e=_end_e(a, False),
            yaw_rad=math.atan2(a.rotation_e_p[1, 0], a.rotation_e_p[0, 0]),
            length_m=a.spec.length_m,
            slope=math.tan(math.radians(a.spec.slope_deg)),
            half_width_m=a.half_width_m(),
            array_index=i,
            links=(links[i][0], links[i][1]),
        )
        for i, a in enumerate(arrays)
    ]
    for name, pa, pb, width, i, j in connectors:
        d = pb - pa
        run = math.hypot(d[0], d[1])
        out.append(
            Surface(
                name=name,
                origin_e=pa,
                yaw_rad=math.atan2(d[1], d[0]),
                length_m=run,
                slope=float(d[2]) / run,
                half_width_m=width,
                array_index=None,
                links=(i, j),
            )
        )
    return out
