"""The rmp_can error tree, named for what the caller can do about each error.

::

    RMPError
     +-- CodecError (also ValueError)      the bytes or values are wrong: fix the input
     |    +-- FrameLengthError              payload is not the 8 bytes every RMP frame has
     |    +-- UnknownMessageError           an arbitration ID the protocol does not define
     |    +-- CommandRangeError             a command value outside the protocol's range
     +-- TransportError                     the bus/serial link failed: reconnect or check wiring
     +-- ConfigurationError (also ValueError)  bad bus or driver options: fix the options
"""

from __future__ import annotations


class RMPError(Exception):
    """Base of every error raised by rmp_can."""


class CodecError(RMPError, ValueError):
    """A frame or value cannot be encoded or decoded."""


class FrameLengthError(CodecError):
    """The payload length is not what the message requires (8 bytes on the RMP)."""


class UnknownMessageError(CodecError):
    """The arbitration ID is not one the protocol defines; never guessed."""

    def __init__(self, can_id: int, message: str | None = None) -> None:
        self.can_id = can_id
        super().__init__(message or f"unknown RMP message id 0x{can_id:03X}")


class CommandRangeError(CodecError):
    """A command field is outside the range the RMP accepts."""


class TransportError(RMPError):
    """The underlying bus or serial port failed; the cause is kept in ``__cause__``."""


class ConfigurationError(RMPError, ValueError):
    """Invalid bus or driver configuration."""
