"""The emulated probe's TCP in {E}, checked against computations that share none of its code."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebotd.config import load_scenario
from pipebotd.config.models import ArmControl
from pipebotd.config.scenario import Scenario
from pipebotd.control.arm import ArmGeometry, ArmJoints, ArmKinematics
from pipebotd.hil.inspection import (
    CONTACT_TOLERANCE_M,
    defect_position_e,
    probe_sense,
    tcp_position_e,
)
from pipebotd.hil.world import World

ARM = ArmControl()
SCENARIO = load_scenario(Path(__file__).parent.parent / "config/scenarios/paper-two-arrays.toml")


def set_pose(world: World, position_e: list[float], rpy: list[float], joints: ArmJoints) -> None:
    world.vehicle.position_e[:] = position_e
    world.vehicle.rpy_rad[:] = rpy
    for name, value in joints.items():
        world.joint(name).position = value


def axis_angle(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rodrigues' formula: a rotation written without the frames module."""
    k = np.asarray(axis, dtype=float)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def test_hand_computed_poses(paper_scenario: Scenario) -> None:
    world = World(paper_scenario)
    # Yaw 90° (facing North), arm hanging, guide at +0.1 m (to the body's left = West).
    set_pose(world, [1.0, 2.0, 3.0], [0.0, 0.0, math.pi / 2], ArmJoints(linear_guide=0.1))
    # {0}: shoulder (0, 0.1, -0.05), TCP 0.5 m below it: (0, 0.1, -0.55); in {B} + (0.25, 0, -0.1)
    # = (0.25, 0.1, -0.65); yawed 90° CCW: x_B → +y_E, y_B → −x_E.
    assert tcp_position_e(world) == pytest.approx([1.0 - 0.1, 2.0 + 0.25, 3.0 - 0.65], abs=1e-12)
    # Yaw 0, shoulder pitched 90°: the straight arm points forward (East).
    set_pose(world, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], ArmJoints(shoulder_pitch=math.pi / 2))
    assert tcp_position_e(world) == pytest.approx([1.0 + 0.25 + 0.5, 2.0, 3.0 - 0.15], abs=1e-12)
    # Rolled +90° about x_B (right side down): the body's −z points along +y_E.
    set_pose(world, [0.0, 0.0, 0.0], [math.pi / 2, 0.0, 0.0], ArmJoints())
    assert tcp_position_e(world) == pytest.approx([0.25, 0.65, 0.0], abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-math.pi, math.pi),
    st.floats(-0.28, 0.28),
    st.lists(st.floats(-2.5, 2.5), min_size=3, max_size=3),
)
def test_agrees_with_the_product_of_transforms(
    position: list[float],
    roll: float,
    pitch: float,
    yaw: float,
    d0: float,
    q: list[float],
) -> None:
    world = World(SCENARIO)
    joints = ArmJoints(d0, q[0], q[1], q[2])
    set_pose(world, position, [roll, pitch, yaw], joints)
    # Independent: Eq. 11's chain of joint transforms (not Eq. 8's closed form), and
    # the attitude as Rodrigues rotations about z, then the new y, then the new x.
    tcp_0 = ArmKinematics(ArmGeometry.from_config(ARM)).pose(joints)[:3, 3]
    r = axis_angle((0, 0, 1), yaw) @ axis_angle((0, 1, 0), pitch) @ axis_angle((1, 0, 0), roll)
    expected = np.asarray(position) + r @ (np.asarray(ARM.arm_base_b_m) + tcp_0)
    assert tcp_position_e(world) == pytest.approx(expected, abs=1e-9)


def test_the_probe_senses_the_defect_only_there(paper_scenario: Scenario) -> None:
    world = World(paper_scenario)
    g = world.arrays[0]
    d = paper_scenario.arrays[0].defects[0]
    defect = defect_position_e(g, d.pipe, d.x_m, d.angle_deg)
    assert defect == pytest.approx([3.0 + 1.9, 4.0, 1.5 - 0.2])  # pipe 1's bottom
    # Arm hanging: put the body so that the hanging TCP lands on the defect.
    hang_b = np.asarray(ARM.arm_base_b_m) + np.array([0.0, 0.0, -0.05 - 0.5])
    set_pose(world, list(defect - hang_b), [0.0, 0.0, 0.0], ArmJoints())
    reading, contact = probe_sense(world)
    assert reading == pytest.approx(1.0) and contact
    # 3 cm (one defect size) along the pipe: e^-1; 2.5 cm under the pipe: no contact.
    world.vehicle.position_e[0] += d.size_m
    assert probe_sense(world)[0] == pytest.approx(math.exp(-1.0))
    world.vehicle.position_e[0] -= d.size_m
    world.vehicle.position_e[2] -= CONTACT_TOLERANCE_M + 0.005
    assert probe_sense(world) == (0.0, False)
