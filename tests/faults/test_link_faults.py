"""Link faults (reliability rows 4-8): the real driver and control loop against the emulator,
over real ptys, through the fault proxy.

Every bound comes from a configuration object (the loop's ``link_stale_s`` and period, the
driver's reply timeout, the controller's CONF_TM and wheel acceleration), never a literal.
Timing figures are printed (run with ``-s``); assertions are about behaviour: what was
accepted, what was latched, what reached the robot. Where an assertion mentions time it is an
implication that holds however late a thread is scheduled (e.g. "a tick whose reply deadline
ended past the stale threshold carried the stale event").
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from firmware_proto.errors import DecodeError, RejectedError, ReplyTimeoutError, ScoutError
from firmware_proto.framing import END, START, Frame, FrameFinder, decode_frame
from firmware_proto.messages import MessageType, StateReply, decode_command, decode_reply
from firmware_proto.state import STATE_PAYLOAD_SIZE, ScoutState
from scoutd.robot import open_robot
from scoutd.runtime.loop import ConnectSettings, ControlLoop, SourceOutput
from scoutd.runtime.safety import LATCH_LINK_LOST, ResetRefusedError, SafetyLayer, WheelCommand
from scoutd.service.config import LoopSection
from sim_backend.fault_proxy import HOST_TO_ROBOT, ROBOT_TO_HOST, FaultProxy
from sim_backend.pty_server import EmulatorThread

#: Per-command reply deadline given to the driver: a paced VM reply takes 12.5 ms on the wire
#: at 38400 baud, and a deadline well under the 0.1 s tick keeps a stalled tick from overrunning.
REPLY_TIMEOUT_S = 0.05
RATE_HZ = 10.0
#: Wheel speed the loop tests drive at (0.1 in/s).
CRUISE = 120
STATE_FRAME_SIZE = STATE_PAYLOAD_SIZE + 6
#: Upper bound on any wait for the emulator or the proxy; only ever a cap, never a figure.
WAIT_S = 5.0


def wait_for(predicate, wait_s: float = WAIT_S) -> bool:
    deadline = time.monotonic() + wait_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


class Cruise:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(CRUISE, CRUISE, "human"))


class RobotWire:
    """Proxy tap: every command the robot actually received, and every reply it sent, both
    decoded from the bytes before any fault touched them (robot->host) or after (host->robot)."""

    def __init__(self) -> None:
        self._to_robot = FrameFinder()
        self.commands: list = []
        self.from_robot = bytearray()
        self.to_host = bytearray()

    def __call__(self, direction: str, received: bytes, delivered: bytes) -> None:
        if direction == HOST_TO_ROBOT:
            self.commands += [decode_command(f) for f in self._to_robot.feed(delivered) if isinstance(f, Frame)]
        else:
            self.from_robot += received
            self.to_host += delivered

    def damaged_bytes_per_frame(self) -> list[int]:
        """For faults that keep every byte in place (bit flips): how many bytes of each frame
        the robot sent were changed on the way. The robot's stream holds frames only."""
        assert len(self.to_host) == len(self.from_robot), "only for faults that neither add nor drop bytes"
        counts, offset = [], 0
        for frame in self.robot_frames():
            end = offset + len(frame.raw)
            counts.append(
                sum(a != b for a, b in zip(self.from_robot[offset:end], self.to_host[offset:end], strict=True))
            )
            offset = end
        return counts

    def robot_frames(self) -> list[Frame]:
        return [f for f in FrameFinder().feed(bytes(self.from_robot)) if isinstance(f, Frame)]


@pytest.fixture
def cable(tmp_path: Path, request):
    """The emulator (paced at the baud rate unless the test says otherwise) behind a proxy."""
    pacing = getattr(request, "param", True)
    with EmulatorThread(seed=11, pacing=pacing) as emu:
        with FaultProxy(emu.link_path, tmp_path / "scout", seed=5) as proxy:
            wire = RobotWire()
            proxy.add_tap(wire)
            yield emu, proxy, wire
        assert proxy.error is None


def make_loop(robot, **kw) -> ControlLoop:
    return ControlLoop(robot.driver, SafetyLayer(), rate_hz=RATE_HZ, clock=robot.clock, **kw)


def has_event(tick, kind: str) -> bool:
    return any(e.kind == kind for e in tick.events)


# ---------------------------------------------------------------------- row 4: replies stop

STALL_AT = 5
#: Ticks the stall lasts beyond the loop's ``link_latch_after_s`` (counted from the stale
#: event): a shorter stall is noise the loop rides out by itself (tests/runtime/test_loop.py),
#: this one is a lost link that stays latched until re-armed.
STALLED_TICKS_PAST_LATCH = 3
TICKS_AFTER_RESUME = 6


def _run_stall(cable, *, rearm: bool):
    emu, proxy, wire = cable
    robot = open_robot(str(proxy.link_path), reply_timeout_s=REPLY_TIMEOUT_S)
    loop = make_loop(robot)
    loop.set_source(Cruise())
    ticks, marks = [], {}
    stalled_ticks_after_stale = math.ceil(loop.link_latch_after_s / loop.period_s) + STALLED_TICKS_PAST_LATCH

    class Script:
        def on_tick(self, tick):
            ticks.append(tick)
            if tick.index == STALL_AT:
                marks["last_reply_s"] = robot.driver.last_state_monotonic
                proxy.stall(ROBOT_TO_HOST)
                marks["stalled"] = tick.index
            if "stalled" in marks and "stale" not in marks and has_event(tick, "link_stale"):
                marks["stale"] = tick.index
            if "stale" in marks and "resumed" not in marks and tick.index >= marks["stale"] + stalled_ticks_after_stale:
                proxy.resume(ROBOT_TO_HOST)
                marks["resumed"] = tick.index
            if "resumed" in marks and "answered" not in marks and tick.state is not None:
                marks["answered"] = tick.index
            if rearm and "answered" in marks and "reset" not in marks and tick.index >= marks["answered"] + 2:
                try:
                    loop.safety.reset(robot.clock.now())
                except ResetRefusedError as exc:
                    marks["refused"] = str(exc)
                marks["reset"] = tick.index

    loop.add_listener(Script())
    last = "reset" if rearm else "answered"
    try:
        loop.run(until=lambda t: last in marks and t.index >= marks[last] + TICKS_AFTER_RESUME or t.index > 100)
    finally:
        robot.close()
    return loop, robot, ticks, marks


def test_row4_replies_stop_with_the_port_open_link_goes_stale_and_the_stop_stays_latched(cable):
    loop, robot, ticks, marks = _run_stall(cable, rearm=False)
    assert "stale" in marks and "answered" in marks, marks
    timeout_s = robot.driver.timeouts.default_s
    after_stall = ticks[marks["stalled"] + 1 :]
    first_unanswered = after_stall[0]
    assert first_unanswered.state is None
    stale_tick = ticks[marks["stale"]]
    stale_event = next(e for e in stale_tick.events if e.kind == "link_stale")
    # Never early: the threshold had passed since the last reply the loop received.
    assert stale_event.time_s - ticks[marks["stalled"]].host_monotonic_s >= loop.link_stale_s
    # Never missed: any unanswered tick whose reply deadline ended past the threshold (counted
    # from the first unanswered tick's start, before which the last reply had come) is stale.
    due = [
        t
        for t in after_stall
        if t.state is None and t.host_monotonic_s + timeout_s >= first_unanswered.host_monotonic_s + loop.link_stale_s
    ]
    assert stale_tick.index <= due[0].index
    assert any(e.kind == "link_lost" for t in ticks for e in t.events)
    # The stale tick's own command was on the wire before its reply failed; from the next tick
    # on the stop is latched, through the resume and the fresh replies.
    assert ticks[marks["stale"]].latched == LATCH_LINK_LOST
    for t in ticks[marks["stale"] + 1 :]:
        assert t.latched == LATCH_LINK_LOST and t.command == (0, 0), t
    assert robot.driver.counters.timeouts >= 2 and robot.driver.counters.link_errors == 0
    latency = stale_event.time_s - marks["last_reply_s"]
    print(
        f"\nrow 4: link_stale {latency * 1000:.0f} ms after the last reply; threshold "
        f"{loop.link_stale_s * 1000:.0f} ms + one read timeout {timeout_s * 1000:.0f} ms = "
        f"{(loop.link_stale_s + timeout_s) * 1000:.0f} ms (ticks every {loop.period_s * 1000:.0f} ms)"
    )


def test_row4_once_replies_resume_a_reset_rearms_motion(cable):
    """Replies came back on the same open port: the operator's reset must be accepted and the
    robot may move again. (The loop must tell the safety layer the link is healthy again,
    as it does after a reconnect; otherwise a stale link can never be re-armed.)"""
    loop, robot, ticks, marks = _run_stall(cable, rearm=True)
    assert "reset" in marks, marks
    assert "refused" not in marks, f"replies are back on the open port, yet the reset was refused: {marks['refused']}"
    after_reset = ticks[marks["reset"] + 1 :]
    assert any(t.command is not None and t.command != (0, 0) for t in after_reset)


# ---------------------------------------------------------------------- row 5: unplugged


def test_row5_unplug_mid_motion_link_down_watchdog_stops_wheels_reconnect_stays_stopped(cable):
    emu, proxy, wire = cable
    robot = open_robot(str(proxy.link_path), reply_timeout_s=REPLY_TIMEOUT_S)
    connect = ConnectSettings()
    loop = make_loop(robot, connect=connect, reconnect_initial_s=0.1, reconnect_max_s=0.4)
    loop.set_source(Cruise())
    ticks, marks = [], {}
    expiries_before = emu.controller.counters.watchdog_expiries

    def wheels_at_rest() -> bool:
        with emu.lock:
            emu.controller.advance_to(emu.controller.clock.now())
            right, left = emu.controller.wheel_drives
            return right.speed == left.speed == 0.0 and emu.robot.wheel_speeds_m_s == (0.0, 0.0)

    def watch_wheels():
        # Sampled every physics step, so the figure is not rounded up to a control tick.
        step_s = emu.controller.config.physics_step_s
        while "at_rest_s" not in marks and not give_up.is_set():
            if wheels_at_rest():
                marks["at_rest_s"] = time.monotonic()
            time.sleep(step_s)

    give_up = threading.Event()
    watcher = threading.Thread(target=watch_wheels, daemon=True)

    class Script:
        def on_tick(self, tick):
            ticks.append(tick)
            now = robot.clock.now()
            if "unplugged" not in marks and tick.state is not None and tick.state.right_wheel_speed >= CRUISE // 2:
                # The wheels may still be ramping toward the last VM: brake from the faster.
                marks["decel_s"] = max(
                    max(abs(w.speed), abs(w.target_speed)) / w.acceleration for w in emu.controller.wheel_drives
                )
                proxy.unplug()
                marks["unplugged"] = tick.index
                # Its counters are updated just after each write: let the last one land first.
                assert wait_for(lambda: proxy.counters(HOST_TO_ROBOT).held == 0)
                marks["last_byte_s"] = proxy.counters(HOST_TO_ROBOT).last_delivered_s
                marks["commands_at_unplug"] = len(wire.commands)
                watcher.start()
            elif "unplugged" in marks and "replugged" not in marks:
                cap = marks["last_byte_s"] + connect.watchdog_s + marks["decel_s"] + WAIT_S
                if "at_rest_s" in marks or now > cap:
                    proxy.replug()
                    marks["replugged"] = tick.index
                    marks["attempts_unplugged"] = robot.driver.counters.reconnect_attempts
            if has_event(tick, "link_restored") and "restored" not in marks:
                marks["restored"] = tick.index
            if "restored" in marks and "reset" not in marks and tick.index >= marks["restored"] + 3:
                marks["commands_at_reset"] = len(wire.commands)
                loop.safety.reset(now)
                marks["reset"] = tick.index

    loop.add_listener(Script())
    try:
        stats = loop.run(until=lambda t: "reset" in marks and t.index >= marks["reset"] + 8 or t.index > 150)
    finally:
        give_up.set()
        robot.close()
    assert {"unplugged", "at_rest_s", "replugged", "restored", "reset"} <= set(marks), marks
    kinds = Counter(e.kind for t in ticks for e in t.events)
    assert kinds["link_down"] == 1 and kinds["link_restored"] >= 1
    # One latch (the same event may be handed on twice: by the loop and by the safety layer).
    assert len({e.time_s for t in ticks for e in t.events if e.kind == "link_lost"}) == 1
    assert loop.failure is None and stats.link_errors == 1 and stats.reconnects == 1
    assert emu.error is None and proxy.error is None and proxy.unplugs == 1
    # The controller's watchdog, not the host, stopped the wheels while the cable was out.
    assert emu.controller.counters.watchdog_expiries > expiries_before
    # Back-off: fewer attempts than ticks while the link was down.
    unplugged_ticks = marks["replugged"] - marks["unplugged"]
    assert 2 <= marks["attempts_unplugged"] < unplugged_ticks
    # Nothing but zero speed reached the robot between the unplug and the re-arm...
    vms = [
        c for c in wire.commands[marks["commands_at_unplug"] : marks["commands_at_reset"]] if c.TYPE == MessageType.VM
    ]
    assert vms and all((c.right_wheel, c.left_wheel) == (0, 0) for c in vms)
    assert all(t.latched == LATCH_LINK_LOST for t in ticks[marks["unplugged"] + 1 : marks["reset"]])
    # ...and after the re-arm the robot moves again.
    after = [c for c in wire.commands[marks["commands_at_reset"] :] if c.TYPE == MessageType.VM]
    assert any(c.right_wheel > 0 for c in after)
    at_rest = marks["at_rest_s"] - marks["last_byte_s"]
    bound = connect.watchdog_s + marks["decel_s"]
    print(
        f"\nrow 5: wheels at rest {at_rest:.2f} s after the last byte reached the robot; CONF_TM "
        f"{connect.watchdog_s} s + deceleration {marks['decel_s']:.2f} s = {bound:.2f} s; "
        f"{marks['attempts_unplugged']} reconnect attempts over {unplugged_ticks} ticks unplugged"
    )


# ---------------------------------------------------------------------- rows 6-8: damaged bytes


@dataclass
class Run:
    """What happened over a series of exchanges, with the robot's own replies for comparison."""

    exchanges: int = 0
    accepted: list[ScoutState] = field(default_factory=list)
    outcomes: Counter = field(default_factory=Counter)
    host_rx: bytearray = field(default_factory=bytearray)
    sent_frames: list[bytes] = field(default_factory=list)

    @property
    def sent_states(self) -> set[ScoutState]:
        replies = (decode_reply(decode_frame(raw)) for raw in self.sent_frames)
        return {r.state for r in replies if isinstance(r, StateReply)}

    def checksum_valid_states(self) -> dict[ScoutState, bytes]:
        """Every state frame that passes every framing check anywhere in what the host received:
        a superset of what any frame finder could accept."""
        rx = bytes(self.host_rx)
        found = {}
        i = rx.find(START)
        while i >= 0:
            raw = rx[i : i + STATE_FRAME_SIZE]
            if len(raw) == STATE_FRAME_SIZE and raw[-1] == END:
                try:
                    reply = decode_reply(decode_frame(raw))
                except ScoutError:
                    reply = None
                if isinstance(reply, StateReply):
                    found[reply.state] = raw
            i = rx.find(START, i + 1)
        return found

    def intact_frames_seen(self) -> int:
        rx = bytes(self.host_rx)
        return sum(1 for raw in self.sent_frames if raw in rx)


def exchange_series(emu, proxy, wire, robot, n: int) -> Run:
    """``n`` alternating GS / VM(0, 0) exchanges with whatever faults the plan holds."""
    run = Run()
    robot.driver.add_tap(lambda d, data, t: run.host_rx.extend(data) if d == "rx" else None)
    first_frame = len(wire.robot_frames())
    replies_before = emu.controller.counters.replies
    for i in range(n):
        try:
            state = robot.driver.read_state() if i % 2 == 0 else robot.driver.drive_wheels(0, 0)
        except ReplyTimeoutError:
            run.outcomes["timeout"] += 1
        except (RejectedError, DecodeError) as exc:  # checksum passed, still refused
            run.outcomes[type(exc).__name__] += 1
        else:
            run.accepted.append(state)
            run.outcomes["accepted"] += 1
        run.exchanges += 1
    proxy.plan.clear()
    expected = emu.controller.counters.replies - replies_before
    assert wait_for(lambda: len(wire.robot_frames()) - first_frame >= expected)
    run.sent_frames = [f.raw for f in wire.robot_frames()[first_frame:]]
    return run


def check_nothing_corrupt_accepted(run: Run) -> list[int]:
    """Every accepted state is one the robot sent, or a frame that passed the 8-bit sum in what
    the host received (a collision two or more damaged bytes can make). Returns, for each such
    collision, how many bytes it differs from the nearest frame the robot sent."""
    sent = run.sent_states
    valid = run.checksum_valid_states()
    collisions = []
    for state in run.accepted:
        if state in sent:
            continue
        assert state in valid, f"accepted a state that no frame passing the checksum carried: {state}"
        raw = valid[state]
        distance = min(sum(a != b for a, b in zip(raw, s, strict=True)) for s in run.sent_frames if len(s) == len(raw))
        assert distance >= 2, "a single damaged byte always changes an 8-bit sum; it must not pass"
        collisions.append(distance)
    # Replies keep the robot's order: controller time never runs backwards among accepted states.
    genuine = [s.controller_time_ms for s in run.accepted if s in sent]
    assert genuine == sorted(genuine)
    return collisions


def open_through(proxy):
    return open_robot(str(proxy.link_path), reply_timeout_s=REPLY_TIMEOUT_S)


def test_row6_corruption_noise_and_fake_headers_never_yield_a_corrupt_reply(cable):
    emu, proxy, wire = cable
    robot = open_through(proxy)
    try:
        before = robot.driver.counters
        proxy.plan.set(ROBOT_TO_HOST, corrupt_rate=0.01, noise_rate=0.005, fake_header_rate=0.002)
        run = exchange_series(emu, proxy, wire, robot, 240)
        after = robot.driver.counters
    finally:
        robot.close()
    damage = proxy.counters(ROBOT_TO_HOST)
    assert damage.corrupted and damage.noise_bytes and damage.fake_headers
    collisions = check_nothing_corrupt_accepted(run)
    assert after.bad_frames > before.bad_frames and after.resyncs > before.resyncs
    assert run.outcomes["accepted"] > 0 and run.outcomes["timeout"] > 0
    intact = run.intact_frames_seen()
    genuine = sum(1 for s in run.accepted if s in run.sent_states)
    print(
        f"\nrow 6: {run.exchanges} exchanges, {run.outcomes['accepted'] / run.exchanges:.1%} succeeded; "
        f"{genuine}/{intact} intact frames recovered ({genuine / max(intact, 1):.2%}); "
        f"{after.bad_frames - before.bad_frames} bad frames counted; corrupt frames accepted "
        f"(8-bit sum collisions): {len(collisions)}; outcomes {dict(run.outcomes)}"
    )


@pytest.mark.parametrize("cable", [False], indirect=True)
def test_row7_bit_flips_inside_frames_are_rejected_and_slips_are_measured(cable):
    emu, proxy, wire = cable
    robot = open_through(proxy)
    try:
        before = robot.driver.counters
        proxy.plan.set(ROBOT_TO_HOST, bit_flip_rate=0.012)
        run = exchange_series(emu, proxy, wire, robot, 300)
        after = robot.driver.counters
    finally:
        robot.close()
    assert proxy.counters(ROBOT_TO_HOST).bits_flipped > 0
    slips = check_nothing_corrupt_accepted(run)
    damage = wire.damaged_bytes_per_frame()[-len(run.sent_frames) :]
    flipped_frames = sum(1 for n in damage if n)
    multiple = sum(1 for n in damage if n >= 2)
    assert flipped_frames > 0 and after.bad_frames > before.bad_frames
    assert len(slips) <= multiple
    print(
        f"\nrow 7: {flipped_frames} of {len(damage)} frames had flipped bits ({multiple} with two or more "
        f"damaged bytes); {after.bad_frames - before.bad_frames} bad frames counted, "
        f"{flipped_frames - len(slips)} rejected; {len(slips)} slipped past the 8-bit sum = "
        f"{len(slips) / flipped_frames:.2%} of damaged frames, {len(slips) / max(multiple, 1):.2%} of multiply "
        f"damaged ones (byte distances {slips}); outcomes {dict(run.outcomes)}"
    )


@pytest.mark.parametrize("cable", [False], indirect=True)
def test_row8_absurd_length_fields_keep_the_driver_buffer_within_one_frame(cable):
    emu, proxy, wire = cable
    robot = open_through(proxy)
    finder = robot.driver._finder  # the driver's own frame finder: its buffer is the bound at stake
    peak = [0]
    for name in ("feed", "flush"):
        original = getattr(finder, name)

        def watched(*args, _original=original):
            found = _original(*args)
            peak[0] = max(peak[0], finder.pending)
            return found

        setattr(finder, name, watched)
    # In front of each reply: a header claiming the longest LENGTH the finder allows, then
    # more garbage than a whole frame of that length.
    longest = finder.max_length
    garbage = bytes((i * 37 + 11) & 0xFF for i in range(2 * finder.max_frame_size))
    blob = bytes((START, longest & 0xFF, longest >> 8)) + garbage

    def ahead_of_each_reply(direction, data, t):
        if direction == "tx":
            proxy.inject(ROBOT_TO_HOST, blob, ahead_of_next=True)

    try:
        before = robot.driver.counters
        robot.driver.add_tap(ahead_of_each_reply)
        held_back = exchange_series(emu, proxy, wire, robot, 8)
        robot.driver.remove_tap(ahead_of_each_reply)
        peak_behind_blob = peak[0]
        proxy.plan.set(ROBOT_TO_HOST, fake_header_rate=0.004, noise_rate=0.004)
        run = exchange_series(emu, proxy, wire, robot, 150)
        after = robot.driver.counters
    finally:
        robot.close()
    assert proxy.counters(ROBOT_TO_HOST).injected == held_back.exchanges * len(blob)
    # Every intact reply behind a maximal false frame and its garbage was still found...
    assert held_back.outcomes["accepted"] == held_back.exchanges
    # ...while the finder never held more than one frame of the largest length it allows.
    assert peak_behind_blob <= finder.max_frame_size and peak[0] <= finder.max_frame_size
    assert proxy.counters(ROBOT_TO_HOST).fake_headers > 0
    assert after.bad_frames > before.bad_frames and after.resyncs > before.resyncs
    check_nothing_corrupt_accepted(held_back)
    check_nothing_corrupt_accepted(run)
    print(
        f"\nrow 8: finder buffer peak {peak_behind_blob} bytes behind {held_back.exchanges} maximal false "
        f"headers, {peak[0]} overall (max frame size {finder.max_frame_size}); "
        f"{after.bad_frames - before.bad_frames} bad frames, {after.resyncs - before.resyncs} resyncs; "
        f"random fake headers: outcomes {dict(run.outcomes)}"
    )


# ---------------------------------------------------------------------- row 23: line noise


def test_row23_a_command_whose_length_claims_kilobytes_is_ridden_out_by_a_quiet_line(cable):
    """A damaged LENGTH high byte (01 08 0f: 3852 bytes claimed) in front of a VM: the
    controller swallows every resend into that claim. The driver stops sending after two
    silent sends, the controller abandons the claim after its frame gap, and a reply comes back
    although the host sent far fewer bytes than the claim (a fill would need them all)."""
    _emu, proxy, _wire = cable
    robot = open_robot(str(proxy.link_path), reply_timeout_s=LoopSection().link_stale_s / 2)
    false_header = bytes((START, 0x08, 0x0F))
    claimed = (false_header[1] | false_header[2] << 8) + 4
    try:
        robot.driver.read_state()
        sent_before = proxy.counters(HOST_TO_ROBOT).bytes_delivered
        proxy.inject(HOST_TO_ROBOT, false_header)  # the command follows well within the frame gap
        assert wait_for(lambda: proxy.counters(HOST_TO_ROBOT).injected == len(false_header))
        failed = 0
        for _ in range(5):
            try:
                robot.driver.drive_wheels(0, 0)
                break
            except ReplyTimeoutError:
                failed += 1
        else:
            pytest.fail("no intact reply in 5 commands behind a LENGTH claiming kilobytes")
        sent = proxy.counters(HOST_TO_ROBOT).bytes_delivered - sent_before
        resends = robot.driver.counters.resends
    finally:
        robot.close()
    assert sent < claimed
    print(f"\nrow 23: behind a {claimed}-byte claim: {failed} command(s) timed out, {sent} B sent, {resends} resends")


NOISE_RATE = 0.001
NOISE_TICKS = 120


def test_row23_a_demonstration_recorded_at_0_1_percent_corruption_has_no_latched_stop_and_no_gap(cable, tmp_path):
    """Both directions of the cable corrupt 0.1 % of their bytes (the paced emulator on a real
    pty, the proxy in between, the daemon's reply deadline of half the stale threshold): the
    recorded episode has no stop that needs a re-arm, the link is never stale, and no two
    recorded steps are further apart than the loop's ``link_stale_s``.

    The gaps are taken on the ticks' schedule (absolute deadlines), so a gap is a count of
    periods: at 10 Hz a tick without a fresh state makes a gap of two periods, which is the
    stale threshold; two such ticks in a row would exceed it. That is the noise a command with a
    damaged LENGTH can cost (the controller waits out its frame gap before it listens again)."""
    from scoutd.runtime.demo import RecordingListener
    from scoutd.runtime.recorder import Recorder
    from scoutd.runtime.recording import open_recording

    _emu, proxy, _wire = cable
    robot = open_robot(str(proxy.link_path), reply_timeout_s=LoopSection().link_stale_s / 2)
    loop = make_loop(robot)
    loop.set_source(Cruise())
    recorder = Recorder(tmp_path / "noisy.mcap", {"task": "row23"}, clock=robot.clock.now)
    listener = RecordingListener(recorder)
    loop.add_listener(listener)
    ticks = []
    loop.add_listener(type("Ticks", (), {"on_tick": lambda self, t: ticks.append(t)})())
    for direction in (HOST_TO_ROBOT, ROBOT_TO_HOST):
        proxy.plan.set(direction, corrupt_rate=NOISE_RATE)
    try:
        loop.connect()
        listener.begin()
        loop.run(connect=False, until=lambda t: t.index >= NOISE_TICKS, shutdown=False)
        listener.end()
        resends = robot.driver.counters.resends
    finally:
        loop.shutdown()
        recorder.close()
        robot.close()
    corrupted = proxy.counters(HOST_TO_ROBOT).corrupted + proxy.counters(ROBOT_TO_HOST).corrupted
    assert corrupted > 0, "the cable corrupted nothing: raise NOISE_TICKS"
    kinds = [e.kind for t in ticks for e in t.events]
    assert "link_lost" not in kinds and loop.stats.stale_latched == 0, kinds
    assert ticks[-1].latched is None
    assert "link_stale" not in kinds and "link_stale_stop" not in kinds, kinds
    steps = next(iter(open_recording(tmp_path / "noisy.mcap").episodes.values())).steps
    recorded = [t for t in ticks if t.state is not None]
    gaps = [b.scheduled_s - a.scheduled_s for a, b in itertools.pairwise(recorded)]
    assert len(steps) >= NOISE_TICKS * 0.8 and max(gaps) <= loop.link_stale_s + 1e-9
    wall_gaps = [b - a for a, b in itertools.pairwise(s["host_monotonic_s"] for s in steps)]
    print(
        f"\nrow 23: {corrupted} bytes corrupted over {len(ticks)} ticks; {resends} resends; "
        f"{len(steps)} steps recorded, {len(ticks) - len(recorded)} ticks without a fresh state; longest gap "
        f"{max(gaps) * 1000:.0f} ms on the schedule, {max(wall_gaps) * 1000:.0f} ms as recorded (stale threshold "
        f"{loop.link_stale_s * 1000:.0f} ms); 0 stale stops, 0 re-arms"
    )
