"""The errors of the CAN driver: one small hierarchy, each message one line.

::

    CanDriverError
    ├── ProtocolDefinitionError   the DBC and the code that binds it disagree (a build error)
    ├── EncodeError               a value that cannot be put on the wire (NaN, wrong shape, bad seq)
    ├── FrameError                a received frame that is not a valid protocol frame
    │   ├── UnknownFrameError     arbitration id not in the DBC
    │   ├── FrameTypeError        extended id, remote, error or CAN FD frame
    │   ├── FrameLengthError      DLC differs from the DBC
    │   └── SignalRangeError      a decoded value outside its DBC range or VAL_ table
    └── BusError                  the bus cannot be opened or used (names interface and channel)
"""

from __future__ import annotations


class CanDriverError(Exception):
    """Base of every error raised by :mod:`drivers.can`."""


class ProtocolDefinitionError(CanDriverError):
    """The DBC file and the code that binds it to the model's vectors disagree."""


class EncodeError(CanDriverError, ValueError):
    """A value that cannot be encoded: not finite, wrong shape, or a counter out of 0..255."""


class FrameError(CanDriverError):
    """A received frame that is not a valid frame of the protocol.

    Parameters
    ----------
    frame
        Name of the DBC frame, or the arbitration id in hex when the id is unknown.
    problem
        What is wrong with it, one line.
    """

    def __init__(self, frame: str, problem: str) -> None:
        super().__init__(f"CAN frame {frame}: {problem}")
        self.frame = frame
        self.problem = problem


class UnknownFrameError(FrameError):
    """The arbitration id is not defined in the DBC."""


class FrameTypeError(FrameError):
    """An extended-id, remote, error or CAN FD frame; the protocol uses classic 11-bit frames."""


class FrameLengthError(FrameError):
    """The DLC (or the payload length) differs from the DBC's."""


class SignalRangeError(FrameError):
    """A decoded signal outside the range (or the VAL_ table) that the DBC gives it."""


class BusError(CanDriverError):
    """The CAN bus cannot be opened or used.

    Parameters
    ----------
    interface, channel
        The python-can interface and channel, as configured.
    reason
        Why, one line; for open failures it says how to fix the environment where it can.
    retryable
        True when waiting may help (device absent, kernel module not loaded, network namespace
        not up yet); False for configuration mistakes (unknown interface, missing library).
    """

    def __init__(self, interface: str, channel: str, reason: str, *, retryable: bool) -> None:
        super().__init__(f"CAN bus {interface}:{channel}: {reason}")
        self.interface = interface
        self.channel = channel
        self.reason = reason
        self.retryable = retryable

    @property
    def bus(self) -> str:
        """The bus as ``interface:channel``."""
        return f"{self.interface}:{self.channel}"
