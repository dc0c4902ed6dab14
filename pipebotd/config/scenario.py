"""The site: pipe arrays, supports, no-fly zones, home and inspection points (all in {E}).

{E} is the site frame of the total station: x = East, y = North, z = Height (m).
An array's frame {P_i} has its origin on the array's top centre-line at the end
where the pipes start (the nominal landing end), X along the pipes, Z up; a
point of the array is ``origin_e + R_z(yaw) @ (x, y, 0)``.
"""

from __future__ import annotations

import math
from typing import Annotated, NamedTuple, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Positive = Annotated[float, Field(gt=0)]


class Joint(NamedTuple):
    """Arrays i and j joined in Γ (Eq. 24): i's far end (at_end_i) or start meets j's."""

    i: int
    at_end_i: bool
    j: int
    at_end_j: bool


class _Model(BaseModel):
    """Strict: no coercion of strings to numbers or booleans, and every number finite."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class Defect(_Model):
    """A surface defect on one pipe, for the emulated inspection sensor."""

    pipe: Annotated[int, Field(ge=0)]
    x_m: Annotated[float, Field(ge=0)]
    """Position along the pipe, in {P_i} X."""
    angle_deg: Annotated[float, Field(ge=-180, le=360)] = 270.0
    """Around the pipe axis: 0 = +Y_P side, 90 = top, 270 = bottom (where defects gather)."""
    size_m: Positive = 0.02
    kind: str = "corrosion"


class PipeArray(_Model):
    name: str
    origin_e: Vec3
    """{P_i} origin in {E}: top centre-line at the start end of the pipes (m)."""
    yaw_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    """Direction of the pipes (X_P), counter-clockwise from East."""
    n_pipes: Annotated[int, Field(ge=2, le=12)] = 3
    length_m: Positive = 2.0
    pipe_diameter_m: Annotated[float, Field(gt=0, le=0.2)] = 0.2
    """The rolling base takes pipes up to 20 cm Ø (§II-C)."""
    gap_m: Positive = 0.1
    """Free separation between adjacent pipe surfaces, S_pipe."""
    slope_deg: Annotated[float, Field(ge=-45, le=45)] = 0.0
    """Inclination of the pipes along X_P (positive: rising)."""
    support_leg_radius_m: Annotated[float, Field(ge=0)] = 0.03
    """The support frames at both ends: legs from the ground to the pipes, modelled as cylinders."""
    defects: list[Defect] = []

    def pitch_m(self) -> float:
        """Centre-to-centre distance of adjacent pipes, D_pipe + S_pipe."""
        return self.pipe_diameter_m + self.gap_m

    def pipe_offset_y(self, k: int) -> float:
        """Y_P of pipe k's axis (pipes numbered 0… across the array, centred on X_P)."""
        return (k - (self.n_pipes - 1) / 2) * self.pitch_m()

    def half_width_m(self) -> float:
        """From the centre-line to the outer surface of the outer pipes, across the array."""
        return (self.n_pipes - 1) / 2 * self.pitch_m() + self.pipe_diameter_m / 2

    def end_top_e(self, at_end: bool) -> tuple[float, float, float]:
        """The top centre of one end in {E}: the start (x_P = 0) or the far end (x_P =
        length_m, as the emulated world measures it)."""
        x = self.length_m if at_end else 0.0
        yaw = math.radians(self.yaw_deg)
        ox, oy, oz = self.origin_e
        return (
            ox + x * math.cos(yaw),
            oy + x * math.sin(yaw),
            oz + x * math.tan(math.radians(self.slope_deg)),
        )

    def footprint_e(self) -> list[tuple[float, float]]:
        """The four corners of the array's horizontal footprint in {E} (x, y)."""
        yaw = math.radians(self.yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        run = self.length_m * math.cos(math.radians(self.slope_deg))
        w = self.half_width_m()
        ox, oy = self.origin_e[0], self.origin_e[1]
        return [
            (ox + c * x - s * y, oy + s * x + c * y)
            for x, y in ((0, -w), (run, -w), (run, w), (0, w))
        ]

    def height_range_e(self) -> tuple[float, float]:
        """Lowest pipe bottom and highest pipe top of the array in {E} z."""
        rise = self.length_m * math.sin(math.radians(self.slope_deg))
        top = self.origin_e[2]
        return (min(top, top + rise) - self.pipe_diameter_m, max(top, top + rise))

    @model_validator(mode="after")
    def _defects_on_pipes(self) -> Self:
        for d in self.defects:
            if d.pipe >= self.n_pipes:
                raise ValueError(f"defect on pipe {d.pipe} but the array has {self.n_pipes} pipes")
            if d.x_m > self.length_m:
                raise ValueError(f"defect at x={d.x_m} m beyond the pipe length {self.length_m} m")
        return self


class NoFlyZone(_Model):
    name: str = "no-fly"
    min_e: Vec3
    max_e: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if any(a >= b for a, b in zip(self.min_e, self.max_e, strict=True)):
            raise ValueError("no-fly zone min_e must be below max_e on every axis")
        return self


class InspectionPoint(_Model):
    name: str
    array: str
    """Name of the array the point lies on."""
    position_e: Vec3
    """The point in {E} on the array's top centre-line, above the gap to inspect."""
    gap: Annotated[int, Field(ge=0)] = 0
    """Which gap between adjacent pipes the arm reaches through (0 = between pipes 0 and 1)."""


class PlannerParams(_Model):
    """PP-HR parameters, Table 3 by default."""

    delta_m: Positive = 0.5
    mu: Positive = 10.0
    r_robot_m: Positive = 0.6
    mos_m: Annotated[float, Field(ge=0)] = 0.1
    beta_deg: Annotated[float, Field(gt=0, lt=90)] = 15.0
    e_fly_over_e_roll: Annotated[float, Field(ge=1)] = 3.0
    e_roll_j_per_m: Positive = 40.0
    """Absolute energy per metre rolled (J/m); flying costs e_fly_over_e_roll times more."""
    end_margin_m: Annotated[float, Field(ge=0)] = 0.25
    """Landing and rolling stations stay this far from an array's ends: the base must stand
    on the pipes (the base follower keeps 0.15 m; the rollers' half-wheelbase is 0.11 m).
    An inspection point inside the margin is refused; only a roll across a Γ joint passes it."""
    max_slope_deg: Annotated[float, Field(ge=0, le=45)] = 10.0
    max_iterations: Annotated[int, Field(gt=0)] = 600
    """PP-HR iterations per sub-path (each tree); the goal-directed connect step and the
    exact pass over the explored corridor reach the lattice optimum well within this."""
    neighbour_radius_m: Positive = 1.5
    cruise_height_m: Annotated[float, Field(ge=0)] = 0.0
    """Optional minimum flight height above ground; 0 leaves it to the lattice."""
    min_climb_m: Annotated[float, Field(ge=0)] = 0.3
    """A take-off climbs (a landing descends) at least this far straight up from where the
    robot stands, and further when Eq. 22 needs it: clear of the pad and the ground effect."""
    vertical_transitions: bool = True
    """Take-offs and landings go straight up and down between the standing point and the
    apex above it, as the autopilot flies them (PX4 AUTO.TAKEOFF and AUTO.LAND are
    vertical); False also allows any branch inside the β cone (Eq. 23)."""
    max_connector_m: Positive = 1.0
    """Longest connector between the joined ends of two arrays connected in Γ (Eq. 24)."""
    max_memory_mib: Annotated[float, Field(gt=0)] = 400.0
    """The lattice is refused, before anything is allocated, when its estimated size exceeds
    this (the Raspberry Pi has 1 GiB for everything)."""


class Scenario(_Model):
    name: str
    description: str = ""
    workspace_min_e: Vec3 = [0.0, 0.0, 0.0]
    workspace_max_e: Vec3 = [10.0, 10.0, 5.0]
    home_e: Vec3
    """Take-off and final landing point on the ground."""
    arrays: Annotated[list[PipeArray], Field(min_length=1)]
    connection: list[list[int]] | None = None
    """Γ (Eq. 24): 1 where the base can roll from array i to j; the identity if omitted."""
    no_fly: list[NoFlyZone] = []
    inspection_points: Annotated[list[InspectionPoint], Field(min_length=1)]
    planner: PlannerParams = PlannerParams()
    total_station_e: Vec3 = [0.0, -20.0, 1.5]
    """Where the total station stands (for line of sight), at least 20 m from the arrays (§V-A)."""

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        names = [a.name for a in self.arrays]
        if len(set(names)) != len(names):
            raise ValueError(f"array names must be unique: {names}")
        ip_names = [p.name for p in self.inspection_points]
        twice = sorted({n for n in ip_names if ip_names.count(n) > 1})
        if twice:
            raise ValueError(
                f"inspection point names must be unique: {', '.join(map(repr, twice))} "
                "given more than once"
            )
        lo, hi = self.workspace_min_e, self.workspace_max_e
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise ValueError("workspace_min_e must be below workspace_max_e on every axis")

        def inside(p: list[float]) -> bool:
            return all(a <= x <= b for a, x, b in zip(lo, p, hi, strict=True))

        if not inside(self.home_e):
            raise ValueError(f"home_e {self.home_e} is outside the workspace {lo}..{hi}")
        for p in self.inspection_points:
            if p.array not in names:
                raise ValueError(f"inspection point {p.name!r} names unknown array {p.array!r}")
            if not inside(p.position_e):
                raise ValueError(f"inspection point {p.name!r} is outside the workspace")
            arr = self.arrays[names.index(p.array)]
            if p.gap >= arr.n_pipes - 1:
                raise ValueError(
                    f"inspection point {p.name!r}: gap {p.gap} but array {arr.name!r} "
                    f"has only {arr.n_pipes - 1} gaps"
                )
        for a in self.arrays:
            zmin, zmax = a.height_range_e()
            corners = a.footprint_e()
            if any(not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]) for x, y in corners) or not (
                lo[2] <= zmin and zmax <= hi[2]
            ):
                raise ValueError(
                    f"array {a.name!r} is not entirely inside the workspace {lo}..{hi}"
                )
        for i, a in enumerate(self.arrays):
            for b in self.arrays[i + 1 :]:
                if _arrays_overlap(a, b):
                    raise ValueError(f"arrays {a.name!r} and {b.name!r} overlap")
        for z in self.no_fly:
            if all(zl <= x <= zh for zl, x, zh in zip(z.min_e, self.home_e, z.max_e, strict=True)):
                raise ValueError(f"home_e {self.home_e} lies inside no-fly zone {z.name!r}")
        for p in self.inspection_points:
            _on_centre_line(p, self.arrays[names.index(p.array)], self.planner.end_margin_m)
        n = len(self.arrays)
        if self.connection is not None:
            g = self.connection
            if len(g) != n or any(len(row) != n for row in g):
                raise ValueError(f"connection matrix Γ must be {n}×{n}")
            for i in range(n):
                if g[i][i] != 1:
                    raise ValueError("connection matrix Γ must have ones on its diagonal (Eq. 24)")
                for j in range(n):
                    if g[i][j] not in (0, 1):
                        raise ValueError("connection matrix Γ holds only 0 and 1")
                    if g[i][j] != g[j][i]:
                        raise ValueError(f"connection matrix Γ is not symmetric at ({i}, {j})")
        return self

    def gamma(self) -> list[list[int]]:
        n = len(self.arrays)
        if self.connection is None:
            return [[int(i == j) for j in range(n)] for i in range(n)]
        return [list(r) for r in self.connection]

    def joints(self) -> list[Joint]:
        """Each pair joined in Γ, at the ends nearest each other (where the base crosses)."""
        gamma = self.gamma()
        out: list[Joint] = []
        for i, a in enumerate(self.arrays):
            for j in range(i + 1, len(self.arrays)):
                if gamma[i][j]:
                    b = self.arrays[j]
                    ei, ej = min(
                        ((ei, ej) for ei in (False, True) for ej in (False, True)),
                        key=lambda e: math.dist(a.end_top_e(e[0]), b.end_top_e(e[1])),
                    )
                    out.append(Joint(i, ei, j, ej))
        return out

    def joined_ends(self, index: int) -> tuple[bool, bool]:
        """Whether array ``index``'s start and far end are joined to another array."""
        ends = [False, False]
        for jt in self.joints():
            if jt.i == index:
                ends[int(jt.at_end_i)] = True
            if jt.j == index:
                ends[int(jt.at_end_j)] = True
        return ends[0], ends[1]

    def joined_ends_by_name(self) -> dict[str, tuple[bool, bool]]:
        """``joined_ends`` of every array, by name."""
        return {a.name: self.joined_ends(i) for i, a in enumerate(self.arrays)}

    def array(self, name: str) -> PipeArray:
        for a in self.arrays:
            if a.name == name:
                return a
        raise KeyError(name)


def _arrays_overlap(a: PipeArray, b: PipeArray) -> bool:
    """Whether the pipes of two arrays would intersect: footprints and heights both overlap.

    Touching footprints (arrays end to end, as connected arrays are) do not count.
    """
    za, zb = a.height_range_e(), b.height_range_e()
    if za[1] <= zb[0] or zb[1] <= za[0]:
        return False
    pa, pb = a.footprint_e(), b.footprint_e()
    for poly in (pa, pb):  # separating axis theorem on the two rectangles
        for k in range(4):
            (x0, y0), (x1, y1) = poly[k], poly[(k + 1) % 4]
            nx, ny = y0 - y1, x1 - x0
            proj_a = [nx * x + ny * y for x, y in pa]
            proj_b = [nx * x + ny * y for x, y in pb]
            tol = 1e-9 * max(1.0, math.hypot(nx, ny))
            if max(proj_a) <= min(proj_b) + tol or max(proj_b) <= min(proj_a) + tol:
                return False
    return True


def _on_centre_line(p: InspectionPoint, a: PipeArray, end_margin_m: float) -> None:
    """An inspection point must lie on its array's top centre-line, within the pipes' length
    and at least ``end_margin_m`` (along the pipes) from either end, where the base stands."""
    yaw = math.radians(a.yaw_deg)
    dx, dy = p.position_e[0] - a.origin_e[0], p.position_e[1] - a.origin_e[1]
    x_p = math.cos(yaw) * dx + math.sin(yaw) * dy
    y_p = -math.sin(yaw) * dx + math.cos(yaw) * dy
    run = a.length_m * math.cos(math.radians(a.slope_deg))
    top = a.origin_e[2] + x_p * math.tan(math.radians(a.slope_deg))
    if not (-1e-6 <= x_p <= run + 1e-6):
        raise ValueError(
            f"inspection point {p.name!r} is {x_p:.3f} m along array {a.name!r}, "
            f"outside its pipes (0..{run:.3f} m)"
        )
    s_m = x_p / math.cos(math.radians(a.slope_deg))
    margin = min(end_margin_m, a.length_m / 2)
    if not (margin - 1e-6 <= s_m <= a.length_m - margin + 1e-6):
        raise ValueError(
            f"inspection point {p.name!r} is {s_m:.3f} m along array {a.name!r}, inside the "
            f"end margin (planner.end_margin_m {end_margin_m:g} m of {a.length_m:g} m pipes): "
            "the base cannot stand there"
        )
    if abs(y_p) > a.half_width_m():
        raise ValueError(
            f"inspection point {p.name!r} is {y_p:.3f} m off the centre-line of array {a.name!r}"
        )
    if abs(p.position_e[2] - top) > 0.1:
        raise ValueError(
            f"inspection point {p.name!r} is at z={p.position_e[2]} m but the top of array "
            f"{a.name!r} is at z={top:.3f} m there"
        )
