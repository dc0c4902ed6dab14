"""Γ joints in the emulated world: the base rolls over a joined end onto the next array."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.autopilot.emulator import Guidance
from drivers.autopilot.frames import rotation_from_rpy
from drivers.rolling_base.emulator import RollingBaseEmulator, RollingBaseModel
from pipebotd.config import load_scenario
from pipebotd.config.scenario import Scenario
from pipebotd.hil.multirotor import Hexarotor
from pipebotd.hil.world import World

ROOT = Path(__file__).resolve().parents[1]
YARD = ROOT / "config" / "scenarios" / "yard-four-racks.toml"


@pytest.fixture
def yard() -> Scenario:
    return load_scenario(YARD)


def place(world: World, array: int, x_p: float, psi_rad: float = 0.0) -> None:
    arr = world.arrays[array]
    v = world.vehicle
    v.position_e = arr.to_e([x_p, 0.0, 0.174])
    v.position_e[2] = arr.top_height_at(x_p) + 0.174
    v.rpy_rad = np.array([0.0, 0.0, math.radians(arr.spec.yaw_deg) + psi_rad])
    v.contact = "array"
    v.array_index = array
    v.surface_index = array


def roll(world: World, emu: RollingBaseEmulator, speed: float, seconds: float) -> None:
    emu.state = emu.state.ENABLED
    emu.speed_cmd_m_s, emu.steering_cmd_rad = speed, 0.0
    for _ in range(round(seconds / 0.01)):
        world.step(0.01)
        emu.step(world, 0.01)


def test_a_joint_in_gamma_is_a_connector_between_the_nearest_ends(yard: Scenario) -> None:
    world = World(yard)
    names = [s.name for s in world.surfaces]
    assert names == ["rack-A", "rack-B", "rack-C", "rack-D", "rack-A–rack-B"]
    a, b, c, _, joint = world.surfaces
    assert a.links == (None, 4) and b.links == (4, None) and c.links == (None, None)
    assert joint.links == (0, 1) and joint.array_index is None
    assert joint.length_m == pytest.approx(0.35)  # rack-A's end to rack-B's start
    np.testing.assert_allclose(joint.to_e([joint.length_m, 0.0, 0.0]), b.origin_e, atol=1e-9)


def test_the_base_rolls_over_the_joint_onto_the_next_array_and_back(yard: Scenario) -> None:
    world = World(yard)
    world.add(Hexarotor(world, Guidance()))  # disarmed: it keeps the vehicle on its support
    place(world, 0, 2.5)
    ideal = RollingBaseModel(accel_m_s2=1e9, steering_slew_deg_s=1e9)
    emu = RollingBaseEmulator(world, model=ideal)
    v = world.vehicle
    seen: list[str | None] = []
    emu.state = emu.state.ENABLED
    emu.speed_cmd_m_s = 0.15
    for _ in range(800):  # 8 s at 0.15 m/s: 1.2 m, from x_P 2.5 on rack-A over the joint
        world.step(0.01)
        emu.step(world, 0.01)
        name = None if v.surface_index is None else world.surfaces[v.surface_index].name
        if not seen or seen[-1] != name:
            seen.append(name)
    assert seen == ["rack-A", "rack-A–rack-B", "rack-B"]
    assert v.contact == "array" and v.array_index == 1 and not v.at_array_end
    # straight on at rack-A's heading: 1.2 m from x_P 2.5 is 0.35 m past the connector
    b = world.arrays[1]
    p = b.to_p(v.position_e)
    assert math.hypot(p[0], p[1]) == pytest.approx(2.5 + 1.2 - 3.35, abs=0.01)
    assert v.position_e[2] == pytest.approx(b.top_height_at(float(p[0])) + 0.174, abs=1e-6)
    # and back the same way, onto rack-A
    roll(world, emu, -0.15, 8.0)
    assert v.array_index == 0 and world.surfaces[v.surface_index or 0].name == "rack-A"
    assert world.arrays[0].to_p(v.position_e)[0] == pytest.approx(2.5, abs=0.01)


def test_an_end_joined_to_nothing_still_stops_the_base(yard: Scenario) -> None:
    world = World(yard)
    place(world, 1, 2.5)  # rack-B: its far end is joined to nothing
    emu = RollingBaseEmulator(world)
    roll(world, emu, 0.15, 6.0)
    v = world.vehicle
    assert v.at_array_end and v.array_index == 1
    assert world.arrays[1].to_p(v.position_e)[0] == pytest.approx(3.0 - 0.11, abs=1e-6)


@pytest.mark.parametrize(
    ("heading_deg", "roll_deg", "pitch_deg"), [(0, 0, -6), (180, 0, 6), (90, -6, 0)]
)
def test_a_base_on_a_sloped_rack_rests_level_with_its_pipes(
    yard: Scenario, heading_deg: float, roll_deg: float, pitch_deg: float
) -> None:
    """rack-D rises 6° East. Facing uphill the nose is up (pitch < 0 in FLU/ENU); across
    the slope facing North the left (West) side is the low side (roll < 0). Level, the arm met
    the pipes 3 cm off at the contour (the yard dry-run's IP-D1 collision)."""
    world = World(yard)
    world.add(Hexarotor(world, Guidance()))
    place(world, 3, 1.5, math.radians(heading_deg))
    world.step(0.01)
    v = world.vehicle
    assert v.contact == "array" and v.array_index == 3
    assert math.degrees(v.rpy_rad[0]) == pytest.approx(roll_deg, abs=1e-6)
    assert math.degrees(v.rpy_rad[1]) == pytest.approx(pitch_deg, abs=1e-6)
    # the base's z axis is the surface's normal
    r = np.array(rotation_from_rpy(*v.rpy_rad))
    slope = math.tan(math.radians(6.0))
    np.testing.assert_allclose(r[:, 2], np.array([-slope, 0.0, 1.0]) / math.hypot(slope, 1.0))
