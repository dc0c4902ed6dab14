"""SerialLink's write path on a real pty: direct when the port takes the bytes, queued when not."""

from __future__ import annotations

import asyncio
import os
import tty
from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest

from drivers.common.errors import NotConnected
from drivers.common.transport import SerialLink

pytestmark = pytest.mark.hil  # a real pty


@dataclass
class Pty:
    master: int
    link: SerialLink
    task: asyncio.Task[None]


@pytest.fixture
async def pty() -> AsyncIterator[Pty]:
    master, slave = os.openpty()
    tty.setraw(master)
    name = os.ttyname(slave)
    link = SerialLink("test", name, 115200, on_data=lambda data: None)
    task = asyncio.create_task(link.run(), name="serial-link")
    await link.wait_connected(2.0)
    try:
        yield Pty(master, link, task)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        os.close(slave)
        os.close(master)


def read_master(fd: int, n: int, timeout_s: float = 5.0) -> bytes:
    import select

    out = bytearray()
    while len(out) < n:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        assert ready, f"only {len(out)} of {n} bytes arrived"
        out += os.read(fd, n - len(out))
    return bytes(out)


async def test_a_pty_write_reaches_the_wire_before_the_loop_turns(pty: Pty) -> None:
    assert pty.link._fd is not None  # a local port: the direct path is in use
    pty.link.write(b"\xff\xff\x07\xfd\x07")
    # No await between the write and the read: the bytes left in write() itself.
    assert read_master(pty.master, 5) == b"\xff\xff\x07\xfd\x07"
    assert pty.link.bytes_out == 5


async def test_what_a_full_port_does_not_take_is_queued_in_order(pty: Pty) -> None:
    # Nobody reads the master: the pty's buffer fills, the rest must queue on the
    # transport (never spin in write()), and every byte arrives in order once read.
    frames = [bytes([i % 251]) * 997 for i in range(400)]  # ~400 kB, far beyond a pty buffer
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    for f in frames:
        pty.link.write(f)
    assert loop.time() - t0 < 1.0
    transport = pty.link._transport
    assert transport is not None and transport.get_write_buffer_size() > 0
    want = b"".join(frames)
    got = bytearray()
    while len(got) < len(want):
        got += await loop.run_in_executor(None, os.read, pty.master, 65536)
    assert bytes(got) == want
    assert pty.link.bytes_out == len(want)


async def test_a_closed_link_refuses_writes(pty: Pty) -> None:
    pty.task.cancel()
    await asyncio.gather(pty.task, return_exceptions=True)
    with pytest.raises(NotConnected):
        pty.link.write(b"x")
