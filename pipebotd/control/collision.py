"""Collision detector (Fig. 17): ε_TCP = |⁰r_ref − FK(q_measured)| and servo overloads.

ε_TCP above ``threshold_m`` for ``samples_to_trip`` consecutive samples, or any
servo reporting overload, trips the detector once; it stays tripped (latched)
until ``reset()``. The caller stops the trajectory, holds the servos where they
are (the measured joints as goals) and publishes the trip.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from pipebotd.control.arm import ArmJoints, ArmKinematics
from pipebotd.frames import Vec, VecLike, vec3

if TYPE_CHECKING:
    from pipebotd.config.models import ArmControl

TripReason = Literal["tcp_error", "overload"]


@dataclass(frozen=True)
class CollisionTrip:
    t_s: float
    reason: TripReason
    epsilon_tcp_m: float
    r_ref_0: tuple[float, float, float]
    r_measured_0: tuple[float, float, float]
    overloaded: tuple[str, ...] = ()


class CollisionDetector:
    def __init__(
        self, kinematics: ArmKinematics, threshold_m: float = 0.03, samples_to_trip: int = 2
    ) -> None:
        if threshold_m <= 0 or samples_to_trip < 1:
            raise ValueError("threshold must be positive and samples_to_trip ≥ 1")
        self.kinematics = kinematics
        self.threshold_m = threshold_m
        self.samples_to_trip = samples_to_trip
        self.trip: CollisionTrip | None = None
        self.epsilon_tcp_m = 0.0
        self.max_epsilon_tcp_m = 0.0
        self.r_measured_0: Vec | None = None
        """FK of the last measured joints (the TCP in {0}), for callers that need it too."""
        self._over = 0

    @classmethod
    def from_config(cls, kinematics: ArmKinematics, cfg: ArmControl) -> CollisionDetector:
        return cls(kinematics, cfg.collision_threshold_m, cfg.collision_samples)

    @property
    def tripped(self) -> bool:
        return self.trip is not None

    def reset(self) -> None:
        self.trip = None
        self._over = 0
        self.epsilon_tcp_m = 0.0
        self.max_epsilon_tcp_m = 0.0

    def update(
        self,
        t_s: float,
        r_ref_0: VecLike,
        measured: ArmJoints,
        overload: Mapping[str, bool] | None = None,
    ) -> CollisionTrip | None:
        """One sample; returns the trip on the sample that trips, else None."""
        ref = vec3(r_ref_0)
        meas = self.kinematics.fk_joints(measured)
        self.r_measured_0 = meas
        eps = float(np.linalg.norm(ref - meas))
        self.epsilon_tcp_m = eps
        self.max_epsilon_tcp_m = max(self.max_epsilon_tcp_m, eps)
        if self.trip is not None:
            return None
        overloaded = tuple(sorted(j for j, flag in (overload or {}).items() if flag))
        self._over = self._over + 1 if eps > self.threshold_m else 0
        reason: TripReason | None = None
        if overloaded:
            reason = "overload"
        elif self._over >= self.samples_to_trip:
            reason = "tcp_error"
        if reason is None:
            return None
        self.trip = CollisionTrip(
            t_s,
            reason,
            eps,
            (float(ref[0]), float(ref[1]), float(ref[2])),
            (float(meas[0]), float(meas[1]), float(meas[2])),
            overloaded,
        )
        return self.trip
