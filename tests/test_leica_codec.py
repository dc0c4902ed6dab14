"""GeoCOM codec: CRC-16/ARC against geocompy's, round trips, line reassembly, fuzz."""

from __future__ import annotations

import contextlib
import random

from geocompy.communication import crc16_bitwise
from hypothesis import given
from hypothesis import strategies as st

from drivers.leica.codec import (
    Coordinate,
    GeoComChecksumError,
    GeoComCodecError,
    GeoComReply,
    GeoComRequest,
    LineBuffer,
    crc16_arc,
    format_float,
    rotate,
    rotation_e_b,
)

numbers = st.one_of(
    st.integers(-(10**9), 10**9).map(str),
    st.floats(-1e6, 1e6, allow_nan=False).map(format_float),
)
values = st.lists(
    st.one_of(numbers, st.text("ABCXYZ019 ", max_size=8).map(lambda s: f'"{s}"')), max_size=9
).map(tuple)
trids = st.integers(0, 32767)
requests = st.builds(GeoComRequest, st.integers(0, 65535), values, trids, st.booleans())
replies = st.builds(
    GeoComReply, st.integers(0, 65535), values, trids, st.integers(0, 3200), st.booleans()
)


def test_crc_is_arc_with_its_check_value() -> None:
    assert crc16_arc(b"123456789") == 0xBB3D


@given(st.binary(max_size=64))
def test_crc_matches_geocompy(data: bytes) -> None:
    assert crc16_arc(data) == crc16_bitwise(data)


def test_request_formats_as_documented() -> None:
    assert GeoComRequest(2082, ("100", "1"), 5).to_bytes() == b"\n%R1Q,2082,5:100,1\r\n"
    r = GeoComRequest(0, (), 3, use_crc=True)
    assert r.text() == f"%R1Q,0,3,{crc16_arc(b'%R1Q,0,3:')}:"
    assert GeoComReply(0, ("1.5",), 7).text() == "%R1P,0,7:0,1.5"


@given(requests)
def test_request_round_trip(req: GeoComRequest) -> None:
    assert GeoComRequest.from_bytes(req.to_bytes().strip()) == req


@given(replies)
def test_reply_round_trip(rep: GeoComReply) -> None:
    assert GeoComReply.from_bytes(rep.to_bytes()) == rep


@given(st.lists(replies, min_size=1, max_size=6), st.randoms(use_true_random=False))
def test_lines_one_byte_and_random_splits_with_garbage(
    reps: list[GeoComReply], rnd: random.Random
) -> None:
    stream = b"".join(
        bytes(rnd.choice(b"xyz\x00\xff") for _ in range(rnd.randint(0, 5))) + r.to_bytes()
        for r in reps
    )
    one = LineBuffer()
    lines = [ln for b in stream for ln in one.feed(bytes([b]))]
    assert [GeoComReply.from_bytes(ln) for ln in lines] == reps
    split = LineBuffer()
    got: list[bytes] = []
    i = 0
    while i < len(stream):
        n = rnd.randint(1, 12)
        got += split.feed(stream[i : i + n])
        i += n
    assert got == lines


def test_ten_thousand_garbage_and_mutations_raise_only_the_codec_error() -> None:
    rnd = random.Random(2)
    good = [
        GeoComReply(
            0, Coordinate(1.5, -2.0, 3.25, 99, 1.5, -2.0, 3.25, 99).values(), 12, 0, True
        ).to_bytes(),
        GeoComRequest(2082, ("100", "1"), 4, True).to_bytes(),
        GeoComReply(1284, ("1",), 3).to_bytes(),
    ]
    buf = LineBuffer()
    crc_caught = 0
    for i in range(10_000):
        if i % 2:
            data = bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 60)))
        else:
            m = bytearray(rnd.choice(good))
            for _ in range(rnd.randint(1, 3)):
                j = rnd.randrange(len(m))
                m[j] = rnd.randrange(256) if rnd.random() < 0.5 else m[j] ^ (1 << rnd.randrange(8))
            data = bytes(m)
        for parse in (GeoComReply.from_bytes, GeoComRequest.from_bytes):
            try:
                parse(data)
            except GeoComChecksumError:
                crc_caught += 1
            except GeoComCodecError:
                pass
        for line in buf.feed(data):
            for parse in (GeoComReply.from_bytes, GeoComRequest.from_bytes):
                with contextlib.suppress(GeoComCodecError):
                    parse(line)
    assert crc_caught > 100
    assert buf.feed(b"junk" * 300) == [] and buf.overflows >= 1
    assert buf.feed(b"\r\n" + good[2]) == [good[2].strip()]


def test_coordinate_needs_eight_values() -> None:
    c = Coordinate(1.0, 2.0, 3.0, 5, 1.0, 2.0, 3.0, 5)
    assert Coordinate.of(GeoComReply(0, c.values())) == c
    try:
        Coordinate.of(GeoComReply(0, c.values()[:7]))
    except GeoComCodecError:
        pass
    else:
        raise AssertionError("seven values accepted")


def test_rotation_is_zyx() -> None:
    import math

    r = rotation_e_b(0.0, 0.0, math.pi / 2)
    x, y, z = rotate(r, (1.0, 0.0, 0.0))
    assert abs(x) < 1e-12 and abs(y - 1) < 1e-12 and z == 0
    r = rotation_e_b(math.pi / 2, 0.0, 0.0)
    x, y, z = rotate(r, (0.0, 0.0, 1.0))
    assert abs(y + 1) < 1e-12 and abs(z) < 1e-12
