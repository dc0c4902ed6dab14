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

Station set-up, as a surveyor's script does it before tracking:

* ``TMC_SetStation``/``TMC_GetStation`` (E0, N0, H0, instrument height),
  ``TMC_SetHeight``/``TMC_GetHeight`` (reflector height), ``TMC_SetOrientation`` (the
  Hz reading of where the telescope points now). Coordinates are then
  ``station + R(orientation)·(prism − instrument) + (0, 0, hi − ht)``; the defaults (all
  zero) report the prism relative to the instrument in the site's axes, which is what
  the daemon's client expects unless it sets the station up itself.
* ``TMC_SetPrismCorr``/``TMC_GetPrismCorr`` and ``BAP_SetPrismType``/
  ``BAP_GetPrismType``: the instrument adds its configured constant to the raw EDM
  distance; the mounted prism has its own (``StationModel.prism_constant_m``, the
  GRZ101 360° mini prism, BAP type MINI360 = 7). A configured constant that differs from
  the mounted prism's shifts every slope distance by the difference, as on the
  instrument. The power-up configuration matches the mounted prism.
* ``TMC_GetFace`` and ``AUT_ChangeFace`` (face II reads Hz + 180°, V → 360° − V);
  ``TMC_GetAngle1``/``TMC_GetAngle5`` (where the telescope points; it points north,
  horizontal, before any aiming); ``TMC_QuickDist``, ``TMC_GetSimpleCoord`` and
  ``BAP_MeasDistanceAngle`` (measure through the same model as ``TMC_GetCoordinate``);
  ``AUT_MakePositioning`` (turn to Hz/V; with ATR mode 1, fine-adjust onto a prism in
  the ATR field or answer 8710), ``AUT_Search`` (a prism inside the window around the
  telescope is found, else 8710).
* ``CSV_GetDateTime`` (UTC, bytes as ``'0C'``), ``CSV_GetIntTemp``,
  ``CSV_CheckPower`` and ``CSV_GetDeviceConfig`` answer from the model.

Deliberate simplifications (what a real MS50 does beyond this, and why it is left out):

* The telescope moves at once: positioning, searching and changing face take no time,
  so a reply never reports a motor still turning. Nothing the daemon does depends on
  the motors' speed; the tracking model above limits what the telescope can follow.
* ``AUT_ChangeFace`` and ``AUT_MakePositioning`` release a lock (status 0): the real
  instrument also drops LOCK when the telescope is driven away from the prism.
* ``TMC_DoMeasure`` modes 4 (signal) and 11 (frequency) are accepted and replace any
  distance measurement, which leaves ``TMC_GetCoordinate`` at 1285 (angles only) until a
  distance program runs again; the signal and frequency values themselves
  (``TMC_GetSignal``) are not emulated, nothing in the project reads them.
* The angle accuracy, the inclination values and the compensator are constants: the
  instrument stands still and levelled in every scenario.
* A request that cannot be decoded gets COM_WRONG_FORMAT (3078) under its own
  transaction id where that id is readable (else 0); an out-of-range or non-finite
  parameter (``1e309``) gets GRC_IVPARAM (2).

This module is the GeoCOM side (the RPC table and its handlers); the instrument's state,
configuration, tracking and measuring models are in :mod:`drivers.leica.instrument`
(:class:`~drivers.leica.instrument.Instrument`, this emulator's base class).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from drivers.leica.codec import (
    GeoComChecksumError,
    GeoComCodecError,
    GeoComReply,
    GeoComRequest,
    Rc,
    Rpc,
    quote,
    request_head,
)
from drivers.leica.instrument import (
    ATR_FIELD_RAD,
    CAP_ATR,
    CAP_EGL,
    CAP_LASERPLUMB,
    CAP_MOTORIZED,
    CAP_POWERSEARCH,
    CAP_REFLESS,
    DEVICE_CLASS_TS50_1,
    LOCKED,
    MEASURE_CMDS,
    OTHER_MEASURE_CMDS,
    PRISM_CONSTANTS_M,
    UNLOCKED,
    Instrument,
    StationWorld,
    angle_between,
    angles,
    from_angles,
)
from drivers.leica.instrument import LeicaFaults as LeicaFaults
from drivers.leica.instrument import StationModel as StationModel
from drivers.leica.instrument import StationVehicleView as StationVehicleView


class TotalStationEmulator(Instrument):
    name = "total-station"

    def __init__(
        self,
        world: StationWorld,
        rng: random.Random | None = None,
        model: StationModel = StationModel(),
    ) -> None:
        super().__init__(world, rng, model)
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
            Rpc.TMC_SetStation: self._set_station,
            Rpc.TMC_GetStation: self._get_station,
            Rpc.TMC_SetHeight: self._set_height,
            Rpc.TMC_GetHeight: lambda r: (Rc.OK, (self._f(self.reflector_height_m),)),
            Rpc.TMC_SetOrientation: self._set_orientation,
            Rpc.TMC_SetPrismCorr: self._set_prism_corr,
            Rpc.TMC_GetPrismCorr: lambda r: (Rc.OK, (self._f(self.prism_corr_m),)),
            Rpc.BAP_SetPrismType: self._set_prism_type,
            Rpc.BAP_GetPrismType: lambda r: (Rc.OK, (str(self.prism_type),)),
            Rpc.TMC_GetFace: lambda r: (Rc.OK, (str(self.face),)),
            Rpc.TMC_GetAngle1: self._get_angle1,
            Rpc.TMC_GetAngle5: self._get_angle5,
            Rpc.TMC_QuickDist: self._quick_dist,
            Rpc.TMC_GetSimpleCoord: self._get_simple_coord,
            Rpc.BAP_MeasDistanceAngle: self._meas_distance_angle,
            Rpc.AUT_Search: self._aut_search,
            Rpc.AUT_MakePositioning: self._make_positioning,
            Rpc.AUT_ChangeFace: self._change_face,
            Rpc.CSV_GetDateTime: self._get_datetime,
            Rpc.CSV_GetIntTemp: lambda r: (
                Rc.OK,
                (self._f(self.model.internal_temperature_c),),
            ),
            Rpc.CSV_CheckPower: lambda r: (
                Rc.OK,
                tuple(map(str, (self.model.battery_percent, self.model.power_source, 0))),
            ),
            Rpc.CSV_GetDeviceConfig: lambda r: (
                Rc.OK,
                (
                    str(DEVICE_CLASS_TS50_1),
                    str(
                        CAP_MOTORIZED
                        | CAP_ATR
                        | CAP_EGL
                        | CAP_LASERPLUMB
                        | CAP_REFLESS
                        | CAP_POWERSEARCH
                    ),
                ),
            ),
        }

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
                self.wrong_format += 1
                trid, crc = request_head(line)
                reply = GeoComReply(Rc.OK, (), trid or 0, Rc.COM_WRONG_FORMAT, use_crc=crc)
                self.send(reply.to_bytes())
            return
        self.requests += 1
        handler = self._handlers.get(req.rpc)
        if handler is None:
            rc, values = int(Rc.COM_PROC_UNAVAIL), tuple[str, ...]()
        else:
            try:
                rc, values = handler(req)
            except (ValueError, IndexError, OverflowError, GeoComCodecError):
                rc, values = int(Rc.IVPARAM), ()
        reply = GeoComReply(int(rc), values, req.trid or 0, 0, req.use_crc)
        self.send(reply.to_bytes())

    # ------------------------------------------------------------------ handlers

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
                self._single_distance = angles(self._rel())[2]
            else:
                return Rc.TMC_DIST_ERROR, ()
        elif cmd in OTHER_MEASURE_CMDS:
            self.measuring = False
            self._single_distance = None
        else:
            return Rc.IVPARAM, ()
        return Rc.OK, ()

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
        if self.aim is not None and angle_between(self.aim, rel) > window:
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

    def _get_coordinate(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        t = self.time_ms() if rc in (Rc.OK, Rc.TMC_ACCURACY_GUARANTEE) else self._last_time()
        enh = tuple(self._f(x) for x in self._coordinates(p))
        return rc, (*enh, str(t), *enh, str(t))

    def _get_simple(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        hz, v, s = self._reading(p)
        return rc, (self._f(hz), self._f(v), self._f(s))

    def _get_full(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        hz, v, s = self._reading(p)
        f = self._f
        return rc, (f(hz), f(v), f(1.5e-6), f(0.0), f(0.0), f(1.0e-5), f(s), f(20.0))

    def _set_station(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        e0, n0, h0, hi = self._floats(req, 4)
        self.station_enh = (e0, n0, h0)
        self.instrument_height_m = hi
        return Rc.OK, ()

    def _get_station(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._floats(req, 0)
        values = (*self.station_enh, self.instrument_height_m)
        return Rc.OK, tuple(self._f(x) for x in values)

    def _set_height(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (ht,) = self._floats(req, 1)
        self.reflector_height_m = ht
        return Rc.OK, ()

    def _set_orientation(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (hz,) = self._floats(req, 1)
        raw_hz = angles(self._pointing())[0]
        if self.face == 1:
            raw_hz += math.pi
        self.orientation_rad = (hz - raw_hz) % math.tau
        return Rc.OK, ()

    def _set_prism_corr(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (corr,) = self._floats(req, 1)
        if abs(corr) > 0.9999:
            return Rc.IVPARAM, ()
        self.prism_corr_m = corr
        return Rc.OK, ()

    def _set_prism_type(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (kind,) = self._ints(req, 1)
        if kind not in PRISM_CONSTANTS_M:
            return Rc.IVPARAM, ()
        self.prism_type = kind
        self.prism_corr_m = PRISM_CONSTANTS_M[kind]
        return Rc.OK, ()

    def _get_angle1(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 1)
        hz, v = self._angle_values()
        t = str(self.time_ms())
        f = self._f
        return Rc.OK, (f(hz), f(v), f(1.5e-6), t, f(0.0), f(0.0), f(1.0e-5), t, str(self.face))

    def _get_angle5(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 1)
        hz, v = self._angle_values()
        return Rc.OK, (self._f(hz), self._f(v))

    def _quick_dist(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._floats(req, 0)
        self.measuring = True  # QuickDist leaves the EDM tracking
        rc, (hz, v, s) = self._measured_reading()
        return rc, (self._f(hz), self._f(v), self._f(s))

    def _get_simple_coord(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._ints(req, 2)
        rc, p = self._measure()
        return rc, tuple(self._f(x) for x in self._coordinates(p))

    def _meas_distance_angle(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        (mode,) = self._ints(req, 1)
        if not 0 <= mode <= 6:
            return Rc.IVPARAM, ()
        if mode == 5:  # CLEAR
            self.measuring, self._single_distance = False, None
        elif mode == 6:  # STOP_TRK
            self.measuring = False
        elif mode >= 2:  # DEF_DIST, TRK_DIST, RTRK_DIST: ATR fine-adjusts first
            if self.atr_on and self._target_in_window(2 * ATR_FIELD_RAD):
                self.aim = self._rel()
            if mode == 2:
                self.measuring = False
                if self._target_under_crosshair():
                    self._single_distance = angles(self._rel())[2]
                else:
                    self._single_distance = None
            else:
                self.measuring = True
        if mode in (2, 3, 4):
            rc, (hz, v, s) = self._measured_reading()
        else:
            (hz, v), s, rc = self._angle_values(), 0.0, Rc.OK
        return rc, (self._f(hz), self._f(v), self._f(s), str(mode))

    def _aut_search(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        hz_area, v_area, _ = self._floats(req, 3)
        if hz_area < 0 or v_area < 0:
            return Rc.IVPARAM, ()
        if not self.atr_on:
            return Rc.AUT_NOT_ENABLED, ()
        if not self._target_in_window(max(hz_area, v_area, 2 * ATR_FIELD_RAD)):
            return Rc.AUT_NO_TARGET, ()
        self.aim = self._rel()
        return Rc.OK, ()

    def _make_positioning(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        hz, v, pos_mode, atr_mode, _ = self._floats(req, 5)
        if not 0 <= v <= math.tau or pos_mode not in (0, 1) or atr_mode not in (0, 1):
            return Rc.IVPARAM, ()
        self.face = 1 if v > math.pi else 0
        raw_hz = hz - self.orientation_rad - (math.pi if self.face == 1 else 0.0)
        raw_v = math.tau - v if self.face == 1 else v
        self.aim = from_angles(raw_hz, raw_v, 1.0)
        self._release_lock()
        if atr_mode == 1:
            if not self._target_in_window(2 * ATR_FIELD_RAD):
                return Rc.AUT_NO_TARGET, ()
            self.aim = self._rel()
        return Rc.OK, ()

    def _change_face(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        pos_mode, atr_mode, _ = self._floats(req, 3)
        if pos_mode not in (0, 1) or atr_mode not in (0, 1):
            return Rc.IVPARAM, ()
        self.aim = self._pointing()
        self.face ^= 1
        self._release_lock()
        if atr_mode == 1:
            if not self._target_in_window(2 * ATR_FIELD_RAD):
                return Rc.AUT_NO_TARGET, ()
            self.aim = self._rel()
        return Rc.OK, ()

    def _get_datetime(self, req: GeoComRequest) -> tuple[int, tuple[str, ...]]:
        self._floats(req, 0)
        now = self.model.clock()
        fields_ = (now.month, now.day, now.hour, now.minute, now.second)
        return Rc.OK, (str(now.year), *(f"'{b:02X}'" for b in fields_))
