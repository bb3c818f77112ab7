"""The safety layer between every command source (teleop, policy) and the wire.

Owns: the rules that turn a requested wheel command into one that is safe to send this tick:
command timeout, rejection of non-finite values, speed clamping, the acceleration limit, and
the latched stops (bumper, e-stop, link loss, operator stop) with their explicit reset; and
the `SafetyEvent` record of each intervention. Must never: do I/O, read a clock (the caller
passes monotonic seconds, so a wall-clock step cannot matter), or let a non-integer,
non-finite, out-of-limit or unencodable value out.

Decisions worth knowing:

* Stopping is never slowed: the acceleration limit applies only when a wheel speeds up or
  reverses. A wheel asked to go slower in the same direction, or to stop, gets it at once;
  a reversal first drops that wheel to 0 and then ramps. The controller's own AC ramp still
  shapes the physical deceleration.
* ``requested=None`` (no fresh command this tick) repeats the last accepted command until
  ``command_timeout_s`` has passed since it arrived; then zero, with one "command_timeout"
  event per silence. A rejected (non-finite) command counts as fresh but commands zero.
* A latch discards the held command, so after `reset` the robot waits for a fresh one.
* A stale link (`link_stale`: no intact reply for the loop's threshold) stops the robot under
  the link-loss latch, but provisionally: `link_restored` lifts it without a person, so line
  noise never needs a re-arm. `link_lost` (an unplug, a reconnect, or a stale stretch that
  outlasted the loop's ``link_latch_after_s``) makes it a latch that only `reset` clears.
* With no robot state yet (``state=None``) only zero is allowed: bumper and e-stop unknown.
* Gaps between `filter` calls longer than ``max_accel_dt_s`` count as that long for the
  acceleration limit, so a stalled loop cannot release a speed step when it resumes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from firmware_proto.units import DEFAULT_ACCELERATION, DEFAULT_MAX_WHEEL_SPEED, S16_MAX

COMMAND_SOURCES = frozenset({"human", "policy", "safety"})

LATCH_BUMPER = "bumper"
LATCH_ESTOP = "estop"
LATCH_LINK_LOST = "link_lost"
LATCH_OPERATOR = "operator_stop"


class ResetRefusedError(RuntimeError):
    """`SafetyLayer.reset` was refused; the message says why and what to do."""


class SafetyStateView(Protocol):
    """The part of the robot state the safety layer reads (ScoutState satisfies it).

    Read-only properties, so a frozen state (or one computing the flag) matches too."""

    @property
    def bumper(self) -> int: ...

    @property
    def emergency_stop(self) -> bool: ...


@dataclass(frozen=True)
class WheelCommand:
    """Wheel speeds (right, left) in 0.1 in/s and who asked for them.

    Values are whatever a source produced (possibly NaN from a policy); only the output of
    `SafetyLayer.filter` is guaranteed to be integers within limits.
    """

    right: float
    left: float
    source: str = "human"

    def __post_init__(self) -> None:
        if self.source not in COMMAND_SOURCES:
            raise ValueError(f"WheelCommand.source must be one of {sorted(COMMAND_SOURCES)}, got {self.source!r}")


ZERO_COMMAND = WheelCommand(0, 0, "safety")


@dataclass(frozen=True)
class SafetyEvent:
    """One intervention of the safety layer, at monotonic ``time_s``, for the recorder."""

    kind: str
    time_s: float
    detail: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SafetyDecision:
    """What to send this tick: ``cmd`` holds integers within the configured limits.

    ``source`` is the requester's ("human"/"policy") when its command passed (possibly
    clamped or ramped), else "safety"; ``latched`` is the first active latch reason or None.
    """

    cmd: WheelCommand
    source: str
    events: tuple[SafetyEvent, ...]
    latched: str | None


def _require(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        raise ValueError(f"SafetyConfig.{name} must be {expected}, got {value!r}")


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety layer; wheel figures in firmware units (0.1 in/s, 0.1 in/s^2)."""

    command_timeout_s: float = 0.5
    max_wheel_speed: int = DEFAULT_MAX_WHEEL_SPEED
    max_wheel_accel: float = DEFAULT_ACCELERATION
    max_accel_dt_s: float = 0.25

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "max_wheel_accel", "max_accel_dt_s"):
            value = getattr(self, name)
            _require(
                _is_number(value) and math.isfinite(value) and value > 0,
                name,
                value,
                "a finite number above 0",
            )
        speed = self.max_wheel_speed
        _require(
            isinstance(speed, int) and not isinstance(speed, bool) and 0 < speed <= S16_MAX,
            "max_wheel_speed",
            speed,
            f"an integer 1..{S16_MAX} (0.1 in/s; larger cannot be encoded)",
        )


def _finite_pair(requested: WheelCommand) -> tuple[float, float] | None:
    try:
        right, left = float(requested.right), float(requested.left)
    except (TypeError, ValueError):
        return None
    if math.isfinite(right) and math.isfinite(left):
        return right, left
    return None


def _ramp(current: float, target: int, max_step: float) -> float:
    """One wheel toward ``target``: slowing and stopping at once, speeding up by ``max_step``."""
    if target == 0 or (current * target > 0 and abs(target) <= abs(current)):
        return float(target)
    base = current if current * target > 0 else 0.0  # a reversal brakes to 0 first
    if abs(target - base) <= max_step:
        return float(target)
    return base + math.copysign(max_step, target)


class SafetyLayer:
    """Filters one requested command per control tick into a safe one.

    Thread-safe: `stop_request`, `link_lost` and `reset` may come from another thread (the
    control socket) while the loop calls `filter`. Events raised outside `filter` are also
    delivered in the next decision, so the recorder sees every event exactly once.
    """

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()
        self._lock = threading.Lock()
        self._last_now_s: float | None = None
        self._held: tuple[int, int, str] | None = None
        self._last_fresh_s: float | None = None
        self._timeout_reported = False
        self._state_unknown_reported = False
        self._output = (0.0, 0.0)
        self._latches: dict[str, SafetyEvent] = {}
        self._link_down = False
        #: The link-loss latch is only the provisional stop of a stale link (see `link_stale`).
        self._link_stale_only = False
        self._bumper = 0
        self._emergency_stop = False
        self._pending: list[SafetyEvent] = []

    @property
    def latched(self) -> str | None:
        with self._lock:
            return self._first_latch()

    def _first_latch(self) -> str | None:
        return next(iter(self._latches), None)

    def filter(
        self,
        now_s: float,
        requested: WheelCommand | None,
        state: SafetyStateView | None,
    ) -> SafetyDecision:
        """The command to send at monotonic time ``now_s``.

        Raises ValueError if ``now_s`` is not finite or is earlier than the previous call's.
        """
        if not (_is_number(now_s) and math.isfinite(now_s)):
            raise ValueError(f"filter needs finite monotonic seconds, got now_s={now_s!r}")
        with self._lock:
            if self._last_now_s is not None and now_s < self._last_now_s:
                raise ValueError(
                    f"now_s went backwards ({now_s} after {self._last_now_s}); pass time.monotonic() seconds"
                )
            dt = 0.0 if self._last_now_s is None else now_s - self._last_now_s
            self._last_now_s = now_s
            events, self._pending = self._pending, []
            self._observe_state(now_s, state, events)
            self._take_request(now_s, requested, events)
            source = "safety"
            target = (0, 0)
            if self._latches:
                self._held = None
            elif state is None:
                if not self._state_unknown_reported:
                    self._state_unknown_reported = True
                    events.append(SafetyEvent("state_unknown", now_s))
            elif self._held is not None:
                target, source = (self._held[0], self._held[1]), self._held[2]
            max_step = self.config.max_wheel_accel * min(dt, self.config.max_accel_dt_s)
            self._output = (
                _ramp(self._output[0], target[0], max_step),
                _ramp(self._output[1], target[1], max_step),
            )
            right, left = int(self._output[0]), int(self._output[1])
            return SafetyDecision(
                cmd=WheelCommand(right, left, source),
                source=source,
                events=tuple(events),
                latched=self._first_latch(),
            )

    def _observe_state(self, now_s: float, state: SafetyStateView | None, events: list[SafetyEvent]) -> None:
        if state is None:
            return
        self._state_unknown_reported = False
        self._bumper = int(state.bumper)
        self._emergency_stop = bool(state.emergency_stop)
        if self._bumper != 0:
            self._latch(LATCH_BUMPER, "bumper_latched", now_s, {"bumper": self._bumper}, events)
        if self._emergency_stop:
            self._latch(LATCH_ESTOP, "estop_latched", now_s, {}, events)

    def _latch(
        self,
        reason: str,
        kind: str,
        now_s: float,
        detail: Mapping[str, Any],
        events: list[SafetyEvent],
    ) -> SafetyEvent | None:
        if reason in self._latches:
            return None
        event = SafetyEvent(kind, now_s, dict(detail))
        self._latches[reason] = event
        self._held = None
        events.append(event)
        return event

    def _take_request(self, now_s: float, requested: WheelCommand | None, events: list[SafetyEvent]) -> None:
        if requested is None:
            silent_for = None if self._last_fresh_s is None else now_s - self._last_fresh_s
            if silent_for is not None and silent_for > self.config.command_timeout_s:
                if not self._timeout_reported:
                    self._timeout_reported = True
                    last = self._held
                    events.append(
                        SafetyEvent(
                            "command_timeout",
                            now_s,
                            {
                                "silent_s": silent_for,
                                "last_command": None if last is None else [last[0], last[1]],
                                "last_source": None if last is None else last[2],
                            },
                        )
                    )
                self._held = None
            return
        self._last_fresh_s = now_s
        self._timeout_reported = False
        pair = _finite_pair(requested)
        if pair is None:
            events.append(
                SafetyEvent(
                    "nonfinite_command",
                    now_s,
                    {
                        "right": repr(requested.right),
                        "left": repr(requested.left),
                        "source": requested.source,
                    },
                )
            )
            self._held = (0, 0, "safety")
            return
        limit = self.config.max_wheel_speed
        right = max(-limit, min(limit, int(pair[0])))
        left = max(-limit, min(limit, int(pair[1])))
        if abs(pair[0]) > limit or abs(pair[1]) > limit:
            events.append(
                SafetyEvent(
                    "speed_clamped",
                    now_s,
                    {
                        "requested": [pair[0], pair[1]],
                        "clamped": [right, left],
                        "source": requested.source,
                    },
                )
            )
        self._held = (right, left, requested.source)

    def stop_request(self, now_s: float, reason: str) -> SafetyEvent | None:
        """Latch an operator stop; returns the event, or None if one was already latched."""
        with self._lock:
            return self._latch(LATCH_OPERATOR, "operator_stop", now_s, {"reason": reason}, self._pending)

    def link_stale(self, now_s: float) -> SafetyEvent | None:
        """Stop because no intact reply has come for a while. The stop shows as the link-loss
        latch, but `link_restored` lifts it by itself unless `link_lost` came in between."""
        with self._lock:
            self._link_down = True
            if LATCH_LINK_LOST in self._latches:
                return None
            self._link_stale_only = True
            return self._latch(LATCH_LINK_LOST, "link_stale_stop", now_s, {}, self._pending)

    def link_lost(self, now_s: float) -> SafetyEvent | None:
        """Latch a stop because the robot link failed; it outlives the reconnect until `reset`.
        A provisional stale-link stop becomes this latch (with its own "link_lost" event)."""
        with self._lock:
            self._link_down = True
            if self._link_stale_only:
                self._link_stale_only = False
                del self._latches[LATCH_LINK_LOST]
            return self._latch(LATCH_LINK_LOST, "link_lost", now_s, {}, self._pending)

    def link_restored(self, now_s: float) -> None:
        """The link is back. A provisional stale-link stop is lifted ("link_stale_cleared");
        a link-loss latch stays until `reset`, which is now allowed."""
        with self._lock:
            if self._link_down:
                self._link_down = False
                self._pending.append(SafetyEvent("link_restored", now_s))
            if self._link_stale_only:
                self._link_stale_only = False
                del self._latches[LATCH_LINK_LOST]
                self._pending.append(SafetyEvent("link_stale_cleared", now_s))

    def reset(self, now_s: float) -> SafetyEvent:
        """Clear every latch and re-arm; the robot then waits for a fresh command.

        Raises `ResetRefusedError` while the cause is still present: a pressed bumper, a
        pressed e-stop (both as last reported by the robot), or a link that is still down.
        """
        with self._lock:
            if self._bumper != 0:
                raise ResetRefusedError(
                    f"cannot reset: bumper still pressed (zones 0b{self._bumper:06b}); "
                    "move the robot clear of the obstacle first"
                )
            if self._emergency_stop:
                raise ResetRefusedError("cannot reset: the emergency stop is still pressed; release it first")
            if self._link_down:
                raise ResetRefusedError("cannot reset: the robot link is still down; wait for it to reconnect")
            cleared = list(self._latches)
            self._latches.clear()
            self._link_stale_only = False
            self._held = None
            self._last_fresh_s = None
            self._timeout_reported = False
            event = SafetyEvent("reset", now_s, {"cleared": cleared})
            self._pending.append(event)
            return event
