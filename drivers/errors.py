"""The drivers' exception types; every message names the device (port, servo ID, joint).

All subclass :class:`controller.backend.BackendError`, so the command line reports them as one line and
the controller can tell "this backend cannot be used" from a bug.
"""

from __future__ import annotations

from controller.backend import BackendError


class DriverError(BackendError):
    """A device could not be used; ``device`` names it (e.g. "servo id 3 (lf_knee) on /dev/ttyUSB0")."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device
        self.detail = message


class HardwareConfigError(DriverError):
    """The ``[hardware]`` table is malformed; ``device`` is "file: key"."""


class PortError(DriverError):
    """A serial port or CAN channel cannot be opened, read or written."""


class CommunicationError(DriverError):
    """A request got no valid answer (after the retry budget)."""


class NoReplyError(CommunicationError):
    """A device stayed silent for the whole timeout."""


class CorruptReplyError(CommunicationError):
    """A reply arrived with a bad CRC, a wrong length or from the wrong device."""


class StatusError(DriverError):
    """A Dynamixel answered with an error in its status byte (bits 0..6)."""

    def __init__(self, device: str, code: int, message: str) -> None:
        super().__init__(device, message)
        self.code = code


class HardwareAlertError(DriverError):
    """A Dynamixel reports a hardware error (alert bit 7); ``hw_error`` is its Hardware Error Status."""

    def __init__(self, device: str, hw_error: int | None, message: str) -> None:
        super().__init__(device, message)
        self.hw_error = hw_error


class ModelMismatchError(DriverError):
    """A device answered with another model number than the setup expects."""


class CommandRejectedError(DriverError):
    """A command was refused before anything was sent (NaN, wrong shape, out of range)."""


class ImuError(DriverError):
    """The BNO055 answered with an error status, or its chip ID is wrong."""

    def __init__(self, device: str, status: int | None, message: str) -> None:
        super().__init__(device, message)
        self.status = status
