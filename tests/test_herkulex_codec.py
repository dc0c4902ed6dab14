"""HerkuleX codec: golden vectors, a pyherkulex-style reference, round trips, reassembly, fuzz."""

from __future__ import annotations

import contextlib
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.herkulex.codec import (
    BROADCAST_ID,
    DRS_0101,
    DRS_0402,
    FACTORY_ID,
    Ack,
    BadChecksum,
    Command,
    Garbage,
    HerkulexChecksumError,
    HerkulexCodecError,
    IJog,
    IJogEntry,
    JogFlag,
    Message,
    Packet,
    PacketReader,
    Ram,
    ReadAck,
    Reboot,
    RegisterRead,
    RegisterWrite,
    Rollback,
    SJog,
    SJogEntry,
    Stat,
    TorqueMode,
    decode,
    decode_bytes,
    jog_speed,
    playtime_ticks,
    speed_jog,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# ---------------------------------------------------------------- golden vectors
def test_golden_stat_to_factory_id() -> None:
    assert Stat(FACTORY_ID).to_bytes() == h("FF FF 07 FD 07 FC 02")


def test_golden_stat_ack_detail_0x42() -> None:
    frame = h("FF FF 09 FD 47 F0 0E 00 42")
    assert Ack(FACTORY_ID, Command.STAT, 0x00, 0x42).to_bytes() == frame
    assert decode_bytes(frame) == Ack(FACTORY_ID, Command.STAT, 0x00, 0x42)


def test_golden_broadcast_torque_on() -> None:
    msg = RegisterWrite(BROADCAST_ID, Ram.TORQUE_CONTROL, bytes((TorqueMode.ON,)))
    assert msg.to_bytes() == h("FF FF 0A FE 03 A2 5C 34 01 60")


def test_golden_i_jog_512_green_672ms() -> None:
    msg = IJog((IJogEntry(FACTORY_ID, 512, JogFlag.GREEN, playtime_ticks(0.672)),), FACTORY_ID)
    assert playtime_ticks(0.672) == 60
    assert msg.to_bytes() == h("FF FF 0C FD 05 32 CC 00 02 04 FD 3C")
    assert decode_bytes(msg.to_bytes()) == msg


# Captured from DRS-0101 servos and published with the robot-mitya/herkulex-servo scripts.
@pytest.mark.parametrize(
    ("frame", "message"),
    [
        ("FF FF 07 FD 09 F2 0C", Reboot(FACTORY_ID)),
        ("FF FF 07 FE 07 FE 00", Stat(BROADCAST_ID)),
        ("FF FF 0A FD 03 A0 5E 34 01 60", RegisterWrite(FACTORY_ID, 52, b"\x60")),
        ("FF FF 0A FD 03 C0 3E 35 01 01", RegisterWrite(FACTORY_ID, 53, b"\x01")),
        ("FF FF 09 FD 04 C8 36 3A 02", RegisterRead(FACTORY_ID, 58, 2)),
        ("FF FF 0C FD 05 20 DE 1E 02 08 FD 3C", IJog((IJogEntry(0xFD, 542, 0x08, 60),), 0xFD)),
        ("FF FF 0D FD 44 B2 4C 3A 02 1F 62 00 42", ReadAck(0xFD, 58, b"\x1f\x62", 0, 0x42)),
    ],
)
def test_captured_frames(frame: str, message: Message) -> None:
    assert decode_bytes(h(frame)) == message
    assert message.to_bytes() == h(frame)


def test_captured_position_answer_is_10_degrees() -> None:
    ack = decode_bytes(h("FF FF 0D FD 44 B2 4C 3A 02 1F 62 00 42"))
    assert isinstance(ack, ReadAck)
    counts = ack.u16() & DRS_0101.position_mask
    assert counts == 543
    assert math.degrees(DRS_0101.counts_to_rad(counts)) == pytest.approx(10.075)


# ----------------------------------------- pyherkulex reference (documented formula)
def pyherkulex_style(body: list[int]) -> bytes:
    """What pyherkulex's send_data does: body = [size, pID, cmd, data…]; cs over body."""
    x = 0
    for b in body:
        x ^= b
    cs1 = x & 0xFE
    cs2 = (~cs1) & 0xFE
    out = list(body)
    out.insert(0, 0xFF)
    out.insert(1, 0xFF)
    out.insert(5, cs1)
    out.insert(6, cs2)
    return bytes(out)


ids = st.integers(0, 0xFE)
u8 = st.integers(0, 255)


@given(pid=ids, cmd=u8, data=st.binary(max_size=40))
def test_checksums_agree_with_pyherkulex(pid: int, cmd: int, data: bytes) -> None:
    body = [7 + len(data), pid, cmd, *data]
    assert Packet(pid, cmd, data).to_bytes() == pyherkulex_style(body)


@given(
    pid=st.integers(0, 0xFD),
    goal=st.integers(0, 1023),
    led=st.sampled_from([0, 4, 8, 16]),
    ticks=u8,
)
def test_i_jog_layout_agrees_with_pyherkulex(pid: int, goal: int, led: int, ticks: int) -> None:
    # set_servo_position(servoid, goalposition, goaltime, led) in pyherkulex
    body = [0x0C, pid, 0x05, goal & 0xFF, goal >> 8, led, pid, ticks]
    assert IJog((IJogEntry(pid, goal, led, ticks),), pid).to_bytes() == pyherkulex_style(body)


@given(pid=st.integers(0, 0xFD), speed=st.integers(1, 1023))
def test_speed_jog_negative_sets_0x4000(pid: int, speed: int) -> None:
    assert speed_jog(-speed) == 0x4000 | speed
    assert jog_speed(speed_jog(-speed)) == -speed
    assert jog_speed(speed_jog(speed)) == speed


def test_model_conversions() -> None:
    assert DRS_0101.rad_to_counts(0.0) == 512
    assert DRS_0402.rad_to_counts(0.0) == 16384
    assert DRS_0101.counts_to_rad(512 + 100) == pytest.approx(math.radians(32.5))
    assert DRS_0402.counts_to_rad(16384 + 1000) == pytest.approx(math.radians(27.78))
    assert DRS_0101.rad_to_counts(10.0) == 1023
    for q in (-1.0, -0.3, 0.0, 0.2, 1.1):
        assert DRS_0402.counts_to_rad(DRS_0402.rad_to_counts(q)) == pytest.approx(q, abs=3e-4)


# --------------------------------------------------------------------- round trips
mem = st.sampled_from(["ram", "eep"])
messages = st.one_of(
    st.builds(RegisterWrite, ids, u8, st.binary(min_size=1, max_size=40), mem),
    st.builds(RegisterRead, ids, u8, st.integers(1, 100), mem),
    st.builds(
        IJog,
        st.lists(
            st.builds(IJogEntry, ids, st.integers(0, 0xFFFF), u8, u8), min_size=1, max_size=10
        ).map(tuple),
        ids,
    ),
    st.builds(
        SJog,
        u8,
        st.lists(
            st.builds(SJogEntry, ids, st.integers(0, 0xFFFF), u8), min_size=1, max_size=10
        ).map(tuple),
        ids,
    ),
    st.builds(Stat, ids),
    st.builds(Reboot, ids),
    st.builds(Rollback, ids, st.booleans(), st.booleans()),
    st.builds(ReadAck, ids, u8, st.binary(min_size=1, max_size=60), u8, u8, mem),
    st.builds(Ack, ids, st.sampled_from([c for c in Command if c not in (2, 4)]), u8, u8),
)


@given(messages)
def test_round_trip_every_message(msg: object) -> None:
    frame = msg.to_bytes()  # type: ignore[attr-defined]
    assert decode_bytes(frame) == msg
    assert Packet.from_bytes(frame).to_bytes() == frame


def test_encoder_rejects_out_of_range() -> None:
    with pytest.raises(HerkulexCodecError):
        Packet(256, 1)
    with pytest.raises(HerkulexCodecError):
        SJog(300, (SJogEntry(1, 0, 0),)).to_bytes()
    with pytest.raises(HerkulexCodecError):
        IJog(()).to_bytes()
    with pytest.raises(HerkulexCodecError):
        speed_jog(2000)


def test_bit0_flips_pass_the_checksum() -> None:
    """A protocol weakness, kept visible: cs1 = XOR & 0xFE ignores bit 0 of every byte."""
    frame = bytearray(ReadAck(1, 58, b"\x00\x02", 0, 0x42).to_bytes())
    frame[10] ^= 0x01
    assert decode_bytes(bytes(frame)) == ReadAck(1, 58, b"\x00\x03", 0, 0x42)


def test_bad_checksum_is_its_own_error() -> None:
    frame = bytearray(Stat(1).to_bytes())
    frame[5] ^= 0x02
    with pytest.raises(HerkulexChecksumError):
        Packet.from_bytes(bytes(frame))


# ---------------------------------------------------------------------- reassembly
@given(st.lists(messages, min_size=1, max_size=6))
def test_reader_one_byte_at_a_time(msgs: list[object]) -> None:
    stream = b"".join(m.to_bytes() for m in msgs)  # type: ignore[attr-defined]
    r = PacketReader()
    got = [item for b in stream for item in r.feed(bytes((b,)))]
    assert [decode(p) for p in got if isinstance(p, Packet)] == msgs
    assert not [g for g in got if not isinstance(g, Packet)]


@given(st.lists(messages, min_size=1, max_size=6), st.randoms(use_true_random=False))
def test_reader_random_splits_with_garbage(msgs: list[object], rnd: random.Random) -> None:
    parts = []
    for m in msgs:
        junk = bytes(rnd.choice([0x00, 0x12, 0xFF, 0x7E, 0xFE]) for _ in range(rnd.randint(0, 5)))
        # garbage never ends in FF (it would merge with the header) in this test
        parts.append(junk.rstrip(b"\xff") + m.to_bytes())  # type: ignore[attr-defined]
    stream = b"".join(parts)
    r = PacketReader()
    got = []
    i = 0
    while i < len(stream):
        n = rnd.randint(1, 9)
        got += r.feed(stream[i : i + n])
        i += n
    assert [decode(p) for p in got if isinstance(p, Packet)] == msgs
    # the recording stays complete: every byte is in a packet or in garbage
    total = sum(len(x.to_bytes()) if isinstance(x, Packet) else len(x.data) for x in got) + len(r)
    assert total == len(stream)


def test_reader_reports_bad_checksum_and_recovers() -> None:
    good = Stat(3).to_bytes()
    bad = bytearray(Ack(3, Command.STAT, 0, 0x42).to_bytes())
    bad[-1] ^= 0x10
    items = PacketReader().feed(bytes(bad) + good)
    assert isinstance(items[0], BadChecksum) and items[0].pid == 3
    assert items[1] == Packet.from_bytes(good)


def test_reader_flush_returns_partial() -> None:
    r = PacketReader()
    assert r.feed(Stat(3).to_bytes()[:5]) == []
    assert r.flush() == Stat(3).to_bytes()[:5]
    assert len(r) == 0


def test_reader_skips_leading_garbage() -> None:
    items = PacketReader().feed(b"\x01\x02\xff" + Stat(1).to_bytes())
    # The stray 0xFF before the real header is garbage too: FF FF FF is not a header
    # followed by a valid size, so the hunt moves one byte on.
    assert items == [Garbage(b"\x01\x02\xff"), Packet(1, Command.STAT)]


# --------------------------------------------------------------------------- fuzz
def test_fuzz_garbage_and_mutations_raise_only_codec_error() -> None:
    rng = random.Random(1234)
    seeds = [
        Stat(1).to_bytes(),
        RegisterRead(2, 58, 2).to_bytes(),
        ReadAck(2, 58, b"\x00\x02", 0, 0x42).to_bytes(),
        SJog(20, (SJogEntry(1, 512, 4), SJogEntry(2, 600, 4))).to_bytes(),
        IJog((IJogEntry(1, 512, 4, 60),)).to_bytes(),
    ]
    reader = PacketReader()
    for i in range(20_000):  # 10,000 garbage + 10,000 mutated
        if i % 2:
            data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
        else:
            m = bytearray(rng.choice(seeds))
            for _ in range(rng.randint(1, 3)):
                op = rng.randrange(3)
                if op == 0 and m:
                    m[rng.randrange(len(m))] = rng.randrange(256)
                elif op == 1:
                    m.insert(rng.randrange(len(m) + 1), rng.randrange(256))
                elif m:
                    del m[rng.randrange(len(m))]
            data = bytes(m)
        with contextlib.suppress(HerkulexCodecError):
            decode_bytes(data)
        for item in reader.feed(data):
            if isinstance(item, Packet):
                with contextlib.suppress(HerkulexCodecError):
                    decode(item)
    assert len(reader) <= 223


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_fuzz_hypothesis_binary(data: bytes) -> None:
    with contextlib.suppress(HerkulexCodecError):
        decode_bytes(data)
    r = PacketReader()
    for item in r.feed(data):
        if isinstance(item, Packet):
            with contextlib.suppress(HerkulexCodecError):
                decode(item)
    assert len(r) <= 223
