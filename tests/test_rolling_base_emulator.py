"""The rolling-base board's answers and the host decoder's versioning rules (issue 16),
bytes fed directly: board→host types are UNKNOWN_TYPE, DISABLE keeps an ESTOP latched,
telemetry is 19 bytes and may grow, new flag bits are kept."""

from __future__ import annotations

import struct

import pytest

from drivers.rolling_base.codec import (
    SYNC,
    TELEMETRY_PAYLOAD_LEN,
    Ack,
    BaseState,
    Disable,
    Drive,
    EmergencyStop,
    Enable,
    Frame,
    FrameBuffer,
    MalformedMessage,
    MsgType,
    Pong,
    Result,
    Telemetry,
    TelemetryFlag,
    crc16_ccitt_false,
)
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.hil.world import World


def raw_frame(seq: int, kind: int, payload: bytes) -> bytes:
    inner = bytes((len(payload), seq, kind)) + payload
    return SYNC + inner + struct.pack("<H", crc16_ccitt_false(inner))


class Bench:
    def __init__(self, world: World) -> None:
        self.emu = RollingBaseEmulator(world)
        self.out = bytearray()
        self.emu.attach(self.out.extend)

    def send(self, data: bytes) -> list[Frame]:
        self.out.clear()
        self.emu.feed(data)
        return FrameBuffer().feed(bytes(self.out))

    def ack(self, data: bytes) -> Ack:
        (reply,) = self.send(data)
        assert isinstance(reply.body, Ack)
        return reply.body


@pytest.fixture
def bench(paper_scenario: Scenario) -> Bench:
    return Bench(World(paper_scenario))


TELEMETRY = Telemetry(
    1000, 50, -120, 50, -100, 12300, BaseState.ENABLED, TelemetryFlag.NONE, 0, 0, 7
)


@pytest.mark.parametrize(
    ("kind", "payload"),
    [
        (MsgType.ACK, b"\x04\x00"),  # well formed
        (MsgType.ACK, b"\x04"),  # too short for an ACK
        (MsgType.ACK, b"\x04\x77"),  # unknown result
        (MsgType.PONG, Pong(1, 0, 3, 300).payload()),
        (MsgType.PONG, b""),
        (MsgType.TELEMETRY, TELEMETRY.payload()),
        (MsgType.TELEMETRY, b"\x00" * 7),
        (MsgType.TELEMETRY, TELEMETRY.payload()[:12] + b"\x09" + TELEMETRY.payload()[13:]),
        (0x42, b""),
    ],
)
async def test_board_to_host_types_are_unknown_to_the_board(
    bench: Bench, kind: int, payload: bytes
) -> None:
    ack = bench.ack(raw_frame(9, kind, payload))
    assert ack == Ack(kind, Result.UNKNOWN_TYPE)


async def test_host_types_keep_their_specific_errors(bench: Bench) -> None:
    assert bench.ack(raw_frame(1, MsgType.DRIVE, b"\x00")).result == Result.BAD_LENGTH
    assert bench.ack(Frame(2, Enable(5)).to_bytes()).result == Result.BAD_VALUE


async def test_disable_leaves_an_emergency_stop_latched(bench: Bench) -> None:
    assert bench.ack(Frame(1, Enable(300)).to_bytes()).result == Result.OK
    assert bench.ack(Frame(2, EmergencyStop()).to_bytes()).result == Result.OK
    assert bench.ack(Frame(3, Disable()).to_bytes()).result == Result.OK
    assert bench.emu.state is BaseState.ESTOP
    assert bench.ack(Frame(4, Drive(50, 0)).to_bytes()).result == Result.ESTOP_LATCHED
    assert bench.ack(Frame(5, Enable(300)).to_bytes()).result == Result.OK  # only ENABLE clears
    assert bench.emu.state is BaseState.ENABLED
    assert bench.ack(Frame(6, Disable()).to_bytes()).result == Result.OK
    assert bench.emu.state is BaseState.DISABLED


def test_telemetry_is_19_bytes_in_a_26_byte_frame() -> None:
    assert TELEMETRY_PAYLOAD_LEN == len(TELEMETRY.payload()) == 19
    assert len(Frame(1, TELEMETRY).to_bytes()) == 26


def test_host_accepts_a_longer_telemetry_and_new_flag_bits() -> None:
    payload = bytearray(TELEMETRY.payload())
    payload[15] = int(TelemetryFlag.NO_LOAD) | 0x40  # a bit a later 1.x may add
    longer = bytes(payload) + b"\x01\x02\x03\x04"
    (frame,) = FrameBuffer().feed(raw_frame(3, MsgType.TELEMETRY, longer))
    t = frame.body
    assert isinstance(t, Telemetry)
    assert t.flags & TelemetryFlag.NO_LOAD and int(t.flags) == 0x42
    assert not t.flags & TelemetryFlag.AT_ARRAY_END
    assert t.last_cmd_seq == 7 and t.supply_mv == 12300
    # shorter than 19 bytes is malformed
    buf = FrameBuffer()
    frames, errors = buf.feed_with_errors(raw_frame(4, MsgType.TELEMETRY, bytes(payload[:18])))
    assert frames == [] and isinstance(errors[0], MalformedMessage)
    assert errors[0].reason == Result.BAD_LENGTH
