"""The one physical world behind every emulator.

Pipes and frames come from the scenario; the vehicle is a rigid body in {E}
(x East, y North, z up) whose contact is the air, the ground, or the top of one
pipe array; the arm holds each joint's measured state; one clock drives all.
Emulators read and write this state through their own small interfaces
(``drivers/*/emulator.py`` declares what each needs) and the HIL launcher steps
the participants that own dynamics (the multirotor, the rolling base, the servos).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import PipeArray, Scenario
from pipebotd.hil.surfaces import site_surfaces

Vec = npt.NDArray[np.float64]
Contact = Literal["air", "ground", "array"]


def rot_z(yaw_rad: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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


@dataclass
class VehicleState:
    """The multirotor's rigid body in {E}; attitude as roll/pitch/yaw (yaw CCW from East)."""

    position_e: Vec = field(default_factory=lambda: np.zeros(3))
    velocity_e: Vec = field(default_factory=lambda: np.zeros(3))
    rpy_rad: Vec = field(default_factory=lambda: np.zeros(3))
    rates_rad_s: Vec = field(default_factory=lambda: np.zeros(3))
    contact: Contact = "ground"
    array_index: int | None = None
    """Which array the vehicle rests on, when contact == "array" (None on a Γ connector)."""
    surface_index: int | None = None
    """Which of ``World.surfaces`` it rests on, when contact == "array"."""
    at_array_end: bool = False
    """Set by the rolling base when it stopped at an end of the array."""


@dataclass
class JointState:
    position: float = 0.0
    velocity: float = 0.0
    blocked: bool = False
    """The joint is held by an obstacle: the ``block_joint`` fault switch, or a link pressed
    against a pipe (pipebotd/hil/arm_contact.py)."""
    blocked_at: float | None = None
    desired: float | None = None
    """Where the servo drives the joint now (its setpoint), written by the servo emulators."""


class Participant(Protocol):
    """Anything with dynamics the launcher steps at a fixed rate."""

    def step(self, world: World, dt_s: float) -> None: ...


class World:
    def __init__(self, scenario: Scenario, clock: Callable[[], float] = time.monotonic) -> None:
        self.scenario = scenario
        self.arrays = site_geometry(scenario)
        self.surfaces = site_surfaces(scenario, self.arrays)
        """The arrays' tops (index i for array i), then the Γ connectors."""
        self.vehicle = VehicleState(position_e=np.asarray(scenario.home_e, dtype=float))
        self.joints: dict[str, JointState] = {}
        self.participants: list[Participant] = []
        self._clock = clock
        self.t0 = clock()
        self.prism_blocked = False
        """Fault switch: line of sight from the total station to the prism is blocked."""

    @property
    def time_s(self) -> float:
        return self._clock() - self.t0

    def joint(self, name: str) -> JointState:
        return self.joints.setdefault(name, JointState())

    def add(self, participant: Participant) -> None:
        self.participants.append(participant)

    def step(self, dt_s: float) -> None:
        for p in self.participants:
            p.step(self, dt_s)

    def array_below(self, p_e: Vec) -> ArrayGeometry | None:
        """The array whose footprint holds p_e's horizontal position, if any."""
        for a in self.arrays:
            if a.contains_xy(p_e):
                return a
        return None

    def snapshot(self) -> dict[str, object]:
        v = self.vehicle
        return {
            "t_s": self.time_s,
            "position_e": v.position_e.tolist(),
            "velocity_e": v.velocity_e.tolist(),
            "rpy_rad": v.rpy_rad.tolist(),
            "contact": v.contact,
            "array_index": v.array_index,
            "surface": None if v.surface_index is None else self.surfaces[v.surface_index].name,
            "at_array_end": v.at_array_end,
            "joints": {
                k: {"position": j.position, "blocked": j.blocked} for k, j in self.joints.items()
            },
            "prism_blocked": self.prism_blocked,
        }
