"""A Leica MS50 robotic total station answering GeoCOM, byte for byte, from the world model.

Every RPC the driver (and geocompy on connect) uses is answered as the instrument
would, in both the plain and the CRC-16/ARC variants (a request carrying a CRC gets a
reply carrying one; a bad CRC gets COM_SRVR_RX_CHECKSUM_ERROR). The prism is where the
world's vehicle puts it (position + attitude × lever arm, §II-C); measurements carry
Gaussian noise of about 1 cm (3-D RMS) in flight and 0.5 mm landed.

The tracking model, sampled at 50 Hz:

* ``AUS_SetUserAtrState(1)`` / ``AUS_SetUserLockState(1)`` enable ATR and LOCK mode;
  ``AUT_FineAdjust`` (or ``BAP_SearchTarget``) aims the telescope at a visible prism;
  ``AUT_LockIn`` then locks (8714 if ATR is off, 8725 if LOCK mode is off, 8710 if no
  prism is in the ATR field).
* Locked, the telescope follows the prism. It loses lock when the prism moves faster
  than ``max_track_speed_m_s`` or the line of sight is blocked (``world.prism_blocked``
  or the ``prism_lost`` fault); it predicts for ``predict_s`` (MOT lock status 2,
  re-locking by itself if the prism reappears), then stops (status 0) until the next
  ``AUT_LockIn``.
* ``TMC_GetCoordinate`` after ``TMC_DoMeasure`` in a continuous EDM mode: 0 while
  locked; 1284 (accuracy not guaranteed) when the prism moves faster than
  ``degraded_speed_m_s``; 1285 (angles only, predicted position) while predicting;
  1292 (no distance) when locked out and no prism under the crosshair; 1285 before any
  distance was measured; 1293 on the ``busy_next`` fault. Failed calls still return the
  eight values (the last ones measured).
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from drivers.common.emulator import ByteEmulator, FaultSwitches
from drivers.leica.codec import (
    GeoComChecksumError,
    GeoComCodecError,
    GeoComReply,
    GeoComRequest,
    LineBuffer,
    Rc,
    Rpc,
    format_float,
    quote,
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


UNLOCKED, LOCKED, PREDICTING = 0, 1, 2  # MOT_ReadLockStatus values


def _angles(d: Vec) -> tuple[float, float, float]:
    """Hz (clockwise from North), zenith angle V, slope distance of vector d = (E, N, H)."""
    hz = math.atan2(d[0], d[1]) % math.tau
    v = math.atan2(math.hypot(d[0], d[1]), d[2])
    return hz, v, float(np.linalg.norm(d))


def _from_angles(hz: float, v: float, s: float) -> Vec:
    sv = s * math.sin(v)
    return np.array([sv * math.sin(hz), sv * math.cos(hz), s * math.cos(v)])


def _angle_between(a: Vec, b: Vec) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0 or nb == 0:
        return math.pi
    return math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb))))


class TotalStationEmulator(ByteEmulator):
    name = "total-station"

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
        self.lock_losses = 0
        self._handlers: dict[int, Callable[[GeoComRequest], tuple[int, tuple[str, ...]]]] = {
            Rpc.COM_NullProc: lambda r: (Rc.OK, ()),
            Rpc.COM_GetDoublePrecision: lambda r: (Rc.OK, (str(self.precision),)),
            Rpc.COM_SetDoublePrecision: self._set_precision,
            Rpc.COM_GetSWVersion: lambda r: (Rc.OK, tuple(map(str, self.model.geocom_version))),
            Rpc.CSV_GetInstrumentNo: lambda r: (Rc.OK, (str(self.model.serial_number),)),
            Rpc.CSV_GetInstrumentName: lambda r: (Rc.OK, (quote(self.model.instrument_name),)),
            Rpc.CSV_GetSWVersion: lambda r: (Rc.OK, tuple(map(str, self.model.firmware_version))),
            Rpc.TMC_SetEdmMode: self._set_edm_mode,
            Rpc.TMC_GetEdmMode: lambda r: (Rc.OK, (str(self.edm_mode),)),
            Rpc.BAP_SetMeasPrg: self._set_meas_prg,
            Rpc.TMC_DoMeasure: self._do_measure,
            Rpc.TMC_GetCoordinate: self._get_coordinate,
            Rpc.TMC_GetSimpleMea: self._get_simple,
            Rpc.TMC_GetFullMeas: self._get_full,
            Rpc.AUS_SetUserAtrState: self._set_atr,
            Rpc.AUS_GetUserAtrState: lambda r: (Rc.OK, (str(int(self.atr_on)),)),
            Rpc.AUS_SetUserLockState: self._set_lock,
            Rpc.AUS_GetUserLockState: lambda r: (Rc.OK, (str(int(self.lock_on)),)),
            Rpc.AUT_FineAdjust: self._fine_adjust,
            Rpc.BAP_SearchTarget: self._search_target,
            Rpc.AUT_LockIn: self._lock_in,
            Rpc.MOT_ReadLockStatus: lambda r: (Rc.OK, (str(self.lock_status),)),
        }

    # ------------------------------------------------------------------ the world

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

    # ------------------------------------------------------------------ protocol

    def feed(self, data: bytes) -> None:
        for line in self.buffer.feed(data):
            self._answer(line)

    def _answer(self, line: bytes) -> None:
        try:
            req = GeoComRequest.from_bytes(line)
        except GeoComChecksumError as exc:
            self.crc_errors += 1
            self.send(
                GeoComReply(
                    Rc.OK, (), exc.trid or 0, Rc.COM_SRVR_RX_CHECKSUM_ERROR, use_crc=True
                ).to_bytes()
            )
            return
        except GeoComCodecError:
            if line.startswith(b"%R1Q"):
                self.send(GeoComReply(Rc.OK, (), 0, Rc.COM_WRONG_FORMAT).to_bytes())
            return
        self.requests += 1
        handler = self._handlers.get(req.rpc)
        if handler is None:
            rc, values = int(Rc.COM_PROC_UNAVAIL), tuple[str, ...]()
        else:
            try:
                rc, values = handler(req)
            except (ValueError, IndexError, GeoComCodecError):
                rc, values = int(Rc.IVPARAM), ()
        reply = GeoComReply(int(rc), values, req.trid or 0, 0, req.use_crc)
        self.send(reply.to_bytes())

    # ------------------------------------------------------------------ handlers

    @staticmethod
    def _ints(req: GeoComRequest, n: int) -> list[int]:
        if len(req.params) != n:
            raise ValueError(f"{n} parameters expected")
        return [int(float(p)) for p in req.params]

    def _set_precision(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (digits,) = self._ints(req, 1)
        if not 0 <= digits <= 15:
            return Rc.IVPARAM, ()
        self.precision = digits
        return Rc.OK, ()

    def _set_edm_mode(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (mode,) = self._ints(req, 1)
        if not 0 <= mode <= 14:
            return Rc.IVPARAM, ()
        self.edm_mode = mode
        return Rc.OK, ()

    def _set_meas_prg(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (prg,) = self._ints(req, 1)
        if not 0 <= prg <= 11:
            return Rc.IVPARAM, ()
        self.meas_prg = prg
        return Rc.OK, ()

    def _continuous(self) -> bool:
        return self.edm_mode in CONTINUOUS_EDM or self.meas_prg in CONTINUOUS_PRG

    def _do_measure(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        cmd, _incl = self._ints(req, 2)
        if cmd == 0:
            self.measuring = False
        elif cmd == 3:
            self.measuring = False
            self._single_distance = None
        elif cmd in MEASURE_CMDS:
            if self._continuous():
                self.measuring = True
            elif self._target_under_crosshair():
                self._single_distance = _angles(self._rel())[2]
            else:
                return Rc.TMC_DIST_ERROR, ()
        else:
            return Rc.IVPARAM, ()
        return Rc.OK, ()

    def _target_under_crosshair(self) -> bool:
        if not self.visible():
            return False
        if self.lock_status == LOCKED:
            return True
        return self.aim is not None and _angle_between(self.aim, self._rel()) <= ATR_FIELD_RAD

    def _set_atr(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (on,) = self._ints(req, 1)
        self.atr_on = bool(on)
        if not self.atr_on:
            self.lock_on = False
            self.lock_status = UNLOCKED
        return Rc.OK, ()

    def _set_lock(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (on,) = self._ints(req, 1)
        self.lock_on = bool(on)
        if self.lock_on:
            self.atr_on = True
        else:
            self.lock_status = UNLOCKED
        return Rc.OK, ()

    def _fine_adjust(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        if len(req.params) != 3:
            raise ValueError("3 parameters expected")
        width, height = float(req.params[0]), float(req.params[1])
        if not self.atr_on:
            return Rc.AUT_NOT_ENABLED, ()
        if not self.visible():
            return Rc.AUT_NO_TARGET, ()
        rel = self._rel()
        window = max(width, height, 2 * ATR_FIELD_RAD) / 2
        if self.aim is not None and _angle_between(self.aim, rel) > window:
            return Rc.AUT_NO_TARGET, ()
        self.aim = rel
        return Rc.OK, ()

    def _search_target(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        if not self.atr_on:
            return Rc.AUT_NOT_ENABLED, ()
        if not self.visible():
            return Rc.AUT_NO_TARGET, ()
        self.aim = self._rel()
        return Rc.OK, ()

    def _lock_in(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        if not self.atr_on:
            return Rc.AUT_NOT_ENABLED, ()
        if not self.lock_on:
            return Rc.AUT_NO_LOCK, ()
        if self.lock_status == LOCKED:
            return Rc.OK, ()
        if (
            not self._target_under_crosshair()
            or self.prism_speed_m_s > self.model.max_track_speed_m_s
        ):
            return Rc.AUT_NO_TARGET, ()
        self.lock_status = LOCKED
        self.aim = self._rel()
        return Rc.OK, ()

    # ------------------------------------------------------------------ measurements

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
            hz, v, _ = _angles(noisy)
            noisy = _from_angles(hz, v, self._single_distance)
        rc = Rc.OK
        if self.prism_speed_m_s > self.model.degraded_speed_m_s:
            rc = Rc.TMC_ACCURACY_GUARANTEE
        self._last = (noisy, int((now - (self._t0 or now)) * 1000))
        return rc, noisy

    def _last_rel(self) -> Vec:
        return self._last[0] if self._last is not None else np.zeros(3)

    def _get_coordinate(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        t = self.time_ms() if rc in (Rc.OK, Rc.TMC_ACCURACY_GUARANTEE) else self._last_time()
        f = self.precision
        enh = tuple(format_float(float(x), f) for x in p)
        return rc, (*enh, str(t), *enh, str(t))

    def _last_time(self) -> int:
        return self._last[1] if self._last is not None else 0

    def _get_simple(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        hz, v, s = _angles(p)
        f = self.precision
        return rc, (format_float(hz, f), format_float(v, f), format_float(s, f))

    def _get_full(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        hz, v, s = _angles(p)
        f = self.precision
        return rc, (
            format_float(hz, f),
            format_float(v, f),
            format_float(1.5e-6, f),
            format_float(0.0, f),
            format_float(0.0, f),
            format_float(1.0e-5, f),
            format_float(s, f),
            format_float(20.0, f),
        )
