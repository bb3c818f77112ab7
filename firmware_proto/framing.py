"""Frames of the Scout wire protocol and an incremental frame finder (§2).

Owns: building a frame from a type and payload, validating one, and finding frames in a byte
stream fed in arbitrary chunks. Must never: open a port, sleep, read a clock, start a thread
or log. Errors are returned as values from the finder (so a stream keeps flowing) and raised
by the one-shot helpers.

Frame layout: START 0x01, LENGTH u16 LE (= TYPE + PAYLOAD + CHECKSUM), TYPE, PAYLOAD,
CHECKSUM (8-bit sum of every byte before it, START included), END 0x5C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple
from zlib import adler32

from firmware_proto.errors import (
    BadEndError,
    BadLengthError,
    BadStartError,
    ChecksumError,
    EncodeError,
    FrameError,
    TruncatedFrameError,
)

START = 0x01
END = 0x5C
#: LENGTH counts TYPE and CHECKSUM at least.
MIN_LENGTH = 2
#: The largest LENGTH the field can carry.
MAX_WIRE_LENGTH = 0xFFFF
#: Default bound for the finder: the Nomadic client's reply buffer is 4096 bytes, and every
#: frame a Scout sends or a Scout client needs is far smaller.
DEFAULT_MAX_LENGTH = 4092
_START_BYTES = bytes((START,))
#: The longest LENGTH whose frame (LENGTH + 4 bytes of at most 0xFF) sums below Adler-32's
#: modulus 65521, so that Adler-32 carries the exact byte sum.
_ADLER_EXACT_LENGTH = 65520 // 0xFF - 4


class Frame(NamedTuple):
    """A frame that passed every framing check. ``raw`` is the whole frame as received.

    A named tuple rather than a frozen dataclass: the finder makes hundreds of thousands of
    these a second in the benchmark and a tuple is several times cheaper to build.
    """

    type: int
    payload: bytes
    raw: bytes = b""


def checksum(data: bytes) -> int:
    """8-bit sum of ``data`` (the bytes before the checksum, START included)."""
    return sum(data) & 0xFF


def encode_frame(frame_type: int, payload: bytes = b"") -> bytes:
    """Build the full frame bytes. Raises ``EncodeError`` for a bad type or oversized payload."""
    if not 0 <= frame_type <= 0xFF:
        raise EncodeError(f"frame type {frame_type} does not fit a byte")
    length = len(payload) + 2
    if length > MAX_WIRE_LENGTH:
        raise EncodeError(f"payload of {len(payload)} bytes does not fit the 16-bit LENGTH field")
    head = bytes((START, length & 0xFF, length >> 8, frame_type)) + bytes(payload)
    return head + bytes((checksum(head), END))


def decode_frame(data: bytes, max_length: int = MAX_WIRE_LENGTH) -> Frame:
    """Validate exactly one whole frame. Raises a ``FrameError`` subclass saying what failed."""
    data = bytes(data)
    if len(data) < 4 + MIN_LENGTH or data[0] != START:
        if data[:1] != _START_BYTES:
            raise BadStartError(f"frame starts with {data[:1].hex() or 'nothing'}, not 01", data)
        raise BadLengthError(f"frame of {len(data)} bytes is shorter than the minimum", data)
    length = data[1] | (data[2] << 8)
    if not MIN_LENGTH <= length <= max_length:
        raise BadLengthError(f"LENGTH {length} outside {MIN_LENGTH}..{max_length}", data)
    if len(data) != length + 4:
        raise BadLengthError(f"LENGTH {length} says {length + 4} bytes, got {len(data)}", data)
    if checksum(data[:-2]) != data[-2]:
        raise ChecksumError(f"checksum {data[-2]:02x} != {checksum(data[:-2]):02x}", data)
    if data[-1] != END:
        raise BadEndError(f"end byte {data[-1]:02x}, not 5c", data)
    return Frame(data[3], data[4:-2], data)


@dataclass
class FinderCounters:
    frames: int = 0
    bad_checksums: int = 0
    bad_end_bytes: int = 0
    bad_lengths: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0


class FrameFinder:
    """Find frames in a byte stream fed in arbitrary chunks.

    ``feed(chunk)`` returns, in stream order, every ``Frame`` completed by the chunk and a
    ``FrameError`` for each failed candidate. After a failed candidate the finder rescans from
    the byte after its start byte, never skipping the whole claimed length, so an intact frame
    hidden behind a false start is still found. The internal buffer never holds more than one
    maximal frame (``max_length + 4`` bytes).
    """

    def __init__(self, max_length: int = DEFAULT_MAX_LENGTH) -> None:
        if not MIN_LENGTH <= max_length <= MAX_WIRE_LENGTH:
            raise ValueError(f"max_length must be within {MIN_LENGTH}..{MAX_WIRE_LENGTH}")
        self.max_length = max_length
        self.max_frame_size = max_length + 4
        self.counters = FinderCounters()
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a candidate frame."""
        return len(self._buf)

    def reset(self) -> int:
        """Forget any partial candidate (e.g. after a reply timeout); returns bytes dropped."""
        dropped = len(self._buf)
        self._buf.clear()
        return dropped

    def flush(self) -> list[Frame | FrameError]:
        """The stream has paused (e.g. a reply deadline passed): give up on the pending
        candidate, rescan what followed its start byte, and return what that finds.

        A false start whose claimed length reaches past the bytes received would otherwise hold
        back the intact frames behind it until more bytes arrive. Afterwards nothing is pending.
        """
        out: list[Frame | FrameError] = []
        while self._buf:
            length = self._buf[1] | (self._buf[2] << 8) if len(self._buf) >= 3 else None
            out.append(
                TruncatedFrameError(
                    f"incomplete frame: LENGTH {length} needs {length + 4 if length is not None else '?'} bytes, "
                    f"only {len(self._buf)} arrived",
                    bytes(self._buf),
                )
            )
            self.counters.resyncs += 1
            del self._buf[:1]
            self._scan(out)
        return out

    def feed(self, chunk: bytes) -> list[Frame | FrameError]:
        out: list[Frame | FrameError] = []
        # One bytes object per feed (the held tail and the chunk joined once), scanned whole:
        # what is left after a scan is an incomplete candidate, shorter than one maximal frame.
        buf = self._buf
        data = bytes(chunk) if not buf else bytes(buf) + bytes(chunk)
        i = self._scan_bytes(data, out)
        self._buf = bytearray(data[i:]) if i < len(data) else bytearray()
        return out

    def _scan(self, out: list[Frame | FrameError]) -> None:
        i = self._scan_bytes(bytes(self._buf), out)
        if i:
            del self._buf[:i]

    def _scan_bytes(self, data: bytes, out: list[Frame | FrameError]) -> int:
        """Append what ``data`` holds to ``out``; return where the unfinished tail begins."""
        # This loop is the finder's whole cost (see bench/frame_finder.py), hence: local names
        # for everything it touches; the frame count taken from the list's growth at the end;
        # errors built without their Python __init__ (``raw`` rides in ``args``, see
        # FrameError); the end of the data found by the IndexError of reading past it, not by
        # a bounds test per candidate; and the checksum through zlib's Adler-32, whose low
        # half is 1 + the plain byte sum while that sum stays below 65521 (frames up to
        # ``_ADLER_EXACT_LENGTH``), at half the cost of ``sum()``.
        max_length = self.max_length
        append = out.append
        find = data.find
        adler = adler32
        new_frame = tuple.__new__  # skips the named tuple's Python-level __new__
        new_error = Exception.__new__
        frame_cls = Frame
        start_byte = _START_BYTES
        exact_length = _ADLER_EXACT_LENGTH
        listed = len(out)
        bad_lengths = bad_ends = bad_sums = garbage = 0
        i = 0
        n = len(data)
        try:
            while True:
                if data[i] != START:
                    j = find(start_byte, i)
                    if j < 0:
                        garbage += n - i
                        i = n
                        break
                    garbage += j - i
                    i = j
                length = data[i + 1] | (data[i + 2] << 8)
                if length > max_length or length < MIN_LENGTH:
                    bad_lengths += 1
                    message = f"LENGTH {length} outside {MIN_LENGTH}..{max_length}"
                    append(new_error(BadLengthError, message, data[i : i + 3]))
                    i += 1
                    continue
                end = i + length + 4
                # The end byte is checked before the sum: one index rejects almost every false
                # start without copying or summing anything.
                if data[end - 1] != END:
                    bad_ends += 1
                    append(new_error(BadEndError, f"end byte {data[end - 1]:02x}, not 5c", data[i:end]))
                    i += 1
                    continue
                raw = data[i:end]
                # The whole frame sums to S + CHECKSUM + END, where S must match CHECKSUM.
                total = adler(raw) - 1 if length <= exact_length else sum(raw)
                if (total - END - 2 * raw[-2]) & 0xFF:
                    bad_sums += 1
                    append(new_error(ChecksumError, "checksum mismatch", raw))
                    i += 1
                    continue
                append(new_frame(frame_cls, (raw[3], raw[4:-2], raw)))
                i = end
        except IndexError:  # a candidate runs past the data: it waits for the next feed
            pass
        errors = bad_lengths + bad_ends + bad_sums
        counters = self.counters
        counters.frames += len(out) - listed - errors
        counters.bad_lengths += bad_lengths
        counters.bad_end_bytes += bad_ends
        counters.bad_checksums += bad_sums
        counters.resyncs += errors
        counters.garbage_bytes += garbage
        return i
