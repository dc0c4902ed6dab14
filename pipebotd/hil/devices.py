"""Which emulators the hardware-in-loop harness serves, and on what kind of port.

Each device issue adds its emulator to :func:`build_devices`. A serial device is
served on a pty (``PtyDevice``); the autopilot on UDP (``UdpDevice``).
"""

from __future__ import annotations

import random
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from drivers.common.emulator import ByteEmulator
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim
from pipebotd.config.models import HerkulexBus, MicroServoBus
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
    run: Callable[[], Awaitable[None]]
    faults: Faults
    extra: dict[str, Any] = field(default_factory=dict)


Device = PtyDevice | UdpDevice


@dataclass(frozen=True)
class HilOptions:
    mavlink_port: int = 14540
    seed: int | None = None
    speedup: float = 1.0


def build_devices(world: World, options: HilOptions, rng: random.Random) -> list[Device]:
    devices: list[Device] = []
    devices += _arm_buses(world, rng)
    return devices


def _arm_buses(world: World, rng: random.Random) -> list[Device]:
    """The arm's two chains, IDs as in the config defaults; servos are world participants."""
    herkulex_ids: dict[str, int] = HerkulexBus.model_fields["ids"].default
    micro_ids: dict[str, int] = MicroServoBus.model_fields["ids"].default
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
    )
    world.add(herkulex)
    world.add(micro)
    return [PtyDevice("herkulex", herkulex), PtyDevice("microservo", micro)]
