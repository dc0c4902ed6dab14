"""HerkuleX numbers (DRS-0101 / DRS-0201 / DRS-0402): packet limits, command codes, the RAM
and EEP register maps, the policy and status bits, and each model's position scale.

Pure constants; :mod:`drivers.herkulex.codec` builds the packets from them and re-exports them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

HEADER = b"\xff\xff"
MIN_SIZE = 7
MAX_SIZE = 223
"""Largest packet the servos accept (manual: 223 bytes)."""
BROADCAST_ID = 0xFE
FACTORY_ID = 0xFD
MAX_ID = 0xFD
TICK_S = 0.0112
"""Playtime and periods are counted in 11.2 ms ticks."""
MAX_PLAYTIME_TICKS = 255
RAM_SIZE = 74
EEP_SIZE = 54
SPEED_NEGATIVE = 0x4000
"""In speed mode the JOG field is a 0–1023 magnitude with this bit for the negative direction."""


class Command(IntEnum):
    EEP_WRITE = 0x01
    EEP_READ = 0x02
    RAM_WRITE = 0x03
    RAM_READ = 0x04
    I_JOG = 0x05
    S_JOG = 0x06
    STAT = 0x07
    ROLLBACK = 0x08
    REBOOT = 0x09

    @property
    def ack(self) -> int:
        return int(self) + 0x40


ACK_OFFSET = 0x40


class Ram(IntEnum):
    """RAM register addresses (RAM 0–47 mirror EEP 6–53)."""

    ID = 0
    ACK_POLICY = 1
    ALARM_LED_POLICY = 2
    TORQUE_POLICY = 3
    MAX_TEMPERATURE = 5
    MIN_VOLTAGE = 6
    MAX_VOLTAGE = 7
    ACCELERATION_RATIO = 8
    MAX_ACCELERATION_TIME = 9
    DEAD_ZONE = 10
    SATURATOR_OFFSET = 11
    SATURATOR_SLOPE = 12
    PWM_OFFSET = 14
    MIN_PWM = 15
    MAX_PWM = 16
    OVERLOAD_PWM_THRESHOLD = 18
    MIN_POSITION = 20
    MAX_POSITION = 22
    POSITION_KP = 24
    POSITION_KD = 26
    POSITION_KI = 28
    POSITION_FEEDFORWARD_1ST_GAIN = 30
    POSITION_FEEDFORWARD_2ND_GAIN = 32
    LED_BLINK_PERIOD = 38
    ADC_FAULT_CHECK_PERIOD = 39
    PACKET_GARBAGE_CHECK_PERIOD = 40
    STOP_DETECTION_PERIOD = 41
    OVERLOAD_DETECTION_PERIOD = 42
    STOP_THRESHOLD = 43
    INPOSITION_MARGIN = 44
    CALIBRATION_DIFFERENCE = 47
    STATUS_ERROR = 48
    STATUS_DETAIL = 49
    TORQUE_CONTROL = 52
    LED_CONTROL = 53
    VOLTAGE = 54
    TEMPERATURE = 55
    CONTROL_MODE = 56
    TICK = 57
    CALIBRATED_POSITION = 58
    ABSOLUTE_POSITION = 60
    DIFFERENTIAL_POSITION = 62
    PWM = 64
    ABSOLUTE_GOAL_POSITION = 68
    DESIRED_TRAJECTORY_POSITION = 70


EEP_RAM_OFFSET = 6
"""EEP address = RAM address + 6 for the mirrored registers."""
EEP_READ_ONLY = range(0, 4)
"""EEP 0–3: model number and firmware version, read only."""

EEP_BAUD_RATE = 4
"""EEP 4: the line speed, a code from :data:`BAUD_RATES` (effective at the next REBOOT)."""

BAUD_RATES: dict[int, int] = {
    0x02: 666666,
    0x03: 500000,
    0x04: 400000,
    0x07: 250000,
    0x09: 200000,
    0x10: 115200,
    0x22: 57600,
}
"""EEP 4 code → bit/s, as the DRS-0101/0201 manual lists them (factory: 0x10, 115200)."""
MAX_READ_LENGTH = MAX_SIZE - 11
"""Most register bytes one read ACK can carry (223 − header, addr, len, two status bytes)."""


class AckPolicy(IntEnum):
    NEVER = 0
    """Only STAT answers."""
    READS = 1
    """Reads and STAT answer (factory default)."""
    ALWAYS = 2


class TorqueMode(IntEnum):
    FREE = 0x00
    BRAKE = 0x40
    ON = 0x60


class StatusError(IntFlag):
    INPUT_VOLTAGE = 0x01
    POT_LIMIT = 0x02
    TEMPERATURE = 0x04
    INVALID_PACKET = 0x08
    OVERLOAD = 0x10
    DRIVER_FAULT = 0x20
    EEP_DISTORTED = 0x40


class StatusDetail(IntFlag):
    MOVING = 0x01
    IN_POSITION = 0x02
    CHECKSUM_ERROR = 0x04
    UNKNOWN_COMMAND = 0x08
    REGISTER_RANGE = 0x10
    GARBAGE = 0x20
    MOTOR_ON = 0x40


class JogFlag(IntFlag):
    """The SET byte of each jog entry."""

    NONE = 0x00
    STOP = 0x01
    SPEED_MODE = 0x02
    GREEN = 0x04
    BLUE = 0x08
    RED = 0x10
    INVALID = 0x20


@dataclass(frozen=True, slots=True)
class ServoModel:
    """Position scale of one HerkuleX model."""

    name: str
    deg_per_count: float
    centre_count: int
    max_count: int
    position_mask: int
    """Bits of the position registers that carry the position (the rest are flags)."""
    max_speed_deg_s: float

    def counts_to_rad(self, counts: int | float) -> float:
        return math.radians((counts - self.centre_count) * self.deg_per_count)

    def rad_to_counts(self, angle_rad: float) -> int:
        counts = round(self.centre_count + math.degrees(angle_rad) / self.deg_per_count)
        return max(0, min(self.max_count, counts))

    def rad_per_count(self) -> float:
        return math.radians(self.deg_per_count)


DRS_0101 = ServoModel("DRS-0101", 0.325, 512, 1023, 0x03FF, 360.0)
DRS_0402 = ServoModel("DRS-0402", 0.02778, 16384, 32767, 0x7FFF, 360.0)
MODELS = {m.name: m for m in (DRS_0101, DRS_0402)}
