"""Serve a byte emulator on a real pseudo-terminal, under a stable symlink.

The driver opens ``<dir>/<name>``, a symlink to the pty's slave side, exactly
as on the robot it opens ``/dev/serial/by-id/…``. :meth:`PtyPort.unplug` closes
the pty (the driver's reads fail as when a USB adapter is pulled) and removes
the link; :meth:`PtyPort.replug` makes a fresh pty and points the link at it.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import tty
from pathlib import Path

from drivers.common.emulator import ByteEmulator

_BAUDS = {
    9600: termios.B9600,
    19200: termios.B19200,
    38400: termios.B38400,
    57600: termios.B57600,
    115200: termios.B115200,
    230400: termios.B230400,
    460800: termios.B460800,
    500000: termios.B500000,
    921600: termios.B921600,
    1000000: termios.B1000000,
}

_SPEEDS = {code: baud for baud, code in _BAUDS.items()}


class PtyPort:
    def __init__(self, name: str, emulator: ByteEmulator, directory: Path, baud: int) -> None:
        self.name = name
        self.emulator = emulator
        self.link = directory / name
        self.baud = baud
        self._master: int | None = None
        self._slave: int | None = None
        self.plugged = False

    @property
    def path(self) -> str:
        return str(self.link)

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        speed = _BAUDS.get(self.baud, termios.B115200)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.link.with_name(self.link.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link)
        asyncio.get_running_loop().add_reader(master, self._readable)
        self.emulator.attach(self._write)
        self.plugged = True

    def _readable(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if data:
            self.emulator.line_baud = self._host_baud(self._master)
            self.emulator.bytes_in += len(data)
            self.emulator.feed(data)

    @staticmethod
    def _host_baud(master: int) -> int | None:
        """The speed the host set on the slave (Linux: the master's termios are the slave's)."""
        try:
            speed = termios.tcgetattr(master)[5]
        except termios.error:
            return None
        return _SPEEDS.get(speed)

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except BlockingIOError:
            # The driver is not reading: a real UART would overrun, so drop.
            pass
        except OSError:
            pass

    def unplug(self) -> None:
        """Pull the cable: close the pty and remove the device link."""
        self.emulator.attach(None)
        if self._master is not None:
            asyncio.get_running_loop().remove_reader(self._master)
            os.close(self._master)
        if self._slave is not None:
            os.close(self._slave)
        self._master = self._slave = None
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        self.plugged = False

    def replug(self) -> None:
        if not self.plugged:
            self.open()

    def close(self) -> None:
        if self.plugged:
            self.unplug()
