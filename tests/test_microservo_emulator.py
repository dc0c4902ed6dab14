"""The micro-servo reference board's bus rules (spec §2–§6, issue 16), bytes fed directly:
SYNC_GOAL broadcast only, SET_ADDRESS's reserved addresses and broadcast, the 2 ms gap,
what latches RX_ERROR."""

from __future__ import annotations

import math

from drivers.microservo.codec import (
    BROADCAST,
    Cmd,
    Frame,
    FrameReader,
    Message,
    Nak,
    NakReason,
    Ping,
    PingReply,
    ReadState,
    SetAddress,
    SetTorque,
    StateReply,
    Status,
    StatusReply,
    SyncGoal,
    SyncRead,
    TorqueMode,
    decode,
)
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim, ProbeSim


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Bench:
    def __init__(self) -> None:
        self.clock = Clock()
        self.emu = MicroServoEmulator(
            [MicroServoSim(1, "wrist_roll"), MicroServoSim(2, "wrist_pitch")],
            probe=ProbeSim(4),
            clock=self.clock,
        )
        self.out = bytearray()
        self.emu.attach(self.out.extend)
        self.seq = 0

    def send(self, data: bytes) -> list[Message]:
        self.out.clear()
        self.emu.feed(data)
        return [decode(f) for f in FrameReader().feed(bytes(self.out)) if isinstance(f, Frame)]

    def frame(self, addr: int, cmd: int, payload: bytes = b"") -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        return Frame(addr, cmd, self.seq, payload).to_bytes()

    def status(self, addr: int) -> int:
        (reply,) = self.send(ReadState(addr, 200).to_frame().to_bytes())
        assert isinstance(reply, StateReply)
        return reply.status


def _torque_on(bench: Bench, addr: int) -> None:
    (reply,) = bench.send(SetTorque(addr, TorqueMode.ON, 1).to_frame().to_bytes())
    assert isinstance(reply, StatusReply)


def test_sync_goal_moves_only_when_broadcast() -> None:
    bench = Bench()
    _torque_on(bench, 1)
    board1 = bench.emu.servos[1]
    goals = SyncGoal(300, ((1, 200_000),), 9).to_frame()
    # to an absent board 9: nobody moves, nobody answers
    assert bench.send(bench.frame(9, Cmd.SYNC_GOAL, goals.payload)) == []
    assert board1.goals_received == 0
    # to board 1 itself: exactly one reply, a NAK, and it does not move
    (nak,) = bench.send(bench.frame(1, Cmd.SYNC_GOAL, goals.payload))
    assert isinstance(nak, Nak) and nak.reason == NakReason.BAD_VALUE
    assert nak.rejected == Cmd.SYNC_GOAL and board1.goals_received == 0
    # to the probe: the same
    (nak4,) = bench.send(bench.frame(4, Cmd.SYNC_GOAL, goals.payload))
    assert isinstance(nak4, Nak) and nak4.addr == 4
    # broadcast: executed, silent
    assert bench.send(goals.to_bytes()) == []
    assert board1.goals_received == 1 and math.isclose(board1.goal, 0.2)


def test_set_address_refuses_reserved_and_taken_addresses() -> None:
    bench = Bench()
    for new in (0x00, 0xF1, 0xFE, 0xFF, 2, 4):
        (reply,) = bench.send(bench.frame(1, Cmd.SET_ADDRESS, bytes((new,))))
        assert isinstance(reply, Nak) and reply.reason == NakReason.BAD_VALUE, new
    assert set(bench.emu.servos) == {1, 2}
    (ok,) = bench.send(bench.frame(1, Cmd.SET_ADDRESS, b"\xf0"))  # the factory address
    assert isinstance(ok, StatusReply) and ok.addr == 1
    (pong,) = bench.send(Ping(0xF0, 3).to_frame().to_bytes())
    assert isinstance(pong, PingReply) and pong.addr == 0xF0
    (nak,) = bench.send(bench.frame(4, Cmd.SET_ADDRESS, b"\x00"))  # the probe too
    assert isinstance(nak, Nak) and nak.reason == NakReason.BAD_VALUE


def test_broadcast_set_address_is_ignored_by_every_board() -> None:
    bench = Bench()
    assert bench.send(bench.frame(BROADCAST, Cmd.SET_ADDRESS, b"\x09")) == []
    assert set(bench.emu.servos) == {1, 2} and bench.emu.probe is not None
    assert bench.emu.probe.addr == 4
    assert isinstance(bench.send(SetAddress(2, 9, 5).to_frame().to_bytes())[0], StatusReply)
    assert set(bench.emu.servos) == {1, 9}


def test_a_gap_over_2_ms_inside_a_frame_abandons_it() -> None:
    bench = Bench()
    req = ReadState(1, 40).to_frame().to_bytes()
    # a frame in two pieces 1 ms apart is fine
    assert bench.send(req[:3]) == []
    bench.clock.t += 0.001
    (reply,) = bench.send(req[3:])
    assert isinstance(reply, StateReply) and not reply.status & Status.RX_ERROR
    # 3 ms apart: abandoned, RX_ERROR on every board, no reply
    assert bench.send(req[:5]) == []
    bench.clock.t += 0.003
    assert bench.send(req[5:]) == []
    assert bench.emu.frames_abandoned == 1
    assert bench.status(1) & Status.RX_ERROR and bench.status(2) & Status.RX_ERROR
    # a long pause between whole frames is no gap inside one
    bench.clock.t += 1.0
    assert bench.emu.frames_abandoned == 1


def test_rx_error_only_for_what_the_spec_lists() -> None:
    bench = Bench()
    (unknown,) = bench.send(bench.frame(1, 0x33))
    assert isinstance(unknown, Nak) and unknown.reason == NakReason.UNKNOWN_COMMAND
    (bad_value,) = bench.send(bench.frame(1, Cmd.TORQUE, b"\x07"))
    assert isinstance(bad_value, Nak) and bad_value.reason == NakReason.BAD_VALUE
    assert not bench.status(1) & Status.RX_ERROR
    (bad_length,) = bench.send(bench.frame(1, Cmd.TORQUE, b"\x01\x00"))
    assert isinstance(bad_length, Nak) and bad_length.reason == NakReason.BAD_LENGTH
    assert bench.status(1) & Status.RX_ERROR
    assert not bench.status(2) & Status.RX_ERROR  # only the addressed board saw it as its own


def test_sync_read_replies_in_the_order_listed() -> None:
    """Spec §5.2: each listed board its READ_STATE reply, in turn, with the request's seq;
    an absent board's turn passes, the probe answers NAK, a duplicate list is ignored."""
    bench = Bench()
    replies = bench.send(SyncRead((2, 9, 1, 4), 33).to_frame().to_bytes())
    assert [type(r) for r in replies] == [StateReply, StateReply, Nak]
    assert [(r.addr, r.seq) for r in replies] == [(2, 33), (1, 33), (4, 33)]
    nak = replies[2]
    assert isinstance(nak, Nak)
    assert (nak.rejected, nak.reason) == (Cmd.SYNC_READ, NakReason.UNKNOWN_COMMAND)
    assert replies[0] == bench.emu.servos[2].state_reply(33)
    assert bench.send(bench.frame(BROADCAST, Cmd.SYNC_READ, bytes((1, 1)))) == []
    assert bench.send(bench.frame(BROADCAST, Cmd.SYNC_READ, b"")) == []
    assert not bench.status(1) & Status.RX_ERROR  # ignored by all, nothing latched


def test_sync_read_unicast_is_refused() -> None:
    bench = Bench()
    (reply,) = bench.send(bench.frame(1, Cmd.SYNC_READ, bytes((1, 2))))
    assert isinstance(reply, Nak) and reply.addr == 1
    assert (reply.rejected, reply.reason) == (Cmd.SYNC_READ, NakReason.BAD_VALUE)
    assert bench.send(bench.frame(9, Cmd.SYNC_READ, bytes((1, 2)))) == []
