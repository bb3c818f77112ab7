"""The control loop against the emulated robot in virtual time: schedule, one command per
tick, connect sequence, safety latches, link loss and listener failures."""

from __future__ import annotations

import itertools
from itertools import pairwise

import pytest

from firmware_proto.framing import Frame, FrameFinder
from firmware_proto.messages import MessageType, decode_command
from scoutd.robot import open_robot, sim_url
from scoutd.runtime.loop import ConnectSettings, ControlLoop, LoopError, SourceOutput
from scoutd.runtime.safety import SafetyConfig, SafetyLayer, WheelCommand

_link_names = itertools.count()


class WireLog:
    """Tap that decodes every command the host sends."""

    def __init__(self) -> None:
        self.finder = FrameFinder()
        self.commands = []

    def __call__(self, direction, data, t) -> None:
        if direction == "tx":
            self.commands += [decode_command(e) for e in self.finder.feed(data) if isinstance(e, Frame)]

    def of_type(self, frame_type):
        return [c for c in self.commands if frame_type == c.TYPE]


@pytest.fixture
def robot():
    handle = open_robot(sim_url("straight-wall", seed=3, link=f"loop-test-{next(_link_names)}"))
    yield handle
    handle.close()


def make_loop(robot, **kw) -> tuple[ControlLoop, WireLog]:
    wire = WireLog()
    robot.driver.add_tap(wire)
    safety = kw.pop("safety", SafetyLayer())
    loop = ControlLoop(robot.driver, safety, clock=robot.clock, **kw)
    return loop, wire


class Constant:
    def __init__(self, right, left, source="human"):
        self.cmd = WheelCommand(right, left, source)

    def poll(self, now_s, state):
        return SourceOutput(self.cmd)


class Once:
    """A fresh command on the first poll only, then silence."""

    def __init__(self, right, left):
        self.cmd = WheelCommand(right, left, "human")
        self.sent = False

    def poll(self, now_s, state):
        if self.sent:
            return SourceOutput()
        self.sent = True
        return SourceOutput(self.cmd)


def test_connect_arms_watchdog_and_sonar_then_one_motion_command_per_tick(robot):
    loop, wire = make_loop(robot, rate_hz=10, connect=ConnectSettings(watchdog_s=2, sonar_rate_4ms=15))
    loop.set_source(Constant(50, 50))
    ticks = []
    loop.add_listener(type("L", (), {"on_tick": lambda self, t: ticks.append(t)})())
    loop.run(duration_s=3.0)
    assert [c.timeout_s for c in wire.of_type(MessageType.CONF_TM)][-1] == 2
    assert wire.of_type(MessageType.CONF_SN)[0].firing_order[:3] == (0, 2, 15)
    vms = wire.of_type(MessageType.VM)
    # one VM per tick, plus the final zero on shutdown
    assert len(ticks) == 30 and len(vms) == len(ticks) + 1
    assert (vms[-1].right_wheel, vms[-1].left_wheel) == (0, 0)
    assert all(t.state is not None for t in ticks)
    assert [t.index for t in ticks] == list(range(30))
    assert ticks[-1].scheduled_s - ticks[0].scheduled_s == pytest.approx(2.9)


def test_late_ticks_are_counted_and_skipped_not_replayed(robot):
    loop, wire = make_loop(robot, rate_hz=10)
    loop.set_source(Constant(0, 0))
    seen = []

    class Slow:
        def on_tick(self, tick):
            seen.append(tick)
            if tick.index == 5:
                robot.clock.sleep(0.35)  # this tick (at 0.5 s) overran into the 0.8 s slot

    loop.add_listener(Slow())
    loop.run(duration_s=2.0)
    gaps = [b.scheduled_s - a.scheduled_s for a, b in pairwise(seen)]
    # The 0.6 and 0.7 s slots are skipped, the 0.8 s slot runs (late, within its period)...
    assert max(gaps) == pytest.approx(0.3)
    assert min(gaps) == pytest.approx(0.1)  # ...and nothing is replayed in a burst
    assert loop.stats.late_ticks == 2
    assert seen[6].skipped_before == 2


def test_command_silence_sends_zero_within_timeout_plus_one_tick(robot):
    config = SafetyConfig(command_timeout_s=0.5)
    loop, wire = make_loop(robot, rate_hz=10, safety=SafetyLayer(config))
    loop.set_source(Once(100, 100))
    ticks = []
    loop.add_listener(type("L", (), {"on_tick": lambda self, t: ticks.append(t)})())
    loop.run(duration_s=2.0)
    first = ticks[0].host_monotonic_s
    zero_at = next(t.host_monotonic_s for t in ticks if t.command == (0, 0))
    assert zero_at - first <= config.command_timeout_s + loop.period_s + 1e-9
    assert any(e.kind == "command_timeout" for t in ticks for e in t.events)


def test_bumper_contact_latches_a_stop_until_reset(robot):
    # Face the wall (at y = 0) from 0.3 m away.
    robot.sim.robot.place(robot.sim.true_pose._replace(y=-0.30, heading=1.5708))
    loop, wire = make_loop(robot, rate_hz=10)
    loop.set_source(Constant(150, 150))
    ticks = []
    loop.add_listener(type("L", (), {"on_tick": lambda self, t: ticks.append(t)})())
    loop.run(duration_s=4.0)
    latched = [t for t in ticks if t.latched == "bumper"]
    assert latched, "driving into the wall must press a bumper"
    first = ticks.index(latched[0])
    assert all(t.command == (0, 0) for t in ticks[first:])
    assert any(e.kind == "bumper_latched" for t in ticks for e in t.events)


def test_link_loss_stops_reconnects_and_stays_stopped_until_rearmed(robot):
    loop, wire = make_loop(robot, rate_hz=10, reconnect_initial_s=0.1)
    loop.set_source(Constant(60, 60))
    ticks = []

    class Cable:
        def on_tick(self, tick):
            ticks.append(tick)
            if tick.index == 5:
                robot.sim.unplug()
            if tick.index == 12:
                robot.sim.replug()

    loop.add_listener(Cable())
    loop.run(duration_s=3.0)
    kinds = [e.kind for t in ticks for e in t.events]
    assert "link_down" in kinds and "link_restored" in kinds
    restored = next(i for i, t in enumerate(ticks) if any(e.kind == "link_restored" for e in t.events))
    after = [t for t in ticks[restored:] if t.command is not None]
    assert after and all(t.command == (0, 0) for t in after)  # 0 motion commands before re-arm
    assert all(t.latched == "link_lost" for t in after)
    assert loop.stats.reconnects == 1


def test_a_failing_listener_stops_the_loop_and_the_robot(robot):
    loop, wire = make_loop(robot, rate_hz=10)
    loop.set_source(Constant(80, 80))

    class Broken:
        def on_tick(self, tick):
            if tick.index == 3:
                raise RuntimeError("disk on fire")

    loop.add_listener(Broken())
    with pytest.raises(LoopError, match="disk on fire"):
        loop.run(duration_s=5.0)
    last = wire.of_type(MessageType.VM)[-1]
    assert (last.right_wheel, last.left_wheel) == (0, 0)
    assert isinstance(loop.failure, LoopError)


def test_a_failing_source_latches_a_stop_with_one_event(robot):
    loop, wire = make_loop(robot, rate_hz=10)

    class Exploding:
        def poll(self, now_s, state):
            raise ValueError("model returned NaN")

    loop.set_source(Exploding())
    ticks = []
    loop.add_listener(type("L", (), {"on_tick": lambda self, t: ticks.append(t)})())
    loop.run(duration_s=1.0)
    assert all(t.command == (0, 0) for t in ticks)
    assert sum(e.kind == "source_error" for t in ticks for e in t.events) == 1
    assert ticks[-1].latched is not None


def test_rate_above_the_wire_limit_is_refused(robot):
    with pytest.raises(ValueError, match="wire limit"):
        ControlLoop(robot.driver, SafetyLayer(), rate_hz=100)


def test_non_finite_policy_output_never_reaches_the_wire(robot):
    loop, wire = make_loop(robot, rate_hz=10)
    values = itertools.cycle([float("nan"), float("inf"), -float("inf"), 1e12, 40000.0, 30.0])

    class Wild:
        def poll(self, now_s, state):
            v = next(values)
            return SourceOutput(WheelCommand(v, -v, "policy"))

    loop.set_source(Wild())
    loop.run(duration_s=3.0)
    vms = wire.of_type(MessageType.VM)
    assert vms
    limit = loop.safety.config.max_wheel_speed
    assert all(abs(v.right_wheel) <= limit and abs(v.left_wheel) <= limit for v in vms)


def test_emergency_stop_latches_until_reset(robot):
    loop, wire = make_loop(robot, rate_hz=10)
    loop.set_source(Constant(60, 60))
    ticks = []

    class Button:
        def on_tick(self, tick):
            ticks.append(tick)
            if tick.index == 5:
                robot.sim.robot.press_estop()
            if tick.index == 10:
                robot.sim.robot.release_estop()

    loop.add_listener(Button())
    loop.run(duration_s=2.0)
    latched = [i for i, t in enumerate(ticks) if t.latched == "estop"]
    assert latched and latched[-1] == len(ticks) - 1  # still latched after release: needs reset
    assert all(t.command == (0, 0) for t in ticks[latched[0] :])


def test_deadman_release_sends_one_zero_command_then_the_safety_timeout_holds(robot):
    from drivers.joystick import JoystickInput
    from scoutd.runtime.sources import TeleopSource

    class Pad:
        def __init__(self):
            self.held = True

        def read(self):
            return JoystickInput(0.8 if self.held else 0.0, 0.0, self.held, False, frozenset(), True)

    pad = Pad()
    loop, wire = make_loop(robot, rate_hz=10)
    loop.set_source(TeleopSource(pad))
    ticks = []

    class Hand:
        def on_tick(self, tick):
            ticks.append(tick)
            if tick.index == 15:
                pad.held = False

    loop.add_listener(Hand())
    loop.run(duration_s=3.0)
    release = 16  # the first tick that reads the released deadman
    assert ticks[release - 1].command != (0, 0)
    assert ticks[release].command == (0, 0) and ticks[release].source == "human"
    assert all(t.command == (0, 0) for t in ticks[release:])


class DriverOnLoopTime:
    """``time`` for the driver module, on the simulation's clock, so reply deadlines are counted
    in virtual seconds as the loop's are (bench/soak.py does the same)."""

    def __init__(self, clock) -> None:
        self._clock = clock

    def monotonic(self) -> float:
        return self._clock.now()

    def sleep(self, dt_s: float) -> None:
        self._clock.sleep(dt_s)


@pytest.fixture
def daemon_robot():
    """The emulated robot with the daemon's reply deadline: half the stale threshold."""
    handle = open_robot(
        sim_url("straight-wall", seed=3, link=f"loop-test-{next(_link_names)}"), reply_timeout_s=0.2 / 2
    )
    yield handle
    handle.close()


def run_with_silent_controller(
    robot, monkeypatch, *, silent_ticks: int, after_ticks: int = 15, rearm_at: int | None = None
):
    """Drive at a constant speed; from tick 5 on the host's commands never reach the controller
    for ``silent_ticks`` ticks (a noisy cable losing everything), then they do again."""
    import drivers.scout

    monkeypatch.setattr(drivers.scout, "time", DriverOnLoopTime(robot.clock))
    loop, _wire = make_loop(robot, rate_hz=10, link_stale_s=0.2, link_latch_after_s=1.0)
    loop.set_source(Constant(60, 60))
    port = robot.driver.link.port
    original_write = port.write
    silent = {"on": False}
    port.write = lambda data: len(data) if silent["on"] else original_write(data)
    ticks = []

    class Cable:
        def on_tick(self, tick):
            ticks.append(tick)
            silent["on"] = 5 <= tick.index + 1 < 5 + silent_ticks
            if rearm_at is not None and tick.index == rearm_at:
                loop.safety.reset(robot.clock.now())

    loop.add_listener(Cable())
    loop.run(until=lambda t: t.index >= 5 + silent_ticks + after_ticks)
    return loop, ticks


def event_ticks(ticks, kind):
    return [t.index for t in ticks if any(e.kind == kind for e in t.events)]


def test_a_short_stale_stretch_stops_the_robot_then_goes_on_without_a_rearm(daemon_robot, monkeypatch):
    loop, ticks = run_with_silent_controller(daemon_robot, monkeypatch, silent_ticks=5)  # 0.5 s < 1 s
    stale = event_ticks(ticks, "link_stale")
    assert len(stale) == 1 and event_ticks(ticks, "link_lost") == []
    cleared = event_ticks(ticks, "link_stale_cleared")
    assert len(cleared) == 1
    answered = next(t.index for t in ticks[stale[0] :] if t.state is not None)
    assert answered < cleared[0] <= answered + 1
    # Stopped while stale (the stale tick's own command was already on the wire) ...
    for t in ticks[stale[0] + 1 : answered]:
        assert t.latched == "link_lost" and t.command == (0, 0) and t.state is None, t
    # ... and moving again once intact replies are back, with nobody re-arming.
    assert all(t.latched is None for t in ticks[answered:])
    assert any(t.command is not None and t.command[0] > 0 and t.state is not None for t in ticks[answered:])
    assert (loop.stats.stale_recovered, loop.stats.stale_latched) == (1, 0)
    assert loop.resends_per_min() > 0  # every silent tick's VM was sent again


def test_a_stale_stretch_beyond_link_latch_after_s_latches_until_rearmed(daemon_robot, monkeypatch):
    rearm_at = 5 + 14 + 5
    loop, ticks = run_with_silent_controller(daemon_robot, monkeypatch, silent_ticks=14, rearm_at=rearm_at)  # 1.4 s
    stale, lost = event_ticks(ticks, "link_stale"), event_ticks(ticks, "link_lost")
    assert len(stale) == 1 and len(lost) == 1 and lost[0] > stale[0]
    restored = event_ticks(ticks, "link_restored")
    assert restored and event_ticks(ticks, "link_stale_cleared") == []
    for t in ticks[stale[0] + 1 : rearm_at + 1]:
        assert t.latched == "link_lost" and t.command in (None, (0, 0)), t
    assert any(t.command is not None and t.command[0] > 0 for t in ticks[rearm_at + 1 :])
    assert (loop.stats.stale_recovered, loop.stats.stale_latched) == (0, 1)


def test_link_latch_after_s_below_the_stale_threshold_is_refused(robot):
    with pytest.raises(ValueError, match="link_latch_after_s"):
        make_loop(robot, link_stale_s=0.5, link_latch_after_s=0.2)


def test_a_zero_odometry_lost_to_line_noise_is_an_event_not_a_crash(robot, monkeypatch):
    """Regression: the soak at 0.1 % corruption died when an episode's ZR drew no intact reply."""
    from firmware_proto.errors import ReplyTimeoutError

    loop, _wire = make_loop(robot, rate_hz=10)
    loop.connect()

    def lost(*_args):
        raise ReplyTimeoutError("no intact reply to ZR")

    monkeypatch.setattr(robot.driver, "zero_odometry", lost)
    assert loop.zero_odometry() is None
    tick = loop.step()
    assert [e.kind for e in tick.events] == ["zero_odometry_failed"] and tick.latched is None
