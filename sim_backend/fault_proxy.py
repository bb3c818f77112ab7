"""A fault-injecting cable between the host and the emulated Scout, on real pseudo-terminals.

Owns: a second pty whose slave is published at a stable link path (the host opens that path
exactly as it would open ``/dev/scout``), a raw connection to the emulator's own pty (its link
path, the "robot end"), a background thread that forwards bytes both ways, and the faults it
applies per direction from a thread-safe ``FaultPlan``: garbage bytes inserted, bytes replaced,
single bits flipped, bytes dropped, fake frame starts with random LENGTH fields inserted,
stalls (the port stays open but nothing arrives), unplugging the host's side of the cable, and
bytes injected on demand (now, or just ahead of the source's next bytes).
Every random draw comes from one seeded generator per direction, so a run with the same seed
over the same byte stream does the same damage. Counters say what was done.
Must never: import ``drivers`` or ``scoutd``, parse or build frames beyond inserting a start
byte (faults are blind to framing, as line noise is), pace bytes (the emulator paces its
replies), or let its thread die silently: an error is kept and re-raised by ``close()``.

The proxy keeps its own descriptor of the host-side slave open, as the emulator does, so the
host can close and reopen the link path without the master reporting EIO.
"""

from __future__ import annotations

import errno
import math
import os
import queue
import random
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from firmware_proto.framing import START
from sim_backend.pty_server import (
    DEFAULT_BAUD,
    SCOUT_BAUD_RATES,
    EmulatorError,
    PublishedPty,
)

HOST_TO_ROBOT = "host_to_robot"
ROBOT_TO_HOST = "robot_to_host"
DIRECTIONS = (HOST_TO_ROBOT, ROBOT_TO_HOST)
#: Longest the thread waits in select; plan changes and requests wake it at once anyway.
_WAIT_S = 0.05
#: How often a lost robot end (the emulator unplugged its own cable) is looked for again.
_UPSTREAM_RETRY_S = 0.05
#: Bytes held per direction (stalled, or the far end not reading) before the oldest are lost,
#: so a long stall in a soak test cannot grow without bound.
MAX_HELD_BYTES = 1 << 20
_READ_SIZE = 4096
_REQUEST_TIMEOUT_S = 5.0

#: ``tap(direction, received, delivered)``: the bytes read from the source and what the faults
#: made of them (possibly nothing), called in the proxy's thread before anything is written.
Tap = Callable[[str, bytes, bytes], None]


class FaultProxyError(EmulatorError):
    """The proxy cannot start or its thread failed (``__cause__`` holds the original error)."""


def _check_direction(direction: str) -> str:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be {HOST_TO_ROBOT!r} or {ROBOT_TO_HOST!r}, got {direction!r}")
    return direction


def _directions(direction: str | None) -> tuple[str, ...]:
    return DIRECTIONS if direction is None else (_check_direction(direction),)


@dataclass(frozen=True)
class FaultRates:
    """Probabilities per byte forwarded, each in [0, 1]."""

    #: A random garbage byte inserted before the byte.
    noise_rate: float = 0.0
    #: The byte replaced by a different random value.
    corrupt_rate: float = 0.0
    #: One random bit of the byte flipped (not applied to a byte already corrupted).
    bit_flip_rate: float = 0.0
    #: The byte dropped.
    drop_rate: float = 0.0
    #: A fake frame start inserted before the byte: 0x01 and two random LENGTH bytes.
    fake_header_rate: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
                and 0.0 <= value <= 1.0
            ):
                raise ValueError(f"FaultRates.{f.name} must be a probability between 0 and 1, got {value!r}")

    @property
    def any(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self))


class FaultPlan:
    """What the proxy does to each direction. Every method is thread-safe and takes effect for
    the next chunk forwarded; the proxy is woken at once."""

    def __init__(self, on_change: Callable[[], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._rates = {d: FaultRates() for d in DIRECTIONS}
        self._stalled = {d: False for d in DIRECTIONS}
        self._on_change = on_change or (lambda: None)

    def set(self, direction: str, **rates: float) -> FaultRates:
        """Change some rates of one direction (``noise_rate=0.01`` ...); returns the new rates.
        Raises ``ValueError`` for an unknown direction, an unknown rate or a bad probability."""
        _check_direction(direction)
        known = {f.name for f in fields(FaultRates)}
        unknown = sorted(set(rates) - known)
        if unknown:
            raise ValueError(f"unknown fault rate {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        with self._lock:
            new = replace(self._rates[direction], **rates)
            self._rates[direction] = new
        self._on_change()
        return new

    def clear(self, direction: str | None = None) -> None:
        """All rates back to 0 (stalls are left as they are)."""
        with self._lock:
            for d in _directions(direction):
                self._rates[d] = FaultRates()
        self._on_change()

    def rates(self, direction: str) -> FaultRates:
        with self._lock:
            return self._rates[_check_direction(direction)]

    def stall(self, direction: str | None = None) -> None:
        """Hold every byte of one direction (both if None) until ``resume``."""
        with self._lock:
            for d in _directions(direction):
                self._stalled[d] = True
        self._on_change()

    def resume(self, direction: str | None = None) -> None:
        """Deliver what was held and forward again."""
        with self._lock:
            for d in _directions(direction):
                self._stalled[d] = False
        self._on_change()

    def stalled(self, direction: str) -> bool:
        with self._lock:
            return self._stalled[_check_direction(direction)]


@dataclass(frozen=True)
class DirectionCounters:
    """What the proxy did to one direction since it started (a snapshot)."""

    #: Bytes read from the source end.
    bytes_received: int = 0
    #: Bytes written to the destination end.
    bytes_delivered: int = 0
    noise_bytes: int = 0
    #: Fake frame starts inserted (three bytes each).
    fake_headers: int = 0
    corrupted: int = 0
    bits_flipped: int = 0
    dropped: int = 0
    #: Bytes added by ``inject``.
    injected: int = 0
    #: Bytes that had nowhere to go: the host side unplugged, the robot end gone, or the hold
    #: buffer full.
    lost: int = 0
    #: Bytes waiting right now (stalled, or the destination not reading).
    held: int = 0
    #: Monotonic time of the last byte delivered, or None before the first.
    last_delivered_s: float | None = None


@dataclass
class _Lane:
    """One direction's working state, touched only by the proxy thread (counters under lock)."""

    rng: random.Random
    counts: dict
    #: Bytes on their way to the destination.
    out: bytearray = field(default_factory=bytearray)
    #: Injected bytes waiting to go out in front of the source's next chunk.
    prefix: bytearray = field(default_factory=bytearray)


class FaultProxy:
    """Forward bytes between ``link_path`` (host side, created here) and ``upstream_path``
    (the emulator's link), damaging them as ``plan`` says.

    ``with FaultProxy(emu.link_path, tmp / "scout", seed=1) as proxy:`` then open
    ``proxy.link_path`` from the host. Raises ``FaultProxyError`` if the robot end cannot be
    opened, the link path is taken by something that is not a link, or no pty is available;
    ``ValueError`` for a baud rate the Scout does not use.
    """

    def __init__(
        self, upstream_path: str | os.PathLike, link_path: str | os.PathLike, *, seed: int, baud: int = DEFAULT_BAUD
    ) -> None:
        if baud not in SCOUT_BAUD_RATES:
            raise ValueError(f"baud {baud} is not a Scout rate; use one of {', '.join(map(str, SCOUT_BAUD_RATES))}")
        self.upstream_path = Path(upstream_path)
        self.link_path = Path(link_path)
        self.baud = baud
        self.seed = seed
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.plan = FaultPlan(on_change=self._wake)
        self._stats_lock = threading.Lock()
        self._lanes = {d: _Lane(random.Random(f"{seed}:{d}"), asdict(DirectionCounters())) for d in DIRECTIONS}
        self._taps: list[Tap] = []
        self._requests: queue.Queue[tuple[str, tuple, threading.Event]] = queue.Queue()
        self._stop = threading.Event()
        self._dead = threading.Event()
        self._closed = False
        self.error: BaseException | None = None
        self._host_pty = PublishedPty(self.link_path, self.baud)
        self._upstream: int | None = None
        self._next_upstream_try_s = 0.0
        self.unplugs = 0
        self.upstream_losses = 0
        try:
            self._upstream = self._open_upstream()
            self._plug_in()
        except BaseException:
            self._release()
            raise
        self._thread = threading.Thread(target=self._run, name="scout-fault-proxy", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ public controls

    @property
    def plugged_in(self) -> bool:
        return self._master is not None

    @property
    def robot_end_connected(self) -> bool:
        """False while the emulator's own link is gone (the proxy keeps looking for it)."""
        return self._upstream is not None

    @property
    def slave_name(self) -> str:
        """The host-side pty the link points at (changes with every replug)."""
        return self._host_pty.slave_name

    def add_tap(self, tap: Tap) -> None:
        """Call ``tap(direction, received, delivered)`` for every chunk; an exception in it
        stops the proxy and is re-raised by ``close()``."""
        self._taps.append(tap)

    def stall(self, direction: str | None = None) -> None:
        """Nothing arrives in ``direction`` (both if None), though the port stays open."""
        self.plan.stall(direction)

    def resume(self, direction: str | None = None, *, discard: bool = False) -> None:
        """End a stall; held bytes are delivered, or with ``discard`` counted as dropped."""
        if discard:
            self._request("discard", _directions(direction))
        self.plan.resume(direction)

    def unplug(self) -> None:
        """Pull the host's cable: the host-side pty is closed and the link removed, so the
        host's port reports EIO / hang-up and reopening the path fails until ``replug``."""
        self._request("unplug")

    def replug(self) -> None:
        """A new host-side pty, published at the same link path; the host must reopen it."""
        self._request("replug")

    def inject(self, direction: str, data: bytes, *, ahead_of_next: bool = False) -> None:
        """Put ``data`` on the line in ``direction``, untouched by the fault rates: now, or with
        ``ahead_of_next`` just in front of the next bytes the source sends (e.g. the reply to a
        command about to be written). Returns at once."""
        _check_direction(direction)
        self._check_alive()
        self._requests.put(("inject", (direction, bytes(data), ahead_of_next), threading.Event()))
        self._wake()

    def counters(self, direction: str) -> DirectionCounters:
        lane = self._lanes[_check_direction(direction)]
        with self._stats_lock:
            return DirectionCounters(**lane.counts)

    def close(self) -> None:
        """Stop forwarding, close every descriptor and remove the link. Idempotent. Raises
        ``FaultProxyError`` (once) if the forwarding thread had failed."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake()
        self._thread.join(timeout=_REQUEST_TIMEOUT_S)
        self._release()
        if self.error is not None:
            raise FaultProxyError(f"the fault proxy's thread failed: {self.error!r}") from self.error

    def __enter__(self) -> FaultProxy:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ requests to the thread

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\0")
        except (BlockingIOError, OSError):
            pass  # the pipe is already full of wake-ups, or closed: either way nothing to do

    def _check_alive(self) -> None:
        if self._closed:
            raise FaultProxyError("the fault proxy is closed")
        if self._dead.is_set():
            raise FaultProxyError(f"the fault proxy's thread failed: {self.error!r}") from self.error

    def _request(self, action: str, *args) -> None:
        self._check_alive()
        done = threading.Event()
        self._requests.put((action, args, done))
        self._wake()
        deadline = time.monotonic() + _REQUEST_TIMEOUT_S
        while not done.wait(0.01):
            self._check_alive()
            if time.monotonic() > deadline:
                raise FaultProxyError(f"the proxy thread did not carry out {action!r} within {_REQUEST_TIMEOUT_S} s")

    def _handle_requests(self) -> None:
        while True:
            try:
                action, args, done = self._requests.get_nowait()
            except queue.Empty:
                return
            if action == "unplug" and self._master is not None:
                self._unplug()
            elif action == "replug" and self._master is None:
                self._plug_in()
            elif action == "discard":
                for direction in args[0]:
                    lane = self._lanes[direction]
                    with self._stats_lock:
                        lane.counts["dropped"] += len(lane.out)
                        lane.counts["held"] = 0
                    lane.out.clear()
            elif action == "inject":
                direction, data, ahead_of_next = args
                if ahead_of_next:
                    self._lanes[direction].prefix += data
                else:
                    self._put(direction, data, injected=len(data))
            done.set()

    # ------------------------------------------------------------------ descriptors

    def _open_upstream(self) -> int:
        try:
            fd = os.open(self.upstream_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise FaultProxyError(
                f"cannot open the robot end {self.upstream_path}: {exc}; start the emulator "
                f"first and pass its link path"
            ) from exc
        try:
            tty.setraw(fd)
        except OSError as exc:
            os.close(fd)
            raise FaultProxyError(
                f"{self.upstream_path} is not a terminal ({exc}); pass the emulator's link path"
            ) from exc
        return fd

    @property
    def _master(self) -> int | None:
        return self._host_pty.master

    def _plug_in(self) -> None:
        try:
            self._host_pty.open()
        except EmulatorError as exc:
            raise FaultProxyError(str(exc)) from exc

    def _unplug(self) -> None:
        self._host_pty.close()
        self._lose_held(ROBOT_TO_HOST)
        self.unplugs += 1

    def _drop_upstream(self) -> None:
        if self._upstream is not None:
            try:
                os.close(self._upstream)
            except OSError:
                pass
        self._upstream = None
        self._lose_held(HOST_TO_ROBOT)
        self.upstream_losses += 1
        self._next_upstream_try_s = time.monotonic() + _UPSTREAM_RETRY_S

    def _retry_upstream(self) -> None:
        if self._upstream is not None or time.monotonic() < self._next_upstream_try_s:
            return
        try:
            self._upstream = self._open_upstream()
        except FaultProxyError:
            self._next_upstream_try_s = time.monotonic() + _UPSTREAM_RETRY_S

    def _release(self) -> None:
        self._host_pty.release()
        if self._upstream is not None:
            try:
                os.close(self._upstream)
            except OSError:
                pass
            self._upstream = None
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    # ------------------------------------------------------------------ the forwarding loop

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._serve_once()
        except BaseException as exc:  # kept for close(), never silent
            self.error = exc
        finally:
            self._dead.set()

    def _destination(self, direction: str) -> int | None:
        return self._upstream if direction == HOST_TO_ROBOT else self._master

    def _serve_once(self) -> None:
        self._handle_requests()
        self._retry_upstream()
        readers = [self._wake_r]
        sources = {}
        if self._master is not None:
            sources[self._master] = HOST_TO_ROBOT
        if self._upstream is not None:
            sources[self._upstream] = ROBOT_TO_HOST
        readers += list(sources)
        writers = []
        for direction in DIRECTIONS:
            fd = self._destination(direction)
            if fd is not None and self._lanes[direction].out and not self.plan.stalled(direction):
                writers.append(fd)
        readable, writable, _ = select.select(readers, writers, [], _WAIT_S)
        if self._wake_r in readable:
            try:
                while os.read(self._wake_r, 512):
                    pass
            except BlockingIOError:
                pass
        for fd, direction in sources.items():
            if fd in readable:
                self._read_from(fd, direction)
        for direction in DIRECTIONS:
            fd = self._destination(direction)
            if fd is not None and fd in writable:
                self._write_to(fd, direction)

    def _read_from(self, fd: int, direction: str) -> None:
        try:
            data = os.read(fd, _READ_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            data = b""
        if data:
            self._forward(direction, data)
        elif direction == ROBOT_TO_HOST:
            self._drop_upstream()  # the emulator pulled its own cable; look for it again
        else:
            # No slave open on our side (a pty that reports EIO once the host closes, though
            # we hold our own descriptor): wait rather than spin on a readable master.
            time.sleep(_UPSTREAM_RETRY_S)

    def _forward(self, direction: str, data: bytes) -> None:
        lane = self._lanes[direction]
        rates = self.plan.rates(direction)
        delivered = self._damage(lane, rates, data) if rates.any else data
        injected = len(lane.prefix)
        if injected:
            delivered = bytes(lane.prefix) + delivered
            lane.prefix.clear()
        for tap in tuple(self._taps):
            tap(direction, data, delivered)
        self._put(direction, delivered, received=len(data), injected=injected)

    def _put(self, direction: str, delivered: bytes, *, received: int = 0, injected: int = 0) -> None:
        """Queue bytes for the destination (or count them lost if it is gone)."""
        lane = self._lanes[direction]
        lost = len(delivered)
        if self._destination(direction) is not None:
            lane.out += delivered
            lost = max(0, len(lane.out) - MAX_HELD_BYTES)
            del lane.out[:lost]
        with self._stats_lock:  # one step, so a snapshot never sees bytes received but not held
            lane.counts["bytes_received"] += received
            lane.counts["injected"] += injected
            lane.counts["lost"] += lost
            lane.counts["held"] = len(lane.out)

    def _damage(self, lane: _Lane, rates: FaultRates, data: bytes) -> bytes:
        rng = lane.rng
        out = bytearray()
        tally = dict.fromkeys(("noise_bytes", "fake_headers", "dropped", "corrupted", "bits_flipped"), 0)
        for byte in data:
            if rates.noise_rate and rng.random() < rates.noise_rate:
                out.append(rng.randrange(256))
                tally["noise_bytes"] += 1
            if rates.fake_header_rate and rng.random() < rates.fake_header_rate:
                out += bytes((START, rng.randrange(256), rng.randrange(256)))
                tally["fake_headers"] += 1
            if rates.drop_rate and rng.random() < rates.drop_rate:
                tally["dropped"] += 1
                continue
            if rates.corrupt_rate and rng.random() < rates.corrupt_rate:
                byte ^= rng.randrange(1, 256)  # never 0, so the byte always changes
                tally["corrupted"] += 1
            elif rates.bit_flip_rate and rng.random() < rates.bit_flip_rate:
                byte ^= 1 << rng.randrange(8)
                tally["bits_flipped"] += 1
            out.append(byte)
        with self._stats_lock:
            for name, n in tally.items():
                lane.counts[name] += n
        return bytes(out)

    def _write_to(self, fd: int, direction: str) -> None:
        lane = self._lanes[direction]
        try:
            written = os.write(fd, lane.out)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            if direction == HOST_TO_ROBOT:
                self._drop_upstream()
            else:
                self._lose_held(direction)
            return
        del lane.out[:written]
        with self._stats_lock:
            lane.counts["bytes_delivered"] += written
            lane.counts["held"] = len(lane.out)
            lane.counts["last_delivered_s"] = time.monotonic()

    def _lose(self, direction: str, n: int) -> None:
        lane = self._lanes[direction]
        with self._stats_lock:
            lane.counts["lost"] += n
            lane.counts["held"] = len(lane.out)

    def _lose_held(self, direction: str) -> None:
        lane = self._lanes[direction]
        n = len(lane.out)
        lane.out.clear()
        self._lose(direction, n)
