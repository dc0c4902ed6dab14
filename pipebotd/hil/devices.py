"""Which emulators the hardware-in-loop harness serves, and on what kind of port.

Each device issue adds its emulator to :func:`build_devices`. A serial device is
served on a pty (``PtyDevice``); the autopilot on UDP (``UdpDevice``).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol

from drivers.autopilot.emulator import Guidance, Px4Emulator
from drivers.common.emulator import ByteEmulator
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.leica.emulator import StationModel, TotalStationEmulator
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim, ProbeSim
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config.models import HerkulexBus, MicroServoBus, RobotGeometry
from pipebotd.hil.arm_contact import ArmContact
from pipebotd.hil.inspection import probe_sense
from pipebotd.hil.multirotor import Hexarotor, HexarotorParams
from pipebotd.hil.world import World


class Faults(Protocol):
    def update(self, values: dict[str, Any]) -> None: ...

    def as_dict(self) -> dict[str, Any]: ...


@dataclass
class PtyDevice:
    name: str
    emulator: ByteEmulator
    baud: int = 115200


@dataclass
class UdpDevice:
    name: str
    url: str
    """The URL a client uses to reach it (e.g. ``udpin://127.0.0.1:14540`` for MAVSDK)."""
    run: Callable[[], Coroutine[Any, Any, None]]
    faults: Faults
    extra: dict[str, Any] = field(default_factory=dict)


Device = PtyDevice | UdpDevice


@dataclass(frozen=True)
class HilOptions:
    mavlink_port: int = 14540
    seed: int | None = None
    speedup: float = 1.0
    mavlink_heartbeat_hz: float = 1.0
    gcs_port: int | None = None
    """A second MAVLink endpoint, sending to this loopback port, for a ground station (PX4
    SITL's 14550): QGroundControl or MAVProxy watch, or take over, while the daemon flies."""


def build_devices(world: World, options: HilOptions, rng: random.Random) -> list[Device]:
    devices: list[Device] = []
    base = RollingBaseEmulator(world, random.Random(rng.random()))
    world.add(base)  # the launcher's physics steps the rollers (Eq. 1–3)
    devices.append(PtyDevice("rolling-base", base))
    s = world.scenario.total_station_e
    station = TotalStationEmulator(
        world, random.Random(rng.random()), StationModel(station_e=(s[0], s[1], s[2]))
    )
    devices.append(PtyDevice("total-station", station))
    devices.append(autopilot_device(world, options))
    devices += _arm_buses(world, rng)
    return devices


def autopilot_device(world: World, options: HilOptions) -> UdpDevice:
    """PX4 on UDP: the emulator sends to the port MAVSDK listens on; the hexarotor flies."""
    guidance = Guidance()
    # The body rests base_height_m above the roller axes, a roller radius above the surface
    # (ArmControl.arm_base_b_m's pipe-top depth of 0.198 m assumes the same).
    robot = RobotGeometry()
    rest_height_m = robot.base_height_m + robot.roller_diameter_m / 2
    airframe = Hexarotor(world, guidance, HexarotorParams(base_height_m=rest_height_m))
    world.add(airframe)
    px4 = Px4Emulator(
        ("127.0.0.1", options.mavlink_port),
        airframe,
        guidance,
        heartbeat_hz=options.mavlink_heartbeat_hz,
        gcs_target=None if options.gcs_port is None else ("127.0.0.1", options.gcs_port),
    )
    return UdpDevice(
        "autopilot",
        f"udpin://127.0.0.1:{options.mavlink_port}",
        px4.run,
        px4.faults,
        extra={"emulator": px4, "airframe": airframe},
    )


def _arm_buses(world: World, rng: random.Random) -> list[Device]:
    """The arm's two chains, IDs as in the config defaults; servos are world participants.

    The micro-servo chain also carries the inspection probe's board, which reads the
    world's defects at the TCP (``pipebotd.hil.inspection.probe_sense``). The links'
    contact with the pipes (``pipebotd.hil.arm_contact``) steps after the servos."""
    herkulex_ids: dict[str, int] = HerkulexBus.model_fields["ids"].default
    micro_ids: dict[str, int] = MicroServoBus.model_fields["ids"].default
    probe_id: int = MicroServoBus.model_fields["probe_id"].default
    herkulex = HerkulexEmulator(
        [ServoSim(sid, name) for name, sid in herkulex_ids.items()],
        world,
        random.Random(rng.getrandbits(32)),
    )
    micro = MicroServoEmulator(
        [
            MicroServoSim.linear_guide(sid, name)
            if name == "linear_guide"
            else MicroServoSim(sid, name)
            for name, sid in micro_ids.items()
        ],
        world,
        random.Random(rng.getrandbits(32)),
        probe=ProbeSim(probe_id, sense=lambda: probe_sense(world)),
    )
    world.add(herkulex)
    world.add(micro)
    world.add(ArmContact())  # after the servos: holds a joint that drives a link into a pipe
    return [PtyDevice("herkulex", herkulex), PtyDevice("microservo", micro)]
