"""The micro-servo chain (wrist roll, wrist pitch, linear guide), byte-exact to the v1.0 spec.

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
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

from drivers.common.emulator import ByteEmulator
from drivers.herkulex.emulator import JointLike, JointStore
from drivers.microservo.codec import (
    BROADCAST,
    LATCHED,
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
    TorqueMode,
    UnknownCommand,
    decode,
)

FIRMWARE_VERSION = 0x0100


@dataclass
class _FreeJoint:
    position: float = 0.0
    velocity: float = 0.0
    blocked: bool = False
    blocked_at: float | None = None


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

    def state_reply(self, seq: int) -> StateReply:
        return StateReply(
            self.addr,
            self.status,
            round(self.position * 1e6),
            round(self.velocity * 1e6),
            self.current_ma,
            seq,
        )


class MicroServoEmulator(ByteEmulator):
    name = "microservo"

    def __init__(
        self,
        servos: Sequence[MicroServoSim],
        world: JointStore | None = None,
        rng: random.Random | None = None,
    ) -> None:
        super().__init__(rng)
        self.servos = {s.addr: s for s in servos}
        self.world = world
        self._local: dict[str, _FreeJoint] = {}
        self.reader = FrameReader()
        self.requests_seen = 0
        for s in self.servos.values():
            s.initialise(self._joint(world, s.joint))

    def _joint(self, world: JointStore | None, name: str) -> JointLike:
        store = world if world is not None else self.world
        if store is not None:
            return store.joint(name)
        return self._local.setdefault(name, _FreeJoint())

    def step(self, world: JointStore | None, dt_s: float) -> None:
        for s in list(self.servos.values()):
            s.step(self._joint(world, s.joint), dt_s)

    def feed(self, data: bytes) -> None:
        for item in self.reader.feed(data):
            if isinstance(item, BadCrc):
                for s in self.servos.values():  # every board hears the line
                    s.latched |= Status.RX_ERROR
            elif isinstance(item, Frame) and not item.is_reply:
                self.requests_seen += 1
                self._handle(item)

    def _handle(self, frame: Frame) -> None:
        target = self.servos.get(frame.addr)
        try:
            msg = decode(frame)
        except (UnknownCommand, BadLength, MicroServoCodecError) as exc:
            if target is not None:
                target.latched |= Status.RX_ERROR
                reason = (
                    NakReason.UNKNOWN_COMMAND
                    if isinstance(exc, UnknownCommand)
                    else NakReason.BAD_LENGTH
                    if isinstance(exc, BadLength)
                    else NakReason.BAD_VALUE
                )
                self._reply(Nak(target.addr, target.status, frame.command, reason, frame.seq))
            return
        if isinstance(msg, SyncGoal):
            for addr, goal_u in msg.goals:
                s = self.servos.get(addr)
                if s is not None and s.torque == TorqueMode.ON:
                    s.set_goal(goal_u / 1e6, msg.playtime_ms / 1000)
            return
        if frame.addr == BROADCAST:
            for s in self.servos.values():
                self._execute(s, msg)
            return
        if target is not None:
            reply = self._execute(target, msg)
            if reply is not None:
                self._reply(reply)

    def _reply(self, reply: Reply) -> None:
        self.send(reply.to_frame().to_bytes())

    def _execute(self, s: MicroServoSim, msg: Message) -> Reply | None:
        seq = getattr(msg, "seq", 0)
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
            if msg.new_addr in self.servos and msg.new_addr != s.addr:
                return Nak(s.addr, s.status, Cmd.SET_ADDRESS, NakReason.BAD_VALUE, seq)
            reply = StatusReply(s.addr, Cmd.SET_ADDRESS, s.status, seq)
            del self.servos[s.addr]
            s.addr = msg.new_addr
            self.servos[s.addr] = s
            return reply
        return None
