"""The control loop: the one owner of the robot link while the runtime runs.

Owns: the tick schedule (absolute deadlines; a late tick is counted and skipped, never
replayed), the connect sequence (controller watchdog, sonar ring, optional odometry zero),
asking the active command source for a command, passing it through the safety layer, sending
exactly one motion command per tick, fanning the resulting ``Tick`` out to listeners, and
riding out link loss: a stale link (no intact reply for ``link_stale_s``, whatever the driver's
resends) stops the robot until intact replies return, with no person needed; a stale stretch
longer than ``link_latch_after_s``, an unplug or a reconnect latch the stop until re-armed.
Must never: speak bytes (the driver does), decide motion itself (sources and safety do),
know whether the robot is simulated, or read the wall clock.

Time comes from a clock object with ``now()`` (monotonic seconds) and ``sleep(dt_s)``; on a
real robot that is ``SystemClock``, in a simulation with virtual time it is the simulation's
clock, so the same loop runs faster than real time in tests.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from drivers.scout import ReconnectPolicy
from firmware_proto.errors import LinkError, ReplyTimeoutError, ScoutError
from firmware_proto.messages import STANDARD_SONAR_ORDER
from firmware_proto.state import ScoutState
from scoutd.runtime.safety import SafetyDecision, SafetyEvent, SafetyLayer, WheelCommand

log = logging.getLogger("scoutd.loop")

#: The wire limit at 38400 baud: a VM exchange (12 + 48 bytes) takes 15.6 ms (§14).
WIRE_LIMIT_HZ = 64.0
#: The window of the driver's resend rate shown by `scoutctl status` and `watch`.
RESEND_WINDOW_S = 60.0


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, dt_s: float) -> None: ...


class SystemClock:
    """Monotonic time and real sleeping."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            time.sleep(dt_s)


@dataclass(frozen=True)
class SourceOutput:
    """What a command source says this tick.

    ``command`` None means "nothing fresh" (the safety layer's command timeout takes over);
    ``joystick`` is the raw input for the recording; ``annotations`` carries anything the
    source knows that the runtime must record but never act on (in simulation: the true pose
    and the demonstrator's ground-truth label); ``control`` carries episode-control requests
    ("next", "rerecord", "stop").
    """

    command: WheelCommand | None = None
    joystick: Mapping[str, Any] | None = None
    annotations: Mapping[str, Any] = field(default_factory=dict)
    control: frozenset[str] = frozenset()


class CommandSource(Protocol):
    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput: ...


class IdleSource:
    """No motion: the robot stays stopped."""

    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        return SourceOutput()


@dataclass(frozen=True)
class Tick:
    """One control step, as handed to every listener (immutable)."""

    index: int
    #: Loop-clock time the tick was scheduled for, and when it actually ran.
    scheduled_s: float
    host_monotonic_s: float
    #: The state the controller returned for this tick's command; None while the link is down.
    state: ScoutState | None
    #: Wheel speeds sent (right, left) in 0.1 in/s; None when nothing could be sent.
    command: tuple[int, int] | None
    source: str
    joystick: Mapping[str, Any] | None
    annotations: Mapping[str, Any]
    control: frozenset[str]
    events: tuple[SafetyEvent, ...]
    latched: str | None
    #: Ticks skipped just before this one because the loop ran late.
    skipped_before: int = 0


class Listener(Protocol):
    def on_tick(self, tick: Tick) -> None: ...


@dataclass(frozen=True)
class ConnectSettings:
    """What the loop configures on every (re)connect."""

    watchdog_s: int = 1
    sonar_rate_4ms: int = 15
    sonar_order: Sequence[int] = STANDARD_SONAR_ORDER
    zero_odometry: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.watchdog_s, int) and 0 <= self.watchdog_s <= 255):
            raise ValueError(f"watchdog_s must be a whole number of seconds 0..255, got {self.watchdog_s!r}")
        if not (isinstance(self.sonar_rate_4ms, int) and 1 <= self.sonar_rate_4ms <= 255):
            raise ValueError(f"sonar_rate_4ms must be 1..255 (x 4 ms), got {self.sonar_rate_4ms!r}")


@dataclass
class LoopStats:
    ticks: int = 0
    late_ticks: int = 0
    link_errors: int = 0
    reply_timeouts: int = 0
    reconnects: int = 0
    listener_errors: int = 0
    #: Stale stretches that ended by themselves (no re-arm needed), and those that latched.
    stale_recovered: int = 0
    stale_latched: int = 0
    started_s: float | None = None
    last_tick_s: float | None = None

    def achieved_rate_hz(self) -> float:
        if self.ticks < 2 or self.started_s is None or self.last_tick_s is None:
            return 0.0
        span = self.last_tick_s - self.started_s
        return (self.ticks - 1) / span if span > 0 else 0.0


class LoopError(RuntimeError):
    """The loop stopped because of an unhandled error; ``__cause__`` holds it."""


class ControlLoop:
    """Run the robot at ``rate_hz`` through ``safety``, one motion command per tick.

    ``driver`` is a ``drivers.scout.ScoutDriver`` (or anything with the same calls).
    ``on_error(listener, exc)`` is told about every listener exception; a listener that
    raises is dropped after ``max_listener_errors`` and the loop carries on without it,
    except when ``on_error`` re-raises, which stops the loop (the error is kept in
    ``failure`` for the supervisor).
    """

    def __init__(
        self,
        driver,
        safety: SafetyLayer,
        *,
        rate_hz: float = 10.0,
        clock: Clock | None = None,
        connect: ConnectSettings | None = None,
        link_stale_s: float = 0.2,
        link_latch_after_s: float = 1.0,
        reconnect_initial_s: float = 0.1,
        reconnect_max_s: float = 2.0,
        on_error: Callable[[object, BaseException], None] | None = None,
    ) -> None:
        if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= WIRE_LIMIT_HZ):
            raise ValueError(
                f"rate_hz must be above 0 and at most the wire limit {WIRE_LIMIT_HZ:g} Hz, got {rate_hz!r}"
            )
        self.driver = driver
        self.safety = safety
        self.period_s = 1.0 / rate_hz
        self.rate_hz = rate_hz
        self.clock = clock or SystemClock()
        self.connect_settings = connect or ConnectSettings()
        if not (isinstance(link_stale_s, (int, float)) and 0 < link_stale_s <= link_latch_after_s):
            raise ValueError(
                f"link_stale_s must be above 0 and at most link_latch_after_s ({link_latch_after_s!r}), "
                f"got {link_stale_s!r}"
            )
        self.link_stale_s = link_stale_s
        self.link_latch_after_s = link_latch_after_s
        self._reconnect_initial_s = reconnect_initial_s
        self._reconnect_max_s = reconnect_max_s
        self._on_error = on_error
        self._listeners: list[Listener] = []
        self._source: CommandSource = IdleSource()
        self._stop = threading.Event()
        self.stats = LoopStats()
        self.failure: BaseException | None = None
        self._last_state: ScoutState | None = None
        self._last_reply_s: float | None = None
        self._link_up = False
        self._next_reconnect_s = 0.0
        self._reconnect_delay_s = reconnect_initial_s
        self._pending_events: list[SafetyEvent] = []
        self._index = 0
        self._shut_down = False
        self._last_source_error: str | None = None
        self._stale = False
        self._stale_latched = False
        self._was_latched = False
        self._resends_seen = 0
        self._resend_times: deque[tuple[float, int]] = deque()

    # -- wiring --------------------------------------------------------------------------
    def add_listener(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def set_source(self, source: CommandSource | None) -> None:
        """Make ``source`` the one source of motion (None: idle)."""
        self._source = source or IdleSource()

    @property
    def source(self) -> CommandSource:
        return self._source

    @property
    def last_state(self) -> ScoutState | None:
        return self._last_state

    def note_event(self, event: SafetyEvent) -> None:
        """Queue a runtime event (e.g. from the monitor) for the next tick's listeners."""
        self._pending_events.append(event)

    # -- connect ---------------------------------------------------------------------------
    def connect(self) -> ScoutState:
        """Configure the controller: watchdog, sonar ring, odometry. Raises ScoutError."""
        s = self.connect_settings
        self.driver.set_watchdog(s.watchdog_s)
        state = self.driver.configure_sonar(s.sonar_rate_4ms, tuple(s.sonar_order))
        if s.zero_odometry:
            state = self.driver.zero_odometry()
        self._link_up = True
        self._last_state = state
        self._last_reply_s = self.clock.now()
        return state

    def zero_odometry(self) -> ScoutState | None:
        """ZR between ticks (e.g. at an episode start), from the loop's own thread."""
        if not self._link_up:
            return None
        try:
            state = self.driver.zero_odometry()
        except LinkError as exc:
            self._link_down(self.clock.now(), self._pending_events, exc)
            return None
        except ScoutError as exc:  # no intact reply (line noise), a NAK: the odometry is as it was
            log.warning("event=zero_odometry_failed error=%r", str(exc))
            self._pending_events.append(SafetyEvent("zero_odometry_failed", self.clock.now(), {"error": str(exc)}))
            return None
        self._last_state = state
        return state

    # -- running ----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the loop to finish after the current tick (thread-safe, idempotent)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(
        self,
        duration_s: float | None = None,
        *,
        connect: bool = True,
        until: Callable[[Tick], bool] | None = None,
        shutdown: bool = True,
    ) -> LoopStats:
        """Tick until ``duration_s`` (loop clock), ``until(tick)`` is true, or ``request_stop``.

        With ``shutdown`` (the default) it ends by sending zero speed (when the link is up) and
        stopping the listeners; a caller running several phases passes False and calls
        ``shutdown()`` itself. Any exception shuts down regardless.
        """
        clean = False
        try:
            if connect:
                self.connect()
            start = self.clock.now()
            deadline = start
            while not self._stop.is_set():
                if duration_s is not None and deadline - start >= duration_s - 1e-9:
                    break
                now = self.clock.now()
                if now < deadline:
                    self.clock.sleep(deadline - now)
                    now = self.clock.now()
                skipped = 0
                if now - deadline >= self.period_s:
                    skipped = int((now - deadline) // self.period_s)
                    deadline += skipped * self.period_s
                    self.stats.late_ticks += skipped
                tick = self.step(deadline, skipped)
                deadline += self.period_s
                if until is not None and until(tick):
                    break
            clean = True
        except BaseException as exc:
            self.failure = exc
            raise
        finally:
            if shutdown or not clean:
                self.shutdown()
        return self.stats

    def step(self, scheduled_s: float | None = None, skipped_before: int = 0) -> Tick:
        """Run exactly one tick now."""
        now = self.clock.now()
        scheduled = now if scheduled_s is None else scheduled_s
        events: list[SafetyEvent] = self._pending_events
        self._pending_events = []
        if not self._link_up:
            self._try_reconnect(now, events)
        output = self._poll_source(now)
        decision: SafetyDecision = self.safety.filter(now, output.command, self._last_state)
        events.extend(decision.events)
        sent: tuple[int, int] | None = None
        state: ScoutState | None = None
        if self._link_up:
            right, left = int(decision.cmd.right), int(decision.cmd.left)
            try:
                if decision.latched is not None and not self._was_latched:
                    # A stop just latched: the drive's own stop (ST on the Scout controller;
                    # zero velocity then idle on a CAN drive) instead of a zero VM.
                    state = self.driver.stop()
                else:
                    state = self.driver.drive_wheels(right, left)
                sent = (right, left)
                replied_s = self.clock.now()
                if self._stale:
                    self._end_stale(replied_s)
                self._last_reply_s = replied_s
            except ReplyTimeoutError as exc:
                sent = (right, left)  # written, but unanswered
                self.stats.reply_timeouts += 1
                self._check_stale(self.clock.now(), events, exc)
            except LinkError as exc:
                self._link_down(self.clock.now(), events, exc)
            except ScoutError as exc:  # NAK, wrong reply, decode error: not this tick's state
                log.warning("event=bad_reply error=%r", str(exc))
                events.append(SafetyEvent("bad_reply", now, {"error": str(exc)}))
        if state is not None:
            self._last_state = state
        self._note_resends(now)
        if sent is not None:
            self._was_latched = decision.latched is not None
        self.stats.ticks += 1
        if self.stats.started_s is None:
            self.stats.started_s = now
        self.stats.last_tick_s = now
        source = decision.source if sent is not None else "safety"
        tick = Tick(
            self._index,
            scheduled,
            now,
            state,
            sent,
            source,
            output.joystick,
            dict(output.annotations),
            output.control,
            tuple(events),
            self.safety.latched,
            skipped_before,
        )
        self._index += 1
        self._fan_out(tick)
        return tick

    def _poll_source(self, now: float) -> SourceOutput:
        try:
            return self._source.poll(now, self._last_state)
        except Exception as exc:  # a faulty source must stop the robot, not the loop
            message = f"{type(exc).__name__}: {exc}"
            if message != self._last_source_error:  # one event per distinct failure, not one per tick
                self._last_source_error = message
                log.error("event=source_error error=%r", message)
                self._pending_events.append(SafetyEvent("source_error", now, {"error": message}))
                self.safety.stop_request(now, f"command source failed: {message}")
            return SourceOutput()

    def _check_stale(self, now: float, events: list[SafetyEvent], exc: BaseException) -> None:
        silent_s = None if self._last_reply_s is None else now - self._last_reply_s
        if not self._stale and (silent_s is None or silent_s >= self.link_stale_s):
            self._stale = True
            self.safety.link_stale(now)  # the robot stops; lifted when intact replies return
            events.append(SafetyEvent("link_stale", now, {"error": str(exc)}))
            log.warning("event=link_stale error=%r", str(exc))
        if self._stale and not self._stale_latched and (silent_s is None or silent_s >= self.link_latch_after_s):
            self._latch_stale(now)

    def _latch_stale(self, now: float) -> None:
        """The stale stretch outlasted ``link_latch_after_s``: from here on it takes a re-arm."""
        self._stale_latched = True
        self.stats.stale_latched += 1
        self.safety.link_lost(now)  # its "link_lost" event comes with the next decision
        log.error(
            "event=link_lost after=stale silent_s=%.2f",
            now - (self._last_reply_s if self._last_reply_s is not None else now),
        )

    def _end_stale(self, now: float) -> None:
        """Intact replies are back after a stale stretch: the stop is lifted, unless it latched
        (here too when the stretch turned out longer than ``link_latch_after_s``)."""
        if (
            not self._stale_latched
            and self._last_reply_s is not None
            and now - self._last_reply_s >= self.link_latch_after_s
        ):
            self._latch_stale(now)
        if not self._stale_latched:
            self.stats.stale_recovered += 1
        self._stale = self._stale_latched = False
        self.safety.link_restored(now)  # queues "link_restored" for the next decision
        log.info("event=link_restored after=stale latched=%s", self.safety.latched)

    def _note_resends(self, now: float) -> None:
        # A CAN drive (and a test's fake driver) keeps no resend count: it never resends.
        resends = getattr(getattr(self.driver, "counters", None), "resends", 0)
        if resends != self._resends_seen:
            self._resend_times.append((now, resends - self._resends_seen))
            self._resends_seen = resends
        while self._resend_times and self._resend_times[0][0] <= now - RESEND_WINDOW_S:
            self._resend_times.popleft()

    def resends_per_min(self) -> int:
        """Commands the driver sent again over the last minute: a failing cable shows here
        (as a rising count) well before its replies stop for long enough to stop the robot."""
        return sum(n for _, n in tuple(self._resend_times))

    def _link_down(self, now: float, events: list[SafetyEvent], exc: BaseException) -> None:
        self._link_up = False
        self._stale = self._stale_latched = False  # an unplug latches on its own
        self.stats.link_errors += 1
        self.safety.link_lost(now)  # its "link_lost" event comes with the next decision
        events.append(SafetyEvent("link_down", now, {"error": str(exc)}))
        self._next_reconnect_s = now + self._reconnect_delay_s
        log.error("event=link_down error=%r", str(exc))

    def _try_reconnect(self, now: float, events: list[SafetyEvent]) -> None:
        if now < self._next_reconnect_s:
            return
        try:
            self.driver.reconnect(
                ReconnectPolicy(
                    max_attempts=1,
                    deadline_s=None,
                    initial_delay_s=self._reconnect_initial_s,
                    max_delay_s=self._reconnect_max_s,
                )
            )
            self.connect()
        except ScoutError as exc:
            self._reconnect_delay_s = min(self._reconnect_delay_s * 2, self._reconnect_max_s)
            self._next_reconnect_s = now + self._reconnect_delay_s
            log.info("event=reconnect_failed retry_in_s=%.2f error=%r", self._reconnect_delay_s, str(exc))
            return
        self.stats.reconnects += 1
        self._reconnect_delay_s = self._reconnect_initial_s
        self.safety.link_restored(now)  # queues "link_restored" for the next decision
        log.info("event=link_restored latched=%s", self.safety.latched)

    def _fan_out(self, tick: Tick) -> None:
        for listener in list(self._listeners):
            try:
                listener.on_tick(tick)
            except Exception as exc:
                self.stats.listener_errors += 1
                log.error("event=listener_error listener=%s error=%r", type(listener).__name__, str(exc))
                if self._on_error is None:
                    raise LoopError(f"listener {type(listener).__name__} failed: {exc}") from exc
                self._on_error(listener, exc)

    def shutdown(self) -> None:
        """Zero speed first, then stop the listeners (they flush). Idempotent."""
        if self._shut_down:
            return
        self._shut_down = True
        if self._link_up:
            try:
                self.driver.drive_wheels(0, 0)
            except ScoutError as exc:
                log.warning("event=final_stop_failed error=%r", str(exc))
        for listener in list(self._listeners):
            stop = getattr(listener, "stop", None)
            if stop is None:
                continue
            try:
                stop()
            except Exception as exc:
                log.error("event=listener_stop_error listener=%s error=%r", type(listener).__name__, str(exc))
                if self.failure is None:
                    self.failure = exc
