"""The live view end to end: a Foxglove client (foxglove.sdk.v1 over `websockets`) watches a
real-time control loop on the emulated robot, drives it from the Teleop panel's messages, and
a viewer that stops reading cannot delay a tick."""

from __future__ import annotations

import base64
import itertools
import json
import logging
import math
import threading

import pytest
from foxglove_client import FoxgloveClient, double, fields, packed_doubles

from scoutd.live.channels import CHANNELS, SONAR_RING_RADIUS_M, WorldScene, sonar_scan_ranges_m
from scoutd.live.server import LiveView
from scoutd.robot import open_robot, sim_url
from scoutd.runtime.loop import ControlLoop, SourceOutput
from scoutd.runtime.safety import SafetyLayer, WheelCommand

_links = itertools.count()


class Forward:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(40, 40, "human"))


class Ticks:
    def __init__(self) -> None:
        self.ticks = []

    def on_tick(self, tick) -> None:
        self.ticks.append(tick)


class Running:
    """A real-time loop on the emulator with a live view attached, run in a thread."""

    def __init__(self, *, rate_hz=10.0, allow_teleop=False, source=None, **view_kw) -> None:
        self.robot = open_robot(sim_url("straight-wall", seed=3, virtual=False, link=f"live-{next(_links)}"))
        self.loop = ControlLoop(self.robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=self.robot.clock)
        self.view = LiveView(
            port=0,
            allow_teleop=allow_teleop,
            world=WorldScene.of(self.robot.sim.robot.world, "wall-follow-left"),
            true_pose=self.robot.true_pose,
            **view_kw,
        ).start()
        self.record = Ticks()
        self.loop.add_listener(self.record)
        self.loop.add_listener(self.view)
        self.loop.set_source(self.view.teleop if source is None else source)
        self.thread = threading.Thread(target=self.loop.run, daemon=True)
        self.thread.start()

    def client(self, **kw) -> FoxgloveClient:
        client = FoxgloveClient(self.view.url, **kw)
        client.wait_for_channels(self.view_topics())
        return client

    def view_topics(self):
        return list(CHANNELS)

    def close(self) -> None:
        self.loop.request_stop()
        self.thread.join(timeout=10)
        self.robot.close()


@pytest.fixture
def running(request):
    made = []

    def make(**kw):
        made.append(Running(**kw))
        return made[-1]

    yield make
    for run in made:
        run.close()


def test_channels_are_advertised_with_their_schemas_and_values_match_the_emulator(running):
    run = running(source=Forward())
    client = run.client()
    assert client.ws.subprotocol == "foxglove.sdk.v1"
    for topic, spec in CHANNELS.items():
        channel = client.channels[topic]
        assert (channel["schemaName"], channel["encoding"]) == (spec.schema_name, spec.message_encoding), topic
    assert base64.b64decode(client.channels["/sonar/scan"]["schema"]) == CHANNELS["/sonar/scan"].schema_data
    client.subscribe("/sonar/scan", "/odom/pose", "/sim/world", "/wheels")
    _, scene = client.first("/sim/world")  # the static world arrives for a late subscriber
    assert len(fields(fields(scene)[2][0])[11]) == 2  # walls and the ideal path
    _, scan = client.first("/sonar/scan", where=lambda p: math.isfinite(packed_doubles(fields(p)[6][0])[0]))
    ranges = packed_doubles(fields(scan)[6][0])
    states = [t.state for t in list(run.record.ticks) if t.state is not None]
    matching = [s for s in states if sonar_scan_ranges_m(s.sonar_ranges_in) == pytest.approx(ranges)]
    assert matching, "the scan is not any state the emulator returned"
    state = matching[-1]
    assert double(fields(scan), 5) == pytest.approx(math.radians(337.5))
    for sonar, reading in enumerate(state.sonar_ranges_in):  # metres from the centre, at i x 22.5 deg
        expected = math.inf if reading == 255 else reading * 0.0254 + SONAR_RING_RADIUS_M
        assert ranges[sonar] == pytest.approx(expected)
    _, pose = client.first("/odom/pose", where=lambda p: True)
    position = fields(fields(fields(pose)[3][0])[1][0])
    xs = [s.x_m for s in [t.state for t in list(run.record.ticks) if t.state is not None]]
    assert min(abs(double(position, 1) - x) for x in xs) < 1e-9
    _, wheels = client.first("/wheels", where=lambda p: json.loads(p)["command_right_m_s"] > 0)
    sent = {t.command[0] * 0.00254 for t in list(run.record.ticks) if t.command}  # ramped up to 40
    assert min(abs(json.loads(wheels)["command_right_m_s"] - v) for v in sent) < 1e-12
    client.close()


def teleop_client(run, channel_id=7):
    client = run.client()
    client.subscribe("/log")
    client.advertise(channel_id, "/cmd_vel", "geometry_msgs/msg/Twist")
    return client


def wait_ticks(run, condition, max_ticks=60):
    """Ticks from now until ``condition(tick)`` holds (an assertion after ``max_ticks``)."""
    start = len(run.record.ticks)
    event = threading.Event()

    class Until:
        def on_tick(self, tick):
            if condition(tick) or len(run.record.ticks) - start > max_ticks:
                event.set()

    watcher = Until()
    run.loop.add_listener(watcher)
    assert event.wait(timeout=max_ticks * run.loop.period_s + 10)
    run.loop.remove_listener(watcher)
    ticks = run.record.ticks[start:]
    assert condition(ticks[-1]), f"not within {max_ticks} ticks"
    return ticks


def test_teleop_drives_the_robot_and_silence_stops_it(running):
    run = running(allow_teleop=True)
    client = teleop_client(run)
    stop = threading.Event()

    def publish():
        while not stop.wait(0.05):
            client.publish_twist(7, 0.2, 0.0)

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    ticks = wait_ticks(run, lambda t: t.state is not None and t.state.right_wheel_speed > 0)
    driven = [t.command for t in ticks if t.command and t.command[0] > 0]
    assert driven and all(right == left for right, left in driven)
    assert max(right for right, _ in driven) <= run.loop.safety.config.max_wheel_speed
    stop.set()
    publisher.join()
    ticks = wait_ticks(run, lambda t: t.command == (0, 0), max_ticks=20)
    # the deadman (0.5 s) stops it: never more than the deadman's ticks after the last message
    assert len([t for t in ticks if t.command != (0, 0)]) <= 0.5 / run.loop.period_s + 2
    assert all(t.command == (0, 0) for t in wait_ticks(run, lambda t: True, max_ticks=0) if t.command)
    client.close()


def test_teleop_off_refuses_and_logs(running, caplog):
    run = running(allow_teleop=False)
    client = teleop_client(run)
    with caplog.at_level(logging.WARNING, logger="scoutd.live.teleop"):
        for _ in range(5):
            client.publish_twist(7, 0.2, 0.0)
        _, log = client.first("/log", where=lambda p: b"teleop is off" in p)
    assert double(fields(log), 2) == 4  # error
    assert run.view.teleop.refused >= 1 and run.view.teleop.seat is None
    assert "teleop_refused" in caplog.text
    ticks = wait_ticks(run, lambda t: True, max_ticks=5)
    assert all(t.command in (None, (0, 0)) for t in run.record.ticks)
    client.close()
    del ticks


def test_a_second_publisher_does_not_get_the_seat(running):
    run = running(allow_teleop=True)
    first = teleop_client(run, channel_id=1)
    second = teleop_client(run, channel_id=2)
    first.publish_twist(1, 0.1, 0.0)
    wait_ticks(run, lambda t: run.view.teleop.seat is not None, max_ticks=20)
    seat = run.view.teleop.seat
    second.publish_twist(2, -0.3, 0.0)
    _, log = second.first("/log", where=lambda p: b"holds the driver's seat" in p)
    assert run.view.teleop.seat == seat
    ticks = wait_ticks(run, lambda t: bool(t.command) and t.command[0] > 0, max_ticks=20)
    assert all(t.command[0] >= 0 for t in ticks if t.command)  # the second client's reverse never sent
    first.close()
    second.close()


def test_a_viewer_that_stops_reading_never_delays_a_tick(running):
    run = running(rate_hz=50.0, source=Forward(), viewer_backlog=16)
    # websockets stops reading the socket when its queue is full; the small window fills at once
    stuck = run.client(max_queue=1, receive_buffer=4096)
    stuck.subscribe(*CHANNELS)
    watcher = run.client()
    watcher.subscribe("/wheels")
    before = len(run.record.ticks)
    ticks = wait_ticks(run, lambda t: len(run.record.ticks) - before >= 150, max_ticks=200)
    assert len(ticks) >= 150 and all(t.command is not None for t in ticks)  # the loop went on
    assert run.view.stats.dropped_ticks == 0  # the publisher kept up; the SDK dropped for the viewer
    wait_ticks(run, lambda t: True, max_ticks=2)
    # the publisher kept up: no more waiting than one batch of ticks (and the few in flight)
    one_batch = math.ceil(run.view.batch_s * 50.0) + 1
    assert run.view.stats.ticks_published >= run.view.stats.ticks_queued - one_batch - 3
    watcher.first("/wheels", timeout_s=5)  # a healthy viewer is still served
    watcher.close()
    stuck.close()


def test_nothing_is_encoded_without_a_viewer_and_a_viewer_gets_only_what_it_subscribed_to(running):
    run = running(source=Forward())
    published = run.view.stats.messages_published
    wait_ticks(run, lambda t: run.view.stats.ticks_published >= 10, max_ticks=40)
    client = run.client()  # connected and shown the channels, but subscribed to none
    wait_ticks(run, lambda t: True, max_ticks=5)
    assert not published, "nothing is watched, so nothing may be encoded"
    client.subscribe("/odom/path")
    _, path = client.first("/odom/path")
    # the trail grew while nobody watched: the first trail sent holds those ticks' poses
    assert len(fields(path)[3]) >= 10
    wait_ticks(run, lambda t: True, max_ticks=5)
    assert set(published) == {"/odom/path"}
    client.close()  # the viewer leaves: encoding stops again
    wait_ticks(run, lambda t: True, max_ticks=3)
    after_leaving = published["/odom/path"]
    wait_ticks(run, lambda t: True, max_ticks=12)
    assert published["/odom/path"] == after_leaving


def fake_tick(index, host_s=0.0, events=()):
    return type("T", (), {"annotations": {}, "index": index, "host_monotonic_s": host_s, "events": events})()


def test_the_queue_is_bounded_and_drops_the_oldest():
    view = LiveView(port=0, queue_ticks=3)  # not started: nothing consumes the queue
    run_ticks = [fake_tick(i, 0.1 * i) for i in range(5)]
    for tick in run_ticks:
        view.on_tick(tick)
    assert view.stats.dropped_ticks == 2
    assert [entry[0].index for entry in view._queue] == [2, 3, 4]
    assert view._doorbell.qsize() == 1  # one ring waits for the publisher, however many ticks


def test_the_publisher_is_woken_once_per_batch_of_ticks_and_at_once_for_a_safety_event():
    view = LiveView(port=0, batch_s=0.08)  # not started: the test plays the publisher's part
    rang = []

    def tick(index, host_s, events=()):
        view.on_tick(fake_tick(index, host_s, events))
        rang.append(view._doorbell.qsize())
        while not view._doorbell.empty():  # what the publisher does when it wakes
            view._doorbell.get_nowait()
            view._rung = False

    for i in range(6):  # 10 Hz: every second tick wakes it
        tick(i, 0.1 * i)
    assert rang == [0, 1, 0, 1, 0, 1]
    tick(6, 0.6, events=("bumper",))  # a safety event goes out at once
    assert rang[-1] == 1
    assert [entry[0].index for entry in view._queue] == list(range(7))  # every tick is kept for it
    with pytest.raises(ValueError, match="batch_s"):
        LiveView(port=0, batch_s=5)


def test_a_viewer_gets_the_moving_channels_at_the_view_rate_and_every_event_and_pose():
    from firmware_proto.state import ScoutState
    from scoutd.runtime.loop import Tick
    from scoutd.runtime.safety import SafetyEvent

    view = LiveView(port=0, rate_hz=5.0, world=None, true_pose=lambda: (0.0, 0.0, 0.0)).start()
    client = FoxgloveClient(view.url)
    client.wait_for_channels(["/sonar/scan", "/log", "/odom/path"])
    client.subscribe("/sonar/scan", "/wheels", "/log", "/odom/path")
    pause = threading.Event()  # never set: a sleep that reads as one
    for _ in range(200):  # the SDK has taken the subscriptions (10 s at most)
        if view._subscribed_topics() == {"/sonar/scan", "/wheels", "/log", "/odom/path"}:
            break
        pause.wait(0.05)
    for i in range(20):  # 2 s of a 10 Hz loop, a bumper event on every tick
        state = ScoutState(x_tenth_in=100 * i)
        event = SafetyEvent("bumper_latched", 0.1 * i, {"tick": i})
        view.on_tick(Tick(i, 0.1 * i, 100.0 + 0.1 * i, state, (0, 0), "safety", None, {}, frozenset(), (event,), None))
    for _ in range(200):  # the publisher takes them (10 s at most)
        if view.stats.ticks_published == 20:
            break
        pause.wait(0.05)
    published = view.stats.messages_published
    assert view.stats.ticks_published == 20 and view.stats.ticks_sent == 10
    assert published["/sonar/scan"] == published["/wheels"] == 10  # 5 Hz of a 10 Hz loop
    assert published["/log"] == 20  # events are never thinned
    _, path = client.first("/odom/path", where=lambda p: len(fields(p)[3]) >= 10)
    xs = [double(fields(fields(entry)[1][0]), 1) for entry in fields(path)[3]]
    assert xs == pytest.approx([0.254 * i for i in range(len(xs))])  # every tick's pose, none skipped
    client.close()
    view.stop()


def test_an_address_that_is_not_this_machines_is_named_as_the_problem_not_the_port():
    """Found by a user: `run --live 8.8.8.8:8765` said "choose another port"."""
    from scoutd.live.server import LiveViewError

    with pytest.raises(LiveViewError, match="192.0.2.1 is no address of this machine") as refused:
        LiveView(address="192.0.2.1", port=0).start()  # TEST-NET-1: never a local address
    assert "choose another port" not in str(refused.value)
