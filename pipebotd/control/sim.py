"""The 50 Hz arm loop run against the servo model, without I/O.

This is what the daemon's async runner does each period — send the generator's goals,
read the servos back, feed the collision detector, hold on a trip — written as a plain
loop over ``servo_model.ArmServos`` so tests and ``tools/bench/arm_accuracy.py`` can run it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipebotd.control.arm import ArmJoints, ArmKinematics
from pipebotd.control.collision import CollisionDetector, CollisionTrip
from pipebotd.control.servo_model import ArmServos
from pipebotd.control.trajectory import TrajectoryGenerator
from pipebotd.frames import Vec


@dataclass
class TrackingRun:
    t_s: list[float] = field(default_factory=list)
    r_ref_0: list[Vec] = field(default_factory=list)
    r_measured_0: list[Vec] = field(default_factory=list)
    epsilon_tcp_m: list[float] = field(default_factory=list)
    fine_t_s: list[float] = field(default_factory=list)
    fine_joints: list[dict[str, float]] = field(default_factory=list)
    """Unquantised joint positions at the servo-model rate (for speeds, accelerations)."""
    trip: CollisionTrip | None = None
    commands: int = 0

    def errors(self) -> Vec:
        return np.asarray(self.epsilon_tcp_m, dtype=float)


def run_tracking(
    kinematics: ArmKinematics,
    generator: TrajectoryGenerator,
    servos: ArmServos,
    detector: CollisionDetector | None = None,
    *,
    substeps: int = 20,
    settle_s: float = 0.0,
    record_fine: bool = False,
) -> TrackingRun:
    """Run the generator to its end (plus ``settle_s``) or until the detector trips."""
    run = TrackingRun()
    period = generator.period_s
    dt = period / substeps
    last = None
    t = 0.0
    extra = round(settle_s / period)
    k = 0
    while True:
        g = generator.step()
        if g is not None:
            servos.command(g.goals.as_dict(), g.playtime_s)
            run.commands += 1
            last = g
        elif k >= extra:
            break
        else:
            k += 1
        assert last is not None
        ref = last.r_ref_0 if g is not None else last.r_goal_0
        meas = ArmJoints.from_mapping(servos.measured())
        r_meas = kinematics.fk_joints(meas)
        run.t_s.append(t)
        run.r_ref_0.append(np.asarray(ref, dtype=float))
        run.r_measured_0.append(r_meas)
        run.epsilon_tcp_m.append(float(np.linalg.norm(np.asarray(ref) - r_meas)))
        if detector is not None:
            trip = detector.update(t, ref, meas, servos.overloads())
            if trip is not None:
                run.trip = trip
                servos.hold()
                break
        for _ in range(substeps):
            servos.step(dt)
            t += dt
            if record_fine:
                run.fine_t_s.append(t)
                run.fine_joints.append(servos.true_positions())
    return run
