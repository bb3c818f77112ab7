"""The one exception hierarchy of the Super Scout stack.

Owns: every error type a caller of ``firmware_proto`` or ``drivers`` may see, rooted at
``ScoutError``. Must never: carry behaviour beyond describing what went wrong.

    ScoutError
    ├── EncodeError      a value cannot be put on the wire (never wrapped or truncated)
    ├── FrameError       bytes that are not a valid frame
    │   ├── BadStartError, BadLengthError, ChecksumError, BadEndError, TruncatedFrameError
    ├── DecodeError      a valid frame whose payload does not fit its message type
    ├── LinkError        the transport failed or is gone (missing device, unplugged)
    │   └── PortBusyError  another program holds the port
    ├── ReplyTimeoutError no (complete) reply within the command's deadline
    └── RejectedError    the controller answered, but not with what was asked
        ├── NakError       it sent a NAK
        └── WrongReplyError a reply of another type
"""

from __future__ import annotations


class ScoutError(Exception):
    """Root of every error raised by the Scout protocol, driver and emulator."""


class EncodeError(ScoutError, ValueError):
    """A value does not fit its wire encoding (e.g. 40000 in a signed 16-bit field)."""


class FrameError(ScoutError):
    """Bytes that failed frame validation. ``raw`` holds the offending bytes if known.

    The bytes ride in ``args`` beside the message rather than in an attribute: the frame finder
    makes tens of thousands of these a second on a noisy stream, and an exception without an
    instance dictionary is about half the cost to build. ``str()`` stays the message alone.
    """

    def __init__(self, message: str, raw: bytes = b"") -> None:
        super().__init__(message, bytes(raw))

    @property
    def raw(self) -> bytes:
        args = self.args
        return args[1] if len(args) > 1 else b""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class BadStartError(FrameError):
    """A frame did not begin with the start byte 0x01."""


class BadLengthError(FrameError):
    """The LENGTH field is below the minimum or above the configured maximum."""


class ChecksumError(FrameError):
    """The 8-bit sum of the frame did not match its checksum byte."""


class BadEndError(FrameError):
    """The byte after the checksum was not the end byte 0x5C."""


class TruncatedFrameError(FrameError):
    """A candidate frame was still incomplete when the stream paused (``FrameFinder.flush``)."""


class DecodeError(ScoutError, ValueError):
    """A frame passed framing checks but its payload does not fit its message type."""


class LinkError(ScoutError, OSError):
    """The transport failed: device missing, unplugged, or closed under us."""


class PortBusyError(LinkError):
    """Another program holds the serial port (its exclusive lock); never share it."""


class ReplyTimeoutError(ScoutError, TimeoutError):
    """No complete reply arrived within the command's deadline."""


class RejectedError(ScoutError):
    """The controller answered, but not with the reply the command needs."""


class NakError(RejectedError):
    """The controller answered with a NAK (type 8)."""


class WrongReplyError(RejectedError):
    """The reply's type did not match the command's type."""
