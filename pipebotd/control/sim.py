"""The 50 Hz arm loop run against the servo model, without I/O.

This is what the daemon's async runner does each period — read the servos, call
``ArmMotion.step`` (collision detector, next goals), send the goals, hold on a trip —
written as a plain loop over ``servo_model.ArmServos`` so tests and
``tools/bench/arm_accuracy.py`` can run it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipebotd.control.arm import ArmJoints, ArmKinematics
from pipebotd.control.arm_motion import ArmMotion, MotionState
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
    """Run the generator to its end (plus ``settle_s``) or until the detector trips.

    Each period goes through ``ArmMotion.step`` exactly as the daemon's runner does.
    Without a detector, one with an unreachable threshold is used (it never trips).
    """
    run = TrackingRun()
    det = detector or CollisionDetector(kinematics, threshold_m=1e9)
    motion = ArmMotion(generator, det)
    period = generator.period_s
    dt = period / substeps
    t = 0.0
    settle = round(settle_s / period)
    final_ref = np.asarray(generator.goals[-1].r_goal_0, dtype=float)
    while True:
        meas = ArmJoints.from_mapping(servos.measured())
        step = motion.step(meas, servos.overloads())
        if step.state is MotionState.DONE:
            if settle <= 0:
                break
            settle -= 1
            ref = final_ref
        elif step.state is MotionState.TRIPPED:
            run.trip = motion.trip
            if step.goals is not None:
                servos.command(step.goals.as_dict(), step.playtime_s)
                run.commands += 1
            break
        else:
            assert step.goals is not None
            assert step.r_ref_0 is not None
            servos.command(step.goals.as_dict(), step.playtime_s)
            run.commands += 1
            ref = np.asarray(step.r_ref_0, dtype=float)
        r_meas = kinematics.fk_joints(meas)
        run.t_s.append(t)
        run.r_ref_0.append(ref)
        run.r_measured_0.append(r_meas)
        run.epsilon_tcp_m.append(float(np.linalg.norm(ref - r_meas)))
        for _ in range(substeps):
            servos.step(dt)
            t += dt
            if record_fine:
                run.fine_t_s.append(t)
                run.fine_joints.append(servos.true_positions())
    return run
