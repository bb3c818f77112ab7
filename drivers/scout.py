"""The host-side client of the Scout controller.

Owns: the transaction model (one command at a time: drain stale input, send, wait for the
reply within the command's deadline, accept only an intact frame of the command's own type;
a command whose repetition is harmless is sent again at once when its reply is damaged or
missing, within the same deadline),
the robot-terms API on top of it, the link counters, and reconnecting after the link is lost.
Must never: decide what the robot should do (no re-sending of motion after a reconnect, never a
second PR or positional MV, no
clamping of speeds: that is the runtime's safety layer), parse bytes itself (``firmware_proto``
does), import ``sim_backend``, or read the wall clock.

Stricter than the Nomadic client (protocol reference §4): a reply of another type raises
``WrongReplyError``, a NAK raises ``NakError``, a frame that fails its checks is counted and
never accepted, and a missing reply raises ``ReplyTimeoutError`` instead of leaving stale state.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

from drivers.link import DEFAULT_BAUD, SerialLink, Tap
from firmware_proto import codecs, units
from firmware_proto import messages as msg
from firmware_proto.errors import (
    DecodeError,
    EncodeError,
    FrameError,
    LinkError,
    NakError,
    ReplyTimeoutError,
    WrongReplyError,
)
from firmware_proto.framing import DEFAULT_MAX_LENGTH, Frame, FrameFinder
from firmware_proto.messages import STANDARD_SONAR_ORDER, MessageType
from firmware_proto.state import SONAR_COUNT, STATE_PAYLOAD_SIZE, ScoutState

#: Watchdog the driver arms on every connect (§14: power-on value is 0, the host must set it).
DEFAULT_WATCHDOG_S = 1
#: Frame overhead: START, LENGTH (2), TYPE, CHECKSUM, END.
_FRAME_OVERHEAD = 6
#: Whole-frame size of each reply the driver asks for; used only to know how long the rest of a
#: reply needs on the wire, never to validate it (the frame finder does that).
_REPLY_FRAME_SIZE = {
    **{t: STATE_PAYLOAD_SIZE + _FRAME_OVERHEAD for t in msg.STATE_REPLY_TYPES},
    MessageType.GET_SN: SONAR_COUNT + 4 + _FRAME_OVERHEAD,
    MessageType.GET_RC: 8 + _FRAME_OVERHEAD,
    MessageType.GET_RV: 6 + _FRAME_OVERHEAD,
    MessageType.GET_RA: 6 + _FRAME_OVERHEAD,
    MessageType.GET_BP: 7 + _FRAME_OVERHEAD,
}

#: Commands sent again at once when their reply is damaged or missing: each leaves the
#: controller in the same state however often it arrives (a speed, a stop, a query, a setting,
#: an odometry redefinition). Never PR, PA or an MV with a position axis: a second one moves the
#: robot twice as far. CONF_SER is left out too: once taken, the controller listens at another
#: rate and the repetition can only be noise to it.
RESENDABLE_TYPES = frozenset(
    {
        MessageType.VM,
        MessageType.GS,
        MessageType.ST,
        MessageType.LP,
        MessageType.ZR,
        MessageType.DP,
        MessageType.DA,
        MessageType.CONF_TM,
        MessageType.CONF_SN,
        MessageType.GET_SN,
        MessageType.GET_RC,
        MessageType.GET_RV,
        MessageType.GET_RA,
        MessageType.GET_BP,
    }
)
_POSITION_MODES = frozenset({msg.MVMode.PR, msg.MVMode.PA})
#: Sends of one command at most (the first and two resends): three VM exchanges at 38400 baud
#: take about 50 ms of wire time, so they fit in one 100 ms tick with room for the rest of it.
MAX_SENDS = 3
#: How long one send waits for the first byte of its reply before the next is sent: the
#: exchange's wire time times this, plus ``SEND_SLACK_S`` for the controller's turnaround and
#: host scheduling.
#: A reply that is merely late is harmless (it is drained before the next command).
SEND_WIRE_FACTOR = 1.5
SEND_SLACK_S = 0.005
#: After bytes without an intact reply, a send gives up when nothing more has come this long past
#: where the reply should have ended (its expected size, at the wire's pace). A controller streams
#: a reply without a pause; an emulator sharing a loaded host's two cores (or a test's GIL) can
#: stall for a scheduling slice, and a resend into the rest of a late reply only doubles it.
REPLY_STALL_S = 0.02
#: Sends in a row that drew no byte at all before the driver keeps the line quiet for the
#: controller's frame gap (``ReplyTimeouts.controller_frame_gap_s``). One silent send is most
#: often a command the controller dropped (a damaged byte failed its checksum), and a resend at
#: once mends it. Two in a row mean the controller is likely still counting the bytes a damaged
#: LENGTH claims: a damaged high byte claims up to 4 KB, over a second of wire at 38400 baud,
#: and every resend only feeds that claim. Silence is what ends it: the controller abandons a
#: partial frame after its frame gap and rescans what followed (resends included).
QUIET_AFTER_SILENT_SENDS = 2


def is_resendable(command: msg.Message) -> bool:
    """Whether sending ``command`` twice leaves the robot as sending it once would."""
    if isinstance(command, msg.MV):
        return not {command.right_mode, command.left_mode, command.unused_mode} & _POSITION_MODES
    return command.frame_type in RESENDABLE_TYPES


#: Reads spent discarding stale input before a command; what keeps arriving after them is left
#: to the frame finder, which never takes a frame of the wrong type as the reply.
_MAX_DRAIN_READS = 8

_TYPE_NAMES = {v: k for k, v in vars(MessageType).items() if not k.startswith("_")}


def type_name(frame_type: int) -> str:
    return _TYPE_NAMES.get(frame_type, f"type {frame_type}")


@dataclass(frozen=True)
class ReplyTimeouts:
    """How long each command may take to answer, in seconds (protocol reference §1.3)."""

    default_s: float = 1.0
    #: ZR may take up to two minutes on a real controller (PLAYER-ND, ISR-ND, RWI).
    zero_odometry_s: float = 120.0
    special_s: float = 30.0
    #: WS answers after its own timeout at the latest; this is the margin on top of it.
    wait_stopped_margin_s: float = 1.0
    #: The silence after which the controller gives up a partial frame and rescans the bytes
    #: behind its start (the emulator's ``ControllerConfig.frame_gap_timeout_s``). The driver
    #: keeps the line this quiet after ``QUIET_AFTER_SILENT_SENDS`` unanswered sends.
    controller_frame_gap_s: float = 0.1

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ReplyTimeouts.{name} must be a positive number of seconds, got {value!r}")

    def for_command(self, command: msg.Message) -> float:
        if isinstance(command, msg.WS):
            return command.timeout_s + self.wait_stopped_margin_s
        if isinstance(command, msg.ZR):
            return self.zero_odometry_s
        if isinstance(command, msg.SPECIAL):
            return self.special_s
        return self.default_s


@dataclass(frozen=True)
class ReconnectPolicy:
    """Exponential back-off between re-open attempts; stops at whichever limit comes first."""

    initial_delay_s: float = 0.05
    max_delay_s: float = 2.0
    #: ``None``: no limit on the number of attempts.
    max_attempts: int | None = None
    #: ``None``: no time limit. Measured on the monotonic clock from the first attempt.
    deadline_s: float | None = 30.0

    def __post_init__(self) -> None:
        if not (0 < self.initial_delay_s <= self.max_delay_s):
            raise ValueError(
                "ReconnectPolicy needs 0 < initial_delay_s <= max_delay_s, got "
                f"{self.initial_delay_s} and {self.max_delay_s}"
            )
        if self.max_attempts is not None and self.max_attempts < 1:
            raise ValueError(f"ReconnectPolicy.max_attempts must be at least 1, got {self.max_attempts}")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ValueError(f"ReconnectPolicy.deadline_s must be positive, got {self.deadline_s}")


@dataclass(frozen=True)
class LinkCounters:
    """A snapshot of what the link has seen since the driver was opened."""

    transactions: int = 0
    #: Replies accepted (intact, of the right type, decoded).
    frames: int = 0
    #: Candidate frames that failed a framing check (checksum, end byte, length); never accepted.
    bad_frames: int = 0
    resyncs: int = 0
    #: Intact frames of the right type whose payload did not fit it.
    decode_errors: int = 0
    timeouts: int = 0
    naks: int = 0
    wrong_replies: int = 0
    #: Commands sent again because their reply was damaged or missing (``is_resendable`` ones).
    resends: int = 0
    #: Bytes found waiting before a command was sent, and thrown away.
    stale_bytes_drained: int = 0
    link_errors: int = 0
    reconnects: int = 0
    reconnect_attempts: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    tap_errors: int = 0


#: The counters the driver adds up itself: every one of LinkCounters but ``resyncs``, which the
#: frame finder keeps. The byte and tap counts are those of links already closed; the open link
#: keeps its own, and ``counters`` adds them in.
_TALLIED = tuple(f.name for f in fields(LinkCounters) if f.name != "resyncs")


def _finite(value: float, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EncodeError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise EncodeError(f"{name} must be finite, got {value!r}; nothing was sent")
    return v


def _whole(value: object, name: str, unit: str) -> int:
    """An integer field given in firmware units; floats are refused rather than rounded."""
    if isinstance(value, float) and not math.isfinite(value):
        raise EncodeError(f"{name} must be finite, got {value!r}; nothing was sent")
    whole = codecs.whole_number(value)
    if whole is None:
        raise EncodeError(f"{name} must be a whole number of {unit}, got {value!r}; round it first (nothing was sent)")
    return whole


class ScoutDriver:
    """A connection to one Scout controller (real or emulated), usable from several threads.

    Every call that talks to the controller is one transaction and returns fresh data: the
    ``ScoutState`` of the reply, or the typed reply for the GET_* queries. Each may raise:

    * ``EncodeError`` (a ``ValueError``) before anything is sent, for a value that cannot be
      put on the wire;
    * ``LinkError`` when the transport fails; the driver is then down until ``reconnect()``;
    * ``ReplyTimeoutError`` when no intact reply arrives within the command's deadline (for a
      resendable command: to any of its sends);
    * ``NakError`` / ``WrongReplyError`` when the controller answers with a NAK or another type;
    * ``DecodeError`` for an intact reply whose payload does not fit its type.
    """

    def __init__(
        self,
        link: SerialLink,
        *,
        url: str,
        baud: int,
        exclusive: bool,
        timeouts: ReplyTimeouts,
        reconnect_policy: ReconnectPolicy,
        watchdog_s: int | None,
        taps: list[Tap],
    ) -> None:
        self.url = url
        self._baud = baud
        self._exclusive = exclusive
        self.timeouts = timeouts
        self.reconnect_policy = reconnect_policy
        self.watchdog_s = watchdog_s
        self._taps = taps
        self._link: SerialLink | None = link
        self._finder = FrameFinder(max_length=DEFAULT_MAX_LENGTH)
        self._lock = threading.Lock()
        self._reconnect_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._tally = dict.fromkeys(_TALLIED, 0)
        self._closed = False
        self._down_reason: LinkError | None = None
        self._last_state: ScoutState | None = None
        self._last_state_monotonic: float | None = None
        #: Sends in a row, across commands, that drew no byte; and, once there were
        #: ``QUIET_AFTER_SILENT_SENDS``, the monotonic time before which nothing is written.
        self._silent_sends = 0
        self._quiet_until: float | None = None

    # -- life-cycle -------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        url: str,
        *,
        baud: int = DEFAULT_BAUD,
        exclusive: bool = True,
        timeouts: ReplyTimeouts | None = None,
        reconnect_policy: ReconnectPolicy | None = None,
        watchdog_s: int | None = DEFAULT_WATCHDOG_S,
    ) -> ScoutDriver:
        """Open ``url`` (device path, ``socket://``, ``scoutsim://``) and arm the watchdog.

        Sends nothing but CONF_TM ``watchdog_s`` (``None`` sends nothing at all). Raises
        ``LinkError`` for a missing or busy device, or the errors of ``set_watchdog``.
        """
        if watchdog_s is not None:
            _whole(watchdog_s, "watchdog_s", "seconds")
        taps: list[Tap] = []
        link = SerialLink.open(url, baud=baud, exclusive=exclusive, taps=taps)
        driver = cls(
            link,
            url=url,
            baud=baud,
            exclusive=exclusive,
            timeouts=timeouts or ReplyTimeouts(),
            reconnect_policy=reconnect_policy or ReconnectPolicy(),
            watchdog_s=watchdog_s,
            taps=taps,
        )
        try:
            if watchdog_s is not None:
                driver.set_watchdog(watchdog_s)
        except ReplyTimeoutError as exc:
            driver.close()
            raise ReplyTimeoutError(
                f"{url} opened but nothing answered CONF_TM within "
                f"{driver.timeouts.default_s:g} s: is the robot switched on, "
                f"and cabled to this port at {baud} baud?"
            ) from exc
        except BaseException:
            driver.close()
            raise
        return driver

    def close(self) -> None:
        """Close the port. Idempotent; sends nothing (stop the robot first if it moves)."""
        if self._closed:
            return
        self._closed = True
        link = self._link
        if link is not None:
            link.cancel_read()
        with self._lock:
            self._drop_link()

    def __enter__(self) -> ScoutDriver:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def is_connected(self) -> bool:
        return self._link is not None and not self._closed

    @property
    def link(self) -> SerialLink | None:
        """The open transport, or ``None`` while the driver is down."""
        return self._link

    def reconnect(self, policy: ReconnectPolicy | None = None) -> None:
        """Re-open the same URL with exponential back-off, then arm the watchdog again.

        Re-sends no motion: the caller decides when the robot may move again. A port that opens
        but does not answer counts as a failed attempt. Raises ``LinkError`` naming the last
        failure once the policy's attempts or deadline run out, and ``NakError`` /
        ``WrongReplyError`` at once if what answers is not a Scout controller.
        """
        policy = policy or self.reconnect_policy
        with self._reconnect_lock:
            if self._closed:
                raise LinkError(f"the driver for {self.url} is closed; open a new one")
            with self._lock:
                self._drop_link()
            start = time.monotonic()
            delay = policy.initial_delay_s
            attempts = 0
            while True:
                attempts += 1
                self._count(reconnect_attempts=1)
                try:
                    self._try_connect()
                except (LinkError, ReplyTimeoutError) as exc:
                    last_error = exc
                else:
                    self._count(reconnects=1)
                    return
                if policy.max_attempts is not None and attempts >= policy.max_attempts:
                    break
                if policy.deadline_s is not None and time.monotonic() + delay - start > policy.deadline_s:
                    break
                time.sleep(delay)
                delay = min(delay * 2.0, policy.max_delay_s)
            raise LinkError(
                f"could not reconnect to {self.url} after {attempts} attempts over "
                f"{time.monotonic() - start:.1f} s: {last_error}"
            ) from last_error

    def _try_connect(self) -> None:
        link = SerialLink.open(self.url, baud=self._baud, exclusive=self._exclusive, taps=self._taps)
        with self._lock:
            if self._closed:
                link.close()
                raise LinkError(f"the driver for {self.url} was closed while reconnecting")
            self._link = link
            self._down_reason = None
            if self.watchdog_s is None:
                return
            command = msg.CONF_TM(self.watchdog_s)
            try:
                self._transact(command, command.to_bytes())
            except BaseException:
                # Half a connection is none: a silent or refusing controller is not "connected".
                self._drop_link()
                raise

    def _drop_link(self) -> None:
        """Close and forget the link, folding its counts into the totals. Caller holds _lock."""
        link = self._link
        if link is None:
            return
        link.close()
        self._silent_sends, self._quiet_until = 0, None  # a new link starts with a fresh controller parse
        with self._stats_lock:  # one step, so a counters snapshot never counts a link twice
            self._link = None
            self._tally["bytes_in"] += link.bytes_in
            self._tally["bytes_out"] += link.bytes_out
            self._tally["tap_errors"] += link.tap_errors

    # -- observation --------------------------------------------------------------------------
    def add_tap(self, tap: Tap) -> None:
        """Call ``tap(direction, data, t_monotonic)`` with every raw chunk sent ("tx") and
        received ("rx"), before decoding. A tap that raises is logged and counted, not fatal."""
        self._taps.append(tap)

    def remove_tap(self, tap: Tap) -> None:
        self._taps.remove(tap)

    @property
    def counters(self) -> LinkCounters:
        with self._stats_lock:
            t = dict(self._tally)
            link = self._link
            if link is not None:
                t["bytes_in"] += link.bytes_in
                t["bytes_out"] += link.bytes_out
                t["tap_errors"] += link.tap_errors
        return LinkCounters(resyncs=self._finder.counters.resyncs, **t)

    @property
    def last_state(self) -> ScoutState | None:
        """The state of the last accepted state reply (``None`` before the first)."""
        return self._last_state

    @property
    def last_state_monotonic(self) -> float | None:
        """Host monotonic time at which ``last_state`` arrived."""
        return self._last_state_monotonic

    def _count(self, **deltas: int) -> None:
        with self._stats_lock:
            for name, delta in deltas.items():
                self._tally[name] += delta

    # -- the transaction ----------------------------------------------------------------------
    def request(self, command: msg.Message) -> msg.Message:
        """Send one command and return its decoded reply. See the class docstring for errors."""
        frame = command.to_bytes()  # an unencodable value fails here, before the lock or wire
        with self._lock:
            if self._closed:
                raise LinkError(f"the driver for {self.url} is closed; open a new one")
            if self._link is None:
                raise LinkError(
                    f"the link to {self.url} is down ({self._down_reason}); call reconnect()"
                ) from self._down_reason
            return self._transact(command, frame)

    def _transact(self, command: msg.Message, frame: bytes) -> msg.Message:
        """One exchange on the current link. Caller holds ``_lock``."""
        link = self._link
        assert link is not None
        self._count(transactions=1)
        try:
            return self._exchange(
                link,
                frame,
                command.frame_type,
                self.timeouts.for_command(command),
                MAX_SENDS if is_resendable(command) else 1,
            )
        except LinkError as exc:
            self._count(link_errors=1)
            self._down_reason = exc
            self._drop_link()
            raise

    def _exchange(
        self, link: SerialLink, frame: bytes, expected_type: int, timeout_s: float, sends: int
    ) -> msg.Message:
        deadline = time.monotonic() + timeout_s
        reply_size = _REPLY_FRAME_SIZE.get(expected_type, 0)
        # A single send waits the whole deadline; a resendable one gives each send the
        # exchange's wire time (with a margin) unless it is the last.
        send_s = timeout_s
        if sends > 1 and reply_size:
            send_s = (len(frame) + reply_size) * link.byte_time_s * SEND_WIRE_FACTOR + SEND_SLACK_S
        for sent in range(1, sends + 1):
            # A quiet stretch left by earlier sends: a reply to this command arriving in it (the
            # controller's rescan found an earlier send) is taken; anything else was an older
            # command's and is dropped.
            reply = self._keep_quiet(link, expected_type if sent > 1 else None, reply_size, deadline)
            if reply is not None:
                return reply
            if time.monotonic() >= deadline:
                break
            if sent > 1:
                self._count(resends=1)
            self._drain(link)
            self._finder.reset()
            link.write(frame)
            on_wire_s = time.monotonic() + len(frame) * link.byte_time_s
            last = sent == sends
            before = link.bytes_in
            reply = self._await_reply(link, expected_type, reply_size, deadline, None if last else send_s)
            if link.bytes_in != before:
                self._silent_sends = 0
            else:
                self._silent_sends += 1
                if self._silent_sends >= QUIET_AFTER_SILENT_SENDS:
                    self._quiet_until = on_wire_s + self.timeouts.controller_frame_gap_s + SEND_SLACK_S
            if reply is not None:
                return reply
            if last or time.monotonic() >= deadline:
                break
        self._count(timeouts=1)
        raise ReplyTimeoutError(f"no intact reply to {type_name(expected_type)} from {self.url} within {timeout_s:g} s")

    def _keep_quiet(
        self, link: SerialLink, expected_type: int | None, reply_size: int, deadline: float
    ) -> msg.Message | None:
        """Write nothing until the quiet stretch ends (or ``deadline``), reading meanwhile.

        With ``expected_type`` the bytes are searched for that reply (a resend's wait);
        without, they belong to an earlier command and are dropped as stale.
        """
        quiet_until = self._quiet_until
        if quiet_until is None:
            return None
        until_s = min(quiet_until, deadline)
        while time.monotonic() < until_s:
            chunk = link.read_rest(reply_size or 1, until_s)
            if not chunk:
                if self._closed:
                    raise LinkError(f"the driver for {self.url} was closed while keeping the line quiet")
                continue
            self._silent_sends = 0
            if expected_type is None:
                self._count(stale_bytes_drained=len(chunk))
                continue
            reply = self._first_reply(self._finder.feed(chunk), expected_type)
            if reply is not None:
                return reply
        if time.monotonic() >= quiet_until:
            self._quiet_until = None
        return None

    def _drain(self, link: SerialLink) -> None:
        drained = 0
        for _ in range(_MAX_DRAIN_READS):  # bounded: a babbling line must not hold the host here
            chunk = link.read_ready()
            if not chunk:
                break
            drained += len(chunk)
        if drained:
            self._count(stale_bytes_drained=drained)

    def _await_reply(
        self, link: SerialLink, expected_type: int, reply_size: int, deadline: float, silence_s: float | None
    ) -> msg.Message | None:
        """The reply to the command just sent, or None once ``deadline`` passes without one.

        A send that may be repeated (``silence_s`` given) gives up sooner: when nothing has
        come for ``silence_s`` after the send (the reply is missing), or when bytes that held no
        intact reply are followed by nothing for ``REPLY_STALL_S`` past where the reply should
        have ended (it was damaged, and waiting longer cannot mend it). While bytes keep coming
        it waits: a resend would only meet the rest of a long reply on the line.
        """
        received = 0
        until_s = deadline if silence_s is None else min(deadline, time.monotonic() + silence_s)
        while True:
            if received:
                chunk = link.read_rest(reply_size - received, until_s)
            else:
                chunk = link.read_some(until_s - time.monotonic())
            if chunk:
                received += len(chunk)
                reply = self._first_reply(self._finder.feed(chunk), expected_type)
                if reply is not None:
                    return reply
                if silence_s is not None:
                    # Counted from where the reply should end, so that its rest is waited for in
                    # one nap (bench/link_rate.py: one wake-up a reply, was three).
                    rest_s = max(0, reply_size - received) * link.byte_time_s
                    until_s = min(deadline, time.monotonic() + rest_s + REPLY_STALL_S)
            elif self._closed:  # close() woke this read; the reply will never be wanted
                raise LinkError(
                    f"the driver for {self.url} was closed while waiting for {type_name(expected_type)}'s reply"
                )
            if time.monotonic() >= until_s:
                # A false start may be holding back an intact reply that arrived behind it.
                return self._first_reply(self._finder.flush(), expected_type)

    def _first_reply(self, found: list[Frame | FrameError], expected_type: int) -> msg.Message | None:
        """The first intact frame among ``found``, checked against the command's type."""
        for item in found:
            if isinstance(item, FrameError):  # counted, skipped, never accepted
                self._count(bad_frames=1)
                continue
            if item.type == expected_type:
                try:
                    reply = msg.decode_reply(item)
                except DecodeError as exc:
                    self._count(decode_errors=1)
                    raise DecodeError(f"reply to {type_name(expected_type)}: {exc}") from exc
                self._count(frames=1)
                if isinstance(reply, msg.StateReply):
                    self._last_state = reply.state
                    self._last_state_monotonic = time.monotonic()
                return reply
            if item.type == MessageType.NAK:
                self._count(naks=1)
                raise NakError(f"the controller refused {type_name(expected_type)} with a NAK")
            self._count(wrong_replies=1)
            raise WrongReplyError(f"asked {type_name(expected_type)}, the controller answered {type_name(item.type)}")
        return None

    def _state(self, command: msg.Message) -> ScoutState:
        reply = self.request(command)
        assert isinstance(reply, msg.StateReply)
        return reply.state

    # -- robot-terms API ----------------------------------------------------------------------
    def read_state(self) -> ScoutState:
        """GS: the controller's current state."""
        return self._state(msg.GS())

    def drive_wheels(self, right_wheel_speed: int, left_wheel_speed: int) -> ScoutState:
        """VM: run the wheels at these speeds (0.1 in/s, integers) until replaced or the
        watchdog expires."""
        return self._state(
            msg.VM(
                _whole(right_wheel_speed, "right_wheel_speed", "0.1 in/s"),
                _whole(left_wheel_speed, "left_wheel_speed", "0.1 in/s"),
            )
        )

    def drive(self, linear_m_s: float, angular_rad_s: float) -> ScoutState:
        """VM from a body velocity (m/s forward, rad/s counter-clockwise); wheel speeds are
        truncated toward zero, as Nomadic's ``scout_vm`` does."""
        right, left = units.twist_to_wheels(_finite(linear_m_s, "linear_m_s"), _finite(angular_rad_s, "angular_rad_s"))
        if max(abs(right), abs(left)) > units.S16_MAX:
            raise EncodeError(
                f"drive({linear_m_s}, {angular_rad_s}) needs wheel speeds "
                f"({right:.0f}, {left:.0f}) beyond ±{units.S16_MAX} 0.1 in/s; nothing was sent"
            )
        return self.drive_wheels(int(right), int(left))

    def stop(self) -> ScoutState:
        """ST: stop and hold position."""
        return self._state(msg.ST())

    def limp(self) -> ScoutState:
        """LP: motors off; the wheels turn freely."""
        return self._state(msg.LP())

    def zero_odometry(self) -> ScoutState:
        """ZR: x, y and heading become 0 (may take long on a real controller)."""
        return self._state(msg.ZR())

    def set_odometry(self, x_m: float, y_m: float, heading_rad: float) -> ScoutState:
        """DP then DA: redefine the odometry pose. Both frames are checked before either is sent."""
        dp = msg.DP(
            round(units.m_to_tenth_inches(_finite(x_m, "x_m"))), round(units.m_to_tenth_inches(_finite(y_m, "y_m")))
        )
        da = msg.DA(units.heading_to_wire(_finite(heading_rad, "heading_rad")))
        dp.to_bytes()
        da.to_bytes()
        self._state(dp)
        return self._state(da)

    def configure_sonar(self, rate_4ms: int = 15, order: Sequence[int] = STANDARD_SONAR_ORDER) -> ScoutState:
        """CONF_SN: fire one sonar every ``rate_4ms`` x 4 ms, in ``order``."""
        return self._state(msg.CONF_SN(_whole(rate_4ms, "rate_4ms", "4 ms steps"), tuple(order)))

    def sonar_off(self) -> ScoutState:
        """CONF_SN with an order that begins with 255: the ring stops firing."""
        return self._state(msg.CONF_SN.ring_off())

    def set_watchdog(self, timeout_s: float) -> ScoutState:
        """CONF_TM: the controller stops the wheels when no frame arrives for ``timeout_s``
        whole seconds (0 disables it; a whole float such as 2.0 is taken as 2)."""
        if isinstance(timeout_s, float) and timeout_s.is_integer():
            timeout_s = int(timeout_s)
        return self._state(msg.CONF_TM(_whole(timeout_s, "timeout_s", "seconds (0..255)")))

    def set_acceleration(self, right_tenth_in_s2: int, left_tenth_in_s2: int | None = None) -> ScoutState:
        """AC: wheel accelerations (0.1 in/s^2) for VM and PR; the left wheel defaults to the
        right's, as every Scout driver sends them."""
        right = _whole(right_tenth_in_s2, "right_tenth_in_s2", "0.1 in/s^2")
        left = right if left_tenth_in_s2 is None else _whole(left_tenth_in_s2, "left_tenth_in_s2", "0.1 in/s^2")
        return self._state(msg.AC(right, left))

    def set_move_speed(self, right_tenth_in_s: int, left_tenth_in_s: int | None = None) -> ScoutState:
        """SP: wheel speeds (0.1 in/s) that PR moves use; does not move the robot."""
        right = _whole(right_tenth_in_s, "right_tenth_in_s", "0.1 in/s")
        left = right if left_tenth_in_s is None else _whole(left_tenth_in_s, "left_tenth_in_s", "0.1 in/s")
        return self._state(msg.SP(right, left))

    def move_relative(self, right_tenth_in: int, left_tenth_in: int) -> ScoutState:
        """PR: move each wheel by a distance (0.1 in) at the SP speeds.

        PR is never sent twice (a second one would double the move). When its reply is lost,
        the state is read with GS and the ``ReplyTimeoutError`` says whether the wheels are
        turning, that is whether the move was taken; the caller decides what to do next.
        """
        try:
            return self._state(
                msg.PR(
                    _whole(right_tenth_in, "right_tenth_in", "0.1 in"), _whole(left_tenth_in, "left_tenth_in", "0.1 in")
                )
            )
        except ReplyTimeoutError as exc:
            state = self.read_state()
            taken = state.right_wheel_speed != 0 or state.left_wheel_speed != 0
            raise ReplyTimeoutError(
                f"{exc}; PR was not sent again, and GS shows the wheels "
                + ("turning: the move was taken" if taken else "at rest: the move was not taken, or has already ended")
            ) from exc

    def wait_stopped(self, timeout_s: int) -> ScoutState:
        """WS: the reply comes when both wheels have stopped, or after ``timeout_s`` whole
        seconds without stopping them."""
        return self._state(msg.WS(True, True, False, _whole(timeout_s, "timeout_s", "seconds (0..255)")))

    def read_sonar(self) -> msg.SonarReply:
        """GET_SN: the 16 sonar ranges (inches) and the controller time."""
        return self.request(msg.GET_SN())  # type: ignore[return-value]

    def read_configuration(self) -> msg.ConfigurationReply:
        """GET_RC: x, y (0.1 in) and heading (0.1 degree)."""
        return self.request(msg.GET_RC())  # type: ignore[return-value]

    def read_velocity(self) -> msg.VelocityReply:
        """GET_RV: right and left wheel speeds (0.1 in/s)."""
        return self.request(msg.GET_RV())  # type: ignore[return-value]

    def read_bumpers(self) -> msg.BumperReply:
        """GET_BP: the bumper vector and the controller time."""
        return self.request(msg.GET_BP())  # type: ignore[return-value]
