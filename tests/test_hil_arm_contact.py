"""The HIL's link–pipe contact: a link driven into a pipe is held there; the inspection isn't.

The arm's real servo emulators (HerkuleX and micro-servo chains, as the HIL builds them)
move the world's joints; goals go in through the servos' own command entry points (the
ones their byte protocols call), and the world is stepped at the launcher's 100 Hz.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from drivers.herkulex.codec import Ram, StatusError, TorqueMode, playtime_ticks
from drivers.herkulex.emulator import HerkulexEmulator
from drivers.microservo.codec import TorqueMode as MicroTorque
from drivers.microservo.emulator import MicroServoEmulator
from pipebotd.config.models import ArmControl
from pipebotd.config.scenario import Scenario
from pipebotd.control.arm import ArmJoints
from pipebotd.control.trajectory import TrajectoryGenerator
from pipebotd.hil.arm_contact import ArmContact
from pipebotd.hil.devices import _arm_buses
from pipebotd.hil.inspection import probe_sense
from pipebotd.hil.world import World
from pipebotd.mission.arm_ops import gap_centre_y_p, inspection_motions, kinematics

CFG = ArmControl()
DT = 0.01
# Base on array-1 (origin (3, 4, 1.5), pipes East) at x_P 1.5 over pipe 1, resting on
# the pipe tops: the contour plane x_P 1.5 + 0.25 + 0.15 is the defect's 1.9 m.
ON_ARRAY_E = [4.5, 4.0, 1.5 + 0.174 + 0.024]


class Rig:
    def __init__(self, scenario: Scenario, start: ArmJoints) -> None:
        self.t = 0.0
        self.world = World(scenario, clock=lambda: self.t)
        self.world.vehicle.position_e[:] = ON_ARRAY_E
        self.world.vehicle.contact = "array"
        self.world.vehicle.array_index = 0
        for name, value in start.items():
            self.world.joint(name).position = value
        _arm_buses(self.world, random.Random(1))
        parts = self.world.participants
        self.herkulex = next(p for p in parts if isinstance(p, HerkulexEmulator))
        self.micro = next(p for p in parts if isinstance(p, MicroServoEmulator))
        self.contact = next(p for p in parts if isinstance(p, ArmContact))
        for s in self.herkulex.servos.values():
            s.write_ram(Ram.TORQUE_CONTROL, bytes([TorqueMode.ON]))
        for m in self.micro.servos.values():
            m.set_torque(MicroTorque.ON)

    def send(self, goals: ArmJoints, playtime_s: float) -> None:
        g = goals.as_dict()
        for s in self.herkulex.servos.values():
            s.jog(s.model.rad_to_counts(g[s.joint]), 0, playtime_ticks(playtime_s))
        for m in self.micro.servos.values():
            m.set_goal(g[m.joint], playtime_s)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.t += DT
            self.world.step(DT)

    def joints(self) -> ArmJoints:
        return ArmJoints.from_mapping(
            {n: self.world.joint(n).position for n in ArmJoints().as_dict()}
        )

    def stream(self, gen: TrajectoryGenerator, each: list[float] | None = None) -> None:
        """The runner's 50 Hz loop: goals every period, the world at 100 Hz."""
        while (g := gen.step()) is not None:
            self.send(g.goals, g.playtime_s)
            self.run(gen.period_s)
            if each is not None:
                each.append(probe_sense(self.world)[0])


def gap0_d0(rig: Rig) -> float:
    array = rig.world.scenario.arrays[0]
    return gap_centre_y_p(array, 0) - CFG.arm_base_b_m[1] - CFG.shoulder_offset_0_m[1]


def test_a_forearm_driven_into_a_pipe_is_held_at_its_surface(paper_scenario: Scenario) -> None:
    start = ArmJoints(linear_guide=-0.15)  # straight down through gap 0
    rig = Rig(paper_scenario, start)
    assert gap0_d0(rig) == pytest.approx(-0.15)
    rig.run(0.2)
    assert rig.contact.events == []
    # Turn the elbow's plane towards pipe 1 (+Y), then flex the forearm up into it: at
    # 150° the wrist would sit 6 cm from the pipe's axis, well inside it.
    rig.send(ArmJoints(-0.15, 0.0, math.pi / 2, 0.0), 0.5)
    rig.run(0.7)
    assert rig.contact.events == []
    rig.send(ArmJoints(-0.15, 0.0, math.pi / 2, math.radians(150.0)), 1.0)
    rig.run(1.5)
    elbow = rig.world.joint("elbow")
    assert elbow.blocked
    assert rig.contact.held == {"elbow"}
    assert {e.link for e in rig.contact.events} == {"forearm"}
    assert all(e.joints == ("elbow",) for e in rig.contact.events)
    # Held where the forearm meets the pipe, short of the goal; nothing penetrates.
    assert math.radians(20.0) < elbow.position < math.radians(140.0)
    assert rig.contact.min_clearance_m > -0.002
    assert rig.contact.clearance(rig.world, rig.joints().as_dict()) >= 0.0
    # What the mission's collision detector sees: the TCP far from where it was sent.
    kin = kinematics(CFG)
    sent = kin.fk(-0.15, 0.0, math.pi / 2, math.radians(150.0))
    assert float(np.linalg.norm(kin.fk_joints(rig.joints()) - sent)) > CFG.collision_threshold_m
    # The servo pushes against the pipe: its PWM saturates until it reports an overload
    # and releases its torque; no longer pushing, it is no longer held.
    servo = next(s for s in rig.herkulex.servos.values() if s.joint == "elbow")
    assert servo.pwm == servo.u16(Ram.MAX_PWM)
    rig.run(2.0)
    assert servo.status_error & StatusError.OVERLOAD
    assert not elbow.blocked
    assert rig.contact.clearance(rig.world, rig.joints().as_dict()) >= 0.0
    # Recovered and driven back out, the elbow is free again.
    servo.write_ram(Ram.STATUS_ERROR, bytes([0, 0]))
    servo.write_ram(Ram.TORQUE_CONTROL, bytes([TorqueMode.ON]))
    rig.send(ArmJoints(-0.15, 0.0, math.pi / 2, 0.0), 1.0)
    rig.run(1.3)
    assert not elbow.blocked and rig.contact.held == set()
    assert elbow.position == pytest.approx(0.0, abs=0.01)


def test_the_default_inspection_is_never_blocked_and_reads_the_defect(
    paper_scenario: Scenario,
) -> None:
    rest = ArmJoints.from_mapping({k: math.radians(v) for k, v in CFG.rest_pose_deg.items()})
    rig = Rig(paper_scenario, rest)
    kin = kinematics(CFG)
    array = paper_scenario.arrays[0]
    motions = inspection_motions(CFG, kin, rest, 0.0, 0.0, gap_centre_y_p(array, 0), 2.0)
    readings: list[float] = []
    rig.stream(motions.deploy)
    rig.stream(motions.contour, readings)
    rig.stream(motions.retrieve(kin, CFG, rig.joints()))
    rig.run(0.5)
    assert rig.contact.events == []
    assert not any(j.blocked for j in rig.world.joints.values())
    assert 0.0 <= rig.contact.min_clearance_m < 0.01  # the forearm's end near the surface
    # The probe met the defect under pipe 1 (270°) on the first arc.
    assert max(readings) > 0.3
    # And the arm is back at rest.
    np.testing.assert_allclose(
        [rig.world.joint(n).position for n in ("shoulder_pitch", "elbow")],
        [rest.shoulder_pitch, rest.elbow],
        atol=0.01,
    )
