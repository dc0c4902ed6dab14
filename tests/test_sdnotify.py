"""sd_notify against a real datagram socket, as systemd's would be."""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipebotd.sdnotify import SdNotifier, watchdog_interval_s


@pytest.fixture
def systemd_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    d = tmp_path if len(str(tmp_path)) < 90 else Path(tempfile.mkdtemp(prefix="sd", dir="/tmp"))
    path = d / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2)
    yield sock, str(path)
    sock.close()
    if d != tmp_path:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def abstract_socket() -> Iterator[tuple[socket.socket, str]]:
    name = f"pipebotd-test-{os.getpid()}-{id(object())}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2)
    yield sock, "@" + name
    sock.close()


def test_ready_status_watchdog_stopping(systemd_socket: tuple[socket.socket, str]) -> None:
    sock, path = systemd_socket
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("devices connected")
    assert sock.recv(4096) == b"READY=1\nSTATUS=devices connected"
    assert n.status("RUNNING phase 4/13 roll to ip1\non array-1")
    assert sock.recv(4096) == b"STATUS=RUNNING phase 4/13 roll to ip1 on array-1"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    assert n.sent == 4
    n.close()


def test_abstract_namespace(abstract_socket: tuple[socket.socket, str]) -> None:
    sock, address = abstract_socket
    n = SdNotifier(address)
    assert n.ready()
    assert sock.recv(4096) == b"READY=1"
    n.close()


def test_no_op_without_systemd() -> None:
    n = SdNotifier.from_env({})
    assert not n.enabled
    assert n.ready("x") is False and n.watchdog() is False
    assert n.sent == 0 and n.failed == 0


def test_a_vanished_socket_is_counted_not_raised(tmp_path: Path) -> None:
    n = SdNotifier(str(tmp_path / "gone"))
    assert n.ready() is False
    assert n.watchdog() is False
    assert n.failed == 2
    n.close()


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "20000000"}, 20.0),
        ({"WATCHDOG_USEC": "20000000", "WATCHDOG_PID": str(os.getpid())}, 20.0),
        ({"WATCHDOG_USEC": "20000000", "WATCHDOG_PID": "1"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(env: dict[str, str], expected: float | None) -> None:
    assert watchdog_interval_s(env) == expected


async def test_watchdog_pings_at_half_the_interval(
    systemd_socket: tuple[socket.socket, str],
) -> None:
    sock, path = systemd_socket
    sock.setblocking(False)
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})  # 0.2 s
    loop = asyncio.get_running_loop()
    times: list[float] = []
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(n.run_watchdog())
        while len(times) < 4:
            data = await asyncio.wait_for(loop.sock_recv(sock, 4096), 2)
            assert data == b"WATCHDOG=1"
            times.append(loop.time())
        task.cancel()
    mean_gap = (times[-1] - times[0]) / (len(times) - 1)
    assert 0.05 < mean_gap < 0.19, times  # ~0.1 s: half the 0.2 s deadline
    n.close()


async def test_unhealthy_daemon_withholds_the_ping(
    systemd_socket: tuple[socket.socket, str],
) -> None:
    sock, path = systemd_socket
    sock.setblocking(False)
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})
    healthy = [True, False, False, True]
    calls = 0

    def check() -> bool:
        nonlocal calls
        calls += 1
        return healthy[min(calls - 1, len(healthy) - 1)]

    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(n.run_watchdog(check))
        loop = asyncio.get_running_loop()
        await asyncio.wait_for(loop.sock_recv(sock, 4096), 2)
        await asyncio.wait_for(loop.sock_recv(sock, 4096), 2)
        task.cancel()
    assert calls >= 4  # two pings withheld between the two received
    n.close()


async def test_watchdog_returns_at_once_without_systemd() -> None:
    async with asyncio.timeout(1):
        await SdNotifier.from_env({}).run_watchdog()
        await SdNotifier.from_env({"NOTIFY_SOCKET": "/x"}).run_watchdog()  # no WATCHDOG_USEC
