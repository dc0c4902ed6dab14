"""The MS50's instrument model behind :mod:`drivers.leica.emulator`: its configuration, the
prism as the world puts it, the 50 Hz tracking model, the measurements and the station set-up
geometry (see that module's docstring for the behaviour). The GeoCOM side, the RPC table and
its handlers, is :class:`drivers.leica.emulator.TotalStationEmulator`, a subclass of
:class:`Instrument`.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from drivers.common.emulator import ByteEmulator, FaultSwitches
from drivers.leica.codec import (
    GeoComRequest,
    LineBuffer,
    Rc,
    format_float,
    rotate,
    rotation_e_b,
)

Vec = npt.NDArray[np.float64]
SAMPLE_HZ = 50.0
ATR_FIELD_RAD = math.radians(0.75)
"""Half-width of the ATR field of view: a prism this close to the crosshair is seen."""
CONTINUOUS_EDM = {6, 7, 8, 9}
CONTINUOUS_PRG = {4, 5, 6, 10}
MEASURE_CMDS = {1, 2, 6, 8, 10}
"""TMC_DoMeasure programs that measure a distance (TMC_MEASURE_PRG)."""
OTHER_MEASURE_CMDS = {4, 11}
"""TMC_SIGNAL and TMC_FREQUENCY: accepted, no distance."""
PRISM_MINI360 = 7
PRISM_CONSTANTS_M = {
    0: 0.0,  # ROUND, GPR1xx: Leica's reference prism
    1: 0.0175,  # MINI, GMP101/111
    2: 0.0344,  # TAPE
    3: 0.0231,  # 360, GRZ4/GRZ122
    PRISM_MINI360: 0.030,  # MINI360, GRZ101
    8: 0.0,  # MINIZERO
    11: 0.0231,  # GRZ121
}
"""Leica constants (added to the raw EDM distance) of the BAP_PRISMTYPE values emulated;
the user-defined types (4–6, 9) and the rest answer GRC_IVPARAM."""
DEVICE_CLASS_TS50_1 = 651
"""TPC_DEVICE_CLASS answered for the MS50: the TS50 1\" class (geocompy's list of
classes has no MS50 entry; the MS50 is the TS50's scanning sibling; an assumption)."""
CAP_MOTORIZED, CAP_ATR, CAP_EGL, CAP_LASERPLUMB, CAP_REFLESS, CAP_POWERSEARCH = (
    0x4,
    0x8,
    0x10,
    0x80,
    0x400,
    0x800,
)


class StationVehicleView(Protocol):
    @property
    def position_e(self) -> Vec: ...

    @property
    def rpy_rad(self) -> Vec: ...

    @property
    def contact(self) -> str: ...


class StationWorld(Protocol):
    """What the total station needs of the world: the vehicle and the line of sight."""

    @property
    def vehicle(self) -> StationVehicleView: ...

    @property
    def prism_blocked(self) -> bool: ...


@dataclass
class LeicaFaults(FaultSwitches):
    prism_lost: bool = False
    """The prism is out of sight (same effect as ``world.prism_blocked``)."""
    busy_next: int = 0
    """The next N measurement requests answer TMC_BUSY (1293)."""


@dataclass(frozen=True)
class StationModel:
    station_e: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The instrument's origin in {E}; it reports E/N/H relative to it, axes aligned."""
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.12)
    """The prism in the body frame {B}."""
    sigma_air_m: float = 0.01
    sigma_landed_m: float = 0.0005
    max_track_speed_m_s: float = 5.0
    degraded_speed_m_s: float = 2.0
    predict_s: float = 0.3
    serial_number: int = 1804512
    instrument_name: str = "MS50"
    geocom_version: tuple[int, int, int] = (3, 0, 0)
    firmware_version: tuple[int, int, int] = (5, 50, 0)
    prism_constant_m: float = PRISM_CONSTANTS_M[PRISM_MINI360]
    """Leica constant of the mounted prism, the GRZ101 360° mini prism: +30.0 mm in Leica's
    reflector tables (one third-party chart lists it with the GMP101's +17.5 mm; check the
    instrument's own list before trusting either)."""
    internal_temperature_c: float = 24.5
    battery_percent: int = 87
    power_source: int = 2
    """CSV_POWER_PATH of the supply in use: 1 external, 2 internal battery."""
    clock: Callable[[], dt.datetime] = field(default=lambda: dt.datetime.now(dt.UTC))
    """The instrument's clock (UTC)."""


UNLOCKED, LOCKED, PREDICTING = 0, 1, 2  # MOT_ReadLockStatus values


def angles(d: Vec) -> tuple[float, float, float]:
    """Hz (clockwise from North), zenith angle V, slope distance of vector d = (E, N, H)."""
    hz = math.atan2(d[0], d[1]) % math.tau
    v = math.atan2(math.hypot(d[0], d[1]), d[2])
    return hz, v, float(np.linalg.norm(d))


def from_angles(hz: float, v: float, s: float) -> Vec:
    sv = s * math.sin(v)
    return np.array([sv * math.sin(hz), sv * math.cos(hz), s * math.cos(v)])


def angle_between(a: Vec, b: Vec) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0 or nb == 0:
        return math.pi
    return math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb))))


class Instrument(ByteEmulator):
    """The total station's state and models, without the GeoCOM protocol."""

    def __init__(
        self,
        world: StationWorld,
        rng: random.Random | None = None,
        model: StationModel = StationModel(),
    ) -> None:
        super().__init__(rng)
        self.faults: LeicaFaults = LeicaFaults()
        self.world = world
        self.model = model
        self.buffer = LineBuffer()
        self.precision = 15
        self.edm_mode = 2
        self.meas_prg = 0
        self.atr_on = False
        self.lock_on = False
        self.lock_status = UNLOCKED
        self.measuring = False
        self._single_distance: float | None = None
        self.aim: Vec | None = None
        """Direction the telescope points (station → target), None before any aiming."""
        self._prism: Vec | None = None
        self._prism_t: float | None = None
        self.prism_speed_m_s = 0.0
        self._lost_at = 0.0
        self._last: tuple[Vec, int] | None = None
        self._t0: float | None = None
        self.requests = 0
        self.crc_errors = 0
        self.wrong_format = 0
        self.lock_losses = 0
        # station set-up (the instrument's configuration; zero: relative to the instrument)
        self.station_enh = (0.0, 0.0, 0.0)
        self.instrument_height_m = 0.0
        self.reflector_height_m = 0.0
        self.orientation_rad = 0.0
        """Added to the raw horizontal angle (the site's north) to give the Hz reading."""
        self.face = 0
        self.prism_type = PRISM_MINI360
        self.prism_corr_m = model.prism_constant_m

    # ------------------------------------------------------------------ world

    def _now(self) -> float:
        t = asyncio.get_running_loop().time()
        if self._t0 is None:
            self._t0 = t
        return t

    def time_ms(self) -> int:
        return int((self._now() - (self._t0 or 0.0)) * 1000) & 0x7FFFFFFF

    def prism_e(self) -> Vec:
        v = self.world.vehicle
        r = rotation_e_b(float(v.rpy_rad[0]), float(v.rpy_rad[1]), float(v.rpy_rad[2]))
        arm = rotate(r, self.model.lever_arm_b_m)
        out: Vec = np.asarray(v.position_e, dtype=float) + np.asarray(arm)
        return out

    def _rel(self) -> Vec:
        out: Vec = self.prism_e() - np.asarray(self.model.station_e)
        return out

    def visible(self) -> bool:
        return not (self.world.prism_blocked or self.faults.prism_lost)

    def sample(self) -> None:
        """Update the prism's speed and the lock state (called at 50 Hz by :meth:`run`)."""
        now = self._now()
        rel = self._rel()
        if self._prism is not None and self._prism_t is not None and now > self._prism_t:
            self.prism_speed_m_s = float(np.linalg.norm(rel - self._prism)) / (now - self._prism_t)
        self._prism, self._prism_t = rel, now
        trackable = self.visible() and self.prism_speed_m_s <= self.model.max_track_speed_m_s
        if self.lock_status == LOCKED:
            if trackable:
                self.aim = rel
            else:
                self.lock_status = PREDICTING
                self._lost_at = now
                self.lock_losses += 1
        elif self.lock_status == PREDICTING:
            if trackable:
                self.lock_status = LOCKED
                self.aim = rel
            elif now - self._lost_at > self.model.predict_s:
                self.lock_status = UNLOCKED

    async def run(self) -> None:
        period = 1.0 / SAMPLE_HZ
        while True:
            self.sample()
            await asyncio.sleep(period)

    # ------------------------------------------------------------------ parameters

    @staticmethod
    def _floats(req: GeoComRequest, n: int) -> list[float]:
        """Exactly n finite numbers, else ValueError (answered GRC_IVPARAM)."""
        if len(req.params) != n:
            raise ValueError(f"{n} parameters expected")
        out = [float(p) for p in req.params]
        if not all(math.isfinite(x) for x in out):
            raise ValueError(f"non-finite parameter in {req.params}")
        return out

    @classmethod
    def _ints(cls, req: GeoComRequest, n: int) -> list[int]:
        return [int(x) for x in cls._floats(req, n)]

    def _f(self, x: float) -> str:
        return format_float(x, self.precision)

    # ------------------------------------------------------------------ measurements

    def _continuous(self) -> bool:
        return self.edm_mode in CONTINUOUS_EDM or self.meas_prg in CONTINUOUS_PRG

    def _target_under_crosshair(self) -> bool:
        if not self.visible():
            return False
        if self.lock_status == LOCKED:
            return True
        return self.aim is not None and angle_between(self.aim, self._rel()) <= ATR_FIELD_RAD

    def _sigma(self) -> float:
        landed = self.world.vehicle.contact != "air"
        return (self.model.sigma_landed_m if landed else self.model.sigma_air_m) / math.sqrt(3)

    def _measure(self) -> tuple[int, Vec]:
        """The return code and the measured prism position relative to the station."""
        if self.faults.busy_next > 0:
            self.faults.busy_next -= 1
            return Rc.TMC_BUSY, self._last_rel()
        now = self._now()
        if not self.measuring and self._single_distance is None:
            return Rc.TMC_ANGLE_OK, self._last_rel()
        if self.lock_status == PREDICTING:
            assert self._prism is not None
            return Rc.TMC_ANGLE_OK, self._last_rel()
        if not self._target_under_crosshair():
            return Rc.TMC_DIST_ERROR, self._last_rel()
        s = self._sigma()
        truth = self._rel()
        noisy = truth + np.array([self.rng.gauss(0, s) for _ in range(3)])
        if not self.measuring and self._single_distance is not None:
            hz, v, _ = angles(noisy)
            noisy = from_angles(hz, v, self._single_distance)
        noisy = self._edm(noisy)
        rc = Rc.OK
        if self.prism_speed_m_s > self.model.degraded_speed_m_s:
            rc = Rc.TMC_ACCURACY_GUARANTEE
        self._last = (noisy, int((now - (self._t0 or now)) * 1000))
        return rc, noisy

    def _last_rel(self) -> Vec:
        return self._last[0] if self._last is not None else np.zeros(3)

    def _last_time(self) -> int:
        return self._last[1] if self._last is not None else 0

    def _measured_reading(self) -> tuple[int, tuple[float, float, float]]:
        """One distance measurement through the tracking model, as Hz, V, slope distance;
        the telescope's angles and a zero distance when there is none."""
        rc, p = self._measure()
        if rc not in (Rc.OK, Rc.TMC_ACCURACY_GUARANTEE):
            hz, v = self._angle_values()
            return rc, (hz, v, 0.0)
        return rc, self._reading(p)

    # ------------------------------------------------------------------ station set-up and angles

    def _edm(self, rel: Vec) -> Vec:
        """What the EDM makes of a prism at ``rel``: the configured prism constant is added
        to a raw distance that already includes the mounted prism's own."""
        d = float(np.linalg.norm(rel))
        if d == 0.0:
            return rel
        out: Vec = rel * (d + self.prism_corr_m - self.model.prism_constant_m) / d
        return out

    def _coordinates(self, rel: Vec) -> tuple[float, float, float]:
        """E, N, H as the instrument reports them for a measured vector in the site's axes."""
        c, s = math.cos(self.orientation_rad), math.sin(self.orientation_rad)
        e0, n0, h0 = self.station_enh
        return (
            e0 + c * float(rel[0]) + s * float(rel[1]),
            n0 - s * float(rel[0]) + c * float(rel[1]),
            h0 + self.instrument_height_m + float(rel[2]) - self.reflector_height_m,
        )

    def _reading(self, d: Vec) -> tuple[float, float, float]:
        """Hz, V and slope distance as read in the present face and orientation."""
        hz, v, s = angles(d)
        hz = (hz + self.orientation_rad) % math.tau
        if self.face == 1:
            hz, v = (hz + math.pi) % math.tau, math.tau - v
        return hz, v, s

    def _pointing(self) -> Vec:
        """Where the telescope points (a unit vector); north, horizontal, before any aiming."""
        if self.aim is None or not np.any(self.aim):
            return np.array([0.0, 1.0, 0.0])
        out: Vec = self.aim / float(np.linalg.norm(self.aim))
        return out

    def _angle_values(self) -> tuple[float, float]:
        hz, v, _ = self._reading(self._pointing())
        return hz, v

    def _target_in_window(self, width_rad: float) -> bool:
        """The prism is visible within ``width_rad`` / 2 of where the telescope points."""
        return self.visible() and angle_between(self._pointing(), self._rel()) <= width_rad / 2

    def _release_lock(self) -> None:
        self.lock_status = UNLOCKED
