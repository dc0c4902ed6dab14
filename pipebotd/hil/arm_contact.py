"""Link–pipe contact in the emulated world: a link pressed against a pipe stops there.

The servo emulators move the joints wherever they are driven; nothing in them knows
the pipes. This world participant, stepped after them, puts the arm's links in {E}
(upper arm shoulder → elbow, forearm elbow → wrist centre, capsules of the arm's
``link_radius_m``; from the world's joints and vehicle pose, as
:func:`pipebotd.hil.inspection.tcp_position_e`) and measures their clearance from every
pipe of the site (cylinders about the scenario's pipe axes, pipebotd/control/clearance.py).

When a step would make a link penetrate a pipe, the joints whose own motion since the
last contact-free configuration drives the link in are put back there and
``blocked`` — exactly what the ``block_joint`` fault switch does — so the servo holds
against the obstacle, its PWM (current) rises to an overload and the TCP falls behind
its reference: the mission's collision detector sees a collision. A joint held this way
is released as soon as its servo drives it out of the pipe (its ``desired`` setpoint,
written by the emulators, no longer leads into contact), or its torque is off.
Joints blocked by the fault switch are never touched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import GUIDE, ArmGeometry, ArmJoints, ArmKinematics
from pipebotd.control.clearance import Pipe, link_clearances
from pipebotd.frames import point_0_to_e
from pipebotd.hil.world import World
from pipebotd.log import get_logger
from pipebotd.site import Vec

log = get_logger("pipebotd.hil.arm_contact")

POSITION_JOINTS = (GUIDE, "shoulder_pitch", "shoulder_yaw", "elbow")
"""The joints that move the links (the wrist only turns the probe at the TCP)."""
RELEASE_PROBE = {GUIDE: 0.002, "shoulder_pitch": 0.01, "shoulder_yaw": 0.01, "elbow": 0.01}
"""How far (m, rad) towards its setpoint a held joint is tried before it is released."""
NEAR_M = 1.0
"""Beyond this from every array's footprint the links are not checked."""


@dataclass(frozen=True)
class ContactEvent:
    t_s: float
    joints: tuple[str, ...]
    """The joints blocked (the ones that drove the link in)."""
    link: str
    clearance_m: float
    """The penetration that was prevented (negative)."""


@dataclass
class ArmContact:
    """World participant: blocks the joint that drives an arm link into a pipe."""

    arm: ArmControl = field(default_factory=ArmControl)
    events: list[ContactEvent] = field(default_factory=list)
    held: set[str] = field(default_factory=set)
    """Joints this model holds against a pipe now."""
    min_clearance_m: float = math.inf
    """The smallest link clearance seen (after blocking) since construction."""

    def __post_init__(self) -> None:
        self.kin = ArmKinematics(ArmGeometry.from_config(self.arm))
        b = self.arm.arm_base_b_m
        self._base = (b[0], b[1], b[2])
        self._free: dict[str, float] | None = None
        self._pipes: list[Pipe] | None = None

    def pipes(self, world: World) -> list[Pipe]:
        if self._pipes is None:
            self._pipes = [
                Pipe(*g.pipe_axis_e(k), g.pipe_radius_m)
                for g in world.arrays
                for k in range(g.spec.n_pipes)
            ]
        return self._pipes

    def clearances(self, world: World, q: Mapping[str, float]) -> dict[str, float]:
        """Each link's clearance (m) from the site's pipes for joints q at the world's pose."""
        joints = ArmJoints(**{n: q[n] for n in POSITION_JOINTS})
        v = world.vehicle
        s = self.kin.shoulder_0(joints.linear_guide)
        e = self.kin.elbow_0(joints.linear_guide, joints.shoulder_pitch)
        w = self.kin.fk_joints(joints)
        pts = [point_0_to_e(p, v.position_e, v.rpy_rad, self._base) for p in (s, e, w)]
        links: dict[str, tuple[Vec, Vec]] = {
            "upper_arm": (pts[0], pts[1]),
            "forearm": (pts[1], pts[2]),
        }
        return link_clearances(links, self.pipes(world), self.arm.link_radius_m)

    def clearance(self, world: World, q: Mapping[str, float]) -> float:
        return min(self.clearances(world, q).values())

    def _near_pipes(self, world: World) -> bool:
        p = world.vehicle.position_e
        return any(g.contains_xy(p, NEAR_M) for g in world.arrays)

    def step(self, world: World, dt_s: float) -> None:
        if not self._near_pipes(world):
            self._free = None
            self._release_all(world)
            return
        q = {n: world.joint(n).position for n in POSITION_JOINTS}
        self._release(world, q)
        c = self.clearances(world, q)
        worst_link = min(c, key=lambda k: c[k])
        worst = c[worst_link]
        if worst >= 0.0:
            self._free = q
            self.min_clearance_m = min(self.min_clearance_m, worst)
            return
        free = self._free
        if free is None:
            # In contact without a joint having moved it there (placed or carried in by the
            # vehicle): nothing to hold.
            self.min_clearance_m = min(self.min_clearance_m, worst)
            return
        base = self.clearance(world, free)
        # Joints that moved since the free configuration (a joint blocked by the fault
        # switch stays where the switch holds it).
        moved = [
            n
            for n in POSITION_JOINTS
            if abs(q[n] - free[n]) > 1e-12 and (not world.joint(n).blocked or n in self.held)
        ]
        # The ones whose own motion drives a link in; if none alone does, all of them.
        drivers = [n for n in moved if self.clearance(world, {**free, n: q[n]}) < base - 1e-9]
        if not drivers:
            drivers = moved
        # Held where the link meets the pipe: the furthest point of the drivers' own motion
        # from the free configuration that is still clear (bisection).
        lo, hi = 0.0, 1.0
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            trial = {**q, **{n: free[n] + mid * (q[n] - free[n]) for n in drivers}}
            if self.clearance(world, trial) >= 0.0:
                lo = mid
            else:
                hi = mid
        hold = {n: free[n] + lo * (q[n] - free[n]) for n in drivers}
        if not set(drivers) <= self.held:
            log.warning(
                "arm link against a pipe: holding the joint driving it in",
                link=worst_link,
                joints=sorted(set(drivers) - self.held),
                penetration_mm=round(-1000 * worst, 1),
            )
        for n, value in hold.items():
            j = world.joint(n)
            j.position = value
            j.blocked = True
            j.blocked_at = value
            j.velocity = 0.0
            self.held.add(n)
        after = {**q, **hold}
        self._free = after if self.clearance(world, after) >= 0.0 else free
        self.min_clearance_m = min(self.min_clearance_m, self.clearance(world, after))
        self.events.append(ContactEvent(world.time_s, tuple(drivers), worst_link, worst))

    def _release(self, world: World, q: Mapping[str, float]) -> None:
        """Free the held joints whose servo no longer drives them into the pipe."""
        for n in sorted(self.held):
            j = world.joint(n)
            if j.desired is None:
                continue
            delta = j.desired - j.position
            step = math.copysign(min(abs(delta), RELEASE_PROBE[n]), delta)
            here = self.clearance(world, q)
            there = self.clearance(world, {**q, n: q[n] + step})
            # Not pushing (holding, or torque off), or pushing out of the pipe.
            if abs(delta) < 1e-9 or there > here + 1e-9:
                j.blocked = False
                j.blocked_at = None
                self.held.discard(n)

    def _release_all(self, world: World) -> None:
        for n in sorted(self.held):
            j = world.joint(n)
            j.blocked = False
            j.blocked_at = None
        self.held.clear()
