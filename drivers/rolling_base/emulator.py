"""The STM32 rolling-base board, byte for byte (docs/protocols/rolling-base.md), with physics.

The board side of the protocol: it answers every command with an ACK (or PONG), streams
telemetry at 50 Hz, and stops the rollers by itself when no DRIVE arrives within the
command timeout. Its servos are modelled as the real ones: the forward continuous-rotation
servo (71 rpm on Ø48 mm rollers, v_max ≈ 0.178 m/s) with a finite acceleration, the
steering HerkuleX DRS-0402 behind the bar-lever (±30°) with a finite slew rate.

While the vehicle rests on an array the base moves it with the tricycle model
(Eq. 1–3) in that array's frame {P_i}; it stops at the array's ends (and says so),
except at an end joined to another array in Γ, where it rolls on over the connector
onto the next array (``pipebotd.hil.surfaces``); in the air the rollers spin freely
and move nothing. The world reaches it through
:class:`RollingWorld`, which ``pipebotd.hil.world.World`` satisfies.

Protocol details the spec settles and the board follows: a board→host type (ACK, PONG,
TELEMETRY) or any unknown type sent to the board is answered UNKNOWN_TYPE, whatever its
payload; DISABLE during an emergency stop is acknowledged and leaves ESTOP latched (only
ENABLE clears it); telemetry is the 19-byte v1.0 payload.

Deliberate simplification: the supply voltage is a constant (``supply_mv``), so
SUPPLY_LOW is never set; no scenario drains the base's battery.
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from drivers.common.emulator import ByteEmulator, FaultSwitches
from drivers.rolling_base.codec import (
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    Ack,
    BaseState,
    Disable,
    Drive,
    EmergencyStop,
    Enable,
    Frame,
    FrameBuffer,
    MalformedMessage,
    MsgType,
    Payload,
    Ping,
    Pong,
    Result,
    Telemetry,
    TelemetryFlag,
)

Vec = npt.NDArray[np.float64]

TELEMETRY_HZ = 50.0
FIRMWARE_BUILD = 0x0103
BOARD_TYPES = frozenset(
    {MsgType.PING, MsgType.ENABLE, MsgType.DISABLE, MsgType.DRIVE, MsgType.ESTOP}
)
"""The host→board message types; anything else sent to the board is UNKNOWN_TYPE."""


class SurfaceView(Protocol):
    """What the base needs of a strip it rolls on (an array's top, or a Γ connector):
    its frame (x along from its start, y across, z up), its length, and what joins it."""

    @property
    def yaw_rad(self) -> float: ...

    @property
    def length_m(self) -> float: ...

    @property
    def links(self) -> tuple[int | None, int | None]:
        """The surfaces joined at x = 0 and x = length (None: an end it stops at)."""
        ...

    @property
    def array_index(self) -> int | None: ...

    def to_p(self, p_e: Vec) -> Vec: ...

    def to_e(self, p_p: Vec) -> Vec: ...

    def top_height_at(self, x_p: float) -> float: ...


class VehicleView(Protocol):
    position_e: Vec
    velocity_e: Vec
    rpy_rad: Vec
    at_array_end: bool
    array_index: int | None
    surface_index: int | None

    @property
    def contact(self) -> str: ...


class RollingWorld(Protocol):
    @property
    def vehicle(self) -> VehicleView: ...

    @property
    def surfaces(self) -> Sequence[SurfaceView]:
        """The arrays' tops (index i for array i), then the connectors."""
        ...


@dataclass
class RollingBaseFaults(FaultSwitches):
    ignore_commands: bool = False
    """The board's RX line is dead: commands are not received (the command stream is
    missing), so the firmware timeout stops the rollers; telemetry keeps flowing."""
    steering_fault: bool = False
    """The steering servo reports an overload (status error 0x10, detail 0x20)."""


@dataclass(frozen=True)
class RollingBaseModel:
    """The base's mechanics (§II-C, Fig. 7)."""

    roller_diameter_m: float = 0.048
    roller_separation_m: float = 0.22
    """ℓ in Eq. 1."""
    forward_servo_max_rpm: float = 71.0
    steering_max_deg: float = 30.0
    steering_slew_deg_s: float = 120.0
    """Steering roller rate through the bar-lever (the DRS-0402 is faster unloaded)."""
    accel_m_s2: float = 0.4
    end_margin_m: float = 0.11
    """Half the roller separation: the base's centre stops this far from an end."""
    supply_mv: int = 12300

    @property
    def v_max_m_s(self) -> float:
        return self.forward_servo_max_rpm / 60.0 * math.pi * self.roller_diameter_m


class RollingBaseEmulator(ByteEmulator):
    name = "rolling-base"

    def __init__(
        self,
        world: RollingWorld,
        rng: random.Random | None = None,
        model: RollingBaseModel = RollingBaseModel(),
        step_physics: bool = False,
        timeout_ms: int = 300,
    ) -> None:
        """``step_physics``: the emulator steps its own physics in :meth:`run` (standalone use);
        under ``pipebot-hil`` the launcher steps it as a world participant instead."""
        super().__init__(rng)
        self.faults: RollingBaseFaults = RollingBaseFaults()
        self.world = world
        self.model = model
        self.step_physics = step_physics
        self.buffer = FrameBuffer()
        self.state = BaseState.DISABLED
        self.timeout_ms = timeout_ms
        self.speed_cmd_m_s = 0.0
        self.steering_cmd_rad = 0.0
        self.roller_speed_m_s = 0.0
        """The forward servo's actual surface speed."""
        self.steering_rad = 0.0
        self.last_cmd_seq = 0
        self.telemetry_seq = 0
        self.commands_received = 0
        self.timeouts = 0
        self.bad_frames_seen = 0
        self._last_drive_t: float | None = None
        self._t0: float | None = None
        self.moved_m = 0.0

    # ----------------------------------------------------------------- protocol side

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def feed(self, data: bytes) -> None:
        if self.faults.ignore_commands:
            return
        frames, errors = self.buffer.feed_with_errors(data)
        for err in errors:
            self.bad_frames_seen += 1
            if isinstance(err, MalformedMessage):
                # a type the board does not take (a board→host one included) is unknown to
                # it, whatever its payload
                known = err.kind in BOARD_TYPES
                self._reply(err.seq, Ack(err.kind, err.reason if known else Result.UNKNOWN_TYPE))
        for frame in frames:
            self._handle(frame.seq, frame.body)

    def _reply(self, seq: int, body: Payload) -> None:
        self.send(Frame(seq, body).to_bytes())

    def _handle(self, seq: int, body: Payload) -> None:
        self.commands_received += 1
        kind = int(body.TYPE)
        if isinstance(body, Ping):
            self._reply(seq, Pong(PROTOCOL_MAJOR, PROTOCOL_MINOR, FIRMWARE_BUILD, self.timeout_ms))
            return
        if isinstance(body, Enable):
            if not 50 <= body.timeout_ms <= 2000:
                self._reply(seq, Ack(kind, Result.BAD_VALUE))
                return
            self.timeout_ms = body.timeout_ms
            self.state = BaseState.ENABLED
            self.speed_cmd_m_s = 0.0
            self._last_drive_t = self._now()
            self._accept(seq, kind)
            return
        if isinstance(body, Disable):
            if self.state is not BaseState.ESTOP:  # an emergency stop stays latched until ENABLE
                self.state = BaseState.DISABLED
            self.speed_cmd_m_s = 0.0
            self._accept(seq, kind)
            return
        if isinstance(body, EmergencyStop):
            self.state = BaseState.ESTOP
            self.speed_cmd_m_s = 0.0
            self.roller_speed_m_s = 0.0  # the board cuts the servo's PWM: it brakes at once
            self._accept(seq, kind)
            return
        if isinstance(body, Drive):
            if self.state is BaseState.ESTOP:
                self._reply(seq, Ack(kind, Result.ESTOP_LATCHED))
                return
            if self.state is BaseState.DISABLED:
                self._reply(seq, Ack(kind, Result.NOT_ENABLED))
                return
            v_max = self.model.v_max_m_s
            g_max = math.radians(self.model.steering_max_deg)
            v = body.speed_mm_s / 1000.0
            g = math.radians(body.steering_cdeg / 100.0)
            clamped = abs(v) > v_max + 5e-4 or abs(g) > g_max + 1e-4
            self.speed_cmd_m_s = max(-v_max, min(v_max, v))
            self.steering_cmd_rad = max(-g_max, min(g_max, g))
            self.state = BaseState.ENABLED
            self._last_drive_t = self._now()
            self._accept(seq, kind, Result.CLAMPED if clamped else Result.OK)
            return
        # a host-bound message (ACK, PONG, TELEMETRY) sent to the board
        self._reply(seq, Ack(kind, Result.UNKNOWN_TYPE))

    def _accept(self, seq: int, kind: int, result: Result = Result.OK) -> None:
        self.last_cmd_seq = seq
        self._reply(seq, Ack(kind, result))

    def check_timeout(self, now: float) -> None:
        """The firmware watchdog: no DRIVE for ``timeout_ms`` while enabled → stop."""
        if (
            self.state is BaseState.ENABLED
            and self._last_drive_t is not None
            and now - self._last_drive_t > self.timeout_ms / 1000.0
        ):
            self.state = BaseState.TIMED_OUT
            self.speed_cmd_m_s = 0.0
            self.timeouts += 1

    def telemetry(self, now: float) -> Telemetry:
        if self._t0 is None:
            self._t0 = now
        v = self.world.vehicle
        flags = TelemetryFlag.NONE
        if v.at_array_end and v.contact == "array":
            flags |= TelemetryFlag.AT_ARRAY_END
        if v.contact == "air":
            flags |= TelemetryFlag.NO_LOAD
        err, detail = (0x10, 0x20) if self.faults.steering_fault else (0, 0)
        if err:
            flags |= TelemetryFlag.STEERING_FAULT
        return Telemetry(
            board_time_ms=int((now - self._t0) * 1000) & 0xFFFFFFFF,
            roller_speed_mm_s=round(self.measured_speed_m_s() * 1000),
            steering_cdeg=round(math.degrees(self.steering_rad) * 100),
            speed_cmd_mm_s=round(self.speed_cmd_m_s * 1000),
            steering_cmd_cdeg=round(math.degrees(self.steering_cmd_rad) * 100),
            supply_mv=self.model.supply_mv,
            state=self.state,
            flags=flags,
            steering_status_error=err,
            steering_status_detail=detail,
            last_cmd_seq=self.last_cmd_seq,
        )

    def measured_speed_m_s(self) -> float:
        v = self.world.vehicle
        if v.contact == "array" and v.at_array_end:
            return 0.0  # stalled against the end
        return self.roller_speed_m_s

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / TELEMETRY_HZ
        last = loop.time()
        next_t = last + period
        while True:
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            now = loop.time()
            if self.step_physics:
                self.step(self.world, min(now - last, 0.1))
            last = now
            self.check_timeout(now)
            self.telemetry_seq = (self.telemetry_seq + 1) & 0xFF
            self.send(Frame(self.telemetry_seq, self.telemetry(now)).to_bytes())
            next_t += period
            if next_t < now:
                next_t = now + period

    # ------------------------------------------------------------------- physics side

    def step(self, world: RollingWorld, dt_s: float) -> None:
        """Advance the servos and, on an array, the vehicle (Eq. 1–3)."""
        if dt_s <= 0:
            return
        m = self.model
        stopped = self.state is not BaseState.ENABLED
        target_v = 0.0 if stopped else self.speed_cmd_m_s
        dv = m.accel_m_s2 * dt_s
        self.roller_speed_m_s += max(-dv, min(dv, target_v - self.roller_speed_m_s))
        dg = math.radians(m.steering_slew_deg_s) * dt_s
        self.steering_rad += max(-dg, min(dg, self.steering_cmd_rad - self.steering_rad))
        veh = world.vehicle
        index = veh.surface_index
        if index is None or world.surfaces[index].array_index != veh.array_index:
            index = veh.array_index  # placed on an array by hand (a test, a fault switch)
        if veh.contact != "array" or index is None:
            return  # in the air (or on the ground) the rollers move nothing
        surf = world.surfaces[index]
        p = surf.to_p(veh.position_e)
        psi = float(veh.rpy_rad[2]) - surf.yaw_rad
        v = self.roller_speed_m_s
        g = self.steering_rad
        psi_new = psi + v / m.roller_separation_m * math.tan(g) * dt_s  # Eq. 1
        x_new = p[0] + math.cos(g) * math.cos(psi) * v * dt_s  # Eq. 2
        y_new = p[1] + math.cos(g) * math.sin(psi) * v * dt_s  # Eq. 3
        # A joined end (Γ) is rolled over; at any other end the base stops short of it.
        start_joined, end_joined = (link is not None for link in surf.links)
        lo = -math.inf if start_joined else m.end_margin_m
        hi = math.inf if end_joined else surf.length_m - m.end_margin_m
        p0 = float(p[0])
        at_end = False
        if x_new < lo and x_new < p0:
            at_end, x_new = True, min(lo, p0)
        elif x_new > hi and x_new > p0:
            at_end, x_new = True, max(hi, p0)
        if at_end:
            # the base cannot roll past the end: it stops there, heading and all
            y_new, psi_new = float(p[1]), psi
        z_offset = float(veh.position_e[2]) - surf.top_height_at(p0)
        new_e = surf.to_e(np.array([x_new, y_new, 0.0]))
        new_e[2] = surf.top_height_at(x_new) + z_offset
        heading = psi_new + surf.yaw_rad
        link = surf.links[1] if x_new > surf.length_m else surf.links[0] if x_new < 0 else None
        if link is not None:
            # over the joint, onto the next surface: same place, same heading, its frame
            surf = world.surfaces[link]
            new_e[2] = surf.top_height_at(float(surf.to_p(new_e)[0])) + z_offset
            veh.surface_index = link
            veh.array_index = surf.array_index
        veh.velocity_e = (new_e - veh.position_e) / dt_s
        self.moved_m += float(np.linalg.norm(new_e - veh.position_e))
        veh.position_e = new_e
        rpy = np.array(veh.rpy_rad, dtype=float)
        rpy[2] = math.remainder(heading, math.tau)
        veh.rpy_rad = rpy
        veh.at_array_end = at_end
