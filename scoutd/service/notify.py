"""Telling systemd how the daemon is doing: our own small sd_notify, and the watchdog pinger.

Owns: finding the notification socket from the environment systemd gives a ``Type=notify``
service (``NOTIFY_SOCKET``, ``WATCHDOG_USEC``, ``WATCHDOG_PID``), sending the state datagrams
(READY, STATUS, STOPPING, RELOADING, WATCHDOG, EXTEND_TIMEOUT_USEC), and pinging the watchdog
only while the caller says the runtime is healthy. Must never: raise because systemd is
absent or a send failed (a service that crashes for want of a status line is worse than one
that cannot report), block the caller on a full socket, or decide on its own what "healthy"
means.

Why our own instead of python-systemd: the protocol is one datagram of ``KEY=value`` lines
to an AF_UNIX socket, and the library is a C extension that is not on every robot.

The watchdog is the reason this module exists: systemd restarts the daemon when pings stop
(reliability row 14), so pings must stop when the control loop freezes, and only then. A
loop whose robot was unplugged is still alive and riding out the fault (row 5); it must keep
its watchdog and report the trouble in STATUS instead. ``healthy_while_ticking`` encodes that.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping

log = logging.getLogger("scoutd.notify")


def _socket_address(value: str) -> str | None:
    """The AF_UNIX address for a NOTIFY_SOCKET value; None when unusable (logged)."""
    if value.startswith("/"):
        return value
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]  # Linux abstract namespace: leading NUL, no file
    log.warning(
        "event=notify_socket_unsupported value=%r "
        'hint="only a path or an @abstract name is understood; notifications disabled"',
        value,
    )
    return None


def _watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    usec = environ.get("WATCHDOG_USEC")
    if not usec:
        return None
    watchdog_pid = environ.get("WATCHDOG_PID")
    if watchdog_pid:
        try:
            if int(watchdog_pid) != pid:
                return None  # the watchdog belongs to another process (we are a child of it)
        except ValueError:
            log.warning("event=watchdog_pid_invalid value=%r", watchdog_pid)
            return None
    try:
        interval_us = int(usec)
    except ValueError:
        log.warning("event=watchdog_usec_invalid value=%r", usec)
        return None
    if interval_us <= 0:
        return None
    return interval_us / 1e6


class Notifier:
    """Sends state datagrams to systemd; every call is a cheap no-op without a socket.

    Every sending call returns True when the datagram went out and False otherwise (no
    socket configured, or a send error). Send errors are counted in ``send_errors``; the
    first one is logged, later ones only counted, so a vanished systemd cannot flood the log.
    Thread-safe: the watchdog pinger and the daemon's main thread share one Notifier.
    """

    def __init__(self, address: str | None, *, watchdog_interval_s: float | None = None) -> None:
        self.address = address
        self._watchdog_interval_s = watchdog_interval_s
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self.sent = 0
        self.send_errors = 0

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ, *, pid: int | None = None) -> Notifier:
        """The Notifier systemd set up for this process (a disabled one outside systemd).

        ``pid`` is the process the watchdog must belong to (default: this one); a
        WATCHDOG_PID naming another process means the watchdog is not ours to feed.
        """
        own_pid = os.getpid() if pid is None else pid
        raw = environ.get("NOTIFY_SOCKET", "")
        address = _socket_address(raw) if raw else None
        return cls(address, watchdog_interval_s=_watchdog_interval_s(environ, own_pid))

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def watchdog_interval_s(self) -> float | None:
        """systemd's WatchdogSec for this process, or None when no watchdog is ours."""
        return self._watchdog_interval_s

    # -- the messages ----------------------------------------------------------------------
    def ready(self, status: str | None = None) -> bool:
        """Start-up finished (for scoutd: only after the first valid frame, row 15)."""
        lines = ["READY=1"]
        if status is not None:
            lines.append(f"STATUS={_one_line(status)}")
        return self.send(*lines)

    def status(self, text: str) -> bool:
        """The one-line status `systemctl status scoutd` shows."""
        return self.send(f"STATUS={_one_line(text)}")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    def reloading(self) -> bool:
        # systemd 253+ requires the monotonic time with RELOADING to order it against READY.
        monotonic_us = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.send("RELOADING=1", f"MONOTONIC_USEC={monotonic_us}")

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for ``seconds`` more before systemd gives up on start-up or shutdown."""
        return self.send(f"EXTEND_TIMEOUT_USEC={max(0, int(seconds * 1e6))}")

    def send(self, *lines: str) -> bool:
        """Send one datagram of ``KEY=value`` lines; False (never an exception) on failure."""
        if self.address is None or not lines:
            return False
        payload = "\n".join(lines).encode("utf-8", "replace")
        with self._lock:
            try:
                if self._sock is None:
                    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                    sock.setblocking(False)  # a stuck systemd must not stall the watchdog thread
                    self._sock = sock
                self._sock.sendto(payload, self.address)
            except OSError as exc:
                self.send_errors += 1
                if self.send_errors == 1:
                    log.warning(
                        'event=notify_failed address=%r error=%r hint="further failures are only counted"',
                        self.address.replace("\0", "@"),
                        str(exc),
                    )
                return False
            self.sent += 1
            return True

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


def _one_line(text: str) -> str:
    # A newline would start a new KEY=value assignment inside the datagram.
    return " ".join(str(text).splitlines())


def healthy_while_ticking(loop, max_tick_age_s: float) -> Callable[[], bool]:
    """A ``healthy()`` for the pinger: true while ``loop`` has ticked within ``max_tick_age_s``.

    ``loop`` is a ``scoutd.runtime.loop.ControlLoop`` (or anything with ``clock.now()``,
    ``stats.last_tick_s`` and ``stopping``). Link state is deliberately not part of it: a
    loop reconnecting to an unplugged robot is healthy; a loop stuck inside a tick is not.
    """
    if not max_tick_age_s > 0:
        raise ValueError(f"max_tick_age_s must be above 0, got {max_tick_age_s!r}")

    def healthy() -> bool:
        last = loop.stats.last_tick_s
        if last is None or loop.stopping:
            return False
        return loop.clock.now() - last <= max_tick_age_s

    return healthy


class WatchdogPinger:
    """Pings the systemd watchdog every half interval, but only while ``healthy()`` is true.

    The decision is ``should_ping`` (pure), one check is ``check(now_s)``, and ``start()``
    runs checks on a daemon thread until ``stop()``. ``healthy`` is called from that thread;
    an exception from it counts as unhealthy (and is logged once per run of failures), so a
    broken health check lets systemd restart us rather than hiding a fault.
    """

    def __init__(
        self,
        notifier: Notifier,
        healthy: Callable[[], bool],
        *,
        interval_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        interval = notifier.watchdog_interval_s() if interval_s is None else interval_s
        if interval is not None and not interval > 0:
            raise ValueError(f"watchdog interval must be above 0 s, got {interval!r}")
        self.notifier = notifier
        self.healthy = healthy
        self.interval_s = interval
        self.clock = clock
        self.last_ping_s: float | None = None
        self.pings = 0
        self.withheld = 0
        self._was_healthy: bool | None = None  # None: not checked yet
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        """False when systemd gave us no watchdog: nothing to ping."""
        return self.interval_s is not None and self.notifier.enabled

    @property
    def ping_period_s(self) -> float | None:
        return None if self.interval_s is None else self.interval_s / 2

    def should_ping(self, now_s: float, last_ping_s: float | None, healthy: bool) -> bool:
        """Ping when healthy and half the watchdog interval has passed since the last ping."""
        if not healthy or self.interval_s is None:
            return False
        return last_ping_s is None or now_s - last_ping_s >= self.interval_s / 2

    def _is_healthy(self) -> bool:
        try:
            ok = bool(self.healthy())
        except Exception as exc:
            if self._was_healthy is not False:
                log.error("event=watchdog_health_check_failed error=%r", f"{type(exc).__name__}: {exc}")
            ok = False
        if ok != self._was_healthy:
            if ok:
                log.info("event=watchdog_resumed" if self._was_healthy is False else "event=watchdog_feeding")
            elif self._was_healthy is None:
                log.info('event=watchdog_waiting reason="runtime has not ticked yet"')
            else:
                log.error(
                    'event=watchdog_withheld reason="runtime not healthy" '
                    'consequence="systemd restarts scoutd when WatchdogSec passes"'
                )
        self._was_healthy = ok
        return ok

    def check(self, now_s: float | None = None) -> bool:
        """Ping if due and healthy; True when a ping was sent."""
        if not self.active:
            return False
        now = self.clock() if now_s is None else now_s
        healthy = self._is_healthy()
        if not self.should_ping(now, self.last_ping_s, healthy):
            if not healthy:
                self.withheld += 1
            return False
        self.last_ping_s = now
        if self.notifier.watchdog():
            self.pings += 1
            return True
        return False

    def start(self) -> bool:
        """Run checks on a background thread; False (and no thread) when there is no watchdog."""
        if not self.active or self.interval_s is None or self._thread is not None:
            return False
        # Checking four times per interval keeps each ping within 3/4 of the interval even
        # when a check lands just before a ping falls due.
        step_s = self.interval_s / 4
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(step_s,), name="scoutd-watchdog", daemon=True)
        self._thread.start()
        return True

    def _run(self, step_s: float) -> None:
        while not self._stop.is_set():
            self.check()
            self._stop.wait(step_s)

    def stop(self) -> None:
        """Stop the thread (idempotent); pings end, so call it only when shutting down."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()
