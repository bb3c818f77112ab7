"""The byte transport under the Scout driver: one serial-like port opened by URL.

Owns: opening any transport through ``serial.serial_for_url`` (a device path, ``socket://``,
the emulator's ``scoutsim://``) with the Scout line settings (8N1, raw, no flow control), the
exclusive lock on real ports, turning every OS or pyserial failure into a ``LinkError`` with one
sentence saying what to do, raw-byte taps in both directions, and the byte counters.
Must never: build or parse frames, decide what to send, retry, or import ``sim_backend``
(the ``scoutsim://`` handler is found by package name only).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import stat
import time
from collections.abc import Callable
from typing import Literal

import serial

from firmware_proto.errors import LinkError, PortBusyError

log = logging.getLogger(__name__)

#: Baud rates the Nomadic client accepts (§1.1).
SUPPORTED_BAUDS = (4800, 9600, 19200, 38400)
DEFAULT_BAUD = 38400
#: Bits on the wire per byte at 8N1: start, 8 data, stop.
BITS_PER_BYTE = 10
#: Longest single blocking read. Reads never block past a caller's deadline by more than this,
#: and the pyserial timeout is set once at open (changing it re-applies termios every time).
POLL_SLICE_S = 0.02
#: Sleeping for the rest of a reply only pays off above this (shorter waits block in read).
MIN_SLEEP_S = 0.001
#: The nap for the rest of a reply ends this much before the last byte is due, so that the last
#: bytes wake a waiting read as they come instead of waiting out the nap's timer slack and
#: wake-up. bench/link_rate.py, three alternating pairs on a quiet machine: 0.953-0.955 of the
#: wire limit at 0.152-0.163 ms CPU per cycle without it, 0.960-0.961 at 0.195-0.212 ms with it.
NAP_EARLY_S = 0.0003
#: A write that cannot finish in this time means the line is wedged, not slow.
WRITE_TIMEOUT_S = 1.0
#: Bytes asked of one direct read from an OS port: more than any Scout reply.
READ_LIMIT = 4096
#: The package that holds the emulator's pyserial URL handler (``protocol_scoutsim``).
SIM_HANDLER_PACKAGE = "sim_backend"

Direction = Literal["tx", "rx"]
Tap = Callable[[Direction, bytes, float], None]

_EMULATOR_HINT = "To try without a robot use --sim or `scoutctl emulator --link /tmp/scout`."


def _is_url(url: str) -> bool:
    return "://" in url


def _prepare_url_handlers(url: str) -> None:
    """Let pyserial find ``scoutsim://`` without this module importing the emulator."""
    if url.lower().startswith("scoutsim://") and SIM_HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(SIM_HANDLER_PACKAGE)


def _is_terminal_device(path: str) -> bool:
    """True if ``path`` is a character device that answers terminal ioctls (a serial port or a pty)."""
    try:
        if not stat.S_ISCHR(os.stat(path).st_mode):
            return False
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError:
        return True  # cannot tell: let the original error speak
    try:
        return os.isatty(fd)
    finally:
        os.close(fd)


def open_error(url: str, exc: BaseException) -> LinkError:
    """One sentence for a failed open: what is wrong with ``url`` and what to do next."""
    code = getattr(exc, "errno", None)
    if (
        not _is_url(url)
        and os.path.exists(url)
        and (code in (errno.ENOTTY, errno.EISDIR) or not _is_terminal_device(url))
    ):
        # pyserial would say "Could not configure port: (25, 'Inappropriate ioctl for device')"
        return LinkError(
            f"{url} is not a serial device: the robot's port is usually /dev/scout or /dev/ttyUSB0. {_EMULATOR_HINT}"
        )
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
        return LinkError(f"no serial device at {url}: is the robot connected? {_EMULATOR_HINT}")
    if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
        return PortBusyError(
            f"{url} is busy: another program holds it (a running scoutd or a "
            f"terminal program); stop that program and try again"
        )
    if code in (errno.EACCES, errno.EPERM):
        return LinkError(
            f"no permission to open {url}: add your user to the group that owns it "
            f"(usually `dialout`) or install the udev rule from systemd/"
        )
    if isinstance(exc, ValueError):
        return LinkError(
            f"cannot open {url}: {exc}. Use a device path such as /dev/scout, "
            f"socket://host:port, or scoutsim://?world=straight-wall"
        )
    return LinkError(f"cannot open {url}: {exc}")


class SerialLink:
    """One open port. Every method raises ``LinkError`` (from the original) when the port fails.

    Not thread-safe on its own: the driver serialises every use behind its transaction lock.
    Taps are called with the raw bytes, before anything is decoded, and with the monotonic time.
    """

    def __init__(self, port: serial.SerialBase, url: str, baud: int, taps: list[Tap] | None = None) -> None:
        self._port = port
        self.url = url
        self.baud = baud
        self.byte_time_s = BITS_PER_BYTE / baud
        self.bytes_in = 0
        self.bytes_out = 0
        self.tap_errors = 0
        # An OS serial device (or pty) delivers bytes as they come off the line, so the rest of
        # a reply is best waited for by sleeping through its wire time; any other transport (a
        # socket, the emulator's URL, which may run on virtual time) is asked to block for it.
        self._sleep_for_rest = isinstance(port, serial.Serial)
        # On an OS port (opened non-blocking by pyserial) reads and writes go straight to the
        # descriptor: one system call where pyserial's read costs an ioctl, a select and a
        # timeout object, which was most of the host's CPU per exchange (bench/link_rate.py).
        # pyserial's abort pipe is watched too, so ``cancel_read`` still wakes a waiting read.
        self._fd: int | None = None
        self._abort_fd: int | None = None
        if self._sleep_for_rest and isinstance(getattr(port, "fd", None), int):
            self._fd = port.fd
            self._abort_fd = getattr(port, "pipe_abort_read_r", None)
        # Shared with the owner on purpose, so taps survive a reconnect onto a new link.
        self._taps: list[Tap] = taps if taps is not None else []

    @classmethod
    def open(
        cls, url: str, *, baud: int = DEFAULT_BAUD, exclusive: bool = True, taps: list[Tap] | None = None
    ) -> SerialLink:
        """Open ``url`` at ``baud`` 8N1 raw without flow control.

        ``exclusive`` takes an advisory lock on a real port so a second program cannot share it;
        URL transports have no device to lock. Raises ``LinkError`` saying why it failed, or
        ``ValueError`` for a baud rate the Scout does not use.
        """
        if baud not in SUPPORTED_BAUDS:
            raise ValueError(
                f"baud {baud} is not one the Scout controller uses; "
                f"choose one of {', '.join(map(str, SUPPORTED_BAUDS))}"
            )
        _prepare_url_handlers(url)
        options = dict(
            baudrate=baud,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            xonxoff=False,
            rtscts=False,
            dsrdtr=False,
            timeout=POLL_SLICE_S,
            write_timeout=WRITE_TIMEOUT_S,
        )
        if not _is_url(url):
            options["exclusive"] = exclusive
        try:
            port = serial.serial_for_url(url, **options)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise open_error(url, exc) from exc
        return cls(port, url, baud, taps)

    # -- taps -----------------------------------------------------------------------------
    def add_tap(self, tap: Tap) -> None:
        self._taps.append(tap)

    def remove_tap(self, tap: Tap) -> None:
        self._taps.remove(tap)

    def _tap(self, direction: Direction, data: bytes) -> None:
        if not self._taps:
            return
        t = time.monotonic()
        for tap in tuple(self._taps):
            try:
                tap(direction, data, t)
            except Exception:  # a broken recorder must not take the link down with it
                self.tap_errors += 1
                log.exception("raw-byte tap %r failed on %d %s bytes", tap, len(data), direction)

    # -- bytes ----------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        self._tap("tx", data)
        try:
            written = 0
            if self._fd is not None:
                try:
                    written = os.write(self._fd, data)
                except BlockingIOError:
                    written = 0
            if written < len(data):  # the rest (a full output buffer) with pyserial's write timeout
                self._port.write(data[written:])
        except (OSError, serial.SerialException) as exc:
            raise LinkError(f"writing to {self.url} failed: {exc}") from exc
        self.bytes_out += len(data)

    def waiting(self) -> int:
        """Bytes that can be read now without blocking."""
        try:
            waiting: int = self._port.in_waiting  # pyserial is untyped: its count, typed here
            return waiting
        except (OSError, serial.SerialException) as exc:
            raise LinkError(f"{self.url} failed: {exc}") from exc

    def read_ready(self) -> bytes:
        """Whatever has arrived, without blocking (possibly nothing)."""
        if self._fd is not None:
            return self._read_fd(self._fd)
        n = self.waiting()
        return self._read(n) if n else b""

    def read_some(self, wait_s: float = POLL_SLICE_S) -> bytes:
        """Whatever has arrived; if nothing has, block up to ``wait_s`` (at most
        ``POLL_SLICE_S``) for a first byte. Transports other than an OS port wait their own
        read timeout, ``POLL_SLICE_S``."""
        fd = self._fd
        if fd is not None:
            data = self._read_fd(fd)
            if data:
                return data
            if wait_s <= 0.0:
                return b""
            watched = [fd] if self._abort_fd is None else [fd, self._abort_fd]
            try:
                ready, _, _ = select.select(watched, [], [], min(wait_s, POLL_SLICE_S))
            except (OSError, ValueError) as exc:
                raise LinkError(f"{self.url} failed: {exc}") from exc
            if self._abort_fd is not None and self._abort_fd in ready:
                try:
                    os.read(self._abort_fd, 1000)
                except OSError:
                    pass
                return b""
            if not ready:
                return b""
            data = self._read_fd(fd)
            if not data:  # readable yet empty: the device has gone (pyserial says the same)
                raise LinkError(
                    f"reading from {self.url} failed: the device reports readiness to "
                    f"read but returned no data (disconnected?)"
                )
            return data
        n = self.waiting()
        if n:
            return self._read(n)
        data = self._read(1)
        if data:
            n = self.waiting()
            if n:
                data += self._read(n)
        return data

    def read_rest(self, n: int, latest_s: float) -> bytes:
        """Wait for about ``n`` more bytes, but not past the monotonic time ``latest_s``; return
        what has arrived (possibly fewer, possibly nothing)."""
        if n > 0 and not self._sleep_for_rest:
            return self._read(n)
        if n > 0:
            wire_s = min(n * self.byte_time_s - NAP_EARLY_S, latest_s - time.monotonic())
            if wire_s >= MIN_SLEEP_S:
                # Sleeping costs one wake-up; a blocking read would wake once per paced byte.
                time.sleep(wire_s)
        return self.read_some(latest_s - time.monotonic())

    def _read_fd(self, fd: int) -> bytes:
        """One non-blocking read of the port's descriptor ``fd``; b"" when nothing is waiting."""
        try:
            data = os.read(fd, READ_LIMIT)
        except BlockingIOError:
            return b""
        except OSError as exc:
            raise LinkError(f"reading from {self.url} failed: {exc}") from exc
        if not data:  # raw mode without VMIN: nothing waiting reads as b"", not EAGAIN
            return data
        self.bytes_in += len(data)
        self._tap("rx", data)
        return data

    def _read(self, n: int) -> bytes:
        try:
            data: bytes = self._port.read(n)  # pyserial is untyped: its bytes, typed here
        except (OSError, serial.SerialException) as exc:
            raise LinkError(f"reading from {self.url} failed: {exc}") from exc
        if data:
            self.bytes_in += len(data)
            self._tap("rx", data)
        return data

    def cancel_read(self) -> None:
        """Wake a read blocked in another thread (best effort; not every transport can)."""
        cancel = getattr(self._port, "cancel_read", None)
        if cancel is not None:
            try:
                cancel()
            except (OSError, serial.SerialException, NotImplementedError):
                pass

    @property
    def is_open(self) -> bool:
        return bool(self._port.is_open)

    @property
    def port(self) -> serial.SerialBase:
        """The pyserial object, for transports that expose more (e.g. the emulator's)."""
        return self._port

    def close(self) -> None:
        """Close the port; idempotent, and quiet if the device is already gone."""
        try:
            self._port.close()
        except (OSError, serial.SerialException) as exc:
            log.debug("closing %s: %s", self.url, exc)
