"""``pipebot-hil``: serve every emulator of the shared world on real ports.

Serial devices are served on ptys under ``--dir`` (stable symlinks), the
autopilot on UDP. A JSON map of device name → port is written to
``--ports-json`` once everything is up, with the control socket's path under
``"control"``. The control socket speaks JSON lines::

    {"cmd": "ping"}                                        → {"ok": true}
    {"cmd": "state"}                                       → {"ok": true, "world": {...}}
    {"cmd": "switches"}                                    → {"ok": true, "switches": {...}}
    {"cmd": "fault", "device": "herkulex", "set": {...}}   → {"ok": true, "faults": {...}}
    {"cmd": "unplug", "device": "herkulex"}  / "replug"
    {"cmd": "world", "set": {"prism_blocked": true}}
    {"cmd": "block_joint", "joint": "elbow", "blocked": true}

It runs until SIGTERM or SIGINT, then closes every port and exits 0. Started by a
dry-run (``--parent-pid``), it also dies with its parent: the kernel sends it SIGTERM
when the parent dies, even by SIGKILL (``PR_SET_PDEATHSIG``), and ``--remove-dir``
names the directory it owns and removes on the way out (ports, control socket, log).
The verbs ``pipebot-hil switches|fault|unplug|world`` are its command-line client
(:mod:`pipebotd.hil.inject`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ctypes
import json
import os
import random
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

from pipebotd.config import ConfigError, load_scenario
from pipebotd.hil.devices import Device, HilOptions, PtyDevice, build_devices
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World

PHYSICS_HZ = 100.0


class HilServer:
    def __init__(
        self,
        world: World,
        directory: Path,
        options: HilOptions | None = None,
        devices: list[Device] | None = None,
    ) -> None:
        self.world = world
        self.directory = directory
        self.options = options = options or HilOptions()
        self.rng = random.Random(options.seed)
        self.devices = devices if devices is not None else build_devices(world, options, self.rng)
        self.ports: dict[str, PtyPort] = {}
        self.control_path = directory / "control.sock"
        self._server: asyncio.AbstractServer | None = None
        self.ready = asyncio.Event()

    def port_map(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for d in self.devices:
            if isinstance(d, PtyDevice):
                out[d.name] = self.ports[d.name].path
            else:
                out[d.name] = d.url
        out["control"] = str(self.control_path)
        return out

    async def run(self) -> None:
        """Serve until cancelled."""
        self.directory.mkdir(parents=True, exist_ok=True)
        try:
            async with asyncio.TaskGroup() as tg:
                for d in self.devices:
                    if isinstance(d, PtyDevice):
                        port = PtyPort(d.name, d.emulator, self.directory, d.baud)
                        port.open()
                        self.ports[d.name] = port
                        tg.create_task(d.emulator.run(), name=f"emu-{d.name}")
                    else:
                        tg.create_task(d.run(), name=f"emu-{d.name}")
                with contextlib.suppress(FileNotFoundError):
                    self.control_path.unlink()
                self._server = await asyncio.start_unix_server(
                    self._control_client, path=str(self.control_path)
                )
                tg.create_task(self._physics(), name="physics")
                self.ready.set()
                await asyncio.Event().wait()
        finally:
            if self._server is not None:
                self._server.close()
            for port in self.ports.values():
                port.emulator.cancel_pending()
                port.close()
            with contextlib.suppress(FileNotFoundError):
                self.control_path.unlink()

    async def _physics(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / PHYSICS_HZ
        last = loop.time()
        next_t = last + period
        while True:
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            now = loop.time()
            dt = min(now - last, 0.05)
            last = now
            self.world.step(dt * self.options.speedup)
            next_t += period
            if next_t < now:
                next_t = now + period

    def device(self, name: str) -> Device:
        for d in self.devices:
            if d.name == name:
                return d
        raise KeyError(f"no device {name!r}; known: {[d.name for d in self.devices]}")

    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req.get("cmd")
        if cmd == "ping":
            return {"ok": True}
        if cmd == "state":
            return {"ok": True, "world": self.world.snapshot(), "ports": self.port_map()}
        if cmd == "fault":
            d = self.device(str(req["device"]))
            faults = d.emulator.faults if isinstance(d, PtyDevice) else d.faults
            faults.update(dict(req.get("set", {})))
            return {"ok": True, "faults": faults.as_dict()}
        if cmd == "switches":
            out: dict[str, Any] = {}
            for d in self.devices:
                faults = d.emulator.faults if isinstance(d, PtyDevice) else d.faults
                out[d.name] = faults.as_dict()
            out["world"] = {"prism_blocked": self.world.prism_blocked}
            return {"ok": True, "switches": out}
        if cmd in ("unplug", "replug"):
            name = str(req["device"])
            if name not in self.ports:
                raise KeyError(f"{name!r} is not a serial device")
            getattr(self.ports[name], cmd)()
            return {"ok": True}
        if cmd == "world":
            for key, value in dict(req.get("set", {})).items():
                if key == "prism_blocked":
                    self.world.prism_blocked = bool(value)
                elif key == "displace_e":
                    # A gust: the vehicle is carried by this vector (m) at once; the
                    # autopilot sees it in its next position sample.
                    shift = [float(v) for v in value]
                    if len(shift) != 3:
                        raise ValueError("displace_e is [dx, dy, dz] in {E} (m)")
                    self.world.vehicle.position_e = self.world.vehicle.position_e + shift
                else:
                    raise KeyError(f"unknown world switch {key!r} (prism_blocked, displace_e)")
            return {"ok": True}
        if cmd == "block_joint":
            j = self.world.joint(str(req["joint"]))
            j.blocked = bool(req.get("blocked", True))
            j.blocked_at = j.position if j.blocked else None
            return {"ok": True}
        raise KeyError(f"unknown command {cmd!r}")

    async def _control_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        try:
            while line := await reader.readline():
                try:
                    req = json.loads(line)
                    if not isinstance(req, dict):
                        raise ValueError("a request is a JSON object")
                    reply = self.handle(req)
                except (ValueError, KeyError, TypeError, AttributeError) as exc:
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                writer.write(json.dumps(reply).encode() + b"\n")
                await writer.drain()
        except ConnectionError:
            pass
        finally:
            writer.close()


class HilControl:
    """A client of the control socket (tests, the daemon's dry-run, tools)."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)

    async def request(self, req: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        async with asyncio.timeout(timeout_s):
            reader, writer = await asyncio.open_unix_connection(self.path)
            try:
                writer.write(json.dumps(req).encode() + b"\n")
                await writer.drain()
                line = await reader.readline()
            finally:
                writer.close()
                with contextlib.suppress(ConnectionError):
                    await writer.wait_closed()
        reply: dict[str, Any] = json.loads(line)
        if not reply.get("ok"):
            raise RuntimeError(f"HIL refused {req}: {reply.get('error')}")
        return reply


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


async def _serve(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    world = World(scenario)
    directory = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="pipebot-hil-"))
    options = HilOptions(
        mavlink_port=args.mavlink_port,
        seed=args.seed,
        speedup=args.speedup,
        gcs_port=args.gcs_port,
    )
    server = HilServer(world, directory, options)
    loop = asyncio.get_running_loop()
    main_task = asyncio.current_task()
    assert main_task is not None
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, main_task.cancel)
    async with asyncio.TaskGroup() as tg:
        serving = tg.create_task(server.run(), name="hil")
        await server.ready.wait()
        ports = server.port_map()
        await asyncio.to_thread(
            _write_atomically, Path(args.ports_json), json.dumps(ports, indent=2)
        )
        print(json.dumps({"event": "hil_ready", "ports": ports}), flush=True)
        try:
            await serving
        except asyncio.CancelledError:
            serving.cancel()
    return 0


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class _Stop(Exception):
    """SIGTERM before the event loop took the signals over: unwind, clean up, exit 0."""


def _raise_stop(signum: int, frame: object) -> None:
    raise _Stop(signum)


def die_with_parent(parent_pid: int) -> bool:
    """Ask the kernel for SIGTERM when the parent dies; False if it is already gone.

    The parent's death is signalled for the thread that forked us: a dry-run forks from
    its event loop's thread, which lives as long as the process.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"prctl(PR_SET_PDEATHSIG): {os.strerror(err)}")
    # The parent may have died between the fork and the prctl: then we are an orphan.
    return os.getppid() == parent_pid


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("switches", "fault", "unplug", "world"):
        from pipebotd.hil import inject  # the client side (it imports this module)

        return inject.main(argv)
    p = argparse.ArgumentParser(prog="pipebot-hil", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, type=Path, help="scenario TOML (the site)")
    p.add_argument("--ports-json", required=True, type=Path, help="where to write the port map")
    p.add_argument("--dir", type=Path, help="directory for the pty links (default: a new temp dir)")
    p.add_argument("--mavlink-port", type=int, default=14540, help="UDP port MAVSDK listens on")
    p.add_argument(
        "--gcs-port",
        type=int,
        default=None,
        help="also send MAVLink to this UDP port, for a ground station (PX4 SITL: 14550)",
    )
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--speedup", type=float, default=1.0, help=argparse.SUPPRESS)
    p.add_argument("--parent-pid", type=int, help="exit (SIGTERM) when this parent process dies")
    p.add_argument("--remove-dir", type=Path, help="a directory this process owns: removed at exit")
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _raise_stop)
    try:
        if args.parent_pid is not None and not die_with_parent(args.parent_pid):
            return 0
        return asyncio.run(_serve(args))
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    except (KeyboardInterrupt, asyncio.CancelledError, _Stop):
        return 0
    finally:
        if args.remove_dir is not None:
            shutil.rmtree(args.remove_dir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
