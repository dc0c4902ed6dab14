"""The one physical world behind every emulator.

Pipes and frames come from the scenario; the vehicle is a rigid body in {E}
(x East, y North, z up) whose contact is the air, the ground, or the top of one
pipe array; the arm holds each joint's measured state; one clock drives all.
Emulators read and write this state through their own small interfaces
(``drivers/*/emulator.py`` declares what each needs) and the HIL launcher steps
the participants that own dynamics (the multirotor, the rolling base, the servos).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from pipebotd.config.scenario import Scenario
from pipebotd.hil.surfaces import site_surfaces
from pipebotd.site import Vec, site_geometry

Contact = Literal["air", "ground", "array"]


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
