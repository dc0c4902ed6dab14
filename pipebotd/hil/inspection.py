"""The emulated inspection sensor: what the probe at the TCP reads near the world's defects.

The probe reads 0 on sound pipe surface and rises towards 1 as it passes over a
configured defect (a Gaussian bump of the defect's size). Readings are only
meaningful in contact, i.e. when the TCP is within a few millimetres of a pipe
surface; off the surface the probe reads 0.

Where the probe is: :func:`tcp_position_e` from the world's vehicle pose and the
arm's joints as the servo emulators store them (``linear_guide`` in m,
``shoulder_pitch``, ``shoulder_yaw``, ``elbow`` in rad), through the arm's own
kinematics (Eq. 8) and frames (Eq. 12). :func:`probe_sense` is what the
micro-servo emulator's probe board samples.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import GUIDE, ArmGeometry, ArmKinematics
from pipebotd.frames import point_0_to_e
from pipebotd.hil.world import World
from pipebotd.site import ArrayGeometry, Vec

CONTACT_TOLERANCE_M = 0.03
"""The probe senses the surface up to this far away (a non-contact eddy-current or
ultrasonic probe's working range; the arm keeps it ``contour_standoff_m`` off)."""


@cache
def _default_arm() -> tuple[ArmKinematics, tuple[float, float, float]]:
    cfg = ArmControl()
    base = cfg.arm_base_b_m
    return ArmKinematics(ArmGeometry.from_config(cfg)), (base[0], base[1], base[2])


def tcp_position_e(world: World, arm: ArmControl | None = None) -> Vec:
    """The TCP (the wrist centre, Eq. 8) in {E} for the world's vehicle pose and joints.

    ``arm`` defaults to ``ArmControl()``, the configuration the daemon's controllers use.
    """
    if arm is None:
        kin, base = _default_arm()
    else:
        b = arm.arm_base_b_m
        kin, base = ArmKinematics(ArmGeometry.from_config(arm)), (b[0], b[1], b[2])
    tcp_0 = kin.fk(
        world.joint(GUIDE).position,
        world.joint("shoulder_pitch").position,
        world.joint("shoulder_yaw").position,
        world.joint("elbow").position,
    )
    v = world.vehicle
    return point_0_to_e(tcp_0, v.position_e, v.rpy_rad, base)


def probe_contact(arrays: list[ArrayGeometry], tcp_e: Vec) -> bool:
    """The probe head touches (or is pressed into) a pipe of any array."""
    return any(distance_to_surface(g, tcp_e) <= CONTACT_TOLERANCE_M for g in arrays)


def probe_sense(world: World, arm: ArmControl | None = None) -> tuple[float, bool]:
    """(reading 0…1, contact) of the probe at the world's TCP: the emulated sensor."""
    tcp = tcp_position_e(world, arm)
    return probe_reading(world.arrays, tcp), probe_contact(world.arrays, tcp)


def defect_position_e(g: ArrayGeometry, pipe: int, x_m: float, angle_deg: float) -> Vec:
    """A point on pipe ``pipe``'s surface: ``x_m`` along it, ``angle_deg`` around its axis
    (0 = +Y_P side, 90 = top, 270 = bottom)."""
    a = math.radians(angle_deg)
    r = g.pipe_radius_m
    p = [x_m, g.pipe_offset_y(pipe) + r * math.cos(a), -r + r * math.sin(a)]
    return g.to_e(p)


def distance_to_surface(g: ArrayGeometry, tcp_e: Vec) -> float:
    """Distance from a point to the nearest pipe surface of an array (negative inside a pipe)."""
    best = math.inf
    for k in range(g.spec.n_pipes):
        a, b = g.pipe_axis_e(k)
        ab = b - a
        t = float(np.clip(np.dot(tcp_e - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        d = float(np.linalg.norm(tcp_e - (a + t * ab))) - g.pipe_radius_m
        best = min(best, d)
    return best


def nearest_surface_point(g: ArrayGeometry, tcp_e: Vec) -> tuple[Vec, float]:
    """The point of the array's pipe surfaces nearest to ``tcp_e``, and the distance to it."""
    best: tuple[Vec, float] | None = None
    for k in range(g.spec.n_pipes):
        a, b = g.pipe_axis_e(k)
        ab = b - a
        t = float(np.clip(np.dot(tcp_e - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        on_axis = a + t * ab
        radial = tcp_e - on_axis
        n = float(np.linalg.norm(radial))
        if n < 1e-12:
            continue
        surface: Vec = on_axis + radial * (g.pipe_radius_m / n)
        d = n - g.pipe_radius_m
        if best is None or d < best[1]:
            best = (surface, d)
    assert best is not None
    return best


def probe_reading(arrays: list[ArrayGeometry], tcp_e: Vec) -> float:
    """The reading of the surface spot under the probe (within its working range): 1 on a
    defect's centre, falling off as a Gaussian of the defect's size along the surface."""
    reading = 0.0
    for g in arrays:
        spot, dist = nearest_surface_point(g, tcp_e)
        if dist > CONTACT_TOLERANCE_M:
            continue
        for d in g.spec.defects:
            p = defect_position_e(g, d.pipe, d.x_m, d.angle_deg)
            along = float(np.linalg.norm(spot - p))
            reading = max(reading, math.exp(-((along / d.size_m) ** 2)))
    return reading
