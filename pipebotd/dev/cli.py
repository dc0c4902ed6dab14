"""pipebot-dev: bring up the robot's hardware one device at a time.

    pipebot-dev [--config PATH | --port URL] [--baud B] herkulex scan [--expect 1,2,3]
    pipebot-dev herkulex set-id OLD NEW | jog ID POSITION [--playtime S] | reboot ID
    pipebot-dev herkulex clear-errors ID
    pipebot-dev microservo scan [--expect 1,2,3,4] | set-address OLD NEW
    pipebot-dev base ping | telemetry [--for S] | estop
    pipebot-dev station info
    pipebot-dev autopilot info

The port and speed come from the daemon's config (``--config``, default
/etc/pipebotd/pipebotd.toml) unless ``--port``/``--baud`` say otherwise. Before anything is
sent the tool asks the daemon's operator socket whether a mission runs (and refuses if one
does), and takes an exclusive lock on the port (refusing if another program has it open).
Exit codes: 0 done, 1 the device failed or did not answer, 2 usage, 3 refused (a mission
runs, the port is busy). Every error is one line on stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import sys
from collections.abc import Awaitable, Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

from drivers.autopilot.param_reader import MavlinkParams
from drivers.common.errors import DriverError
from drivers.leica.client import TotalStationClient
from drivers.leica.codec import GeoComCodecError
from drivers.rolling_base.client import RollingBaseClient
from pipebotd.config.loader import ConfigError, load_config
from pipebotd.config.models import Operator, PipebotConfig, SerialPort
from pipebotd.dev import autopilot as ap
from pipebotd.dev import base, herkulex, microservo, station
from pipebotd.dev.guard import DevError, check_daemon, exclusive_port

EXIT_OK, EXIT_DEVICE, EXIT_USAGE, EXIT_REFUSED = 0, 1, 2, 3
DEFAULT_CONFIG = Path(os.environ.get("PIPEBOTD_CONFIG", "/etc/pipebotd/pipebotd.toml"))
DEFAULT_SOCKET = Path(os.environ.get("PIPEBOT_SOCKET", str(Operator().socket)))
T = TypeVar("T")
Emit = Callable[[str], None]


def _ids(text: str) -> list[int]:
    try:
        return [int(x, 0) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of IDs: {text!r}") from None


def _int(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipebot-dev", description="Bring up one device.")
    p.add_argument("--config", type=Path, help=f"daemon config (default {DEFAULT_CONFIG})")
    p.add_argument("--port", help="the device's port URL (overrides the config)")
    p.add_argument("--baud", type=int, help="line speed (overrides the config)")
    p.add_argument("--socket", type=Path, default=DEFAULT_SOCKET, help="daemon operator socket")
    p.add_argument("--timeout", type=float, help="reply timeout per request, s")
    p.add_argument(
        "--shared",
        action="store_true",
        help="skip the check for other programs holding the port (an emulator's pty)",
    )
    dev = p.add_subparsers(dest="device", required=True, metavar="DEVICE")

    h = dev.add_parser("herkulex", help="the HerkuleX chain (shoulder, elbow)")
    hs = h.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = hs.add_parser("scan", help="every ID 0…0xFD: model, firmware, status, temperature")
    s.add_argument("--expect", type=_ids, default=None, help="IDs that must answer (1,2,3)")
    x = hs.add_parser("set-id", help="write a new ID to EEP and reboot")
    x.add_argument("old", type=_int)
    x.add_argument("new", type=_int)
    x = hs.add_parser("jog", help="torque on and move to POSITION (counts)")
    x.add_argument("id", type=_int)
    x.add_argument("position", type=_int)
    x.add_argument("--playtime", type=float, default=1.0, help="seconds (≤ 2.8)")
    x = hs.add_parser("reboot", help="REBOOT: torque free, RAM from EEP")
    x.add_argument("id", type=_int)
    x = hs.add_parser("clear-errors", help="clear the status error and detail")
    x.add_argument("id", type=_int)

    m = dev.add_parser("microservo", help="the micro-servo chain (wrist, guide, probe)")
    ms = m.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = ms.add_parser("scan", help="PING every address 0x01…0xEF and 0xF0")
    s.add_argument("--expect", type=_ids, default=None, help="addresses that must answer")
    x = ms.add_parser("set-address", help="give a board a new address")
    x.add_argument("old", type=_int)
    x.add_argument("new", type=_int)

    b = dev.add_parser("base", help="the rolling base")
    bs = b.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bs.add_parser("ping", help="protocol version and firmware")
    x = bs.add_parser("telemetry", help="print the telemetry stream")
    x.add_argument("--for", dest="duration", type=float, default=5.0, help="seconds")
    bs.add_parser("estop", help="the emergency-stop state")

    st = dev.add_parser("station", help="the total station (GeoCOM)")
    st.add_subparsers(dest="command", required=True, metavar="COMMAND").add_parser(
        "info", help="name, serial, firmware, battery, prism, one coordinate"
    )
    a = dev.add_parser("autopilot", help="PX4 over MAVLink")
    a.add_subparsers(dest="command", required=True, metavar="COMMAND").add_parser(
        "info", help="PX4 version and the parameters preflight checks"
    )
    return p


def _port(args: argparse.Namespace) -> tuple[str, int]:
    """The URL and baud for the chosen device: --port/--baud, else the config's."""
    config: PipebotConfig | None = None
    if args.port is None:
        path = args.config or DEFAULT_CONFIG
        if args.config is None and not path.exists():
            raise DevError(f"no --port given and no config at {path} (--config PATH)")
        try:
            config = load_config(path)
        except ConfigError as exc:
            raise DevError(exc.problems[0] if exc.problems else str(path)) from exc
        except (OSError, ValueError) as exc:
            raise DevError(f"{path}: {str(exc).splitlines()[0]}") from exc
    if args.device == "autopilot":
        url = args.port or (config.autopilot.url if config else "")
        baud = 0
    else:
        port: SerialPort | None = None
        if config is not None:
            port = {
                "herkulex": config.herkulex.port,
                "microservo": config.microservo.port,
                "base": config.rolling_base.port,
                "station": config.total_station.port,
            }[args.device]
        url = args.port or (port.url if port else "")
        baud = args.baud or (port.baud if port else 115200)
    if url.startswith("hil:"):
        raise DevError(f"the config names {url} (the dry-run's emulator): pass --port")
    return url, baud


def _default_timeout_s(args: argparse.Namespace) -> float:
    """Short for a scan (most IDs are silent), longer for the rest: after a deliberate miss
    (set-id's check that the new ID is free) the link is silent by the drivers' rule and
    each request gets a single attempt, which a loaded host must not miss."""
    return 0.02 if args.command == "scan" else 0.1


async def _serving(run: Callable[[], Coroutine[Any, Any, None]], body: Awaitable[T]) -> T:
    """``body`` while the client's long-lived ``run`` keeps its link; ``run`` stopped after."""
    task = asyncio.create_task(run())
    try:
        return await body
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _herkulex(args: argparse.Namespace, url: str, baud: int, emit: Emit) -> None:
    bus = herkulex.scan_bus(url, baud, args.timeout or _default_timeout_s(args))
    await bus.link.open()

    async def body() -> None:
        if args.command == "scan":
            servos = await herkulex.scan(bus)
            for line in herkulex.format_scan(servos, baud, args.expect or ()):
                emit(line)
            if args.expect and not set(args.expect) <= {s.servo_id for s in servos}:
                raise DevError("expected servos missing")
        elif args.command == "set-id":
            emit(await herkulex.set_id(bus, args.old, args.new))
        elif args.command == "jog":
            emit(await herkulex.jog(bus, args.id, args.position, min(args.playtime, 2.8)))
        elif args.command == "reboot":
            emit(await herkulex.reboot(bus, args.id))
        else:
            emit(await herkulex.clear_errors(bus, args.id))

    await _serving(bus.run, body())


async def _microservo(args: argparse.Namespace, url: str, baud: int, emit: Emit) -> None:
    bus = microservo.scan_bus(url, baud, args.timeout or _default_timeout_s(args))
    await bus.link.open()

    async def body() -> None:
        if args.command == "scan":
            boards = await microservo.scan(bus)
            for line in microservo.format_scan(boards, args.expect or ()):
                emit(line)
            if args.expect and not set(args.expect) <= {b.addr for b in boards}:
                raise DevError("expected boards missing")
        else:
            emit(await microservo.set_address(bus, args.old, args.new))

    await _serving(bus.run, body())


async def _base(args: argparse.Namespace, url: str, baud: int, emit: Emit) -> None:
    tap = base.TelemetryTap()
    timeout_s = args.timeout or 0.05
    client = RollingBaseClient(
        url, baud, tap, request_timeout_s=timeout_s, reconnect_interval_s=3600.0
    )
    await client.link.open()

    async def body() -> None:
        await client.wait_connected(max(1.0, 20 * timeout_s))
        assert client.version is not None
        if args.command == "telemetry":
            await base.stream(client, tap, args.duration, emit, frame_timeout_s=2.0)
            return
        t = await client.wait_telemetry(2.0)
        if args.command == "ping":
            for line in base.format_ping(url, client.version, t):
                emit(line)
        else:
            emit(base.format_estop(t))

    await _serving(client.run, body())


async def _station(args: argparse.Namespace, url: str, baud: int, emit: Emit) -> None:
    client = TotalStationClient(
        url, baud, request_timeout_s=args.timeout or 0.5, reconnect_interval_s=3600.0
    )
    await client.link.open()

    async def body() -> None:
        await client.wait_tracking(4 * client.motor_timeout_s)
        info = await station.read_info(client)
        for line in station.format_info(url, info):
            emit(line)

    await _serving(client.run, body())


async def _autopilot(args: argparse.Namespace, url: str, emit: Emit) -> None:
    async with MavlinkParams(url, request_timeout_s=args.timeout or 0.5) as link:
        version, checks = await ap.read_info(link, heartbeat_timeout_s=5.0)
    for line in ap.format_info(url, version, checks):
        emit(line)


def _budget_s(args: argparse.Namespace) -> float:
    """The whole command's deadline, derived from the per-request timeouts."""
    if args.command == "scan":
        return 254 * 0.5 + 30.0  # each silent ID costs at most one attempt plus its drain
    if args.command == "telemetry":
        return float(args.duration) + 15.0
    if args.device == "station":
        return 60.0  # the session's set-up moves the telescope (motor timeouts of 10 s)
    return 30.0


async def run(argv: list[str], emit: Emit = print) -> int:
    """The tool, in the caller's event loop (tests run it beside the emulators)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    try:
        url, baud = _port(args)
        mode = await asyncio.to_thread(check_daemon, args.socket)  # a blocking socket call
        if mode:
            emit(f"pipebotd is {mode}: no mission runs")
        with exclusive_port(url, shared=args.shared):
            async with asyncio.timeout(_budget_s(args)):
                if args.device == "herkulex":
                    await _herkulex(args, url, baud, emit)
                elif args.device == "microservo":
                    await _microservo(args, url, baud, emit)
                elif args.device == "base":
                    await _base(args, url, baud, emit)
                elif args.device == "station":
                    await _station(args, url, baud, emit)
                else:
                    await _autopilot(args, url, emit)
    except DevError as exc:
        print(f"pipebot-dev: {exc}", file=sys.stderr)
        return exc.code
    except (DriverError, GeoComCodecError, TimeoutError, OSError) as exc:
        what = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, TimeoutError) and not str(exc):
            what = f"{args.device} {args.command} did not finish within {_budget_s(args):g} s"
        print(f"pipebot-dev: {args.device} {args.command}: {what}", file=sys.stderr)
        return EXIT_DEVICE
    except Exception as exc:  # a bug: still one line for the crew, the type says where
        print(f"pipebot-dev: internal error ({type(exc).__name__}): {exc}", file=sys.stderr)
        return EXIT_DEVICE
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    try:
        return asyncio.run(run(sys.argv[1:] if argv is None else argv))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
