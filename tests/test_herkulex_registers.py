"""The HerkuleX emulator's registers as the DRS-0101 manual and the captures give them (issue 16):
factory EEP, read-only EEP 0–3, ROLLBACK and its ID-skip flag, the calibrated position's
upper bits, reads past the map. Requests are built byte by byte the way pyherkulex does."""

from __future__ import annotations

from drivers.herkulex.codec import (
    DRS_0101,
    DRS_0402,
    FACTORY_ID,
    Ack,
    Command,
    Packet,
    PacketReader,
    Ram,
    ReadAck,
    StatusDetail,
    StatusError,
    decode,
)
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from tests.test_herkulex_codec import pyherkulex_style


def frame(pid: int, cmd: int, *data: int) -> bytes:
    return pyherkulex_style([7 + len(data), pid, cmd, *data])


class Bench:
    def __init__(self, *servos: ServoSim) -> None:
        self.emu = HerkulexEmulator(servos)
        self.out = bytearray()
        self.emu.attach(self.out.extend)

    def request(self, data: bytes) -> list[object]:
        self.out.clear()
        self.emu.feed(data)
        reader = PacketReader()
        return [decode(p) for p in reader.feed(bytes(self.out)) if isinstance(p, Packet)]

    def eep(self, pid: int, addr: int, n: int) -> ReadAck:
        (reply,) = self.request(frame(pid, Command.EEP_READ, addr, n))
        assert isinstance(reply, ReadAck)
        return reply

    def ram(self, pid: int, addr: int, n: int) -> ReadAck:
        (reply,) = self.request(frame(pid, Command.RAM_READ, addr, n))
        assert isinstance(reply, ReadAck)
        return reply


def test_factory_eep_holds_the_manuals_defaults() -> None:
    bench = Bench(ServoSim(FACTORY_ID, "elbow"))
    ack = bench.eep(FACTORY_ID, 6, 48)
    assert ack.data[0] == 0xFD  # ID
    e = bytes(ack.data)

    def u16(ram_addr: int) -> int:
        return int.from_bytes(e[ram_addr : ram_addr + 2], "little")

    assert (e[Ram.ACK_POLICY], e[Ram.ALARM_LED_POLICY], e[Ram.TORQUE_POLICY]) == (1, 0x7F, 0x35)
    assert (e[Ram.ACCELERATION_RATIO], e[Ram.MAX_ACCELERATION_TIME]) == (0x19, 0x2D)
    assert (u16(Ram.MAX_PWM), u16(Ram.OVERLOAD_PWM_THRESHOLD)) == (0x03FF, 0x03FE)
    assert (u16(Ram.MIN_POSITION), u16(Ram.MAX_POSITION)) == (0x0015, 0x03EA)
    assert (u16(Ram.POSITION_KP), u16(Ram.POSITION_KD), u16(Ram.POSITION_KI)) == (
        0x01B8,
        0x1F40,
        0,
    )
    periods = (
        e[Ram.LED_BLINK_PERIOD],
        e[Ram.ADC_FAULT_CHECK_PERIOD],
        e[Ram.PACKET_GARBAGE_CHECK_PERIOD],
        e[Ram.STOP_DETECTION_PERIOD],
        e[Ram.OVERLOAD_DETECTION_PERIOD],
    )
    assert periods == (0x2D, 0x2D, 0x12, 0x1B, 0x96)
    # RAM 0–47 mirror EEP 6–53 at power-up
    assert bytes(bench.ram(FACTORY_ID, 0, 48).data) == e


def test_model_and_version_bytes_are_read_only() -> None:
    bench = Bench(ServoSim(3, "elbow"))
    before = bytes(bench.eep(3, 0, 4).data)
    bench.request(frame(3, Command.EEP_WRITE, 0, 4, 9, 9, 9, 9))
    assert bytes(bench.eep(3, 0, 4).data) == before == b"\x01\x01\x00\x01"
    ack = bench.eep(3, 0, 1)
    assert ack.status_error & StatusError.INVALID_PACKET
    assert ack.status_detail & StatusDetail.REGISTER_RANGE
    # a write spanning the boundary still writes what is writable
    bench.request(frame(3, Command.EEP_WRITE, 3, 2, 0x55, 0x02))
    assert bench.eep(3, 3, 2).data == b"\x01\x02"


def test_rollback_without_the_id_skip_returns_to_the_factory_id() -> None:
    bench = Bench(ServoSim(3, "elbow"), ServoSim(4, "wrist"))
    # both flags clear: the ID goes back to 0xFD (after the reboot that loads EEP into RAM)
    bench.request(frame(3, Command.ROLLBACK, 0, 0))
    assert bench.eep(3, 6, 1).data == b"\xfd"
    bench.request(frame(3, Command.REBOOT))
    assert bench.request(frame(3, Command.STAT)) == []
    (stat,) = bench.request(frame(FACTORY_ID, Command.STAT))
    assert isinstance(stat, Ack) and stat.pid == FACTORY_ID
    # the ID-skip flag keeps the ID
    bench.request(frame(4, Command.EEP_WRITE, 30, 2, 0, 0))  # Kp = 0
    bench.request(frame(4, Command.ROLLBACK, 1, 1))
    assert bench.eep(4, 6, 1).data == b"\x04"
    assert bench.eep(4, 30, 2).u16() == 0x01B8
    bench.request(frame(4, Command.REBOOT))
    (stat4,) = bench.request(frame(4, Command.STAT))
    assert isinstance(stat4, Ack) and stat4.pid == 4


def test_calibrated_position_carries_the_upper_bits() -> None:
    bench = Bench(ServoSim(FACTORY_ID, "elbow"))
    ack = bench.ram(FACTORY_ID, Ram.CALIBRATED_POSITION, 4)
    calibrated, absolute = ack.u16(0), ack.u16(2)
    assert calibrated & 0x6000 == 0x6000  # as the captures: 0x621F for position 543
    assert calibrated & DRS_0101.position_mask == absolute == DRS_0101.centre_count
    # the 15-bit model has no spare bits there
    wide = Bench(ServoSim(7, "steering", DRS_0402))
    ack = wide.ram(7, Ram.CALIBRATED_POSITION, 4)
    assert ack.u16(0) == ack.u16(2) == DRS_0402.centre_count


def test_read_past_the_map_answers_and_flags_the_range() -> None:
    bench = Bench(ServoSim(3, "elbow"))
    for memory, n in ((Command.RAM_READ, 255), (Command.EEP_READ, 213), (Command.RAM_READ, 80)):
        (reply,) = bench.request(frame(3, memory, 10, n))
        assert isinstance(reply, ReadAck)
        assert len(reply.data) == min(n, 212) and not any(reply.data)
        assert reply.status_detail & StatusDetail.REGISTER_RANGE
    assert bench.emu.replies_unencodable == 0
