"""The 10 Hz monitor: the devices read into a failsafe snapshot, the robot's state published.

Each period it reads the devices into a :class:`~pipebotd.mission.failsafe.Snapshot`,
submits the events the (pure) failsafe detector raises, and publishes the robot's
state for the recording (``vehicle/state`` at 10 Hz, ``vehicle/pose`` and ``tf`` at
5 Hz, the track into ``mission/scene`` every 2 s).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence

from pipebotd.bus import Bus
from pipebotd.devices import Devices
from pipebotd.mission import task_manager as tm
from pipebotd.mission.estimate import Estimate, fix_age_s
from pipebotd.mission.executors import EstimateFn
from pipebotd.mission.failsafe import FailsafeDetector, Snapshot
from pipebotd.mission.journal import Odometry
from pipebotd.mission.messages import VehicleSample
from pipebotd.planning.plan import SegmentKind
from pipebotd.scene import body_frames, body_pose

Vec3 = tuple[float, float, float]

MONITOR_HZ = 10.0


class Monitor:
    def __init__(
        self,
        devices: Devices,
        bus: Bus,
        detector: FailsafeDetector,
        odometry: Odometry,
        arm_base_b_m: Sequence[float],
        *,
        estimate: EstimateFn,
        airborne: Callable[[], bool],
        state: Callable[[], tm.MissionState],
        submit: Callable[[tm.Event], object],
        started: Callable[[], bool],
        publish_scene: Callable[[], None],
    ) -> None:
        self.dev = devices
        self.bus = bus
        self.detector = detector
        self.odometry = odometry
        self.arm_base_b_m = arm_base_b_m
        self.estimate = estimate
        self.airborne = airborne
        self.state = state
        self.submit = submit
        self.started = started
        self.publish_scene = publish_scene
        self.track: list[Vec3] = []
        """The robot's path so far (a point every 0.5 s that it moved 5 cm), for the scene."""

    def rolling(self) -> bool:
        s = self.state()
        cur = s.current
        return (
            s.mode in tm.ACTIVE_MODES and isinstance(cur, tm.Phase) and cur.kind is SegmentKind.ROLL
        )

    def connected_once(self) -> bool:
        return self.dev.autopilot.position is not None

    def snapshot(self, est: Estimate | None) -> Snapshot:
        ap = self.dev.autopilot
        st = self.dev.station
        tel = self.dev.base.telemetry
        fix = st.latest_fix
        return Snapshot(
            now_ns=time.monotonic_ns(),
            connected_once=self.connected_once(),
            link_ok=ap.link_ok,
            armed=ap.armed,
            airborne=self.airborne(),
            armed_sample_ns=ap.armed_sample.t_mono_ns if ap.armed_sample is not None else None,
            landed_sample_ns=ap.landed.t_mono_ns if ap.landed is not None else None,
            pilot_in_control=ap.pilot_in_control,
            flight_mode=ap.flight_mode,
            fix_age_s=fix_age_s(st),
            fix_quality=fix.quality if fix is not None else None,
            battery_fraction=ap.battery_fraction,
            position_e=est.position_e if est is not None else None,
            rolling=self.rolling(),
            steering_fault=tel is not None and tel.steering_fault,
            steering_status_error=tel.steering_status_error if tel is not None else 0,
        )

    async def run(self) -> None:
        period = 1.0 / MONITOR_HZ
        n = 0
        while True:
            await asyncio.sleep(period)
            n += 1
            est = self.estimate()
            if est is not None:
                self.dev.station.set_attitude(*est.rpy_rad)
            events = self.detector.update(self.snapshot(est))
            for event in events:
                if not isinstance(event, tm.ServoFault):
                    self.submit(event)
            if est is not None:
                self.publish_vehicle(est, n)
            for event in events:
                # An earlier event of this period may have ended the roll already.
                if isinstance(event, tm.ServoFault) and self.rolling():
                    self.submit(event)

    def publish_vehicle(self, est: Estimate, n: int) -> None:
        airborne = self.airborne()
        state = self.state()
        on_array = state.facts.on_array
        self.odometry.air_sample(est.position_e, airborne)
        phase = state.current_phase if self.started() else None
        track = self.track
        if n % 5 == 0 and (not track or math.dist(track[-1], est.position_e) > 0.05):
            track.append(est.position_e)
        if n % 20 == 0:
            self.publish_scene()
        self.bus.publish(
            "vehicle/state",
            VehicleSample(
                position_e=est.position_e,
                velocity_e=est.velocity_e,
                rpy_rad=est.rpy_rad,
                mode="air" if airborne else ("array" if on_array else "ground"),
                array=None if airborne else on_array,
                phase=phase.index if phase is not None else None,
                source="total_station" if est.source == "total_station" else "autopilot",
            ),
        )
        if n % 2 == 0:
            t = time.time_ns()
            self.bus.publish("vehicle/pose", body_pose(t, est.position_e, est.rpy_rad))
            self.bus.publish("tf", body_frames(t, est.position_e, est.rpy_rad, self.arm_base_b_m))
