"""A thin asyncio serial transport that reopens its port when it disappears.

Ports are pyserial URLs: a device path (``/dev/serial/by-id/…``, a pty), or
``socket://host:port`` / ``rfc2217://host:port`` for a device relayed over the
network. The transport knows nothing of framing: it hands every chunk of bytes to
``on_data`` and reports connection changes to ``on_state``. Clients own the codec
and fail their pending requests when ``on_state(False)`` arrives.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
from collections.abc import Callable
from typing import Any

import serial
import serial_asyncio

from drivers.common.errors import NotConnected
from drivers.common.sink import DeviceEvent, Publish, discard


class _Protocol(asyncio.Protocol):
    def __init__(self, link: SerialLink) -> None:
        self._link = link
        self.lost: asyncio.Future[Exception | None] = asyncio.get_running_loop().create_future()

    def data_received(self, data: bytes) -> None:
        self._link._on_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(exc)


class SerialLink:
    """One serial port, kept open by :meth:`run` for the life of the daemon."""

    def __init__(
        self,
        name: str,
        url: str,
        baud: int,
        on_data: Callable[[bytes], None],
        on_state: Callable[[bool], None] | None = None,
        publish: Publish = discard,
        reconnect_interval_s: float = 0.5,
        open_timeout_s: float = 2.0,
    ) -> None:
        self.name = name
        self.url = url
        self.baud = baud
        self._on_data = on_data
        self._on_state = on_state or (lambda up: None)
        self._publish = publish
        self.reconnect_interval_s = reconnect_interval_s
        self.open_timeout_s = open_timeout_s
        self._transport: asyncio.Transport | None = None
        self._protocol: _Protocol | None = None
        self._fd: int | None = None
        """The port's non-blocking file descriptor, for :meth:`write`'s direct path."""
        self._connected = asyncio.Event()
        self.reconnects = 0
        self.bytes_out = 0
        self.bytes_in = 0

    @property
    def connected(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    async def open(self) -> None:
        """Open the port once; raise :class:`NotConnected` with the reason if it cannot be."""
        loop = asyncio.get_running_loop()

        def factory() -> _Protocol:
            return _Protocol(self)

        try:
            async with asyncio.timeout(self.open_timeout_s):
                transport, protocol = await serial_asyncio.create_serial_connection(
                    loop, factory, self.url, baudrate=self.baud
                )
        except (OSError, serial.SerialException, TimeoutError, ValueError) as exc:
            raise NotConnected(f"{self.name}: cannot open {self.url}: {exc}") from exc
        self._transport = transport
        self._protocol = protocol
        self._fd = _nonblocking_fd(transport)
        if self._fd is not None:
            self._read_directly(loop, transport, protocol, self._fd)
        self._connected.set()
        self._on_state(True)

    def write(self, data: bytes) -> None:
        """Send ``data`` now if the port takes it, else queue the rest on the transport.

        serial_asyncio always defers a write to the loop's next turn (a writer added to
        and removed from epoll and one more loop iteration per frame, a good part of the
        daemon's CPU at a few hundred frames a second). With nothing queued, a local
        port's bytes go straight to its non-blocking descriptor here; what it does not
        take (a full output buffer, or an error, which the transport's own write then
        reports as a lost port) goes to the transport as before, so the order on the
        wire and the error handling are unchanged.
        """
        transport = self._transport
        if not self.connected or transport is None:
            raise NotConnected(f"{self.name}: port {self.url} is not open")
        sent = 0
        if self._fd is not None and transport.get_write_buffer_size() == 0:
            with contextlib.suppress(OSError):
                sent = os.write(self._fd, data)
        if sent < len(data):
            transport.write(data[sent:] if sent else data)
        self.bytes_out += len(data)

    def _read_directly(
        self,
        loop: asyncio.AbstractEventLoop,
        transport: asyncio.Transport,
        protocol: _Protocol,
        fd: int,
    ) -> None:
        """Serve the port's reads with one ``os.read`` each, in serial_asyncio's place.

        pyserial's ``read`` (serial_asyncio's reader) runs a ``select`` before every
        ``read`` and a Python loop around them: at the arm's several hundred frames a
        second that was a measurable share of the event loop's CPU. Errors end the
        transport exactly as serial_asyncio's own reader does (``_close`` with a
        ``SerialException``), so ``connection_lost`` and the reconnect are unchanged;
        closing the transport removes this reader like its own.

        ``loop`` is the transport's loop; ``fd`` its port's non-blocking descriptor.
        """
        t: Any = transport
        lost: Any = getattr(t, "_close", None)

        def fail(message: str) -> None:
            if lost is not None:
                lost(exc=serial.SerialException(message))
            else:
                transport.abort()

        def read_ready() -> None:
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                fail(f"read failed: {exc}")
                return
            if not data:
                fail("device reports readiness to read but returned no data")
                return
            self.bytes_in += len(data)
            protocol.data_received(data)

        # serial_asyncio registers ``self._read_ready`` one loop turn after it is created
        # (and again on resume_reading): the instance attribute is what it registers.
        t._read_ready = read_ready
        if getattr(t, "_has_reader", False):
            loop.add_reader(fd, read_ready)

    async def wait_connected(self, timeout_s: float) -> None:
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()

    async def run(self) -> None:
        """Keep the port open: wait for loss, report it, reopen with a fixed interval.

        Meant to be one long-lived task in the daemon's TaskGroup; cancelling it closes the port.
        """
        try:
            while True:
                if not self.connected:
                    try:
                        await self.open()
                    except NotConnected as exc:
                        self._publish(
                            f"{self.name}/event",
                            DeviceEvent(self.name, "open_failed", str(exc), "warning"),
                        )
                        await asyncio.sleep(self.reconnect_interval_s)
                        continue
                    if self.reconnects:
                        self._publish(
                            f"{self.name}/event",
                            DeviceEvent(self.name, "reconnected", self.url, "info"),
                        )
                assert self._protocol is not None
                reason = await self._protocol.lost
                self._drop()
                self.reconnects += 1
                self._publish(
                    f"{self.name}/event",
                    DeviceEvent(self.name, "disconnected", f"{self.url}: {reason}", "error"),
                )
                await asyncio.sleep(self.reconnect_interval_s)
        finally:
            await self.close()

    def _drop(self) -> None:
        transport = self._transport
        if transport is not None and not transport.is_closing():
            # serial_asyncio's transport forgets its port once closed: abort only a live one.
            with contextlib.suppress(AttributeError, OSError):
                transport.abort()
        self._transport = None
        self._protocol = None
        self._fd = None
        self._connected.clear()
        self._on_state(False)

    async def close(self) -> None:
        if self._transport is not None:
            with contextlib.suppress(AttributeError, OSError):
                self._transport.close()
            await asyncio.sleep(0)
            self._drop()


def _nonblocking_fd(transport: asyncio.BaseTransport) -> int | None:
    """The descriptor of a local (posix) port opened non-blocking, else ``None``.

    Network URLs (``socket://``, ``rfc2217://``) and ports opened blocking keep every write
    on serial_asyncio's deferred path.
    """
    port = transport.get_extra_info("serial")
    if not isinstance(port, serial.Serial):  # serial.Serial is the posix class here
        return None
    fd = getattr(port, "fd", None)
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
    except OSError:
        return None
    return fd if flags & os.O_NONBLOCK else None
