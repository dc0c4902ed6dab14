"""The MS50 emulator's answers, RPC by RPC, fed bytes directly (the pty tests cover the link)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from drivers.leica.codec import GeoComReply, GeoComRequest, Rc, Rpc, crc16_arc
from drivers.leica.emulator import StationModel, TotalStationEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.hil.world import World


class Bench:
    def __init__(self, world: World) -> None:
        self.world = world
        self.emu = TotalStationEmulator(world, model=StationModel(station_e=(0.0, -18.0, 1.6)))
        self.out = bytearray()
        self.emu.attach(self.out.extend)
        self.trid = 0

    def call(self, rpc: int, *params: str, crc: bool = False) -> GeoComReply:
        self.trid += 1
        self.out.clear()
        self.emu.feed(GeoComRequest(rpc, params, self.trid, crc).to_bytes())
        reply = GeoComReply.from_bytes(bytes(self.out))
        assert reply.trid == self.trid and reply.use_crc is crc
        return reply


@pytest.fixture
def bench(paper_scenario: Scenario) -> Bench:
    world = World(paper_scenario)
    world.vehicle.position_e = np.array([3.0, 4.0, 1.7])
    return Bench(world)


async def test_identification_rpcs(bench: Bench) -> None:
    assert bench.call(Rpc.COM_NullProc) == GeoComReply(0, (), 1)
    assert bench.call(Rpc.COM_GetDoublePrecision).values == ("15",)
    assert bench.call(Rpc.CSV_GetInstrumentName).string(0) == "MS50"
    assert bench.call(Rpc.CSV_GetInstrumentNo).integer(0) == 1804512
    assert len(bench.call(Rpc.COM_GetSWVersion).values) == 3
    assert len(bench.call(Rpc.CSV_GetSWVersion, crc=True).values) == 3


async def test_lock_in_codes_follow_the_setup_order(bench: Bench) -> None:
    bench.emu.sample()
    assert bench.call(Rpc.AUT_LockIn).rc == Rc.AUT_NOT_ENABLED
    assert bench.call(Rpc.AUS_SetUserAtrState, "1").rc == 0
    assert bench.call(Rpc.AUT_LockIn).rc == Rc.AUT_NO_LOCK
    assert bench.call(Rpc.AUS_SetUserLockState, "1").rc == 0
    assert bench.call(Rpc.AUS_GetUserLockState).values == ("1",)
    bench.world.prism_blocked = True
    assert bench.call(Rpc.AUT_FineAdjust, "0.1", "0.1", "0").rc == Rc.AUT_NO_TARGET
    assert bench.call(Rpc.BAP_SearchTarget, "0").rc == Rc.AUT_NO_TARGET
    bench.world.prism_blocked = False
    assert bench.call(Rpc.AUT_FineAdjust, "0.1", "0.1", "0").rc == 0
    assert bench.call(Rpc.AUT_LockIn).rc == 0
    assert bench.call(Rpc.MOT_ReadLockStatus).values == ("1",)


async def test_coordinates_before_and_after_measuring(bench: Bench) -> None:
    bench.emu.sample()
    r = bench.call(Rpc.TMC_GetCoordinate, "100", "1")
    assert r.rc == Rc.TMC_ANGLE_OK and len(r.values) == 8  # no distance yet, 8 values anyway
    bench.call(Rpc.AUS_SetUserLockState, "1")
    bench.call(Rpc.AUT_FineAdjust, "0.1", "0.1", "0")
    bench.call(Rpc.AUT_LockIn)
    assert bench.call(Rpc.TMC_SetEdmMode, "9").rc == 0
    assert bench.call(Rpc.TMC_DoMeasure, "1", "1").rc == 0
    r = bench.call(Rpc.TMC_GetCoordinate, "100", "1", crc=True)
    assert r.rc == 0
    e, n, h = r.floats(3)
    assert (e, n, h) == pytest.approx((3.0, 22.0, 0.22), abs=0.01)
    full = bench.call(Rpc.TMC_GetFullMeas, "100", "1")
    assert full.rc == 0 and len(full.values) == 8
    assert full.number(6) == pytest.approx(np.linalg.norm([3.0, 22.0, 0.22]), abs=0.01)
    hz, v, s = bench.call(Rpc.TMC_GetSimpleMea, "100", "1").floats(3)
    assert 0 < hz < 0.2 and v == pytest.approx(np.arctan2(np.hypot(3, 22), 0.22), abs=1e-3)
    assert s == pytest.approx(full.number(6), abs=0.01)


async def test_lock_is_lost_when_blocked_and_prediction_times_out(bench: Bench) -> None:
    bench.call(Rpc.AUS_SetUserLockState, "1")
    bench.emu.sample()
    bench.call(Rpc.AUT_FineAdjust, "0.1", "0.1", "0")
    bench.call(Rpc.AUT_LockIn)
    bench.call(Rpc.TMC_DoMeasure, "1", "1")
    bench.call(Rpc.TMC_SetEdmMode, "9")
    bench.call(Rpc.TMC_DoMeasure, "1", "1")
    bench.world.prism_blocked = True
    bench.emu.sample()
    assert bench.call(Rpc.MOT_ReadLockStatus).values == ("2",)
    assert bench.call(Rpc.TMC_GetCoordinate, "100", "1").rc == Rc.TMC_ANGLE_OK
    await asyncio.sleep(0.35)  # the instrument's timing: past its 0.3 s prediction
    bench.emu.sample()
    assert bench.call(Rpc.MOT_ReadLockStatus).values == ("0",)
    assert bench.call(Rpc.TMC_GetCoordinate, "100", "1").rc == Rc.TMC_DIST_ERROR
    assert bench.call(Rpc.AUT_LockIn).rc == Rc.AUT_NO_TARGET


async def test_protocol_errors(bench: Bench) -> None:
    assert bench.call(12345).rc == Rc.COM_PROC_UNAVAIL
    assert bench.call(Rpc.TMC_SetEdmMode).rc == Rc.IVPARAM
    assert bench.call(Rpc.TMC_SetEdmMode, "99").rc == Rc.IVPARAM
    bench.out.clear()
    bad = f"%R1Q,0,9,{crc16_arc(b'%R1Q,0,9:') ^ 1}:".encode()
    bench.emu.feed(b"\n" + bad + b"\r\n")
    reply = GeoComReply.from_bytes(bytes(bench.out))
    assert reply.com_rc == Rc.COM_SRVR_RX_CHECKSUM_ERROR and reply.trid == 9 and reply.use_crc
    bench.out.clear()
    bench.emu.feed(b"\n\r\nnoise\r\n")  # geocompy's buffer clear and line noise: no answer
    assert bench.out == b""


async def test_emulator_survives_ten_thousand_random_lines(bench: Bench) -> None:
    import random

    rnd = random.Random(7)
    alphabet = b'%R1Q,0123456789:.-"\r\n abc'
    for _ in range(10_000):
        bench.emu.feed(bytes(rnd.choice(alphabet) for _ in range(rnd.randint(1, 40))))
    bench.emu.feed(b"\r\n")
    assert bench.call(Rpc.COM_NullProc).rc == 0
