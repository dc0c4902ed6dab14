"""One arm motion as the 50 Hz runner sees it: goals out, measurements in, trip → hold.

The daemon's async runner, every 20 ms:

    measured, overloads = <read the servos>
    step = motion.step(measured, overloads)
    if step.goals is not None:
        <send step.goals with step.playtime_s>
    if step.trip is not None:
        <publish the trip>
    if step.done:
        <next phase>

A motion wraps a ``TrajectoryGenerator`` (deploy / retrieve keyframes, or the contour)
and a ``CollisionDetector``. On a trip it stops the trajectory and returns, once, goals
that hold the arm where it was measured; after that it sends nothing more.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

from pipebotd.control.arm import ArmJoints
from pipebotd.control.collision import CollisionDetector, CollisionTrip
from pipebotd.control.trajectory import TrajectoryGenerator
from pipebotd.frames import Vec


class MotionState(StrEnum):
    RUNNING = "running"
    DONE = "done"
    TRIPPED = "tripped"


@dataclass(frozen=True)
class ArmStep:
    goals: ArmJoints | None
    """Goals to send this period (None: send nothing)."""
    playtime_s: float
    state: MotionState
    epsilon_tcp_m: float
    trip: CollisionTrip | None = None
    """Set on the one period the detector trips."""
    r_ref_0: Vec | None = None
    """The TCP reference this period was checked against (None once finished)."""
    r_measured_0: Vec | None = None
    """FK of the measured joints this period (None once finished)."""

    @property
    def done(self) -> bool:
        return self.state is not MotionState.RUNNING


class ArmMotion:
    def __init__(
        self,
        generator: TrajectoryGenerator,
        detector: CollisionDetector,
        hold_playtime_s: float = 0.0448,
    ) -> None:
        self.generator = generator
        self.detector = detector
        self.hold_playtime_s = hold_playtime_s
        self.state = MotionState.RUNNING
        self.trip: CollisionTrip | None = None

    def step(self, measured: ArmJoints, overloads: Mapping[str, bool] | None = None) -> ArmStep:
        eps = self.detector.epsilon_tcp_m
        if self.state is not MotionState.RUNNING:
            return ArmStep(None, 0.0, self.state, eps)
        g = self.generator.step()
        if g is None:
            self.state = MotionState.DONE
            return ArmStep(None, 0.0, self.state, eps)
        trip = self.detector.update(g.t_s, g.r_ref_0, measured, overloads)
        eps = self.detector.epsilon_tcp_m
        if trip is not None:
            self.state = MotionState.TRIPPED
            self.trip = trip
            meas = self.detector.r_measured_0
            return ArmStep(measured, self.hold_playtime_s, self.state, eps, trip, g.r_ref_0, meas)
        meas = self.detector.r_measured_0
        return ArmStep(g.goals, g.playtime_s, MotionState.RUNNING, eps, None, g.r_ref_0, meas)
