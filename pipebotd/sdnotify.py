"""sd_notify without dependencies: READY=1, STATUS=…, WATCHDOG=1 to systemd.

systemd (``Type=notify``) puts the path of a datagram socket in ``NOTIFY_SOCKET``;
a leading ``@`` means the Linux abstract namespace. With ``WatchdogSec=`` it also
sets ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``); the service must send
``WATCHDOG=1`` more often than that. :meth:`SdNotifier.run_watchdog` pings at
half the interval *from the event loop*, so a stuck loop trips the watchdog and
systemd restarts the daemon (``Restart=on-failure``).

Not under systemd (no ``NOTIFY_SOCKET``) every call is a no-op. A failed send
is counted and logged once, never raised: telling systemd is never worth
crashing the robot for.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable, Mapping

import structlog

log = structlog.get_logger(__name__)


def _address(raw: str) -> str | bytes:
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()  # abstract namespace
    return raw


def watchdog_interval_s(
    environ: Mapping[str, str] | None = None, pid: int | None = None
) -> float | None:
    """systemd's watchdog interval for this process (seconds), or None if there is none."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    wd_pid = env.get("WATCHDOG_PID")
    if wd_pid and wd_pid.strip() != str(os.getpid() if pid is None else pid):
        return None  # the watchdog is meant for another process (e.g. our parent)
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


class SdNotifier:
    def __init__(self, address: str | None = None, watchdog_s: float | None = None) -> None:
        self.address = address or None
        self.watchdog_s = watchdog_s
        self.sent = 0
        self.failed = 0
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> SdNotifier:
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET"), watchdog_interval_s(env))

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=value`` lines in one datagram; False if not sent (or not under systemd)."""
        if self.address is None:
            return False
        payload = "\n".join(assignments).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, _address(self.address))
        except OSError as exc:
            self.failed += 1
            if self.failed == 1:
                log.warning("sd_notify failed", address=self.address, error=str(exc))
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={_one_line(status)}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={_one_line(status)}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    async def run_watchdog(self, healthy: Callable[[], bool] | None = None) -> None:
        """Ping WATCHDOG=1 at half of WATCHDOG_USEC until cancelled; returns at once without one.

        ``healthy`` is asked before every ping: a daemon whose loop runs but whose
        mission is wedged can withhold the ping and let systemd restart it.
        """
        if not self.enabled or self.watchdog_s is None:
            return
        period = self.watchdog_s / 2
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while True:
            if healthy is None or healthy():
                self.watchdog()
            next_at += period
            delay = next_at - loop.time()
            if delay < 0:  # the loop was stuck: don't burst to catch up
                next_at = loop.time()
                delay = 0
            await asyncio.sleep(delay)


def _one_line(text: str) -> str:
    return " ".join(text.split())
