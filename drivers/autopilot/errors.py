"""The autopilot link's errors, one root (:class:`AutopilotError`) under the drivers' own.

Re-exported by :mod:`drivers.autopilot.client`, where the link raises them.
"""

from __future__ import annotations

from drivers.common.errors import DeviceTimeout, DriverError, NotConnected


class AutopilotError(DriverError):
    """Root of the autopilot link's errors."""


class CommandRejected(AutopilotError):
    """PX4 (or MAVSDK) refused a command; ``result`` is the result enum's name."""

    def __init__(self, command: str, result: str, detail: str = "") -> None:
        super().__init__(f"{command}: {result}" + (f" ({detail})" if detail else ""))
        self.command = command
        self.result = result


class CommandTimeout(AutopilotError, DeviceTimeout):
    """No answer, or the expected mode / landed state did not come in time."""


class AutopilotNotConnected(AutopilotError, NotConnected):
    """No autopilot, or its heartbeat is lost."""


class GeofenceMismatch(AutopilotError):
    """The geofence read back from PX4 is not the one uploaded."""


class PilotInControl(AutopilotError):
    """The safety pilot took over; pipebotd does not command until released."""
