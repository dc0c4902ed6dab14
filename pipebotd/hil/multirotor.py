"""The hexarotor's flight physics, stepped by the HIL world.

The emulated PX4 (``drivers.autopilot.emulator``) decides *what* to track; this
participant flies it: a PID cascade (Eq. 19) from position to velocity to
attitude to body rates, the rotor mixing of Eq. 18 with each rotor's thrust
clipped to what an MN4006 with a 15" propeller gives, and a rigid body in {E}.
The body rests on whatever is under it — the ground or the top of a pipe array
— at the surface height plus the rolling base's height. While it rests and the
rotors produce no lift, the horizontal pose belongs to the rolling base (another
participant moves it) and is left alone here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.autopilot.emulator import Guidance, Kinematics
from drivers.autopilot.frames import (
    body_rates_flu_to_frd,
    enu_to_ned,
    enu_to_ned_vector,
    ned_to_enu_vector,
    rotation_from_rpy,
    rpy_flu_enu_to_frd_ned,
    wrap_pi,
    yaw_ned_to_enu,
)
from pipebotd.hil.world import World

G = 9.81
Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class HexarotorParams:
    """The paper's platform (§II-C): 116 × 116 cm, 2.4 kg + 1.3 kg base + ~0.5 kg arm."""

    mass_kg: float = 4.2
    arm_length_m: float = 0.39
    """d in Eq. 18: rotor axis to the centre of gravity (116 cm tip to tip, 15" props)."""
    thrust_coeff: float = 3.3e-5
    """C_T (N·s²): 16 N per rotor at 700 rad/s, about twice the hover thrust in total."""
    drag_coeff: float = 5.3e-7
    """C_D (N·m·s²): yaw torque per Ω²."""
    omega_max_rad_s: float = 700.0
    inertia_kg_m2: tuple[float, float, float] = (0.30, 0.30, 0.50)
    linear_drag_n_s_m: float = 0.35
    base_height_m: float = 0.174
    """The rolling base below the body's reference point (RobotGeometry.base_height_m)."""
    max_tilt_rad: float = math.radians(30.0)
    max_speed_xy_m_s: float = 2.0
    max_speed_up_m_s: float = 1.5
    max_speed_down_m_s: float = 1.0
    max_yaw_rate_rad_s: float = 0.8
    """PX4's MPC_YAWRAUTO_MAX (45°/s): the yaw torque available (~0.4 N·m) cannot do more."""
    substep_s: float = 0.0025


@dataclass
class Pid:
    """Eq. 19: U = Kp (e + 1/T_int ∫e dt + K_d ė), with the integral clamped."""

    kp: float
    t_int_s: float = math.inf
    kd: float = 0.0
    integral_limit: float = 1.0
    integral: float = 0.0
    last_error: float | None = None

    def update(self, error: float, dt_s: float) -> float:
        if math.isfinite(self.t_int_s):
            self.integral = max(
                -self.integral_limit, min(self.integral_limit, self.integral + error * dt_s)
            )
        derivative = 0.0 if self.last_error is None else (error - self.last_error) / dt_s
        self.last_error = error
        integral_term = self.integral / self.t_int_s if math.isfinite(self.t_int_s) else 0.0
        return self.kp * (error + integral_term + self.kd * derivative)

    def reset(self) -> None:
        self.integral = 0.0
        self.last_error = None


def mixing_matrix(p: HexarotorParams) -> Array:
    """Eq. 18: [U_z, U_φ, U_θ, U_ψ] = M · [Ω_1², …, Ω_6²] for the hexa-X in body FLU.

    Rotors 1/2 sit on the ∓y arms and 3–6 at ±30° from the x axis, as in the
    paper's matrix; spin directions alternate around the ring (the paper's
    printed matrix has a few sign/factor typos in columns 4–6, built here from
    the geometry instead).
    """
    angles_deg = (-90.0, 90.0, 30.0, -150.0, -30.0, 150.0)
    spin = (1.0, -1.0, 1.0, -1.0, -1.0, 1.0)
    d, ct, cd = p.arm_length_m, p.thrust_coeff, p.drag_coeff
    m = np.zeros((4, 6))
    for i, (a, s) in enumerate(zip(angles_deg, spin, strict=True)):
        x, y = d * math.cos(math.radians(a)), d * math.sin(math.radians(a))
        m[:, i] = (ct, y * ct, -x * ct, s * cd)
    return m


class Hexarotor:
    """A :class:`~pipebotd.hil.world.Participant` and the emulator's :class:`Airframe`."""

    def __init__(
        self, world: World, guidance: Guidance, params: HexarotorParams = HexarotorParams()
    ) -> None:
        self.world = world
        self.guidance = guidance
        self.p = params
        self.home_e = np.asarray(world.scenario.home_e, dtype=float)
        self.mix = mixing_matrix(params)
        self.unmix = np.linalg.pinv(self.mix)
        self.inertia = np.asarray(params.inertia_kg_m2, dtype=float)
        self.omega_sq = np.zeros(6)
        """Ω_i² of the last step, for telemetry and tests."""
        self.touchdown_speed_m_s = 0.0
        # Eq. 19 gains per axis (x, y, z in {E}; roll, pitch, yaw rates).
        self.vel_pid = [Pid(3.0, 6.0, 0.05), Pid(3.0, 6.0, 0.05), Pid(4.0, 2.0, 0.0)]
        self.rate_pid = [
            Pid(18.0, 2.0, 0.02, 0.3),
            Pid(18.0, 2.0, 0.02, 0.3),
            Pid(8.0, 4.0, 0.0, 0.3),
        ]
        self.k_pos_xy = 0.95
        self.k_pos_z = 1.5
        self.k_att = (6.0, 6.0, 2.0)
        self.time_in_air_s = 0.0
        self._settle_on_support(world)

    # ---- the emulator's view --------------------------------------------------------------

    def kinematics(self) -> Kinematics:
        v = self.world.vehicle
        return Kinematics(
            position_ned=enu_to_ned(v.position_e, self.home_e),
            velocity_ned=enu_to_ned_vector(v.velocity_e),
            rpy_rad=rpy_flu_enu_to_frd_ned(v.rpy_rad),
            rates_rad_s=body_rates_flu_to_frd(v.rates_rad_s),
            on_support=v.contact != "air",
        )

    # ---- contact --------------------------------------------------------------------------

    def support_under(self, world: World, p_e: Array) -> tuple[float, int | None]:
        """Height of the surface under p_e (ground 0, an array top or a Γ connector) and
        that surface's index in ``world.surfaces`` (None: the ground). Where two surfaces
        meet (a joint), the one the vehicle is on keeps it."""
        best, index = 0.0, None
        current = world.vehicle.surface_index
        for i, s in enumerate(world.surfaces):
            if s.contains_xy(p_e):
                top = s.top_height_at(float(s.to_p(p_e)[0]))
                if top > best + 1e-9 or (i == current and top >= best - 1e-9):
                    best, index = top, i
        return best, index

    def _set_support(self, world: World, index: int | None) -> None:
        """Resting on surface ``index`` (None: the ground), level with it."""
        v = world.vehicle
        v.contact = "ground" if index is None else "array"
        v.surface_index = index
        v.array_index = None if index is None else world.surfaces[index].array_index
        v.rpy_rad[0], v.rpy_rad[1] = self._attitude_on(world, index, float(v.rpy_rad[2]))

    @staticmethod
    def _attitude_on(world: World, index: int | None, yaw: float) -> tuple[float, float]:
        """(roll, pitch) of a base resting on surface ``index`` at heading ``yaw``: its z
        axis along the surface's normal (a sloped array pitches it, or rolls it when it
        stands across the slope), so the arm meets the pipes where it would."""
        if index is None:
            return 0.0, 0.0
        surf = world.surfaces[index]
        if surf.slope == 0.0:
            return 0.0, 0.0
        # the normal (-slope, 0, 1) of the surface's frame, in the frame yawed by ``yaw``
        k = 1.0 / math.hypot(surf.slope, 1.0)
        rel = yaw - surf.yaw_rad
        nx, ny, nz = -surf.slope * k * math.cos(rel), surf.slope * k * math.sin(rel), k
        # body z = (sin θ cos φ, -sin φ, cos θ cos φ) for R = Rz(yaw)·Ry(θ)·Rx(φ)
        return math.asin(-ny), math.atan2(nx, nz)

    def _settle_on_support(self, world: World) -> None:
        v = world.vehicle
        if v.contact == "air":
            return
        surface, index = self.support_under(world, v.position_e)
        v.position_e[2] = surface + self.p.base_height_m
        self._set_support(world, index)

    # ---- stepping -------------------------------------------------------------------------

    def step(self, world: World, dt_s: float) -> None:
        v = world.vehicle
        g = self.guidance
        resting = v.contact != "air"
        if resting and not (g.armed and g.lift):
            self._rest(world)
            return
        n = max(1, math.ceil(dt_s / self.p.substep_s - 1e-9))
        h = dt_s / n
        for _ in range(n):
            self._substep(world, h)
            if v.contact != "air" and not (g.armed and g.lift):
                break

    def _rest(self, world: World) -> None:
        """Idle rotors on a support: keep the base's horizontal pose, follow the surface."""
        v = world.vehicle
        self.omega_sq[:] = 0.0
        self._reset_controllers()
        surface, index = self.support_under(world, v.position_e)
        rest_z = surface + self.p.base_height_m
        if v.position_e[2] > rest_z + 0.01:
            v.contact = "air"  # rolled off the edge: it falls
            v.array_index = v.surface_index = None
            return
        v.position_e[2] = rest_z
        v.velocity_e[2] = 0.0
        v.rates_rad_s[:] = 0.0
        self._set_support(world, index)

    def _reset_controllers(self) -> None:
        for pid in (*self.vel_pid, *self.rate_pid):
            pid.reset()

    def _substep(self, world: World, h: float) -> None:
        v = world.vehicle
        g = self.guidance
        p = self.p
        pos, vel = v.position_e, v.velocity_e
        roll, pitch, yaw = (float(a) for a in v.rpy_rad)
        if g.armed:
            thrust, torque = self._control(pos, vel, (roll, pitch, yaw), v.rates_rad_s, h)
        else:
            thrust, torque = 0.0, np.zeros(3)
        # Eq. 18: what the rotors can actually give.
        omega_sq = np.clip(self.unmix @ np.array([thrust, *torque]), 0.0, p.omega_max_rad_s**2)
        if not g.armed:
            omega_sq[:] = 0.0
        self.omega_sq = omega_sq
        u = self.mix @ omega_sq
        r = np.array(rotation_from_rpy(roll, pitch, yaw))
        acc = (
            r[:, 2] * (u[0] / p.mass_kg)
            - np.array([0.0, 0.0, G])
            - vel * (p.linear_drag_n_s_m / p.mass_kg)
        )
        w = v.rates_rad_s
        w_dot = (u[1:] - np.cross(w, self.inertia * w)) / self.inertia
        vel += acc * h
        pos += vel * h
        w += w_dot * h
        # Euler-angle kinematics (ZYX) from body rates.
        cr, sr = math.cos(roll), math.sin(roll)
        cp, tp = math.cos(pitch), math.tan(pitch)
        v.rpy_rad[0] = roll + h * (w[0] + sr * tp * w[1] + cr * tp * w[2])
        v.rpy_rad[1] = pitch + h * (cr * w[1] - sr * w[2])
        v.rpy_rad[2] = wrap_pi(yaw + h * (sr / cp * w[1] + cr / cp * w[2]))
        self._resolve_contact(world)
        if v.contact == "air":
            self.time_in_air_s += h

    def _resolve_contact(self, world: World) -> None:
        v = world.vehicle
        surface, index = self.support_under(world, v.position_e)
        rest_z = surface + self.p.base_height_m
        if v.position_e[2] > rest_z:
            v.contact = "air"
            v.array_index = v.surface_index = None
            return
        if v.contact == "air":
            self.touchdown_speed_m_s = float(np.linalg.norm(v.velocity_e))
        v.position_e[2] = rest_z
        v.velocity_e[:] = 0.0  # friction of the rollers and the skid: no sliding on touchdown
        v.rates_rad_s[:] = 0.0
        self._set_support(world, index)

    def _control(
        self, pos: Array, vel: Array, rpy: tuple[float, float, float], rates: Array, h: float
    ) -> tuple[float, Array]:
        """The cascade of Fig. 18 (Eq. 19 in the velocity and rate loops)."""
        g, p = self.guidance, self.p
        sp_ned = g.position_ned
        # NED setpoint components → {E}: n → y, e → x, d → -z (NaN stays "velocity only").
        sp_e = (sp_ned[1] + self.home_e[0], sp_ned[0] + self.home_e[1], -sp_ned[2] + self.home_e[2])
        ff_e = ned_to_enu_vector(g.velocity_ned)
        kpos = (self.k_pos_xy, self.k_pos_xy, self.k_pos_z)
        v_sp = [
            ff_e[i] + (kpos[i] * (sp_e[i] - pos[i]) if math.isfinite(sp_e[i]) else 0.0)
            for i in range(3)
        ]
        speed_xy = math.hypot(v_sp[0], v_sp[1])
        if speed_xy > p.max_speed_xy_m_s:
            v_sp[0] *= p.max_speed_xy_m_s / speed_xy
            v_sp[1] *= p.max_speed_xy_m_s / speed_xy
        v_sp[2] = max(-p.max_speed_down_m_s, min(p.max_speed_up_m_s, v_sp[2]))
        a_sp = [self.vel_pid[i].update(v_sp[i] - float(vel[i]), h) for i in range(3)]
        f = np.array([a_sp[0], a_sp[1], a_sp[2] + G]) * p.mass_kg
        f[2] = max(f[2], 0.1 * p.mass_kg * G)
        tilt_xy = math.hypot(f[0], f[1])
        max_xy = f[2] * math.tan(p.max_tilt_rad)
        if tilt_xy > max_xy:
            f[0] *= max_xy / tilt_xy
            f[1] *= max_xy / tilt_xy
        roll, pitch, yaw = rpy
        yaw_sp = yaw_ned_to_enu(g.yaw_rad) if math.isfinite(g.yaw_rad) else yaw
        c, s = math.cos(yaw_sp), math.sin(yaw_sp)
        fx, fy = c * f[0] + s * f[1], -s * f[0] + c * f[1]
        pitch_sp = math.atan2(fx, f[2])
        roll_sp = math.atan2(-fy, math.hypot(fx, f[2]))
        thrust = float(np.linalg.norm(f))
        errors = (roll_sp - roll, pitch_sp - pitch, wrap_pi(yaw_sp - yaw))
        limits = (3.0, 3.0, self.p.max_yaw_rate_rad_s)
        rate_sp = [max(-limits[i], min(limits[i], self.k_att[i] * errors[i])) for i in range(3)]
        alpha = np.array(
            [self.rate_pid[i].update(rate_sp[i] - float(rates[i]), h) for i in range(3)]
        )
        torque = alpha * self.inertia
        # Roll and pitch before yaw: the rotors' yaw authority is small (C_D ≪ d·C_T).
        torque[:2] = np.clip(torque[:2], -3.0, 3.0)
        torque[2] = max(-0.4, min(0.4, float(torque[2])))
        return thrust, torque
