"""Micro-servo protocol v1.1 codec: CRC, the spec's examples, round trips, reassembly, fuzz."""

from __future__ import annotations

import binascii
import contextlib
import random
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.microservo.codec import (
    BROADCAST,
    BadCrc,
    BadLength,
    ClearFaults,
    Cmd,
    Frame,
    FrameReader,
    Garbage,
    JointKind,
    MicroServoCodecError,
    MicroServoCrcError,
    Nak,
    NakReason,
    Ping,
    PingReply,
    ProbeFlags,
    ProbeReply,
    ReadProbe,
    ReadState,
    SetAddress,
    SetGoal,
    SetTorque,
    StateReply,
    StatusReply,
    Stop,
    SyncGoal,
    SyncRead,
    TorqueMode,
    crc16,
    decode,
    decode_bytes,
    probe_reading_from_wire,
    probe_reading_to_wire,
    to_bytes,
)

SPEC = Path(__file__).resolve().parent.parent / "docs" / "protocols" / "microservo.md"


def test_crc_check_value_and_independent_reference() -> None:
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value
    rng = random.Random(7)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 60)))
        assert crc16(data) == binascii.crc_hqx(data, 0xFFFF)


def spec_examples() -> list[tuple[str, str]]:
    """``| description | A5 5A … |`` rows of the spec's examples table."""
    rows = re.findall(r"^\| ([^|]+?) \| `((?:[0-9A-F]{2} ?)+)` \|", SPEC.read_text(), re.M)
    assert len(rows) >= 6
    return rows


def test_spec_examples_are_valid_frames() -> None:
    for description, hexes in spec_examples():
        data = bytes.fromhex(hexes)
        body = data[2:-2]
        assert int.from_bytes(data[-2:], "little") == binascii.crc_hqx(body, 0xFFFF), description
        decode_bytes(data)


def test_spec_example_values() -> None:
    ex = {d.strip(): bytes.fromhex(h) for d, h in spec_examples()}
    assert decode_bytes(ex["PING to servo 1, seq 1"]) == Ping(1, 1)
    assert to_bytes(Ping(1, 1)) == ex["PING to servo 1, seq 1"]
    assert (
        to_bytes(SetGoal(2, 523599, 500, 7))
        == ex["SET_GOAL servo 2 to 0.523599 rad in 500 ms, seq 7"]
    )
    sync = SyncGoal(300, ((1, 0), (2, -261799), (3, 150000)), 9)
    assert to_bytes(sync) == ex["SYNC_GOAL 1→0, 2→−0.261799 rad, 3→0.15 m, 300 ms, seq 9"]
    reply = StateReply(3, 0x0006, 150000, 0, 12, 10)
    assert to_bytes(reply) == ex["READ_STATE reply from 3: torque on, in position, 0.15 m, 12 mA"]
    assert (
        to_bytes(SetTorque(BROADCAST, TorqueMode.FREE, 11)) == ex["TORQUE free, broadcast, seq 11"]
    )
    nak = Nak(1, 0x0400, Cmd.SET_GOAL, NakReason.TORQUE_OFF, 12)
    assert to_bytes(nak) == ex["NAK from 1: SET_GOAL refused, torque off (RESET flag set)"]


def test_spec_probe_examples() -> None:
    ex = {d.strip(): bytes.fromhex(h) for d, h in spec_examples()}
    assert to_bytes(ReadProbe(4, 13)) == ex["READ_PROBE to the probe 4, seq 13"]
    assert decode_bytes(ex["READ_PROBE to the probe 4, seq 13"]) == ReadProbe(4, 13)
    ok = decode_bytes(ex["READ_PROBE reply from 4: reading 0.75, contact, valid, sample 1234"])
    assert ok == ProbeReply(4, 0, 49151, ProbeFlags.CONTACT | ProbeFlags.VALID, 1234, 13)
    assert isinstance(ok, ProbeReply)
    assert probe_reading_from_wire(ok.reading) == pytest.approx(0.75, abs=1 / 65535)
    # the frame byte for byte as §5.1 lays it out
    raw = ex["READ_PROBE reply from 4: reading 0.75, contact, valid, sample 1234"]
    assert len(raw) == 17 and raw[3] == 0x89 and raw[5] == 9
    assert int.from_bytes(raw[8:10], "little") == 49151 and raw[10] == 0x03
    assert int.from_bytes(raw[11:15], "little") == 1234
    bad = decode_bytes(ex["READ_PROBE reply from 4: head unplugged (SENSOR_FAULT), sample 1234"])
    assert bad == ProbeReply(4, 0x0080, 0, 0, 1234, 14)
    ping = decode_bytes(ex["PING reply from 4: probe, v1.1, firmware 1.1, RESET"])
    assert ping == PingReply(4, 0x0400, 1, 1, JointKind.PROBE, 0x0101, 0, 0, 15)
    nak = decode_bytes(ex["NAK from 1: READ_PROBE unknown to a servo"])
    assert nak == Nak(1, 0, Cmd.READ_PROBE, NakReason.UNKNOWN_COMMAND, 16)


def test_probe_reading_scale() -> None:
    assert probe_reading_to_wire(0.0) == 0 and probe_reading_to_wire(1.0) == 0xFFFF
    assert probe_reading_to_wire(-0.2) == 0 and probe_reading_to_wire(7.0) == 0xFFFF
    assert probe_reading_to_wire(float("nan")) == 0
    assert probe_reading_from_wire(0xFFFF) == 1.0


@given(st.floats(0.0, 1.0))
def test_probe_reading_round_trip_within_one_count(x: float) -> None:
    back = probe_reading_from_wire(probe_reading_to_wire(x))
    assert abs(back - x) <= 0.5 / 0xFFFF + 1e-12


@given(st.integers(1, 0xEF), st.integers(0, 0xFFFF), st.integers(0, 255), st.integers(0, 2**32 - 1))
def test_probe_reply_round_trip(addr: int, reading: int, flags: int, counter: int) -> None:
    reply = ProbeReply(addr, 0x0004, reading, flags, counter, 3)
    data = to_bytes(reply)
    assert len(data) == 17
    assert decode_bytes(data) == reply


def test_probe_frames_are_strict_requests_lenient_replies() -> None:
    with pytest.raises(MicroServoCodecError):
        decode(Frame(4, Cmd.READ_PROBE, 0, b"\x00"))  # a request has no payload
    with pytest.raises(MicroServoCodecError):
        decode(Frame(4, 0x80 | Cmd.READ_PROBE, 0, bytes(8)))  # a reply is ≥ 9 bytes
    f = ProbeReply(4, 1, 2, 3, 4, 5).to_frame()
    assert decode(Frame(f.addr, f.ctrl, f.seq, f.payload + b"\x01\x02")) == ProbeReply(
        4, 1, 2, 3, 4, 5
    )
    with pytest.raises(MicroServoCodecError):
        ProbeReply(4, 0, 0x10000, 0, 0).to_frame()
    with pytest.raises(MicroServoCodecError):
        ProbeReply(4, 0, 0, 0, 2**32).to_frame()
    with pytest.raises(MicroServoCodecError):
        ReadProbe(0).to_frame()


addrs = st.integers(1, 0xEF)
seqs = st.integers(0, 255)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
messages = st.one_of(
    st.builds(Ping, addrs, seqs),
    st.builds(SetGoal, addrs, i32, u16, seqs),
    st.builds(
        SyncGoal, u16, st.lists(st.tuples(addrs, i32), min_size=1, max_size=9).map(tuple), seqs
    ),
    st.builds(ReadState, addrs, seqs),
    st.builds(SetTorque, st.one_of(addrs, st.just(BROADCAST)), st.sampled_from(TorqueMode), seqs),
    st.builds(ClearFaults, addrs, seqs),
    st.builds(Stop, addrs, seqs),
    st.builds(SetAddress, addrs, addrs, seqs),
    st.builds(
        StatusReply,
        addrs,
        st.sampled_from([Cmd.SET_GOAL, Cmd.TORQUE, Cmd.CLEAR_FAULTS, Cmd.STOP, Cmd.SET_ADDRESS]),
        u16,
        seqs,
    ),
    st.builds(
        PingReply,
        addrs,
        u16,
        st.integers(0, 255),
        st.integers(0, 255),
        st.sampled_from(JointKind),
        u16,
        i32,
        i32,
        seqs,
    ),
    st.builds(StateReply, addrs, u16, i32, i32, st.integers(-32768, 32767), seqs),
    st.builds(Nak, addrs, u16, st.integers(0, 255), st.sampled_from(NakReason), seqs),
    st.builds(ReadProbe, addrs, seqs),
    st.builds(ProbeReply, addrs, u16, u16, st.integers(0, 255), st.integers(0, 2**32 - 1), seqs),
)


@given(messages)
def test_round_trip_every_message(msg: object) -> None:
    data = to_bytes(msg)  # type: ignore[arg-type]
    assert decode_bytes(data) == msg
    assert Frame.from_bytes(data).to_bytes() == data


def test_reply_with_newer_minor_tail_is_accepted() -> None:
    f = StateReply(1, 2, 3, 4, 5, 6).to_frame()
    longer = Frame(f.addr, f.ctrl, f.seq, f.payload + b"\x99\x98")
    assert decode(longer) == StateReply(1, 2, 3, 4, 5, 6)
    with pytest.raises(MicroServoCodecError):
        decode(Frame(1, Cmd.PING, 0, b"\x00"))  # requests are strict


def test_encoder_rejects_bad_values() -> None:
    with pytest.raises(MicroServoCodecError):
        SetGoal(1, 2**31, 0).to_frame()
    with pytest.raises(MicroServoCodecError):
        Ping(0).to_frame()
    with pytest.raises(MicroServoCodecError):
        SyncGoal(10, ()).to_frame()


def test_crc_error_type() -> None:
    data = bytearray(to_bytes(Ping(1, 1)))
    data[-1] ^= 1
    with pytest.raises(MicroServoCrcError):
        Frame.from_bytes(bytes(data))


@given(st.lists(messages, min_size=1, max_size=6))
def test_reader_one_byte_at_a_time(msgs: list[object]) -> None:
    stream = b"".join(to_bytes(m) for m in msgs)  # type: ignore[arg-type]
    r = FrameReader()
    got = [i for b in stream for i in r.feed(bytes((b,)))]
    assert [decode(f) for f in got if isinstance(f, Frame)] == msgs
    assert all(isinstance(f, Frame) for f in got)


@given(st.lists(messages, min_size=1, max_size=6), st.randoms(use_true_random=False))
def test_reader_random_splits_with_garbage(msgs: list[object], rnd: random.Random) -> None:
    stream = b""
    for m in msgs:
        junk = bytes(rnd.choice([0x00, 0xA5, 0x5A, 0x13]) for _ in range(rnd.randint(0, 6)))
        stream += junk.rstrip(b"\xa5") + to_bytes(m)  # type: ignore[arg-type]
    r = FrameReader()
    got = []
    i = 0
    while i < len(stream):
        n = rnd.randint(1, 11)
        got += r.feed(stream[i : i + n])
        i += n
    assert [decode(f) for f in got if isinstance(f, Frame)] == msgs
    total = sum(len(x.to_bytes()) if isinstance(x, Frame) else len(x.data) for x in got)
    assert total + len(r) == len(stream)


def test_reader_bad_crc_then_recovers() -> None:
    bad = bytearray(to_bytes(ReadState(2, 5)))
    bad[4] ^= 0xFF
    items = FrameReader().feed(bytes(bad) + to_bytes(ReadState(3, 6)))
    assert isinstance(items[0], BadCrc) and items[0].claimed_addr == 2
    assert isinstance(items[1], Garbage)
    assert items[2] == ReadState(3, 6).to_frame()


def test_fuzz_garbage_and_mutations_raise_only_codec_error() -> None:
    rng = random.Random(99)
    seeds = [
        to_bytes(m)
        for m in (
            Ping(1, 1),
            SetGoal(2, 5, 100, 3),
            StateReply(1, 2, 3, 4, 5, 6),
            SyncGoal(300, ((1, 0), (2, 9)), 4),
            Nak(1, 0, 2, NakReason.TORQUE_OFF, 7),
            ReadProbe(4, 8),
            ProbeReply(4, 0, 40000, 3, 123456, 9),
        )
    ]
    reader = FrameReader()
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
        with contextlib.suppress(MicroServoCodecError):
            decode_bytes(data)
        for item in reader.feed(data):
            if isinstance(item, Frame):
                with contextlib.suppress(MicroServoCodecError):
                    decode(item)
    assert len(reader) <= 56


@settings(max_examples=300)
@given(st.binary(max_size=200))
def test_fuzz_hypothesis_binary(data: bytes) -> None:
    with contextlib.suppress(MicroServoCodecError):
        decode_bytes(data)
    r = FrameReader()
    for item in r.feed(data):
        if isinstance(item, Frame):
            with contextlib.suppress(MicroServoCodecError):
                decode(item)
    assert len(r) <= 56


def test_spec_sync_read_examples() -> None:
    ex = {d.strip(): bytes.fromhex(h) for d, h in spec_examples()}
    request = ex["SYNC_READ of servos 1, 2, 3, seq 14"]
    assert to_bytes(SyncRead((1, 2, 3), 14)) == request
    assert decode_bytes(request) == SyncRead((1, 2, 3), 14)
    reply = ex["its first reply, from 1: torque on, in position, at 0, 5 mA"]
    assert decode_bytes(reply) == StateReply(1, 0x0006, 0, 0, 5, 14)


def test_sync_read_limits() -> None:
    with pytest.raises(MicroServoCodecError):
        SyncRead(()).to_frame()
    with pytest.raises(MicroServoCodecError):
        SyncRead(tuple(range(1, 11))).to_frame()
    with pytest.raises(MicroServoCodecError):
        SyncRead((1, 1)).to_frame()
    with pytest.raises(MicroServoCodecError):
        SyncRead((BROADCAST,)).to_frame()
    assert SyncRead(tuple(range(1, 10))).to_frame().addr == BROADCAST
    with pytest.raises(BadLength):
        decode(Frame(BROADCAST, Cmd.SYNC_READ, 1, b""))
