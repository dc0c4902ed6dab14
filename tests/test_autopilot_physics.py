"""The hexarotor physics alone (no MAVLink): Eq. 18 mixing, Eq. 19 cascade, contact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.autopilot.emulator import Guidance
from drivers.autopilot.frames import enu_to_ned
from pipebotd.config.scenario import Scenario
from pipebotd.hil.multirotor import G, Hexarotor, HexarotorParams, Pid, mixing_matrix
from pipebotd.hil.world import World


def fly(world: World, seconds: float, dt_s: float = 0.01) -> None:
    for _ in range(round(seconds / dt_s)):
        world.step(dt_s)


def rig(scenario: Scenario) -> tuple[World, Guidance, Hexarotor]:
    world = World(scenario)
    guidance = Guidance()
    hexa = Hexarotor(world, guidance)
    world.add(hexa)
    return world, guidance, hexa


def test_mixing_matrix_has_the_structure_of_eq_18() -> None:
    p = HexarotorParams()
    m = mixing_matrix(p)
    d, ct = p.arm_length_m, p.thrust_coeff
    assert m[0] == pytest.approx([ct] * 6)
    assert m[1, :3] == pytest.approx([-d * ct, d * ct, d * ct / 2])
    assert abs(m[2, 2]) == pytest.approx(d * ct * math.sqrt(3) / 2)
    assert sorted(np.sign(m[3])) == [-1, -1, -1, 1, 1, 1]
    # Equal rotor speeds: pure thrust, no moment.
    u = m @ np.full(6, 400.0**2)
    assert u[1:] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert np.linalg.matrix_rank(m) == 4
    # Hover needs well under the rotors' maximum (the 3 kg payload margin).
    hover_omega_sq = p.mass_kg * G / (6 * ct)
    assert hover_omega_sq < 0.6 * p.omega_max_rad_s**2


def test_pid_is_eq_19() -> None:
    pid = Pid(kp=2.0, t_int_s=4.0, kd=0.5, integral_limit=10.0)
    assert pid.update(1.0, 0.1) == pytest.approx(2.0 * (1.0 + 0.1 / 4.0))
    assert pid.update(2.0, 0.1) == pytest.approx(2.0 * (2.0 + 0.3 / 4.0 + 0.5 * 10.0))


def test_starts_resting_on_the_ground_at_base_height(paper_scenario: Scenario) -> None:
    world, _guidance, hexa = rig(paper_scenario)
    fly(world, 1.0)
    v = world.vehicle
    assert v.contact == "ground" and v.array_index is None
    assert v.position_e[2] == pytest.approx(hexa.p.base_height_m)
    assert hexa.kinematics().on_support


def test_hovers_and_tracks_a_position_with_yaw(paper_scenario: Scenario) -> None:
    world, guidance, hexa = rig(paper_scenario)
    home = paper_scenario.home_e
    guidance.armed = guidance.lift = True
    guidance.position_ned = enu_to_ned([2.0, 2.0, 2.0], home)
    fly(world, 4.0)
    assert world.vehicle.contact == "air"
    assert world.vehicle.position_e == pytest.approx([2.0, 2.0, 2.0], abs=0.05)
    guidance.position_ned = enu_to_ned([4.0, 3.0, 2.5], home)
    guidance.yaw_rad = 0.0  # North
    fly(world, 8.0)
    assert world.vehicle.position_e == pytest.approx([4.0, 3.0, 2.5], abs=0.05)
    assert world.vehicle.rpy_rad[2] == pytest.approx(math.pi / 2, abs=0.05)
    assert np.linalg.norm(world.vehicle.velocity_e) < 0.05
    # While hovering the six rotors share the weight.
    assert hexa.mix[0] @ hexa.omega_sq == pytest.approx(hexa.p.mass_kg * G, rel=0.05)


def test_lands_on_the_top_of_an_array(paper_scenario: Scenario) -> None:
    world, guidance, hexa = rig(paper_scenario)
    home = paper_scenario.home_e
    guidance.armed = guidance.lift = True
    guidance.position_ned = enu_to_ned([4.0, 8.0, 2.5], home)  # over array 2
    fly(world, 8.0)
    n, e, _ = enu_to_ned([4.0, 8.0, 0.0], home)
    guidance.position_ned = (n, e, math.nan)
    guidance.velocity_ned = (0.0, 0.0, 0.7)  # PX4's land speed
    fly(world, 3.0)
    v = world.vehicle
    assert v.contact == "array" and v.array_index == 1
    assert v.position_e[2] == pytest.approx(1.5 + hexa.p.base_height_m)
    assert hexa.touchdown_speed_m_s == pytest.approx(0.7, abs=0.15)
    # Disarmed on the array: the rolling base's moves stand.
    guidance.armed = guidance.lift = False
    for _ in range(50):
        v.position_e[0] += 0.005
        world.step(0.01)
    assert v.position_e[0] == pytest.approx(4.0 + 0.25, abs=0.06)
    assert v.contact == "array"


def test_rolling_off_the_end_falls_to_the_ground(paper_scenario: Scenario) -> None:
    world, _guidance, hexa = rig(paper_scenario)
    v = world.vehicle
    v.position_e[:] = [4.9, 4.0, 1.5 + hexa.p.base_height_m]
    v.contact, v.array_index = "array", 0
    world.step(0.01)
    assert v.contact == "array"
    v.position_e[0] = 5.2  # past the pipes' end (the array is 2 m long from x = 3)
    world.step(0.01)
    assert v.contact == "air"
    fly(world, 1.5)
    assert v.contact == "ground"
    assert v.position_e[2] == pytest.approx(hexa.p.base_height_m)
