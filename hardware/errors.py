"""navctl's one exception tree.

::

    NavctlError
    ├── ConfigError(ValueError)         a bad flag, config key or value       -> exit 2
    ├── InputFileError(ValueError)      a file that is not what it should be  -> exit 2
    └── HardwareError(OSError)          anything a device did or did not do   -> exit 1
        ├── PortError                   a port that does not exist or is busy -> exit 2 at start
        ├── DeviceTimeoutError          no (complete) reply within the timeout
        ├── DeviceReplyError            a reply that is a refusal or has the wrong shape
        │   └── WrongDeviceError        the port answers another instrument's protocol
        ├── DeviceFaultError            the device reports a fault or an open interlock
        └── CameraError                 the camera failed
            ├── CameraTimeoutError      no new frame within the camera timeout
            └── EndOfStreamError             a recording played as a camera has no more frames

``strategies`` and ``imaging`` import no other package of ours, so they raise the builtin
``ValueError``/``TypeError`` with a message naming the value; the CLI translates at its boundary.
pyserial and OpenCV errors are wrapped with ``raise HardwareError(...) from exc`` where they occur.
"""

from __future__ import annotations


class NavctlError(Exception):
    """Root of every error navctl raises on purpose."""


class ConfigError(NavctlError, ValueError):
    """A configuration or command-line value is not allowed; the message names it and the fix."""


class InputFileError(NavctlError, ValueError):
    """An input file is missing, unreadable or not of the expected kind."""


class HardwareError(NavctlError, OSError):
    """A device did not do what it was told, or could not be reached."""


class PortError(HardwareError):
    """A serial port does not exist, cannot be opened, or is held by another process."""


class DeviceTimeoutError(HardwareError):
    """A device gave no complete reply within its timeout; ``received``: the bytes that did
    arrive (a reply framed with another device's terminator, say)."""

    def __init__(self, message: str, received: bytes = b"") -> None:
        super().__init__(message)
        self.received = received


class DeviceReplyError(HardwareError):
    """A device refused a command or answered with something of the wrong shape."""


class WrongDeviceError(DeviceReplyError):
    """The port answers in another instrument's protocol (a laser port that answers like the
    AOD driver: the ports are probably swapped)."""


class DeviceFaultError(HardwareError):
    """A device reports a fault code or an open interlock."""


class CameraError(HardwareError):
    """The camera could not be opened or stopped delivering frames."""


class CameraTimeoutError(CameraError):
    """No new frame arrived within the camera timeout."""


class EndOfStreamError(CameraError):
    """A recording played back as a camera has run out of frames."""
