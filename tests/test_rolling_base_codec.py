"""Rolling-base codec: check value, round trips, reassembly, garbage and mutation fuzz."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.rolling_base.codec import (
    Ack,
    BaseState,
    Disable,
    Drive,
    EmergencyStop,
    Enable,
    Frame,
    FrameBuffer,
    MalformedMessage,
    Ping,
    Pong,
    Result,
    RollingBaseCodecError,
    Telemetry,
    TelemetryFlag,
    crc16_ccitt_false,
)
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.hil.world import World

u8 = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-32768, 32767)

payloads = st.one_of(
    st.just(Ping()),
    st.builds(Enable, u16),
    st.just(Disable()),
    st.builds(Drive, i16, i16),
    st.just(EmergencyStop()),
    st.builds(Ack, u8, st.sampled_from(Result)),
    st.builds(Pong, u8, u8, u16, u16),
    st.builds(
        Telemetry,
        st.integers(0, 0xFFFFFFFF),
        i16,
        i16,
        i16,
        i16,
        u16,
        st.sampled_from(BaseState),
        st.integers(0, 15).map(TelemetryFlag),
        u8,
        u8,
        u8,
    ),
)
frames = st.builds(Frame, u8, payloads)


def test_crc_is_ccitt_false_with_its_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1


def test_known_frame_bytes() -> None:
    # documented example in docs/protocols/rolling-base.md
    assert Frame(7, Ping()).to_bytes() == bytes.fromhex("a55a0007012a45")
    assert Frame(1, Drive(100, -1500)).to_bytes()[:9] == bytes.fromhex("a55a040104640024fa")


@given(frames)
def test_round_trip(frame: Frame) -> None:
    assert Frame.from_bytes(frame.to_bytes()) == frame


@given(st.lists(frames, min_size=1, max_size=8))
def test_one_byte_at_a_time(fs: list[Frame]) -> None:
    buf = FrameBuffer()
    out: list[Frame] = []
    for b in b"".join(f.to_bytes() for f in fs):
        out += buf.feed(bytes([b]))
    assert out == fs


@given(st.lists(frames, min_size=1, max_size=8), st.randoms(use_true_random=False))
def test_random_splits_with_garbage_between(fs: list[Frame], rnd: random.Random) -> None:
    stream = bytearray()
    for f in fs:
        # garbage without a sync pair, so it cannot hide a frame
        stream += bytes(rnd.choice(b"\x00\x11\x5a\xff\x42") for _ in range(rnd.randint(0, 6)))
        stream += f.to_bytes()
    buf = FrameBuffer()
    out: list[Frame] = []
    i = 0
    while i < len(stream):
        n = rnd.randint(1, 9)
        out += buf.feed(bytes(stream[i : i + n]))
        i += n
    assert out == fs


def test_ten_thousand_garbage_and_mutated_inputs_raise_only_the_codec_error() -> None:
    rnd = random.Random(4)
    good = [
        Frame(1, Drive(120, 800)).to_bytes(),
        Frame(
            2, Telemetry(5, 1, 2, 3, 4, 12000, BaseState.ENABLED, TelemetryFlag.NONE, 0, 0, 1)
        ).to_bytes(),
        Frame(3, Enable(300)).to_bytes(),
    ]
    buf = FrameBuffer()
    decoded = 0
    for i in range(10_000):
        if i % 2:
            data = bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 40)))
        else:
            m = bytearray(rnd.choice(good))
            for _ in range(rnd.randint(1, 3)):
                op = rnd.randrange(3)
                if op == 0:
                    m[rnd.randrange(len(m))] ^= 1 << rnd.randrange(8)
                elif op == 1 and len(m) > 1:
                    del m[rnd.randrange(len(m))]
                else:
                    m.insert(rnd.randrange(len(m) + 1), rnd.randrange(256))
            data = bytes(m)
        try:
            Frame.from_bytes(data)
            decoded += 1
        except RollingBaseCodecError:
            pass
        buf.feed(data)  # never raises, whatever comes
    assert buf.bad_frames > 0 and buf.discarded_bytes > 0
    assert decoded < 100  # CRC-16 lets almost nothing through
    # after all that, the buffer still finds a good frame
    assert buf.feed(b"\xa5" * 3 + good[2]) == [Frame.from_bytes(good[2])]


def test_bad_crc_and_malformed_are_told_apart() -> None:
    raw = bytearray(Frame(9, Enable(300)).to_bytes())
    raw[-1] ^= 0xFF
    with pytest.raises(RollingBaseCodecError, match="CRC"):
        Frame.from_bytes(bytes(raw))
    # good CRC, wrong payload length: answerable with BAD_LENGTH
    import binascii
    import struct

    inner = bytes((1, 9, 0x02, 0x05))
    bad = b"\xa5\x5a" + inner + struct.pack("<H", binascii.crc_hqx(inner, 0xFFFF))
    with pytest.raises(MalformedMessage) as info:
        Frame.from_bytes(bad)
    assert info.value.seq == 9 and info.value.reason is Result.BAD_LENGTH
    frames, errors = FrameBuffer().feed_with_errors(bad + Frame(10, Ping()).to_bytes())
    assert frames == [Frame(10, Ping())] and isinstance(errors[0], MalformedMessage)


@settings(max_examples=200)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 10))
def test_drive_of_rejects_non_finite(speed: float, steer: float) -> None:
    try:
        d = Drive.of(speed, steer)
    except RollingBaseCodecError:
        assert speed != speed or abs(speed) == float("inf")
    else:
        assert -32767 <= d.speed_mm_s <= 32767


async def test_board_emulator_survives_garbage(paper_scenario: Scenario) -> None:
    emu = RollingBaseEmulator(World(paper_scenario))
    out = bytearray()
    emu.attach(out.extend)
    rnd = random.Random(11)
    good = [Frame(5, Enable(300)).to_bytes(), Frame(6, Drive(50, 0)).to_bytes()]
    for i in range(10_000):
        if i % 3 == 0:
            m = bytearray(rnd.choice(good))
            m[rnd.randrange(len(m))] ^= 1 << rnd.randrange(8)
            emu.feed(bytes(m))
        else:
            emu.feed(bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 30))))
    emu.feed(b"\x00" * 40 + Frame(9, Ping()).to_bytes())
    answers = FrameBuffer().feed(bytes(out))
    assert answers and answers[-1].seq == 9 and isinstance(answers[-1].body, Pong)
