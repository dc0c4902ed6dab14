"""The root of every driver error; each device subclasses it.

Codec errors (bad frames) and link errors (timeouts, disconnects) are kept apart
so callers can tell "the bytes were wrong" from "no bytes came".
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of all driver errors."""


class CodecError(DriverError, ValueError):
    """A frame could not be encoded or decoded. Carries the offending bytes."""

    def __init__(self, message: str, frame: bytes | None = None) -> None:
        super().__init__(message if frame is None else f"{message} (frame {frame.hex()})")
        self.frame = frame


class LinkError(DriverError):
    """The link to a device failed: not connected, disconnected or silent."""


class DeviceTimeout(LinkError, TimeoutError):
    """A device did not answer a request in time."""


class NotConnected(LinkError):
    """A request was made while the port was closed or being reopened."""
