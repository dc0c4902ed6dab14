"""A daisy chain of HerkuleX servos, byte-exact, for the HIL harness and the tests.

Each servo keeps the manual's RAM and EEP maps and answers with the production
codec. Dynamics: a goal sent with a playtime becomes a trapezoidal desired
trajectory (RAM 70) that reaches the goal at the end of the playtime
(acceleration ratio RAM 8, capped by RAM 9); the shaft follows it as a first-order
lag (τ = :attr:`ServoSim.tau_s`), limited to the model's top speed. PWM is
proportional to the tracking error and saturates at max PWM (RAM 16).

The world's joint store supplies the ``blocked`` flag (a collision with a pipe):
a blocked joint stays at ``blocked_at`` while its desired trajectory moves on, so
the PWM rises; PWM ≥ the overload threshold (RAM 18) for longer than the
overload detection period (RAM 42, ticks) sets status error 0x10, and where
torque policy (RAM 3) & status error ≠ 0 the torque is released (RAM 52 = 0x00)
until RAM 48–49 are cleared and 0x60 is written to RAM 52 again.

Stepping: the emulator is a World participant — ``world.add(emulator)`` and the
HIL launcher's physics loop calls :meth:`HerkulexEmulator.step` (100 Hz). It
writes each servo's position (rad) and velocity (rad/s) into ``world.joint(name)``.
Its :meth:`run` does nothing periodic.

Registers as the DRS-0101/0201 manual gives them: the factory EEP holds the manual's
defaults (ID 0xFD, gains Kp 0x01B8 / Kd 0x1F40 / Ki 0, periods, PWM and position
limits); EEP 0–3 (model, version) are read only: a write there changes nothing and sets
INVALID_PACKET with the register-range detail, as a write past the map does. ROLLBACK
restores the factory EEP, including ID 0xFD unless its ID-skip flag is set (and the baud
rate unless its baud-skip flag is set); like every EEP change it takes effect at the
next REBOOT, when RAM 0–47 are loaded from EEP 6–53 and the servo answers to its new ID.
The calibrated position (RAM 58) of the 10-bit models carries the upper bits 0x6000 the
real servos set (the captures read 0x62xx/0x63xx); a client must mask them with the
model's ``position_mask``.

Deliberate simplifications:

* The DRS-0402's factory gains and periods are taken as the DRS-0101's (the manual at
  hand lists the 0101/0201 values); its position range is its own.
* The gains, the dead zone and the saturator are stored and read back but do not shape
  the dynamics: the shaft follows its desired trajectory with a first-order lag (above),
  which is what the arm controller and its tests need.
* The meaning of the calibrated position's upper bits is not documented; the emulator
  sets them whatever the torque state (the captures were taken with the torque on).
* A read past the end of a map (the manual does not say what the servo answers) sets
  the register-range detail and answers zeros, cut to what one ACK can carry
  (212 bytes); a reply that cannot be encoded is counted in ``replies_unencodable``.
* A servo at another baud rate than the host's line (``ServoSim.baud``, EEP 4; the port
  reports the host's speed in ``line_baud``) hears nothing: the real one would see framing
  errors and maybe set its garbage-check detail, which is not modelled.
* Two servos given the same ID (two ROLLBACKs without the ID skip) both execute what is
  sent to that ID, but only one answers: the real chain would garble the two replies.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from drivers.common.emulator import ByteEmulator, FaultSwitches
from drivers.herkulex.codec import (
    BAUD_RATES,
    BROADCAST_ID,
    DRS_0101,
    EEP_BAUD_RATE,
    EEP_RAM_OFFSET,
    EEP_READ_ONLY,
    EEP_SIZE,
    FACTORY_ID,
    MAX_READ_LENGTH,
    RAM_SIZE,
    TICK_S,
    Ack,
    AckPolicy,
    BadChecksum,
    Command,
    HerkulexCodecError,
    IJog,
    JogFlag,
    Packet,
    PacketReader,
    Ram,
    ReadAck,
    Reboot,
    RegisterRead,
    RegisterWrite,
    Rollback,
    ServoModel,
    SJog,
    Stat,
    StatusDetail,
    StatusError,
    TorqueMode,
    UnknownCommand,
    decode,
    jog_speed,
)


class JointLike(Protocol):
    position: float
    velocity: float
    blocked: bool
    blocked_at: float | None
    desired: float | None
    """Where the servo drives the joint now (its profile's setpoint); for contact models."""


class JointStore(Protocol):
    """What the emulator needs of the world: a joint by name (``World`` satisfies it)."""

    def joint(self, name: str) -> JointLike: ...


@dataclass
class _FreeJoint:
    position: float = 0.0
    velocity: float = 0.0
    blocked: bool = False
    blocked_at: float | None = None
    desired: float | None = None


_LATCHED_DETAIL = (
    StatusDetail.CHECKSUM_ERROR
    | StatusDetail.UNKNOWN_COMMAND
    | StatusDetail.REGISTER_RANGE
    | StatusDetail.GARBAGE
)


CALIBRATED_POSITION_FLAGS_10BIT = 0x6000
"""Upper bits a DRS-0101/0201 sets in its calibrated position (captures: 0x621F)."""


def factory_eep(model: ServoModel, pid: int = FACTORY_ID) -> bytearray:
    """The EEP map as a servo leaves the factory: the DRS-0101/0201 manual's defaults."""
    e = bytearray(EEP_SIZE)
    e[0:2] = b"\x01\x01" if model.max_count == 1023 else b"\x04\x02"
    e[2:4] = b"\x00\x01"
    e[4] = 0x10  # 115200 baud
    r = EEP_RAM_OFFSET

    def put16(addr: int, value: int) -> None:
        e[r + addr : r + addr + 2] = value.to_bytes(2, "little")

    e[r + Ram.ID] = pid
    e[r + Ram.ACK_POLICY] = AckPolicy.READS
    e[r + Ram.ALARM_LED_POLICY] = 0x7F
    e[r + Ram.TORQUE_POLICY] = 0x35
    e[r + Ram.MAX_TEMPERATURE] = 0xDE
    e[r + Ram.MIN_VOLTAGE] = 0x5B
    e[r + Ram.MAX_VOLTAGE] = 0x89
    e[r + Ram.ACCELERATION_RATIO] = 0x19
    e[r + Ram.MAX_ACCELERATION_TIME] = 0x2D
    e[r + Ram.DEAD_ZONE] = 0x00
    e[r + Ram.SATURATOR_OFFSET] = 0x00
    put16(Ram.SATURATOR_SLOPE, 0x0000)
    e[r + Ram.PWM_OFFSET] = 0x00
    e[r + Ram.MIN_PWM] = 0x00
    put16(Ram.MAX_PWM, 0x03FF)
    put16(Ram.OVERLOAD_PWM_THRESHOLD, 0x03FE)
    lo, hi = (0x0015, 0x03EA) if model.max_count == 1023 else (1000, 31767)
    put16(Ram.MIN_POSITION, lo)
    put16(Ram.MAX_POSITION, hi)
    put16(Ram.POSITION_KP, 0x01B8)
    put16(Ram.POSITION_KD, 0x1F40)
    put16(Ram.POSITION_KI, 0x0000)
    put16(Ram.POSITION_FEEDFORWARD_1ST_GAIN, 0x0000)
    put16(Ram.POSITION_FEEDFORWARD_2ND_GAIN, 0x0000)
    e[r + Ram.LED_BLINK_PERIOD] = 0x2D
    e[r + Ram.ADC_FAULT_CHECK_PERIOD] = 0x2D
    e[r + Ram.PACKET_GARBAGE_CHECK_PERIOD] = 0x12
    e[r + Ram.STOP_DETECTION_PERIOD] = 0x1B
    e[r + Ram.OVERLOAD_DETECTION_PERIOD] = 0x96  # 1.68 s
    e[r + Ram.STOP_THRESHOLD] = 0x03
    e[r + Ram.INPOSITION_MARGIN] = 0x03 if model.max_count == 1023 else 35
    e[r + Ram.CALIBRATION_DIFFERENCE] = 0x00
    return e


@dataclass
class ServoSim:
    """One servo's registers and dynamics (positions in counts, float)."""

    pid: int
    joint: str
    model: ServoModel = DRS_0101
    tau_s: float = 0.012
    """First-order lag of the shaft behind the desired trajectory."""
    pwm_full_error_deg: float = 7.04
    """Tracking error at which the PWM saturates. With the manual's overload threshold
    (0x03FE of 0x03FF) the overload timer starts at about 7° of error, where it started
    when the emulator used a threshold of 900 with 8° (the arm's collision handling and
    its tests were tuned against that)."""
    eep: bytearray = field(default_factory=bytearray)
    ram: bytearray = field(default_factory=lambda: bytearray(RAM_SIZE))
    position: float = 0.0
    velocity: float = 0.0
    desired: float = 0.0
    goal: float = 0.0
    speed_target: float = 0.0
    speed_mode: bool = False
    profile_start: float = 0.0
    profile_elapsed_s: float = 0.0
    profile_duration_s: float = 0.0
    profile_accel_s: float = 0.0
    overload_timer_s: float = 0.0
    pwm: int = 0
    time_s: float = 0.0
    initialised: bool = False
    baud: int = 115200
    """The line speed the servo listens and answers at: EEP 4 as of the last REBOOT (a servo
    given here at another speed has that code in its EEP)."""

    def __post_init__(self) -> None:
        if not self.eep:
            self.eep = factory_eep(self.model, self.pid)
            codes = {b: c for c, b in BAUD_RATES.items()}
            if self.baud not in codes:
                raise ValueError(f"servo {self.pid}: no HerkuleX baud code for {self.baud}")
            self.eep[EEP_BAUD_RATE] = codes[self.baud]
        self.load_ram()

    def write_eep(self, addr: int, data: bytes) -> None:
        """An EEP write; the read-only bytes 0–3 stay and the register-range detail is set."""
        for i, b in enumerate(data):
            if addr + i in EEP_READ_ONLY:
                self.raise_error(StatusError.INVALID_PACKET, StatusDetail.REGISTER_RANGE)
                continue
            self.eep[addr + i] = b

    # --- registers
    def load_ram(self) -> None:
        self.baud = BAUD_RATES.get(self.eep[EEP_BAUD_RATE], self.baud)
        self.ram[:] = bytes(RAM_SIZE)
        self.ram[0 : EEP_SIZE - EEP_RAM_OFFSET] = self.eep[EEP_RAM_OFFSET:EEP_SIZE]
        self.ram[Ram.TORQUE_CONTROL] = TorqueMode.FREE
        self.ram[Ram.VOLTAGE] = 100  # 7.4 V at 0.074 V/count
        self.ram[Ram.TEMPERATURE] = 0x40

    def u8(self, addr: int) -> int:
        return self.ram[addr]

    def u16(self, addr: int) -> int:
        return int.from_bytes(self.ram[addr : addr + 2], "little")

    def _put16(self, addr: int, value: int, signed: bool = False) -> None:
        value = max(-32768, min(32767, value)) if signed else max(0, min(0xFFFF, value))
        self.ram[addr : addr + 2] = value.to_bytes(2, "little", signed=signed)

    @property
    def torque(self) -> int:
        return self.ram[Ram.TORQUE_CONTROL]

    @property
    def status_error(self) -> int:
        return self.ram[Ram.STATUS_ERROR]

    def raise_error(self, error: int, detail: int = 0) -> None:
        self.ram[Ram.STATUS_ERROR] |= error
        self.ram[Ram.STATUS_DETAIL] |= detail
        if self.ram[Ram.STATUS_ERROR] & self.ram[Ram.TORQUE_POLICY]:
            self.ram[Ram.TORQUE_CONTROL] = TorqueMode.FREE

    def status(self) -> tuple[int, int]:
        return self.ram[Ram.STATUS_ERROR], self.ram[Ram.STATUS_DETAIL]

    # --- commands
    def write_ram(self, addr: int, data: bytes) -> None:
        torque_before = self.torque
        for i, b in enumerate(data):
            a = addr + i
            if a == Ram.TORQUE_CONTROL:
                if b not in (TorqueMode.FREE, TorqueMode.BRAKE, TorqueMode.ON):
                    self.raise_error(StatusError.INVALID_PACKET, StatusDetail.REGISTER_RANGE)
                    continue
                # The torque stays released while a policy error is latched.
                if b != TorqueMode.FREE and self.status_error & self.ram[Ram.TORQUE_POLICY]:
                    continue
            if a == Ram.STATUS_DETAIL:
                b &= ~_LATCHED_DETAIL & 0xFF
            self.ram[a] = b
        if torque_before != TorqueMode.ON and self.torque == TorqueMode.ON:
            self.hold()
        self._update_registers()

    def hold(self) -> None:
        """Hold where the shaft is (torque on, stop bit)."""
        self.speed_mode = False
        self.goal = self.desired = self.profile_start = self.position
        self.profile_duration_s = self.profile_elapsed_s = 0.0
        self.overload_timer_s = 0.0

    def jog(self, jog: int, flags: int, playtime_ticks: int) -> None:
        if flags & JogFlag.INVALID:
            return
        self.ram[Ram.LED_CONTROL] = (flags >> 2) & 0x07
        if flags & JogFlag.STOP:
            self.hold()
            return
        if flags & JogFlag.SPEED_MODE:
            self.speed_mode = True
            self.ram[Ram.CONTROL_MODE] = 1
            self.speed_target = jog_speed(jog) / 1023 * self._max_speed_counts_s()
            return
        self.speed_mode = False
        self.ram[Ram.CONTROL_MODE] = 0
        lo, hi = self.u16(Ram.MIN_POSITION), self.u16(Ram.MAX_POSITION)
        goal = jog & self.model.position_mask
        if not lo <= goal <= hi:
            self.raise_error(StatusError.POT_LIMIT)
            goal = max(lo, min(hi, goal))
        self.goal = float(goal)
        self.profile_start = self.desired
        self.profile_elapsed_s = 0.0
        duration = playtime_ticks * TICK_S
        accel = min(
            duration * self.ram[Ram.ACCELERATION_RATIO] / 100,
            self.ram[Ram.MAX_ACCELERATION_TIME] * TICK_S,
            duration / 2,
        )
        distance = abs(self.goal - self.profile_start)
        vmax = self._max_speed_counts_s()
        # A playtime too short for the top speed is stretched, as the servo does.
        if duration - accel <= 0 or distance / (duration - accel) > vmax:
            duration = distance / vmax + accel
        self.profile_duration_s = duration
        self.profile_accel_s = accel
        self._put16(Ram.ABSOLUTE_GOAL_POSITION, goal)

    def _max_speed_counts_s(self) -> float:
        return self.model.max_speed_deg_s / self.model.deg_per_count

    def desired_at(self, t: float) -> float:
        """The trapezoidal desired trajectory from profile_start to goal."""
        d = self.goal - self.profile_start
        T, ta = self.profile_duration_s, self.profile_accel_s
        if T <= 0 or t >= T:
            return self.goal
        if ta <= 0:
            return self.profile_start + d * t / T
        vp = d / (T - ta)
        a = vp / ta
        if t < ta:
            return self.profile_start + 0.5 * a * t * t
        if t < T - ta:
            return self.profile_start + 0.5 * vp * ta + vp * (t - ta)
        return self.goal - 0.5 * a * (T - t) ** 2

    # --- dynamics
    def initialise(self, joint: JointLike) -> None:
        """Start where the world's joint is (rad → counts)."""
        self.position = self.desired = self.goal = self.profile_start = self._counts(joint.position)
        self.initialised = True
        self._update_registers()

    def step(self, joint: JointLike, dt_s: float) -> None:
        if not self.initialised:
            self.initialise(joint)
        self.time_s += dt_s
        torque = self.torque
        before = self.position
        if torque == TorqueMode.ON:
            if self.speed_mode:
                self.desired = self.position + self.speed_target * self.tau_s
            else:
                self.profile_elapsed_s += dt_s
                self.desired = self.desired_at(self.profile_elapsed_s)
            if joint.blocked:
                if joint.blocked_at is None:
                    joint.blocked_at = joint.position
                self.position = self._counts(joint.blocked_at)
            else:
                alpha = 1.0 - math.exp(-dt_s / self.tau_s)
                vmax = self._max_speed_counts_s() * dt_s
                self.position += max(-vmax, min(vmax, (self.desired - self.position) * alpha))
            full = self.pwm_full_error_deg / self.model.deg_per_count
            max_pwm = self.u16(Ram.MAX_PWM)
            self.pwm = round(max(-1.0, min(1.0, (self.desired - self.position) / full)) * max_pwm)
        else:
            # Free or braked: the shaft stays (no gravity model); the trajectory follows it.
            if joint.blocked and joint.blocked_at is None:
                joint.blocked_at = joint.position
            self.desired = self.goal = self.profile_start = self.position
            self.profile_duration_s = 0.0
            self.pwm = 0
        self.velocity = (self.position - before) / dt_s if dt_s > 0 else 0.0
        self._overload(dt_s)
        self._update_registers()
        joint.position = self.model.counts_to_rad(self.position)
        joint.velocity = self.velocity * self.model.rad_per_count()
        joint.desired = self.model.counts_to_rad(self.desired)

    def _overload(self, dt_s: float) -> None:
        if self.torque == TorqueMode.ON and abs(self.pwm) >= self.u16(Ram.OVERLOAD_PWM_THRESHOLD):
            self.overload_timer_s += dt_s
            if self.overload_timer_s > self.ram[Ram.OVERLOAD_DETECTION_PERIOD] * TICK_S:
                self.raise_error(StatusError.OVERLOAD)
                self.overload_timer_s = 0.0
                if self.torque != TorqueMode.ON:
                    self.pwm = 0
        else:
            self.overload_timer_s = 0.0

    def _counts(self, angle_rad: float) -> float:
        return self.model.centre_count + math.degrees(angle_rad) / self.model.deg_per_count

    def _update_registers(self) -> None:
        margin = self.ram[Ram.INPOSITION_MARGIN]
        profile_running = self.profile_elapsed_s < self.profile_duration_s
        moving = self.torque == TorqueMode.ON and (
            profile_running or self.speed_mode or abs(self.desired - self.position) > margin
        )
        in_position = (
            self.torque == TorqueMode.ON and not moving and abs(self.position - self.goal) <= margin
        )
        detail = self.ram[Ram.STATUS_DETAIL] & _LATCHED_DETAIL
        detail |= StatusDetail.MOVING if moving else 0
        detail |= StatusDetail.IN_POSITION if in_position else 0
        detail |= StatusDetail.MOTOR_ON if self.torque == TorqueMode.ON else 0
        self.ram[Ram.STATUS_DETAIL] = detail
        self.ram[Ram.TICK] = int(self.time_s / TICK_S) & 0xFF
        pos = round(self.position)
        flags = CALIBRATED_POSITION_FLAGS_10BIT if self.model.position_mask == 0x03FF else 0
        self._put16(Ram.CALIBRATED_POSITION, (max(0, pos) & self.model.position_mask) | flags)
        self._put16(Ram.ABSOLUTE_POSITION, pos)
        self._put16(Ram.DIFFERENTIAL_POSITION, round(self.velocity * TICK_S), signed=True)
        self._put16(Ram.PWM, self.pwm, signed=True)
        self._put16(Ram.DESIRED_TRAJECTORY_POSITION, round(self.desired))
        if not self.speed_mode:
            self._put16(Ram.ABSOLUTE_GOAL_POSITION, round(self.goal))


@dataclass
class HerkulexFaults(FaultSwitches):
    """The common switches plus one the HerkuleX checksum needs.

    ``corrupt_next`` flips a random bit of a random byte; a flip of bit 0 of any
    byte after the header is *not* detectable (cs1 drops bit 0 of the XOR), so
    that switch sometimes hands the client a wrong value, as a noisy line would.
    ``corrupt_checksum_next`` flips one of bits 1–7 of the last byte, which cs1 does
    cover: the packet arrives framed, with a checksum mismatch, every time.
    """

    corrupt_checksum_next: int = 0


class HerkulexEmulator(ByteEmulator):
    """The servos of one chain behind one port; answers as the real chain does."""

    name = "herkulex"
    faults: HerkulexFaults

    def __init__(
        self,
        servos: Sequence[ServoSim],
        world: JointStore | None = None,
        rng: random.Random | None = None,
    ) -> None:
        super().__init__(rng)
        self.faults = HerkulexFaults()
        self.chain = list(servos)
        """Every servo on the chain, in order (two may share an ID after a ROLLBACK)."""
        self.servos = {s.pid: s for s in self.chain}
        self.world = world
        self._local: dict[str, _FreeJoint] = {}
        self.reader = PacketReader()
        self.requests_seen = 0
        self.replies_unencodable = 0
        for sim in self.servos.values():
            sim.initialise(self._joint(world, sim.joint))

    def _joint(self, world: JointStore | None, name: str) -> JointLike:
        store = world if world is not None else self.world
        if store is not None:
            return store.joint(name)
        return self._local.setdefault(name, _FreeJoint())

    def step(self, world: JointStore | None, dt_s: float) -> None:
        """World participant: advance every servo by dt_s."""
        for s in self.servos.values():
            s.step(self._joint(world, s.joint), dt_s)

    def feed(self, data: bytes) -> None:
        for item in self.reader.feed(data):
            if isinstance(item, Packet):
                self.requests_seen += 1
                self._handle(item)
            elif isinstance(item, BadChecksum):
                for s in self._targets(item.pid):
                    s.raise_error(StatusError.INVALID_PACKET, StatusDetail.CHECKSUM_ERROR)

    def send(self, frame: bytes) -> None:
        if self.faults.corrupt_checksum_next > 0 and len(frame) > 7:
            self.faults.corrupt_checksum_next -= 1
            data = bytearray(frame)
            data[-1] ^= 1 << self.rng.randrange(1, 8)
            frame = bytes(data)
        super().send(frame)

    def _listening(self) -> list[ServoSim]:
        """The servos that hear the host: those at the line's speed (all, if it is unknown)."""
        line = self.line_baud
        return [s for s in self.chain if line is None or s.baud == line]

    def _targets(self, pid: int) -> list[ServoSim]:
        return [s for s in self._listening() if pid in (BROADCAST_ID, s.pid)]

    def _handle(self, packet: Packet) -> None:
        targets = self._targets(packet.pid)
        # Jogs are addressed by the entries' IDs, whatever the packet's pID.
        if packet.cmd in (Command.I_JOG, Command.S_JOG):
            targets = self._listening()
        if not targets:
            return
        try:
            msg = decode(packet)
        except UnknownCommand:
            for s in targets:
                s.raise_error(StatusError.INVALID_PACKET, StatusDetail.UNKNOWN_COMMAND)
            return
        except HerkulexCodecError:
            for s in targets:
                s.raise_error(StatusError.INVALID_PACKET, StatusDetail.GARBAGE)
            return
        if isinstance(msg, ReadAck | Ack):
            return  # another servo's reply echoed on the chain
        unicast = packet.pid != BROADCAST_ID
        answered = False
        for s in targets:
            policy = s.ram[Ram.ACK_POLICY]  # as it was when the request arrived
            pid_before = s.pid
            reply = self._execute(s, msg)
            if reply is not None and unicast and pid_before == packet.pid and not answered:
                is_read = isinstance(msg, RegisterRead)
                if (
                    isinstance(msg, Stat)
                    or (is_read and policy >= AckPolicy.READS)
                    or policy >= AckPolicy.ALWAYS
                ):
                    answered = True
                    try:
                        frame = reply.to_bytes()
                    except HerkulexCodecError:
                        self.replies_unencodable += 1
                        continue
                    self.send(frame)
        if isinstance(msg, Reboot):
            self.servos = {s.pid: s for s in self.chain}

    def _execute(self, s: ServoSim, msg: object) -> ReadAck | Ack | None:
        if isinstance(msg, RegisterRead):
            size = RAM_SIZE if msg.memory == "ram" else EEP_SIZE
            if msg.addr + msg.length > size:
                s.raise_error(StatusError.INVALID_PACKET, StatusDetail.REGISTER_RANGE)
                err, det = s.status()
                n = min(msg.length, MAX_READ_LENGTH)
                return ReadAck(s.pid, msg.addr, bytes(n), err, det, msg.memory)
            mem = s.ram if msg.memory == "ram" else s.eep
            err, det = s.status()
            return ReadAck(
                s.pid, msg.addr, bytes(mem[msg.addr : msg.addr + msg.length]), err, det, msg.memory
            )
        if isinstance(msg, RegisterWrite):
            size = RAM_SIZE if msg.memory == "ram" else EEP_SIZE
            if msg.addr + len(msg.data) > size:
                s.raise_error(StatusError.INVALID_PACKET, StatusDetail.REGISTER_RANGE)
            elif msg.memory == "ram":
                s.write_ram(msg.addr, msg.data)
            else:
                s.write_eep(msg.addr, msg.data)
            return Ack(s.pid, msg.command, *s.status())
        if isinstance(msg, IJog):
            for e in msg.entries:
                if e.pid == s.pid and s.torque == TorqueMode.ON:
                    s.jog(e.jog, e.flags, e.playtime_ticks)
            return Ack(s.pid, Command.I_JOG, *s.status())
        if isinstance(msg, SJog):
            for se in msg.entries:
                if se.pid == s.pid and s.torque == TorqueMode.ON:
                    s.jog(se.jog, se.flags, msg.playtime_ticks)
            return Ack(s.pid, Command.S_JOG, *s.status())
        if isinstance(msg, Stat):
            return Ack(s.pid, Command.STAT, *s.status())
        if isinstance(msg, Rollback):
            keep_id, keep_baud = s.eep[EEP_RAM_OFFSET + Ram.ID], s.eep[4]
            s.eep[:] = factory_eep(s.model)
            if msg.skip_id:
                s.eep[EEP_RAM_OFFSET + Ram.ID] = keep_id
            if msg.skip_baud:
                s.eep[4] = keep_baud
            return Ack(s.pid, Command.ROLLBACK, *s.status())
        if isinstance(msg, Reboot):
            reply = Ack(s.pid, Command.REBOOT, 0, 0)
            s.load_ram()
            s.pid = s.ram[Ram.ID]
            s.hold()
            return reply
        return None
