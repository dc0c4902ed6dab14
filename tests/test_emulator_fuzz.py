"""Every serial-device emulator survives a fuzzed byte stream (issue 16): no exception, and
whatever it answers is a well-formed frame of its protocol.

The streams mix random bytes with frames of the protocol (random fields, some bits
flipped), cut into chunks at random, with physics steps between the chunks. Under
``make test`` hypothesis runs derandomized (tests/conftest.py's "ci" profile); ``make fuzz``
explores on a fresh seed with ten times the examples.
"""

from __future__ import annotations

import asyncio
import random
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.herkulex.codec import Garbage, Packet, PacketReader
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.leica.codec import GeoComReply, LineBuffer, Rpc, crc16_arc
from drivers.leica.emulator import StationModel, TotalStationEmulator
from drivers.microservo.codec import Cmd, FrameReader
from drivers.microservo.codec import Frame as MsFrame
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim, ProbeSim
from drivers.rolling_base.codec import SYNC, FrameBuffer, crc16_ccitt_false
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config import load_scenario
from pipebotd.hil.world import World
from tests.conftest import PAPER_SCENARIO

SCENARIO = load_scenario(PAPER_SCENARIO)
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])

seeds = st.integers(0, 2**32 - 1)


def _flip(data: bytes, rng: random.Random) -> bytes:
    """Flip one bit in about a third of the frames."""
    if not data or rng.random() > 0.33:
        return data
    out = bytearray(data)
    out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


def _chunks(stream: bytes, rng: random.Random) -> list[bytes]:
    out, i = [], 0
    while i < len(stream):
        n = rng.randint(1, 40)
        out.append(stream[i : i + n])
        i += n
    return out


def _stream(pieces: list[bytes], rng: random.Random) -> list[bytes]:
    return _chunks(b"".join(_flip(p, rng) for p in pieces), rng)


# ------------------------------------------------------------------------- HerkuleX

herkulex_packets = st.builds(
    lambda pid, cmd, data: Packet(pid, cmd, data).to_bytes(),
    st.sampled_from([1, 2, 3, 0xFD, 0xFE, 0x40]),
    st.integers(0, 0x4A),
    st.binary(max_size=30),
)
herkulex_requests = st.one_of(
    # reads and writes with a sensible shape: [addr, len] / [addr, len, bytes…]
    st.builds(
        lambda pid, cmd, addr, n: Packet(pid, cmd, bytes((addr, n))).to_bytes(),
        st.sampled_from([1, 2, 0xFE]),
        st.sampled_from([2, 4]),
        st.integers(0, 255),
        st.integers(0, 255),
    ),
    st.builds(
        lambda pid, cmd, addr, data: Packet(pid, cmd, bytes((addr, len(data))) + data).to_bytes(),
        st.sampled_from([1, 2, 0xFE]),
        st.sampled_from([1, 3]),
        st.integers(0, 80),
        st.binary(min_size=1, max_size=8),
    ),
    st.builds(
        lambda pid, a, b: Packet(pid, 0x08, bytes((a, b))).to_bytes(),
        st.sampled_from([1, 2, 0xFE]),
        st.integers(0, 1),
        st.integers(0, 1),
    ),
)


@FUZZ
@given(
    pieces=st.lists(
        st.one_of(herkulex_packets, herkulex_requests, st.binary(max_size=20)), max_size=40
    ),
    seed=seeds,
)
def test_herkulex_emulator_survives_fuzz(pieces: list[bytes], seed: int) -> None:
    rng = random.Random(seed)
    emu = HerkulexEmulator([ServoSim(1, "a"), ServoSim(2, "b")], rng=random.Random(seed))
    out = bytearray()
    emu.attach(out.extend)
    for chunk in _stream(pieces, rng):
        emu.feed(chunk)
        emu.step(None, 0.01)
    items = PacketReader().feed(bytes(out))
    assert all(isinstance(i, Packet) for i in items), [
        i for i in items if not isinstance(i, Packet)
    ]
    assert all(i.cmd >= 0x40 for i in items if isinstance(i, Packet))  # only ACKs come back
    assert not any(isinstance(i, Garbage) for i in items)


# ------------------------------------------------------------------------- micro-servo

ms_frames = st.builds(
    lambda addr, cmd, seq, payload: MsFrame(addr, cmd, seq, payload).to_bytes(),
    st.sampled_from([1, 2, 4, 9, 0xF0, 0xFF, 0x00]),
    st.one_of(st.sampled_from([int(c) for c in Cmd]), st.integers(0, 0xFF)),
    st.integers(0, 255),
    st.one_of(st.binary(max_size=2), st.binary(max_size=20)),
)
ms_one_byte = st.builds(  # TORQUE and SET_ADDRESS with a value, to any address
    lambda addr, cmd, seq, value: MsFrame(addr, cmd, seq, bytes((value,))).to_bytes(),
    st.sampled_from([1, 2, 4, 9, 0xF0, 0xFF]),
    st.sampled_from([Cmd.TORQUE, Cmd.SET_ADDRESS]),
    st.integers(0, 255),
    st.one_of(st.integers(0, 4), st.integers(0, 255)),
)
ms_sync = st.builds(
    lambda addr, seq, playtime, goals: MsFrame(
        addr,
        Cmd.SYNC_GOAL,
        seq,
        struct.pack("<H", playtime) + b"".join(struct.pack("<Bi", a, g) for a, g in goals),
    ).to_bytes(),
    st.sampled_from([1, 4, 9, 0xFF]),
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.lists(
        st.tuples(st.integers(0, 9), st.integers(-(2**31), 2**31 - 1)), min_size=1, max_size=9
    ),
)


@FUZZ
@given(
    pieces=st.lists(
        st.one_of(ms_frames, ms_one_byte, ms_sync, st.binary(max_size=20)), max_size=40
    ),
    seed=seeds,
)
def test_microservo_emulator_survives_fuzz(pieces: list[bytes], seed: int) -> None:
    rng = random.Random(seed)
    clock = [0.0]
    emu = MicroServoEmulator(
        [MicroServoSim(1, "a"), MicroServoSim(2, "b"), MicroServoSim.linear_guide(3)],
        probe=ProbeSim(4),
        rng=random.Random(seed),
        clock=lambda: clock[0],
    )
    out = bytearray()
    emu.attach(out.extend)
    for chunk in _stream(pieces, rng):
        clock[0] += rng.choice((0.0001, 0.001, 0.005))
        emu.feed(chunk)
        emu.step(None, 0.002)
    items = FrameReader().feed(bytes(out))
    frames = [i for i in items if isinstance(i, MsFrame)]
    assert len(frames) == len(items)  # nothing but well-formed frames
    assert all(f.is_reply for f in frames)


# ------------------------------------------------------------------------- rolling base


def _rb_frame(seq: int, kind: int, payload: bytes) -> bytes:
    inner = bytes((len(payload), seq, kind)) + payload
    return SYNC + inner + struct.pack("<H", crc16_ccitt_false(inner))


rb_frames = st.builds(
    _rb_frame,
    st.integers(0, 255),
    st.one_of(st.sampled_from([1, 2, 3, 4, 5, 0x80, 0x81, 0x90]), st.integers(0, 255)),
    st.binary(max_size=32),
)


@FUZZ
@given(pieces=st.lists(st.one_of(rb_frames, st.binary(max_size=20)), max_size=40), seed=seeds)
def test_rolling_base_emulator_survives_fuzz(pieces: list[bytes], seed: int) -> None:
    rng = random.Random(seed)
    world = World(SCENARIO)
    world.vehicle.contact = "array"
    world.vehicle.array_index = 0
    emu = RollingBaseEmulator(world, random.Random(seed))
    out = bytearray()
    emu.attach(out.extend)

    async def run() -> None:
        for chunk in _stream(pieces, rng):
            emu.feed(chunk)
            emu.step(world, 0.02)
            emu.check_timeout(asyncio.get_running_loop().time())

    asyncio.run(run())
    buf = FrameBuffer()
    frames = buf.feed(bytes(out))
    assert buf.bad_frames == 0 and buf.discarded_bytes == 0
    assert len(frames) == sum(1 for _ in frames)


# ------------------------------------------------------------------------- GeoCOM

special = st.sampled_from(
    ["1e309", "-1e309", "0", "1", "2", "0.5", "'0C'", "''", '"a,b"', '""', '"', "x", ""]
)
tokens = st.one_of(
    special,
    special,
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=False).map(repr),
    st.text(alphabet="0123456789.,:-e\"'%R", max_size=8),
)
known_rpcs = st.sampled_from([int(r) for r in Rpc])
rpcs = st.one_of(known_rpcs, known_rpcs, known_rpcs, st.integers(0, 99999))


@st.composite
def geocom_lines(draw: st.DrawFn) -> bytes:
    rpc = draw(rpcs)
    params = ",".join(draw(st.lists(tokens, max_size=5)))
    trid = draw(st.one_of(st.none(), st.integers(0, 70000)))
    head = f"%R1Q,{rpc}" + ("" if trid is None else f",{trid}")
    if trid is not None and draw(st.booleans()):
        crc = crc16_arc(f"{head}:{params}".encode())
        head += f",{crc}"
    return (draw(st.sampled_from(["", "\n"])) + f"{head}:{params}\r\n").encode()


@FUZZ
@given(pieces=st.lists(st.one_of(geocom_lines(), st.binary(max_size=30)), max_size=30), seed=seeds)
def test_total_station_emulator_survives_fuzz(pieces: list[bytes], seed: int) -> None:
    rng = random.Random(seed)
    world = World(SCENARIO)
    emu = TotalStationEmulator(
        world, random.Random(seed), StationModel(station_e=(5.0, -18.0, 1.6))
    )
    out = bytearray()
    emu.attach(out.extend)

    async def run() -> None:
        for chunk in _stream(pieces, rng):
            emu.feed(chunk)
            emu.sample()

    asyncio.run(run())
    lines = LineBuffer().feed(bytes(out))
    assert len(lines) == bytes(out).count(b"\n")
    for line in lines:
        GeoComReply.from_bytes(line)  # every answer is a well-formed reply
