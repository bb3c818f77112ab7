"""The Scout driver's transaction rules, against a scripted controller on a real pty pair.

The fake controller here is deliberately dumb: it finds the host's frames with
``firmware_proto`` and answers each with whatever the test scripted, so a test can make it lie
(wrong type, NAK, corrupt bytes, stale bytes) in ways the emulator never would.
"""

from __future__ import annotations

import errno
import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable

import pytest

from drivers.scout import ReconnectPolicy, ReplyTimeouts, ScoutDriver
from firmware_proto import messages as msg
from firmware_proto.errors import (
    DecodeError,
    EncodeError,
    LinkError,
    NakError,
    ReplyTimeoutError,
    WrongReplyError,
)
from firmware_proto.framing import Frame, FrameFinder, encode_frame
from firmware_proto.messages import MessageType
from firmware_proto.state import ScoutState

#: Short deadline for tests that expect no acceptable reply (keeps them fast).
SHORT_TIMEOUTS = ReplyTimeouts(default_s=0.25)


def state_frame(reply_type: int, x_tenth_in: int = 0) -> bytes:
    return msg.StateReply(reply_type, ScoutState(x_tenth_in=x_tenth_in)).to_bytes()


class FakeController:
    """Answers each host frame on the master side of a pty with ``answer(frame, n)``, where
    ``n`` counts the frames received so far (so successive replies can be told apart)."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.frames: list[Frame] = []
        self.answer: Callable[[Frame, int], bytes] = self.like_a_scout
        self._finder = FrameFinder()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def like_a_scout(frame: Frame, n: int) -> bytes:
        if frame.type in msg.STATE_REPLY_TYPES:
            return state_frame(frame.type, x_tenth_in=n)
        if frame.type == MessageType.GET_SN:
            return msg.SonarReply(tuple(range(20, 36)), 5000).to_bytes()
        return msg.NAK().to_bytes()

    def push(self, data: bytes) -> None:
        os.write(self.master, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.02)
            if not ready:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError as exc:
                if exc.errno == errno.EIO:  # no one has the slave open at this instant
                    time.sleep(0.01)
                    continue
                return
            for item in self._finder.feed(data):
                if isinstance(item, Frame):
                    self.frames.append(item)
                    reply = self.answer(item, len(self.frames))
                    if reply:
                        os.write(self.master, reply)

    def unplug(self) -> None:
        """Close both ends, as when a USB adapter is pulled."""
        self._stop.set()
        self._thread.join()
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def frame_types(self) -> list[int]:
        return [f.type for f in self.frames]


@pytest.fixture
def fake():
    controller = FakeController()
    yield controller
    controller.unplug()


@pytest.fixture
def driver(fake):
    d = ScoutDriver.open(fake.path, watchdog_s=None, timeouts=SHORT_TIMEOUTS)
    yield d
    d.close()


def test_open_arms_the_watchdog_and_sends_nothing_else(fake):
    with ScoutDriver.open(fake.path, watchdog_s=3):
        pass
    assert [(f.type, f.payload) for f in fake.frames] == [(MessageType.CONF_TM, bytes([3]))]


def test_a_state_reply_of_the_right_type_is_returned_fresh(driver, fake):
    first = driver.read_state()
    second = driver.drive_wheels(100, -50)
    assert (first.x_tenth_in, second.x_tenth_in) == (1, 2)
    assert fake.frames[1].raw == bytes.fromhex("01 08 00 05 64 00 32 80 00 00 24 5C")
    assert driver.last_state == second
    assert driver.counters.frames == 2


def test_a_reply_of_another_type_raises_wrong_reply(driver, fake):
    fake.answer = lambda frame, n: msg.SonarReply((30,) * 16, 0).to_bytes()
    with pytest.raises(WrongReplyError, match="asked GS.*answered GET_SN"):
        driver.read_state()
    assert driver.counters.wrong_replies == 1
    assert driver.last_state is None


def test_a_nak_raises_nak_error(driver, fake):
    fake.answer = lambda frame, n: bytes.fromhex("01 02 00 08 0B 5C")
    with pytest.raises(NakError, match="VM"):
        driver.drive_wheels(10, 10)
    assert driver.counters.naks == 1


@pytest.mark.parametrize(
    "corrupt",
    [
        pytest.param(lambda raw: raw[:-2] + bytes([(raw[-2] + 1) & 0xFF]) + raw[-1:], id="checksum"),
        pytest.param(lambda raw: raw[:10] + bytes([raw[10] ^ 0x04]) + raw[11:], id="payload-bit-flip"),
        pytest.param(lambda raw: raw[:-1] + b"\x00", id="end-byte"),
        pytest.param(lambda raw: raw[:30], id="truncated"),
    ],
)
def test_a_corrupt_reply_is_never_accepted(driver, fake, corrupt):
    fake.answer = lambda frame, n: corrupt(state_frame(frame.type, x_tenth_in=777))
    with pytest.raises(ReplyTimeoutError, match="GS"):
        driver.read_state()
    counters = driver.counters
    assert counters.frames == 0 and counters.timeouts == 1
    assert driver.last_state is None


def test_garbage_before_the_reply_is_skipped(driver, fake):
    fake.answer = lambda frame, n: b"\x5c\x01\x03\x00\x07\xff\x5c\x00" + state_frame(frame.type, 42)
    assert driver.read_state().x_tenth_in == 42
    assert driver.counters.bad_frames >= 1


def test_an_intact_reply_whose_payload_does_not_fit_raises_decode_error(driver, fake):
    fake.answer = lambda frame, n: encode_frame(frame.type, bytes(10))
    with pytest.raises(DecodeError, match="42 bytes"):
        driver.read_state()


def test_drain_before_send_discards_stale_bytes(driver, fake):
    stale = state_frame(MessageType.GS, x_tenth_in=999) + b"\x01\x2c"
    fake.push(stale)
    deadline = time.monotonic() + 5.0
    while driver.link.waiting() < len(stale) and time.monotonic() < deadline:
        time.sleep(0.005)
    state = driver.read_state()
    assert state.x_tenth_in == 1
    assert driver.counters.stale_bytes_drained == len(stale)


def test_a_missing_device_is_one_line_naming_it_and_the_emulator(tmp_path):
    path = tmp_path / "no-such-scout"
    with pytest.raises(LinkError) as caught:
        ScoutDriver.open(str(path))
    text = str(caught.value)
    assert f"no serial device at {path}" in text
    assert "emulator" in text and "\n" not in text
    assert isinstance(caught.value.__cause__, OSError)


def test_a_second_open_of_the_same_port_is_refused_clearly(driver, fake):
    with pytest.raises(LinkError, match="another program holds it"):
        ScoutDriver.open(fake.path, watchdog_s=None)
    assert driver.read_state().x_tenth_in == 1  # the first owner is undisturbed


def test_an_unsupported_baud_is_refused_before_opening(fake):
    with pytest.raises(ValueError, match="38400"):
        ScoutDriver.open(fake.path, baud=115200)


def test_the_tap_sees_both_directions_raw(driver, fake):
    seen: list[tuple[str, bytes]] = []
    driver.add_tap(lambda direction, data, t: seen.append((direction, data)))
    driver.read_state()
    tx = b"".join(d for direction, d in seen if direction == "tx")
    rx = b"".join(d for direction, d in seen if direction == "rx")
    assert tx == bytes.fromhex("01 02 00 07 0A 5C")
    assert rx == state_frame(MessageType.GS, x_tenth_in=1)


def test_a_failing_tap_is_counted_and_does_not_break_the_link(driver):
    calls: list[str] = []

    def broken(direction, data, t):
        calls.append(direction)
        raise RuntimeError("recorder bug")

    driver.add_tap(broken)
    assert driver.read_state().x_tenth_in == 1
    assert "tx" in calls and "rx" in calls  # rx may come in several chunks
    assert driver.counters.tap_errors == len(calls)


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(lambda d: d.drive(math.nan, 0.0), id="nan-linear"),
        pytest.param(lambda d: d.drive(0.2, math.inf), id="inf-angular"),
        pytest.param(lambda d: d.drive(1e6, 0.0), id="too-fast-to-encode"),
        pytest.param(lambda d: d.drive_wheels(40000, 0), id="wheel-beyond-s16"),
        pytest.param(lambda d: d.drive_wheels(float("nan"), 0), id="wheel-nan"),
        pytest.param(lambda d: d.drive_wheels(10.5, 0), id="wheel-fraction"),
        pytest.param(lambda d: d.set_odometry(0.0, math.nan, 0.0), id="odometry-nan"),
        pytest.param(lambda d: d.set_odometry(100.0, 0.0, 0.0), id="odometry-beyond-s16"),
        pytest.param(lambda d: d.set_watchdog(300), id="watchdog-beyond-byte"),
        pytest.param(lambda d: d.configure_sonar(15, (0, 16)), id="no-sonar-16"),
    ],
)
def test_an_unencodable_command_is_refused_with_nothing_on_the_wire(driver, fake, call):
    tx: list[bytes] = []
    driver.add_tap(lambda direction, data, t: direction == "tx" and tx.append(data))
    with pytest.raises(EncodeError):
        call(driver)
    assert tx == [] and driver.counters.bytes_out == 0
    assert driver.read_state().x_tenth_in == 1  # the controller saw nothing before this


def test_drive_maps_a_twist_onto_wheels_truncating_toward_zero(driver, fake):
    driver.drive(0.254, 0.0)
    driver.drive(0.0, -1.0)
    vm = [msg.VM.decode_payload(f.payload) for f in fake.frames]
    assert (vm[0].right_wheel, vm[0].left_wheel) == (100, 100)
    assert vm[1].right_wheel == -vm[1].left_wheel and vm[1].right_wheel in (-68, -67)


def test_set_odometry_sends_dp_then_da(driver, fake):
    driver.set_odometry(-3.13436, 14.42212, math.pi / 2)
    assert [f.raw.hex() for f in fake.frames] == [
        bytes.fromhex("01 06 00 0C D2 84 2E 16 AD 5C").hex(),
        bytes.fromhex("01 06 00 1E 84 03 00 00 AC 5C").hex(),
    ]


def test_queries_return_their_typed_reply(driver):
    sonar = driver.read_sonar()
    assert sonar.sonar_ranges_in == tuple(range(20, 36)) and sonar.controller_time_ms == 5000


def test_wait_stopped_waits_for_its_own_timeout_plus_a_margin():
    timeouts = ReplyTimeouts(default_s=1.0, wait_stopped_margin_s=1.0, zero_odometry_s=120.0)
    assert timeouts.for_command(msg.WS(True, True, False, 7)) == 8.0
    assert timeouts.for_command(msg.ZR()) == 120.0
    assert timeouts.for_command(msg.GS()) == 1.0
    with pytest.raises(ValueError, match="default_s"):
        ReplyTimeouts(default_s=0.0)


def test_a_lost_link_marks_the_driver_down_and_reconnect_gives_up_by_policy(tmp_path):
    fake = FakeController()
    link_path = tmp_path / "scout"
    link_path.symlink_to(fake.path)
    driver = ScoutDriver.open(str(link_path), watchdog_s=None, timeouts=SHORT_TIMEOUTS)
    try:
        driver.read_state()
        fake.unplug()
        link_path.unlink()
        with pytest.raises(LinkError):
            driver.read_state()
        assert not driver.is_connected
        with pytest.raises(LinkError, match="link .* is down"):
            driver.read_state()
        with pytest.raises(LinkError, match="after 3 attempts"):
            driver.reconnect(ReconnectPolicy(initial_delay_s=0.01, max_delay_s=0.02, max_attempts=3))
        counters = driver.counters
        assert counters.link_errors == 1 and counters.reconnect_attempts == 3 and counters.reconnects == 0

        replacement = FakeController()
        link_path.symlink_to(replacement.path)
        try:
            driver.reconnect(ReconnectPolicy(initial_delay_s=0.01, max_delay_s=0.02, max_attempts=3))
            assert driver.is_connected and driver.counters.reconnects == 1
            assert replacement.frames == []  # nothing re-sent on its own (watchdog_s=None)
            assert driver.read_state().x_tenth_in == 1
        finally:
            driver.close()
            replacement.unplug()
    finally:
        driver.close()


def test_close_is_idempotent_and_later_calls_fail_clearly(fake):
    driver = ScoutDriver.open(fake.path, watchdog_s=None)
    driver.close()
    driver.close()
    assert not driver.is_connected
    with pytest.raises(LinkError, match="closed"):
        driver.read_state()


def test_transactions_from_many_threads_never_interleave(driver, fake):
    errors: list[BaseException] = []

    def worker() -> None:
        try:
            for _ in range(25):
                driver.read_state()
        except BaseException as exc:  # reported below, not swallowed
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert driver.counters.frames == 100 and len(fake.frames) == 100
    assert driver.counters.bad_frames == 0 and driver.counters.stale_bytes_drained == 0


def test_close_wakes_a_transaction_waiting_for_a_reply(fake):
    driver = ScoutDriver.open(fake.path, watchdog_s=None, timeouts=ReplyTimeouts(default_s=30.0))
    fake.answer = lambda frame, n: b""  # the controller has gone silent
    outcome: list[BaseException] = []
    waiter = threading.Thread(target=lambda: outcome.append(pytest.raises(LinkError, driver.read_state).value))
    waiter.start()
    deadline = time.monotonic() + 5.0
    while not fake.frames and time.monotonic() < deadline:
        time.sleep(0.005)
    driver.close()
    waiter.join(timeout=10.0)
    assert not waiter.is_alive()
    assert "closed" in str(outcome[0])


def test_a_reply_arriving_after_its_deadline_is_never_taken_for_the_next_one(driver, fake):
    def late_first(frame: Frame, n: int) -> bytes:
        if n == 1:
            time.sleep(SHORT_TIMEOUTS.default_s + 0.1)
        return state_frame(frame.type, x_tenth_in=n)

    fake.answer = late_first
    with pytest.raises(ReplyTimeoutError):
        driver.read_state()
    sends = driver.counters.resends + 1  # GS is resendable: every send is answered, late
    late_bytes = 48 * sends
    deadline = time.monotonic() + 5.0
    while driver.link.waiting() < late_bytes and time.monotonic() < deadline:
        time.sleep(0.005)
    assert driver.read_state().x_tenth_in == sends + 1
    assert driver.counters.stale_bytes_drained == late_bytes


def _damaged(raw: bytes) -> bytes:
    return raw[:10] + bytes([raw[10] ^ 0x40]) + raw[11:]


@pytest.mark.parametrize("fault", ["damaged", "missing"])
def test_a_resendable_command_is_sent_again_at_once_when_its_reply_is_lost(driver, fake, fault):
    def first_lost(frame: Frame, n: int) -> bytes:
        reply = state_frame(frame.type, x_tenth_in=n)
        if n > 1:
            return reply
        return _damaged(reply) if fault == "damaged" else b""

    fake.answer = first_lost
    state = driver.drive_wheels(40, 40)
    assert state.x_tenth_in == 2
    assert fake.frame_types() == [MessageType.VM, MessageType.VM]
    counters = driver.counters
    assert (counters.resends, counters.timeouts, counters.frames) == (1, 0, 1)
    assert (counters.bad_frames > 0) == (fault == "damaged")


def test_a_reply_that_pauses_midway_is_taken_whole_without_a_resend(driver, fake):
    """A controller streams its reply; an emulator on a loaded host can stall for a scheduling
    slice mid-reply. A pause shorter than ``REPLY_STALL_S`` must not cost a resend."""
    from drivers.scout import REPLY_STALL_S, SEND_SLACK_S

    pause_s = 0.015  # three times the turnaround slack, and well inside the stall allowance
    assert SEND_SLACK_S < pause_s < REPLY_STALL_S

    def paused(frame: Frame, n: int) -> bytes:
        reply = state_frame(frame.type, x_tenth_in=n)
        fake.push(reply[:20])
        time.sleep(pause_s)
        return reply[20:]

    fake.answer = paused
    state = driver.drive_wheels(40, 40)
    assert state.x_tenth_in == 1
    assert fake.frame_types() == [MessageType.VM]
    counters = driver.counters
    assert (counters.resends, counters.bad_frames, counters.frames) == (0, 0, 1)


def test_resends_stop_after_max_sends_and_the_timeout_is_counted_once(driver, fake):
    from drivers.scout import MAX_SENDS

    fake.answer = lambda frame, n: b""
    with pytest.raises(ReplyTimeoutError, match="GS"):
        driver.read_state()
    assert fake.frame_types() == [MessageType.GS] * MAX_SENDS
    assert (driver.counters.resends, driver.counters.timeouts) == (MAX_SENDS - 1, 1)


def test_pr_is_never_sent_twice_and_the_state_says_whether_it_was_taken(driver, fake):
    def pr_unanswered(frame: Frame, n: int) -> bytes:
        if frame.type == MessageType.PR:
            return b""
        return msg.StateReply(frame.type, ScoutState(right_wheel_speed=30, left_wheel_speed=30)).to_bytes()

    fake.answer = pr_unanswered
    with pytest.raises(ReplyTimeoutError, match="PR was not sent again.*turning: the move was taken"):
        driver.move_relative(100, 100)
    assert fake.frame_types() == [MessageType.PR, MessageType.GS]
    assert driver.counters.resends == 0


@pytest.mark.parametrize(
    ("command", "resendable"),
    [
        (msg.VM(10, 10), True),
        (msg.GS(), True),
        (msg.ST(), True),
        (msg.LP(), True),
        (msg.ZR(), True),
        (msg.DP(0, 0), True),
        (msg.DA(0), True),
        (msg.CONF_TM(1), True),
        (msg.GET_SN(), True),
        (msg.GET_BP(), True),
        (msg.PR(10, 10), False),
        (msg.AC(10, 10), False),
        (msg.MV(msg.MVMode.VM, 10, msg.MVMode.VM, 10), True),
        (msg.MV(msg.MVMode.PR, 10, msg.MVMode.VM, 10), False),
        (msg.MV(msg.MVMode.IGNORE, 0, msg.MVMode.PA, 10), False),
    ],
)
def test_only_commands_whose_repetition_is_harmless_are_resendable(command, resendable):
    from drivers.scout import is_resendable

    assert is_resendable(command) is resendable


def test_a_port_where_nothing_answers_says_so_at_open(fake):
    fake.answer = lambda frame, n: b""
    with pytest.raises(ReplyTimeoutError, match="nothing answered CONF_TM.*switched on"):
        ScoutDriver.open(fake.path, timeouts=SHORT_TIMEOUTS)
    with ScoutDriver.open(fake.path, watchdog_s=None):  # and the port was released
        pass


def test_after_two_silent_sends_the_line_is_kept_quiet_for_the_controller_frame_gap(driver, fake):
    from drivers.scout import QUIET_AFTER_SILENT_SENDS

    sent: list[tuple[bytes, float]] = []
    driver.add_tap(lambda direction, data, t: sent.append((data, time.monotonic())) if direction == "tx" else None)
    fake.answer = lambda frame, n: b"" if n <= QUIET_AFTER_SILENT_SENDS else state_frame(frame.type, x_tenth_in=n)
    assert driver.drive_wheels(5, 5).x_tenth_in == QUIET_AFTER_SILENT_SENDS + 1
    vm = msg.VM(5, 5).to_bytes()
    assert [data for data, _ in sent] == [vm] * (QUIET_AFTER_SILENT_SENDS + 1)  # no fill, no extra bytes
    # The send after the quiet stretch went out no sooner than one frame gap after the last
    # silent one (an ordering of events, however late the threads ran).
    assert sent[-1][1] - sent[-2][1] >= driver.timeouts.controller_frame_gap_s
    # One silent send alone is resent at once, and a damaged reply (bytes came) too.
    sent.clear()
    fake.answer = lambda frame, n: b"" if n == 4 else state_frame(frame.type)
    driver.drive_wheels(5, 5)
    assert [data for data, _ in sent] == [vm, vm]
    sent.clear()
    fake.answer = lambda frame, n: _damaged(state_frame(frame.type)) if n == 6 else state_frame(frame.type)
    driver.drive_wheels(5, 5)
    assert [data for data, _ in sent] == [vm, vm]
