"""What makes pipebot-dev safe to run beside the daemon: no mission running, the port ours.

* The daemon: ``status`` on its operator socket (the ``pipebotctl status`` protocol). No
  daemon listening is fine; a daemon that answers in a mode other than idle (or a mission
  over) is flying or driving something, and the tool refuses.
* The port: ``flock(LOCK_EX | LOCK_NB)`` on the device (pyserial's ``exclusive=True`` takes
  the same lock), held for the whole command, and a look through ``/proc/*/fd`` for any
  other process that has the device open (the daemon's serial links do not lock their
  ports, so the lock alone would not see an idle daemon holding them). Network URLs
  (``socket://``, ``rfc2217://``, ``udp…``) are not local devices: neither check applies.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pipebotd.operator.ctl import EXIT_NOT_RUNNING, CtlError, call

IDLE_MODES = frozenset({"IDLE", "COMPLETED", "ABORTED"})
"""Daemon modes in which nothing moves: before ``start``, or after the mission ended."""


class DevError(Exception):
    """A one-line reason to stop, with the exit code it maps to."""

    code = 1


class Refused(DevError):
    """A mission runs, or the port is somebody else's: nothing was sent."""

    code = 3


def check_daemon(socket_path: Path, timeout_s: float = 2.0) -> str:
    """'' if no daemon runs, else its idle mode; raises :class:`Refused` if it is busy."""
    try:
        reply = call(socket_path, {"request": "status"}, timeout_s)
    except CtlError as exc:
        if exc.code == EXIT_NOT_RUNNING:
            return ""
        raise Refused(f"cannot tell whether a mission runs: {exc}") from exc
    result = reply.get("result") if reply.get("ok") else None
    mode = result.get("mode") if isinstance(result, dict) else None
    if not isinstance(mode, str):
        raise Refused(f"pipebotd on {socket_path} answered status without a mode: {reply}")
    if mode not in IDLE_MODES:
        raise Refused(
            f"pipebotd is in {mode} (a mission runs): finish or abort it "
            f"(pipebotctl abort) before using pipebot-dev"
        )
    return mode


def local_device(url: str) -> Path | None:
    """The device file behind a pyserial or MAVSDK URL, or None for a network URL."""
    if url.startswith("serial://"):
        rest = url.removeprefix("serial://")
        path, _, baud = rest.rpartition(":")
        return Path(path if baud.isdigit() else rest)
    if "://" in url:
        return None
    return Path(url)


@dataclass(frozen=True)
class Holder:
    pid: int
    command: str


def other_holders(device: Path) -> list[Holder]:
    """Other processes with ``device`` open (those whose fds this user may read)."""
    try:
        target = device.resolve(strict=True)
    except OSError:
        return []
    me = os.getpid()
    found: list[Holder] = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == me:
            continue
        try:
            fds = list((proc / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                if Path(os.readlink(fd)) == target:
                    raw = (proc / "cmdline").read_bytes().replace(b"\0", b" ").strip()
                    found.append(Holder(int(proc.name), raw.decode(errors="replace")[:80]))
                    break
            except OSError:
                continue
    return found


@contextlib.contextmanager
def exclusive_port(url: str, *, shared: bool = False) -> Iterator[None]:
    """Hold the port's lock for the block; :class:`Refused` if it is busy."""
    device = local_device(url)
    if device is None:
        yield
        return
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise DevError(f"{device}: no such port (is the adapter plugged in?)") from None
    except PermissionError:
        raise DevError(f"{device}: permission denied (are you in the dialout group?)") from None
    except OSError as exc:
        raise DevError(f"{device}: cannot open: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise Refused(f"{device} is busy: another program holds its lock") from None
        holders = [] if shared else other_holders(device)
        if holders:
            who = ", ".join(f"pid {h.pid} ({h.command[:40]})" for h in holders[:3])
            if len(holders) > 3:
                who += f" and {len(holders) - 3} more"
            raise Refused(
                f"{device} is busy: open by {who}; stop it first (or --shared if that is "
                f"the emulator serving the port)"
            )
        yield
    finally:
        os.close(fd)
