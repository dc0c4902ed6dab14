"""The MS50 emulator's station set-up, driven by geocompy over a real pty, and the codec
errors a real client met (issue 16): quoted commas, WRONG_FORMAT's trid, 1e309."""

from __future__ import annotations

import asyncio
import datetime as dt
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.leica.codec import GeoComReply, GeoComRequest, Rc, Rpc, crc16_arc, quote
from drivers.leica.emulator import StationModel, TotalStationEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World

ARM = (0.05, 0.0, 0.12)
STATION_E = (5.0, -18.0, 1.6)
CLOCK = dt.datetime(2026, 12, 17, 9, 5, 7, tzinfo=dt.UTC)


def _world(paper_scenario: Scenario) -> World:
    world = World(paper_scenario)
    world.vehicle.position_e = np.array([3.5, 4.0, 1.7])
    world.vehicle.contact = "array"  # landed: 0.5 mm noise
    return world


def _emulator(world: World) -> TotalStationEmulator:
    model = StationModel(station_e=STATION_E, lever_arm_b_m=ARM, clock=lambda: CLOCK)
    return TotalStationEmulator(world, model=model)


def _setup_session(
    path: str, checksum: bool, prism_e: tuple[float, float, float]
) -> dict[str, Any]:
    """What a surveyor's script does before tracking, with geocompy's own calls."""
    from geocompy.communication import open_serial
    from geocompy.data import Coordinate
    from geocompy.geo import GeoCom
    from geocompy.geo.gcdata import EDMModeV2, Program

    out: dict[str, Any] = {}
    with open_serial(path, speed=115200, timeout=3) as line:
        tps = GeoCom(line, checksum=checksum, attempts=1)

        def ok(name: str, response: Any) -> Any:
            assert bool(response), f"{name}: {response}"
            return response.params

        out["datetime"] = ok("datetime", tps.csv.get_datetime())
        out["temperature"] = ok("temperature", tps.csv.get_internal_temperature())
        out["power"] = ok("power", tps.csv.check_power())
        out["config"] = ok("config", tps.csv.get_instrument_configuration())
        out["prism_type"] = ok("prism type", tps.bap.get_prism_type())
        out["prism_corr"] = ok("prism corr", tps.tmc.get_prism_correction())
        out["face"] = ok("face", tps.tmc.get_face())
        ok("set station", tps.tmc.set_station(Coordinate(*STATION_E), 0.0))
        out["station"] = ok("station", tps.tmc.get_station())
        ok("set height", tps.tmc.set_target_height(0.25))
        out["height"] = ok("height", tps.tmc.get_target_height())
        ok("set height back", tps.tmc.set_target_height(0.0))
        ok("orientation", tps.tmc.set_azimuth(0.0))  # the telescope points north: Hz 0
        ok("edm", tps.tmc.set_edm_mode_v2(EDMModeV2.CONT_FAST))
        ok("atr", tps.aus.switch_user_atr(True))
        # aim roughly at the prism (Hz clockwise from north, V from the zenith), then search
        d = np.array(prism_e) - np.array(STATION_E)
        hz = math.atan2(d[0], d[1]) % math.tau
        v = math.atan2(math.hypot(d[0], d[1]), d[2])
        ok("turn to", tps.aut.turn_to(hz + 0.004, v - 0.004))
        ok("search", tps.aut.search(0.05, 0.05))
        out["angle"] = ok("angle", tps.tmc.get_angle())
        out["angle1"] = ok("angle1", tps.tmc.get_angle_inclination())
        out["meas"] = ok("meas", tps.bap.measure_distance_angle(Program.DISTANCE))
        out["quick"] = ok("quick", tps.tmc.quick_distance())
        out["simple_coord"] = ok("simple coord", tps.tmc.get_simple_coordinate(wait=1))
        ok("change face", tps.aut.change_face())
        out["face2"] = ok("face 2", tps.tmc.get_face())
        out["angle_face2"] = ok("angle face 2", tps.tmc.get_angle())
        ok("change face back", tps.aut.change_face())
        # a wrong prism constant shifts the distance by the difference
        ok("prism corr 0", tps.tmc.set_prism_correction(0.0))
        out["quick_wrong_prism"] = ok("quick, wrong prism", tps.tmc.quick_distance())
        # an unemulated RPC with a comma inside its string is decoded (3081, not 3078)
        out["comma"] = tps.request(5005, ["pipe,bot"]).error
        # an unreadable request is refused under its own transaction id: no TR_ID_MISMATCH
        out["bad"] = tps.request(2012, ['a"b']).error
        out["after_bad"] = ok("after a bad request", tps.tmc.get_face())
    return out


@pytest.mark.parametrize("checksum", [False, True], ids=["plain", "crc"])
async def test_geocompy_sets_the_station_up(
    checksum: bool, paper_scenario: Scenario, hil_dir: Path
) -> None:
    from geocompy.geo.gcdata import DeviceClass, Face, PowerSource, Prism, Program
    from geocompy.geo.gctypes import GeoComCode

    world = _world(paper_scenario)
    emu = _emulator(world)
    prism = emu.prism_e()
    port = PtyPort("total-station", emu, hil_dir, 115200)
    port.open()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(emu.run())
        try:
            prism_t = (float(prism[0]), float(prism[1]), float(prism[2]))
            out = await asyncio.wait_for(
                asyncio.to_thread(_setup_session, port.path, checksum, prism_t), 60
            )
        finally:
            task.cancel()
            port.close()
    assert out["datetime"] == CLOCK.replace(tzinfo=None)
    assert 0 < out["temperature"] < 60
    capacity, active, suggested = out["power"]
    assert 0 <= capacity <= 100 and isinstance(active, PowerSource)
    assert isinstance(suggested, PowerSource)
    device_class, capabilities = out["config"]
    assert device_class is DeviceClass.CLASS_TS50_1 and "ATR" in str(capabilities)
    assert out["prism_type"] is Prism.MINI360 and out["prism_corr"] == pytest.approx(0.030)
    assert out["face"] is Face.F1 and out["face2"] is Face.F2
    station, hi = out["station"]
    assert (station.x, station.y, station.z, hi) == (*STATION_E, 0.0)
    assert out["height"] == pytest.approx(0.25)

    rel = prism - np.array(STATION_E)
    hz = math.atan2(rel[0], rel[1]) % math.tau
    v = math.atan2(math.hypot(rel[0], rel[1]), rel[2])
    dist = float(np.linalg.norm(rel))
    a_hz, a_v = (float(a) for a in out["angle"])
    assert abs(a_hz - hz) < 1e-3 and abs(a_v - v) < 1e-3  # the search found the prism
    assert out["angle1"][-1] is Face.F1 and len(out["angle1"]) == 9
    m_hz, m_v, m_dist, m_prog = out["meas"]
    assert m_prog is Program.DISTANCE and abs(m_dist - dist) < 0.005
    assert abs(float(m_hz) - hz) < 1e-3 and abs(float(m_v) - v) < 1e-3
    assert abs(out["quick"][2] - dist) < 0.005
    coord = out["simple_coord"]
    assert np.linalg.norm(np.array([coord.x, coord.y, coord.z]) - prism) < 0.005
    f2_hz, f2_v = (float(a) for a in out["angle_face2"])
    assert abs((f2_hz - hz) % math.tau - math.pi) < 1e-3 and abs(f2_v - (math.tau - v)) < 1e-3
    assert out["quick_wrong_prism"][2] - dist == pytest.approx(-0.030, abs=0.005)
    assert out["comma"] is GeoComCode.COM_PROC_UNAVAIL
    assert out["bad"] is GeoComCode.COM_WRONG_FORMAT
    assert out["after_bad"] is Face.F1


# ---------------------------------------------------------------- bytes fed directly


class Bench:
    def __init__(self, world: World) -> None:
        self.emu = _emulator(world)
        self.out = bytearray()
        self.emu.attach(self.out.extend)

    def raw(self, line: bytes) -> GeoComReply:
        self.out.clear()
        self.emu.feed(line)
        return GeoComReply.from_bytes(bytes(self.out))


@pytest.fixture
def bench(paper_scenario: Scenario) -> Bench:
    return Bench(_world(paper_scenario))


async def test_quoted_strings_keep_their_commas() -> None:
    req = GeoComRequest(5005, (quote("a,b"), "1", quote(""), quote(",")), 3)
    back = GeoComRequest.from_bytes(req.to_bytes().strip())
    assert back.params == ('"a,b"', "1", '""', '","')
    reply = GeoComReply.from_bytes(b'%R1P,0,3:0,"MS50, rear",7')
    assert reply.string(0) == "MS50, rear" and reply.integer(1) == 7


@pytest.mark.parametrize(
    ("line", "trid", "crc"),
    [
        (b'%R1Q,2012,77:"a"b\r\n', 77, False),
        (b"%R1Q,2012,78:1.0,,x\r\n", 78, False),
        (
            f"%R1Q,2012,79,{crc16_arc(b'%R1Q,2012,79:1.0x')}:1.0x\r\n".encode(),
            79,
            True,
        ),
        (b"%R1Q,2012:abc\r\n", 0, False),
        (b"%R1Q,2012,99999:abc\r\n", 0, False),
    ],
)
async def test_wrong_format_answers_under_the_requests_trid(
    bench: Bench, line: bytes, trid: int, crc: bool
) -> None:
    reply = bench.raw(line)
    assert reply.com_rc == Rc.COM_WRONG_FORMAT and reply.trid == trid and reply.use_crc is crc


async def test_non_finite_parameters_get_ivparam(bench: Bench) -> None:
    for params in (b"1e309", b"-1e309", b"1e308,1"):
        reply = bench.raw(b"%R1Q,107,5:" + params + b"\r\n")
        assert (reply.com_rc, reply.rc, reply.trid) == (0, Rc.IVPARAM, 5)
    assert bench.raw(b"%R1Q,2010,6:1e309,0,0,0\r\n").rc == Rc.IVPARAM
    assert bench.raw(b"%R1Q,107,7:5\r\n").rc == Rc.OK  # the instrument still answers


@pytest.mark.parametrize("mode", [4, 11])
async def test_do_measure_signal_and_frequency_are_accepted(bench: Bench, mode: int) -> None:
    bench.emu.sample()
    assert bench.raw(f"%R1Q,{Rpc.TMC_DoMeasure},1:{mode},1\r\n".encode()).rc == Rc.OK
    # no distance from a signal or frequency measurement: angles only
    assert bench.raw(f"%R1Q,{Rpc.TMC_GetCoordinate},2:100,1\r\n".encode()).rc == (Rc.TMC_ANGLE_OK)


async def test_orientation_and_heights_enter_the_coordinates(bench: Bench) -> None:
    emu = bench.emu
    emu.sample()
    rpc = Rpc

    def call(r: int, *params: object) -> GeoComReply:
        text = ",".join(str(p) for p in params)
        return bench.raw(f"%R1Q,{r},1:{text}\r\n".encode())

    assert call(rpc.AUS_SetUserAtrState, 1).rc == 0
    assert call(rpc.BAP_SearchTarget, 0).rc == 0
    assert call(rpc.TMC_SetEdmMode, 9).rc == 0
    assert call(rpc.TMC_DoMeasure, 1, 1).rc == 0
    e0, n0, h0 = 100.0, 200.0, 50.0
    assert call(rpc.TMC_SetStation, e0, n0, h0, 1.5).rc == 0
    assert call(rpc.TMC_SetHeight, 0.3).rc == 0
    rel = emu.prism_e() - np.array(STATION_E)
    hz_true = math.atan2(rel[0], rel[1]) % math.tau
    # orient so that the prism's direction reads Hz = 90°: the site is turned for the station
    assert call(rpc.TMC_SetOrientation, math.pi / 2).rc == 0
    c = call(rpc.TMC_GetSimpleCoord, 100, 1)
    assert c.rc == 0
    e, n, h = c.floats(3)
    horiz = math.hypot(rel[0], rel[1])
    assert abs(e - (e0 + horiz)) < 0.005 and abs(n - n0) < 0.005
    assert abs(h - (h0 + 1.5 + rel[2] - 0.3)) < 0.005
    angles = call(rpc.TMC_GetAngle5, 1)
    assert abs(angles.number(0) - math.pi / 2) < 1e-6
    assert emu.orientation_rad == pytest.approx((math.pi / 2 - hz_true) % math.tau)
    # the power-up prism matches the mounted one; another type shifts the distance
    assert call(rpc.BAP_SetPrismType, 0).rc == 0
    assert call(rpc.TMC_GetPrismCorr).number(0) == 0.0
    assert call(rpc.BAP_SetPrismType, 4).rc == Rc.IVPARAM  # user prisms: not emulated
    assert call(rpc.TMC_SetPrismCorr, 5).rc == Rc.IVPARAM


async def test_positioning_and_search_need_a_prism_in_view(bench: Bench) -> None:
    emu = bench.emu
    emu.sample()

    def call(r: int, *params: object) -> GeoComReply:
        text = ",".join(str(p) for p in params)
        return bench.raw(f"%R1Q,{r},1:{text}\r\n".encode())

    assert call(Rpc.AUT_Search, 0.1, 0.1, 0).rc == Rc.AUT_NOT_ENABLED
    assert call(Rpc.AUS_SetUserAtrState, 1).rc == 0
    # the telescope starts north and level; the prism is far off that: nothing found
    assert call(Rpc.AUT_Search, 0.1, 0.1, 0).rc == Rc.AUT_NO_TARGET
    assert call(Rpc.AUT_MakePositioning, 0.0, math.pi / 2, 0, 1, 0).rc == Rc.AUT_NO_TARGET
    rel = emu.prism_e() - np.array(STATION_E)
    hz = math.atan2(rel[0], rel[1]) % math.tau
    v = math.atan2(math.hypot(rel[0], rel[1]), rel[2])
    assert call(Rpc.AUT_MakePositioning, hz, v, 0, 1, 0).rc == 0
    assert call(Rpc.AUT_MakePositioning, hz, 7.0, 0, 0, 0).rc == Rc.IVPARAM
    # positioning to a face-II vertical angle changes the face
    assert call(Rpc.AUT_MakePositioning, (hz + math.pi) % math.tau, math.tau - v, 0, 1, 0).rc == 0
    assert call(Rpc.TMC_GetFace).integer(0) == 1
    emu.world.prism_blocked = True  # type: ignore[misc]
    assert call(Rpc.AUT_ChangeFace, 0, 1, 0).rc == Rc.AUT_NO_TARGET
    assert call(Rpc.TMC_GetFace).integer(0) == 0  # the face changed all the same
