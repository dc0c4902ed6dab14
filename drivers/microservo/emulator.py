"""The micro-servo chain (wrist roll, wrist pitch, linear guide, probe), byte-exact to spec v1.1.

Each board: a trapezoidal desired trajectory that reaches the goal at the end of
the playtime (25 % of it accelerating, 25 % braking; stretched when the top speed
would be exceeded), followed by the shaft as a first-order lag; a current
estimate proportional to the tracking error (the firmware derives it from the
H-bridge duty and the back-EMF; here from the error) saturating at the stall
current. A joint the world marks ``blocked`` stays at ``blocked_at``; a current
≥ ``overload_ma`` for longer than ``overload_time_s`` latches OVERLOAD and
releases the torque, and TORQUE on is refused (NAK FAULT_LATCHED) until
CLEAR_FAULTS.

Stepping: a World participant, like the HerkuleX emulator — ``world.add(emulator)``
and the launcher's physics loop calls :meth:`MicroServoEmulator.step`; positions
go to ``world.joint(name)`` in rad (rotary) or m (linear guide).

The inspection probe's board (:class:`ProbeSim`, v1.1) samples at ``sample_rate_hz``
while stepped: its ``sense`` callable says what the head reads and whether it
touches a surface (the HIL wires ``pipebotd.hil.inspection.probe_sense``: the TCP
from the world's vehicle and joints, against the defects of the world's pipes).
Fault switches beyond the common ones: ``probe_unplugged`` (the board answers with
SENSOR_FAULT latched and VALID clear, its counter stops) and ``probe_noise`` (the
standard deviation of Gaussian noise added to each reading).

The bus rules of spec §2–§5, as the firmware applies them: SYNC_GOAL is executed only
when broadcast (sent to a board's own address it is refused with NAK BAD_VALUE, and an
absent board's address moves nobody); SET_ADDRESS accepts 0x01–0xEF and the factory
0xF0 (NAK BAD_VALUE for the reserved 0x00 and 0xF1–0xFF, or an address already on the
chain) and is unicast only (broadcast, every board ignores it: it would give them all
one address); a gap longer than ``inter_byte_timeout_s`` (2 ms) inside a frame abandons
it and latches RX_ERROR on every board; RX_ERROR is latched by what the spec lists (a bad
CRC, a bad length, a timing gap), not by an unknown command or a bad value, which are
answered with their NAK only. SYNC_READ (v1.2) likewise is broadcast only; the listed
boards answer their READ_STATE replies in the order listed, the probe its NAK.

Deliberate simplification: the inter-byte gap is judged between the chunks the port
hands to :meth:`MicroServoEmulator.feed` (a host writes a frame in one write, which a pty
delivers whole); bytes within one chunk are taken as back to back. In a SYNC_READ an
absent board's turn passes at once (the firmware waits its 2 ms slot first).
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from drivers.common.emulator import ByteEmulator, FaultSwitches
from drivers.herkulex.emulator import JointLike, JointStore
from drivers.microservo.codec import (
    BROADCAST,
    FACTORY_ADDRESS,
    LATCHED,
    MAX_ADDRESS,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    TORQUE_FAULTS,
    BadCrc,
    BadLength,
    ClearFaults,
    Cmd,
    Frame,
    FrameReader,
    JointKind,
    Message,
    MicroServoCodecError,
    Nak,
    NakReason,
    Ping,
    PingReply,
    ProbeFlags,
    ProbeReply,
    ReadProbe,
    ReadState,
    Reply,
    SetAddress,
    SetGoal,
    SetTorque,
    StateReply,
    Status,
    StatusReply,
    Stop,
    SyncGoal,
    SyncRead,
    TorqueMode,
    UnknownCommand,
    decode,
    probe_reading_to_wire,
)

FIRMWARE_VERSION = 0x0100
PROBE_FIRMWARE_VERSION = 0x0101
INTER_BYTE_TIMEOUT_S = 0.002
"""Spec §2: a gap longer than this inside a frame abandons it."""


def assignable_address(addr: int) -> bool:
    """Spec §3: a board's address is 0x01–0xEF, or the factory 0xF0."""
    return 1 <= addr <= MAX_ADDRESS or addr == FACTORY_ADDRESS


ProbeSense = Callable[[], tuple[float, bool]]
"""What the probe head senses now: (reading 0…1, in contact)."""


@dataclass
class MicroServoFaults(FaultSwitches):
    probe_unplugged: bool = False
    """The probe head is disconnected from its board: no valid samples, SENSOR_FAULT."""
    probe_noise: float = 0.0
    """Standard deviation of Gaussian noise added to every reading (0…1 units)."""


@dataclass
class _FreeJoint:
    position: float = 0.0
    velocity: float = 0.0
    blocked: bool = False
    blocked_at: float | None = None
    desired: float | None = None


@dataclass
class MicroServoSim:
    """One board. SI units inside (rad or m); µ-units on the wire."""

    addr: int
    joint: str
    kind: JointKind = JointKind.ROTARY
    range_min: float = -math.radians(150)
    range_max: float = math.radians(150)
    max_speed: float = math.radians(300)
    """rad/s (or m/s for the linear guide)."""
    tau_s: float = 0.015
    full_error: float = math.radians(8)
    """Tracking error at which the estimated current reaches the stall current."""
    in_position_margin: float = math.radians(0.5)
    stall_ma: int = 1600
    overload_ma: int = 1200
    overload_time_s: float = 0.5
    accel_fraction: float = 0.25
    position: float = 0.0
    velocity: float = 0.0
    desired: float = 0.0
    goal: float = 0.0
    start: float = 0.0
    elapsed_s: float = 0.0
    duration_s: float = 0.0
    accel_s: float = 0.0
    current_ma: int = 0
    overload_timer_s: float = 0.0
    torque: TorqueMode = TorqueMode.FREE
    latched: Status = Status.RESET
    initialised: bool = False
    goals_received: int = field(default=0)

    @classmethod
    def linear_guide(cls, addr: int, joint: str = "linear_guide") -> MicroServoSim:
        """The igus guide, belt and pulley: ±0.3 m around the arm's midpoint (d0)."""
        return cls(
            addr,
            joint,
            JointKind.LINEAR,
            range_min=-0.3,
            range_max=0.3,
            max_speed=0.25,
            full_error=0.008,
            in_position_margin=0.0005,
        )

    def initialise(self, joint: JointLike) -> None:
        self.position = self.desired = self.goal = self.start = joint.position
        self.initialised = True

    @property
    def status(self) -> int:
        s = self.latched
        if self.torque == TorqueMode.ON:
            s |= Status.TORQUE_ON
            if self.elapsed_s < self.duration_s or abs(self.desired - self.position) > (
                self.in_position_margin
            ):
                s |= Status.MOVING
            elif abs(self.position - self.goal) <= self.in_position_margin:
                s |= Status.IN_POSITION
        elif self.torque == TorqueMode.BRAKE:
            s |= Status.BRAKE
        return int(s)

    def set_torque(self, mode: TorqueMode) -> bool:
        if mode != TorqueMode.FREE and self.latched & TORQUE_FAULTS:
            return False
        if mode == TorqueMode.ON and self.torque != TorqueMode.ON:
            self.hold()
        self.torque = mode
        return True

    def hold(self) -> None:
        self.goal = self.desired = self.start = self.position
        self.duration_s = self.elapsed_s = 0.0
        self.overload_timer_s = 0.0

    def set_goal(self, goal: float, playtime_s: float) -> None:
        self.goals_received += 1
        if not self.range_min <= goal <= self.range_max:
            self.latched |= Status.LIMIT
            goal = max(self.range_min, min(self.range_max, goal))
        self.start, self.goal, self.elapsed_s = self.desired, goal, 0.0
        accel = playtime_s * self.accel_fraction
        distance = abs(goal - self.start)
        if playtime_s - accel <= 0 or distance / (playtime_s - accel) > self.max_speed:
            playtime_s = distance / self.max_speed / (1 - self.accel_fraction)
            accel = playtime_s * self.accel_fraction
        self.duration_s, self.accel_s = playtime_s, accel

    def desired_at(self, t: float) -> float:
        d, T, ta = self.goal - self.start, self.duration_s, self.accel_s
        if T <= 0 or t >= T:
            return self.goal
        if ta <= 0:
            return self.start + d * t / T
        vp = d / (T - ta)
        a = vp / ta
        if t < ta:
            return self.start + 0.5 * a * t * t
        if t < T - ta:
            return self.start + 0.5 * vp * ta + vp * (t - ta)
        return self.goal - 0.5 * a * (T - t) ** 2

    def step(self, joint: JointLike, dt_s: float) -> None:
        if not self.initialised:
            self.initialise(joint)
        before = self.position
        if joint.blocked and joint.blocked_at is None:
            joint.blocked_at = joint.position
        if self.torque == TorqueMode.ON:
            self.elapsed_s += dt_s
            self.desired = self.desired_at(self.elapsed_s)
            if joint.blocked and joint.blocked_at is not None:
                self.position = joint.blocked_at
            else:
                alpha = 1.0 - math.exp(-dt_s / self.tau_s)
                vmax = self.max_speed * dt_s
                self.position += max(-vmax, min(vmax, (self.desired - self.position) * alpha))
            err = max(-1.0, min(1.0, (self.desired - self.position) / self.full_error))
            self.current_ma = round(err * self.stall_ma)
            if abs(self.current_ma) >= self.overload_ma:
                self.overload_timer_s += dt_s
                if self.overload_timer_s > self.overload_time_s:
                    self.latched |= Status.OVERLOAD
                    self.torque = TorqueMode.FREE
                    self.current_ma = 0
            else:
                self.overload_timer_s = 0.0
        else:
            self.desired = self.goal = self.start = self.position
            self.duration_s = 0.0
            self.current_ma = 0
            self.overload_timer_s = 0.0
        self.velocity = (self.position - before) / dt_s if dt_s > 0 else 0.0
        joint.position = self.position
        joint.velocity = self.velocity
        joint.desired = self.desired

    def state_reply(self, seq: int) -> StateReply:
        return StateReply(
            self.addr,
            self.status,
            round(self.position * 1e6),
            round(self.velocity * 1e6),
            self.current_ma,
            seq,
        )


@dataclass
class ProbeSim:
    """The inspection probe's board: no actuator, a sample every 1/``sample_rate_hz``."""

    addr: int
    sense: ProbeSense | None = None
    """None: a probe in free air (reads 0, no contact)."""
    sample_rate_hz: float = 200.0
    reading: float = 0.0
    contact: bool = False
    valid: bool = False
    """Until the first sample (the emulator takes one when it is built)."""
    counter: int = 0
    latched: Status = Status.RESET
    _due_s: float = 0.0

    @property
    def status(self) -> int:
        return int(self.latched)

    @property
    def flags(self) -> int:
        f = ProbeFlags.NONE
        if self.valid:
            f |= ProbeFlags.VALID
            if self.contact:
                f |= ProbeFlags.CONTACT
        return int(f)

    def step(self, dt_s: float, faults: MicroServoFaults, rng: random.Random) -> None:
        self._due_s += dt_s
        n = math.floor(self._due_s * self.sample_rate_hz)
        if n <= 0:
            return
        self._due_s -= n / self.sample_rate_hz
        if faults.probe_unplugged:
            self.latched |= Status.SENSOR_FAULT
            self.valid, self.reading, self.contact = False, 0.0, False
            return
        reading, contact = self.sense() if self.sense is not None else (0.0, False)
        if faults.probe_noise > 0:
            reading += rng.gauss(0.0, faults.probe_noise)
        self.reading = min(1.0, max(0.0, reading))
        self.contact = contact
        self.valid = True
        self.counter = (self.counter + n) & 0xFFFFFFFF

    def reply(self, seq: int) -> ProbeReply:
        wire = probe_reading_to_wire(self.reading) if self.valid else 0
        return ProbeReply(self.addr, self.status, wire, self.flags, self.counter, seq)


class MicroServoEmulator(ByteEmulator):
    name = "microservo"

    def __init__(
        self,
        servos: Sequence[MicroServoSim],
        world: JointStore | None = None,
        rng: random.Random | None = None,
        probe: ProbeSim | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(rng)
        self.clock = clock
        self.inter_byte_timeout_s = INTER_BYTE_TIMEOUT_S
        self._last_rx_s: float | None = None
        self.frames_abandoned = 0
        self.faults: MicroServoFaults = MicroServoFaults()
        self.probe = probe
        self.servos = {s.addr: s for s in servos}
        if probe is not None and probe.addr in self.servos:
            raise ValueError(f"probe address {probe.addr} is a servo's")
        self.world = world
        self._local: dict[str, _FreeJoint] = {}
        self.reader = FrameReader()
        self.requests_seen = 0
        for s in self.servos.values():
            s.initialise(self._joint(world, s.joint))
        if probe is not None:  # the board's first sample, at power-up
            probe.step(1.0 / probe.sample_rate_hz, self.faults, self.rng)

    def _joint(self, world: JointStore | None, name: str) -> JointLike:
        store = world if world is not None else self.world
        if store is not None:
            return store.joint(name)
        return self._local.setdefault(name, _FreeJoint())

    def step(self, world: JointStore | None, dt_s: float) -> None:
        for s in list(self.servos.values()):
            s.step(self._joint(world, s.joint), dt_s)
        if self.probe is not None:
            self.probe.step(dt_s, self.faults, self.rng)

    def _address_free(self, new_addr: int, own: int) -> bool:
        if not assignable_address(new_addr):
            return False
        return new_addr == own or new_addr not in self._addresses()

    def _addresses(self) -> set[int]:
        return set(self.servos) | ({self.probe.addr} if self.probe is not None else set())

    def _rx_error_everywhere(self) -> None:
        for s in self.servos.values():  # every board hears the line
            s.latched |= Status.RX_ERROR
        if self.probe is not None:
            self.probe.latched |= Status.RX_ERROR

    def feed(self, data: bytes) -> None:
        now = self.clock()
        if (
            len(self.reader)
            and self._last_rx_s is not None
            and now - self._last_rx_s > self.inter_byte_timeout_s
        ):
            self.reader.flush()  # the frame in progress is abandoned
            self.frames_abandoned += 1
            self._rx_error_everywhere()
        self._last_rx_s = now
        for item in self.reader.feed(data):
            if isinstance(item, BadCrc):
                self._rx_error_everywhere()
            elif isinstance(item, Frame) and not item.is_reply:
                self.requests_seen += 1
                self._handle(item)

    def _handle(self, frame: Frame) -> None:
        target = self.servos.get(frame.addr)
        probe = self.probe if self.probe is not None and self.probe.addr == frame.addr else None
        try:
            msg = decode(frame)
        except (UnknownCommand, BadLength, MicroServoCodecError) as exc:
            board = target if target is not None else probe
            if board is not None:
                if isinstance(exc, BadLength):
                    board.latched |= Status.RX_ERROR  # spec §6: bad length; not the others
                reason = (
                    NakReason.UNKNOWN_COMMAND
                    if isinstance(exc, UnknownCommand)
                    else NakReason.BAD_LENGTH
                    if isinstance(exc, BadLength)
                    else NakReason.BAD_VALUE
                )
                self._reply(Nak(frame.addr, board.status, frame.command, reason, frame.seq))
            return
        if isinstance(msg, SyncGoal | SyncRead) and frame.addr != BROADCAST:
            # broadcast only (spec §5): a board addressed by it refuses it, as a unicast
            # request always gets one reply; nobody moves
            board_ = target if target is not None else probe
            if board_ is not None:
                self._reply(
                    Nak(frame.addr, board_.status, msg.command, NakReason.BAD_VALUE, frame.seq)
                )
            return
        if isinstance(msg, SyncRead):
            # spec §5.2: the listed boards answer in turn, each after the one before it
            # (an absent board's turn passes); the probe has no state: its NAK in its turn;
            # a list naming a board twice is ignored by all (a broadcast gets no NAK)
            if len(set(msg.addrs)) != len(msg.addrs):
                return
            for addr in msg.addrs:
                s = self.servos.get(addr)
                if s is not None:
                    self._reply(s.state_reply(frame.seq))
                elif self.probe is not None and self.probe.addr == addr:
                    p = self.probe
                    self._reply(
                        Nak(addr, p.status, Cmd.SYNC_READ, NakReason.UNKNOWN_COMMAND, frame.seq)
                    )
            return
        if probe is not None:
            probe_reply = self._execute_probe(probe, msg)
            if probe_reply is not None:
                self._reply(probe_reply)
            return
        if isinstance(msg, SyncGoal):
            for addr, goal_u in msg.goals:
                s = self.servos.get(addr)
                if s is not None and s.torque == TorqueMode.ON:
                    s.set_goal(goal_u / 1e6, msg.playtime_ms / 1000)
            return
        if frame.addr == BROADCAST:
            if isinstance(msg, SetAddress):
                return  # unicast only: it would give every board the same address
            for s in list(self.servos.values()):
                self._execute(s, msg)
            if self.probe is not None and isinstance(msg, ClearFaults):
                self.probe.latched &= ~LATCHED
            return
        if target is not None:
            reply = self._execute(target, msg)
            if reply is not None:
                self._reply(reply)

    def _reply(self, reply: Reply) -> None:
        self.send(reply.to_frame().to_bytes())

    def _execute_probe(self, p: ProbeSim, msg: Message) -> Reply | None:
        seq = getattr(msg, "seq", 0)
        if isinstance(msg, ReadProbe):
            return p.reply(seq)
        if isinstance(msg, Ping):
            kind = JointKind.PROBE
            return PingReply(
                p.addr,
                p.status,
                PROTOCOL_MAJOR,
                PROTOCOL_MINOR,
                kind,
                PROBE_FIRMWARE_VERSION,
                0,
                0,
                seq,
            )
        if isinstance(msg, ClearFaults):
            p.latched &= ~LATCHED
            return StatusReply(p.addr, Cmd.CLEAR_FAULTS, p.status, seq)
        if isinstance(msg, Stop):
            return StatusReply(p.addr, Cmd.STOP, p.status, seq)
        if isinstance(msg, SetAddress):
            if not self._address_free(msg.new_addr, p.addr):
                return Nak(p.addr, p.status, Cmd.SET_ADDRESS, NakReason.BAD_VALUE, seq)
            reply = StatusReply(p.addr, Cmd.SET_ADDRESS, p.status, seq)
            p.addr = msg.new_addr
            return reply
        if isinstance(msg, SyncGoal):
            return None  # a broadcast-only command; the probe has no goal in it anyway
        # SET_GOAL, READ_STATE, TORQUE: a board without an actuator does not know them
        return Nak(p.addr, p.status, msg.command, NakReason.UNKNOWN_COMMAND, seq)

    def _execute(self, s: MicroServoSim, msg: Message) -> Reply | None:
        seq = getattr(msg, "seq", 0)
        if isinstance(msg, ReadProbe):
            return Nak(s.addr, s.status, Cmd.READ_PROBE, NakReason.UNKNOWN_COMMAND, seq)
        if isinstance(msg, Ping):
            return PingReply(
                s.addr,
                s.status,
                PROTOCOL_MAJOR,
                PROTOCOL_MINOR,
                s.kind,
                FIRMWARE_VERSION,
                round(s.range_min * 1e6),
                round(s.range_max * 1e6),
                seq,
            )
        if isinstance(msg, ReadState):
            return s.state_reply(seq)
        if isinstance(msg, SetGoal):
            if s.torque != TorqueMode.ON:
                return Nak(s.addr, s.status, Cmd.SET_GOAL, NakReason.TORQUE_OFF, seq)
            s.set_goal(msg.goal / 1e6, msg.playtime_ms / 1000)
            return StatusReply(s.addr, Cmd.SET_GOAL, s.status, seq)
        if isinstance(msg, SetTorque):
            if not s.set_torque(msg.mode):
                return Nak(s.addr, s.status, Cmd.TORQUE, NakReason.FAULT_LATCHED, seq)
            return StatusReply(s.addr, Cmd.TORQUE, s.status, seq)
        if isinstance(msg, ClearFaults):
            s.latched &= ~LATCHED
            return StatusReply(s.addr, Cmd.CLEAR_FAULTS, s.status, seq)
        if isinstance(msg, Stop):
            s.hold()
            return StatusReply(s.addr, Cmd.STOP, s.status, seq)
        if isinstance(msg, SetAddress):
            if not self._address_free(msg.new_addr, s.addr):
                return Nak(s.addr, s.status, Cmd.SET_ADDRESS, NakReason.BAD_VALUE, seq)
            reply = StatusReply(s.addr, Cmd.SET_ADDRESS, s.status, seq)
            del self.servos[s.addr]
            s.addr = msg.new_addr
            self.servos[s.addr] = s
            return reply
        return None
