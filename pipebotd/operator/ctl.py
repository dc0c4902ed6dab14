"""pipebotctl: the operator's command line for a running pipebotd.

    pipebotctl [--socket PATH] [--json] status
    pipebotctl preflight
    pipebotctl start [--override CHECK]… | pause | resume | abort | return-home
    pipebotctl base-teleop --speed 0.05 --steering -10 --duration 2

Exit codes: 0 done, 1 refused by the daemon (the reason is printed), 2 usage,
3 the daemon is not running, 4 no permission on the socket, 5 no answer.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import sys
from pathlib import Path
from typing import Any

from pipebotd.config.models import Operator
from pipebotd.operator.protocol import MAX_LINE_BYTES, OperatorStatus, encode
from pipebotd.preflight import Check, blocking, format_table

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_NOT_RUNNING, EXIT_PERMISSION, EXIT_NO_ANSWER = range(6)
DEFAULT_SOCKET = Path(os.environ.get("PIPEBOT_SOCKET", str(Operator().socket)))


class CtlError(Exception):
    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def call(path: Path, request: dict[str, Any], timeout_s: float = 10.0) -> dict[str, Any]:
    """Send one request, return the reply object (raises CtlError)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout_s)
        try:
            sock.connect(str(path))
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            raise CtlError(
                f"pipebotd is not running (nothing listening on {path})", EXIT_NOT_RUNNING
            ) from exc
        except PermissionError as exc:
            raise CtlError(
                f"permission denied on {path}: are you in the daemon's group (pipebot)?",
                EXIT_PERMISSION,
            ) from exc
        except TimeoutError as exc:
            raise CtlError(
                f"pipebotd did not accept the connection within {timeout_s:g} s", EXIT_NO_ANSWER
            ) from exc
        except OSError as exc:
            raise CtlError(
                f"cannot connect to {path}: {exc.strerror or exc}", EXIT_NOT_RUNNING
            ) from exc
        try:
            sock.sendall(encode(request))
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = sock.recv(65536)
                if not chunk:
                    raise CtlError(
                        "pipebotd closed the connection without answering", EXIT_NO_ANSWER
                    )
                buf += chunk
                if len(buf) > 16 * MAX_LINE_BYTES:
                    raise CtlError("pipebotd's reply is too long", EXIT_NO_ANSWER)
        except TimeoutError as exc:
            raise CtlError(
                f"pipebotd did not answer within {timeout_s:g} s", EXIT_NO_ANSWER
            ) from exc
        except (ConnectionError, BrokenPipeError) as exc:
            raise CtlError(f"connection to pipebotd lost: {exc}", EXIT_NO_ANSWER) from exc
    try:
        reply = json.loads(buf)
    except ValueError as exc:
        raise CtlError(f"pipebotd sent a malformed reply: {exc}", EXIT_NO_ANSWER) from exc
    if not isinstance(reply, dict):
        raise CtlError("pipebotd sent a malformed reply", EXIT_NO_ANSWER)
    return reply


def format_status(status: OperatorStatus) -> str:
    rows: list[tuple[str, str]] = [("mode", status.mode)]
    if status.phase_index is not None:
        if status.phase_index < status.phase_count:
            rows.append(
                ("phase", f"{status.phase_index + 1}/{status.phase_count} {status.phase_title}")
            )
        else:
            rows.append(("phase", status.phase_title))
    if status.waiting_for:
        rows.append(("waiting", status.waiting_for))
    if status.reason:
        rows.append(("reason", status.reason))
    if status.arm_out:
        rows.append(("arm", "ARM OUT: away from rest; nothing arms or takes off until it rests"))
    for alarm in status.alarms:
        rows.append(("ALARM", alarm))
    if status.elapsed_s is not None:
        m, s = divmod(int(status.elapsed_s), 60)
        rows.append(("elapsed", f"{m}:{s:02d}"))
    if status.position_e is not None:
        x, y, z = status.position_e
        rows.append(("position", f"E {x:.3f}  N {y:.3f}  H {z:.3f} m"))
    else:
        rows.append(("position", "unknown"))
    rows.append(("fix", status.fix_quality))
    if status.battery_fraction is not None or status.battery_voltage_v is not None:
        parts = []
        if status.battery_fraction is not None:
            parts.append(f"{status.battery_fraction:.0%}")
        if status.battery_voltage_v is not None:
            parts.append(f"{status.battery_voltage_v:.1f} V")
        rows.append(("battery", " ".join(parts)))
    else:
        rows.append(("battery", "unknown"))
    if status.armed is not None:
        rows.append(
            (
                "vehicle",
                ("armed" if status.armed else "disarmed")
                + ", "
                + ("airborne" if status.airborne else "on the ground"),
            )
        )
    rows.append(("faults", "none" if not status.faults else status.faults[0]))
    rows += [("", f) for f in status.faults[1:]]
    return "\n".join(f"{k:<9} {v}" for k, v in rows)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipebotctl", description="Control a running pipebotd.")
    p.add_argument(
        "--socket",
        type=Path,
        default=DEFAULT_SOCKET,
        help=f"the daemon's operator socket (default {DEFAULT_SOCKET})",
    )
    p.add_argument("--json", action="store_true", help="print the raw JSON reply")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for a reply")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("status", help="phase, position, fix quality, battery and faults")
    sub.add_parser("preflight", help="the table of preflight checks, pass or fail")
    s = sub.add_parser("start", help="begin the mission (the service waits for this)")
    s.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="CHECK",
        help="start although this preflight check fails (recorded); repeat for several",
    )
    sub.add_parser("pause", help="hold in the air / stop the rollers and the arm")
    sub.add_parser("resume", help="continue the paused or held phase")
    sub.add_parser("abort", help="land here (or stay on the array) and disarm")
    sub.add_parser("return-home", help="retract the arm, take off, fly home, land")
    t = sub.add_parser("base-teleop", help="drive the rolling base by hand (landed, paused)")
    t.add_argument("--speed", type=float, required=True, help="forward speed, m/s (signed)")
    t.add_argument("--steering", type=float, default=0.0, help="steering angle, degrees")
    t.add_argument("--duration", type=float, required=True, help="seconds, then it stops")
    return p


_ids = itertools.count(1)


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    request: dict[str, Any] = {"id": next(_ids), "request": args.command}
    if args.command == "base-teleop":
        request |= {"speed": args.speed, "steering": args.steering, "duration": args.duration}
    if args.command == "start" and args.override:
        request["override"] = args.override
    try:
        reply = call(args.socket, request, args.timeout)
    except CtlError as exc:
        print(f"pipebotctl: {exc}", file=sys.stderr)
        return exc.code
    if args.json:
        print(json.dumps(reply, indent=2))
    if not reply.get("ok"):
        print(f"pipebotctl: {args.command} refused: {reply.get('error', '?')}", file=sys.stderr)
        return EXIT_REFUSED
    if args.json:
        return EXIT_OK
    result = reply.get("result") or {}
    if args.command == "status":
        try:
            print(format_status(OperatorStatus.model_validate(result)))
        except ValueError as exc:
            print(f"pipebotctl: malformed status from pipebotd: {exc}", file=sys.stderr)
            return EXIT_NO_ANSWER
    elif args.command == "preflight":
        try:
            checks = [Check(**c) for c in result.get("checks", [])]
        except TypeError as exc:
            print(f"pipebotctl: malformed preflight from pipebotd: {exc}", file=sys.stderr)
            return EXIT_NO_ANSWER
        print("\n".join(format_table(checks)))
        return EXIT_OK if not blocking(checks) else EXIT_REFUSED
    else:
        print(result.get("message", "ok"))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
