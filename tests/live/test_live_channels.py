"""The pure mapping onto Foxglove's schemas: SI units, REP-103 angles, the frame tree."""

from __future__ import annotations

import json
import math

import pytest
from foxglove.messages import (
    FrameTransform,
    FrameTransforms,
    LaserScan,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)
from foxglove_client import double, fields, packed_doubles

from firmware_proto.state import ScoutState
from scoutd.live.channels import (
    CHANNELS,
    SONAR_RING_RADIUS_M,
    TOPIC_BUMPER,
    TOPIC_LOG,
    TOPIC_MONITOR,
    TOPIC_PATH,
    TOPIC_POSE,
    TOPIC_SCAN,
    TOPIC_TF,
    TOPIC_TRUE_PATH,
    TOPIC_WHEELS,
    TOPIC_WORLD,
    MonitorReading,
    StandardChannels,
    StepEvent,
    WorldScene,
    sonar_angle_rad,
    sonar_scan_ranges_m,
)

T0 = 1_700_000_000_123_456_789


def by_topic(messages):
    out = {}
    for message in messages:
        out.setdefault(message.topic, []).append(message)
    return out


def test_field_numbers_used_by_the_tests_match_the_sdk():
    scan = fields(
        LaserScan(
            start_angle=0.5,
            end_angle=1.5,
            ranges=[1.0, 2.0],
            frame_id="f",
            pose=Pose(position=Vector3(x=3.0), orientation=Quaternion(w=1.0)),
        ).encode()
    )
    assert double(scan, 4) == 0.5 and double(scan, 5) == 1.5
    assert packed_doubles(scan[6][0]) == [1.0, 2.0] and scan[2] == [b"f"]
    assert double(fields(fields(scan[3][0])[1][0]), 1) == 3.0


def test_sonar_ring_as_a_laser_scan_in_metres_at_the_ring_angles():
    ranges_in = tuple(range(10, 26))
    ranges_in = ranges_in[:5] + (255,) + ranges_in[6:]
    msgs = by_topic(StandardChannels().step(T0, ScoutState(sonar_ranges_in=ranges_in)))
    scan = fields(msgs[TOPIC_SCAN][0].data)
    assert scan[2] == [b"base_link"]
    assert double(scan, 4) == 0.0
    assert double(scan, 5) == pytest.approx(math.radians(337.5))
    ranges = packed_doubles(scan[6][0])
    assert len(ranges) == 16
    for sonar, reading in enumerate(ranges_in):
        if reading == 255:
            assert ranges[sonar] == math.inf  # no echo: no return, not 6.5 m
        else:
            assert ranges[sonar] == pytest.approx(reading * 0.0254 + SONAR_RING_RADIUS_M)
    assert pytest.approx(7.5 * 0.0254) == SONAR_RING_RADIUS_M


def test_frames_odom_to_base_link_and_world_to_true_pose_in_simulation():
    channels = StandardChannels()
    state = ScoutState(x_tenth_in=1000, y_tenth_in=-500, heading_tenth_deg=900)
    tf = fields(by_topic(channels.step(T0, state, true_pose=(2.0, 1.0, 0.0)))[TOPIC_TF][0].data)
    transforms = {}
    for raw in tf[1]:
        t = fields(raw)
        translation = fields(t[4][0])
        rotation = fields(t[5][0])
        transforms[(t[2][0].decode(), t[3][0].decode())] = (
            double(translation, 1),
            double(translation, 2),
            2 * math.atan2(double(rotation, 3), double(rotation, 4)),
        )
    x, y, heading = transforms[("odom", "base_link")]
    assert (x, y, heading) == pytest.approx((2.54, -1.27, math.pi / 2))
    assert transforms[("world", "base_link_true")] == pytest.approx((2.0, 1.0, 0.0))
    # world -> odom is fixed at the first step so that base_link starts on base_link_true
    wx, wy, wh = transforms[("world", "odom")]
    assert wx + math.cos(wh) * x - math.sin(wh) * y == pytest.approx(2.0)
    assert wy + math.sin(wh) * x + math.cos(wh) * y == pytest.approx(1.0)
    assert not any("world" in key for key in transforms if key[0] == "world" and key[1] == "base_link")


def test_the_trail_keeps_the_recent_path_only():
    channels = StandardChannels(trail_length=3)
    for i in range(5):
        msgs = by_topic(channels.step(T0 + i, ScoutState(x_tenth_in=100 * i)))
    poses = fields(msgs[TOPIC_PATH][0].data)[3]
    xs = [double(fields(fields(p)[1][0]), 1) for p in poses]
    assert xs == pytest.approx([0.508, 0.762, 1.016])


def test_trails_can_go_every_few_steps_while_every_pose_joins_them():
    channels = StandardChannels(trail_length=10, trail_every=3)
    sent = []
    for i in range(7):
        msgs = by_topic(channels.step(T0 + i, ScoutState(x_tenth_in=100 * i), true_pose=(0.1 * i, 0.0, 0.0)))
        assert len(msgs[TOPIC_POSE]) == 1  # the pose goes every step
        if TOPIC_PATH in msgs:
            assert "/sim/true_path" in msgs
            sent.append((i, len(fields(msgs[TOPIC_PATH][0].data)[3])))
    assert sent == [(0, 1), (3, 4), (6, 7)]
    with pytest.raises(ValueError, match="trail_every"):
        StandardChannels(trail_every=0)


def test_wheels_bumper_and_monitor_are_plottable_si_numbers():
    state = ScoutState(right_wheel_speed=100, left_wheel_speed=100, bumper=0b000101)
    reading = MonitorReading(
        distance=10.0,
        threshold=20.0,
        alerting=True,
        unit="in",
        key_sensors=(3, 4),
        key_values=(30.0, 40.0),
        characteristic_vector=(31.0, 39.0),
    )
    msgs = by_topic(StandardChannels().step(T0, state, command=(50, -50), source="human", monitor=reading))
    wheels = json.loads(msgs[TOPIC_WHEELS][0].data)
    assert wheels["command_right_m_s"] == pytest.approx(0.127)
    assert wheels["command_left_m_s"] == pytest.approx(-0.127)
    assert wheels["linear_m_s"] == pytest.approx(0.254) and wheels["angular_rad_s"] == pytest.approx(0.0)
    assert json.loads(msgs[TOPIC_BUMPER][0].data)["zones"] == [True, False, True, False, False, False]
    monitor = json.loads(msgs[TOPIC_MONITOR][0].data)
    assert monitor["distance"] == pytest.approx(0.254) and monitor["threshold"] == pytest.approx(0.508)
    assert monitor["alert"] == 1.0 and monitor["unit"] == "m" and monitor["key_sensors"] == [3, 4]
    assert monitor["characteristic_vector"] == pytest.approx([31 * 0.0254, 39 * 0.0254])


def test_events_become_logs_with_levels():
    events = [
        StepEvent("safety.bumper_latched", {"bumper": 1}),
        StepEvent("monitor_alert", {"description": "drifting", "request_id": "r-7"}),
        StepEvent("command_timeout", {}),
    ]
    logs = [fields(m.data) for m in StandardChannels().step(T0, None, events=events)]
    assert [double(log, 2) for log in logs] == [4, 3, 2]  # error, warning, info
    assert logs[1][3][0] == b"demonstration request r-7: drifting"
    timestamp = fields(logs[0][1][0])
    assert (timestamp[1][0], timestamp[2][0]) == (T0 // 10**9, T0 % 10**9)


def test_world_scene_has_the_walls_and_the_ideal_path():
    world = WorldScene("w", walls=((0.0, 0.0, 1.0, 0.0), (1.0, 0.0, 1.0, 1.0)), ideal_path=((0.0, 0.5), (1.0, 0.5)))
    update = fields(StandardChannels.scene(T0, world).data)
    entity = fields(update[2][0])
    assert entity[2] == [b"world"]
    lines = [fields(raw) for raw in entity[11]]  # SceneEntity.lines
    assert [len(line[5]) for line in lines] == [4, 2]


def test_every_channel_has_a_standard_or_json_schema():
    for topic, spec in CHANNELS.items():
        assert spec.schema_name.startswith("foxglove.") == (spec.message_encoding == "protobuf"), topic
        assert spec.schema_data
    assert CHANNELS[TOPIC_SCAN].schema_name == "foxglove.LaserScan"
    assert CHANNELS[TOPIC_LOG].schema_name == "foxglove.Log"
    assert CHANNELS[TOPIC_WORLD].schema_name == "foxglove.SceneUpdate"
    assert CHANNELS[TOPIC_TF].schema_name == "foxglove.FrameTransforms"


def _sdk_pose(x, y, heading):
    return Pose(
        position=Vector3(x=x, y=y, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2)),
    )


def _sdk_transform(stamp, parent, child, x, y, heading):
    return FrameTransform(
        timestamp=stamp,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2)),
    )


def test_messages_encoded_in_pieces_are_the_sdks_encoding_of_the_whole_message():
    channels = StandardChannels(trail_length=3)
    odom_trail, true_trail = [], []
    world_odom = None
    for i in range(5):
        state = ScoutState(
            sonar_ranges_in=tuple(range(20 + i, 36 + i))[:15] + (255,),
            x_tenth_in=100 * i,
            y_tenth_in=-30 * i,
            heading_tenth_deg=50 * i,
        )
        true = (0.3 + 0.25 * i, 0.1 * i, 0.02 * i)
        time_ns = T0 + i * 100_000_000
        msgs = {m.topic: m.data for m in channels.step(time_ns, state, true_pose=true)}
        stamp = Timestamp(time_ns // 10**9, time_ns % 10**9)
        odom = (state.x_m, state.y_m, state.heading_rad)
        odom_trail = [*odom_trail, _sdk_pose(*odom)][-3:]
        true_trail = [*true_trail, _sdk_pose(*true)][-3:]
        if world_odom is None:  # read back what the first step fixed; its value is tested above
            tf = fields(msgs[TOPIC_TF])[1]
            t = fields(tf[1])
            rotation = fields(t[5][0])
            world_odom = (
                double(fields(t[4][0]), 1),
                double(fields(t[4][0]), 2),
                2 * math.atan2(double(rotation, 3), double(rotation, 4)),
            )
        assert (
            msgs[TOPIC_SCAN]
            == LaserScan(
                timestamp=stamp,
                frame_id="base_link",
                pose=_sdk_pose(0.0, 0.0, 0.0),
                start_angle=0.0,
                end_angle=sonar_angle_rad(15),  # the values are tested above; this test is about the bytes
                ranges=sonar_scan_ranges_m(state.sonar_ranges_in),
            ).encode()
        )
        assert msgs[TOPIC_POSE] == PoseInFrame(timestamp=stamp, frame_id="odom", pose=_sdk_pose(*odom)).encode()
        assert msgs[TOPIC_PATH] == PosesInFrame(timestamp=stamp, frame_id="odom", poses=odom_trail).encode()
        assert msgs[TOPIC_TRUE_PATH] == PosesInFrame(timestamp=stamp, frame_id="world", poses=true_trail).encode()
        assert (
            msgs[TOPIC_TF]
            == FrameTransforms(
                transforms=[
                    _sdk_transform(stamp, "odom", "base_link", *odom),
                    _sdk_transform(stamp, "world", "odom", *world_odom),
                    _sdk_transform(stamp, "world", "base_link_true", *true),
                ]
            ).encode()
        )


def test_only_the_asked_topics_are_encoded_while_the_trail_keeps_every_pose():
    channels = StandardChannels(trail_length=10)
    for i in range(3):
        assert channels.step(T0 + i, ScoutState(x_tenth_in=100 * i), events=[StepEvent("estop", {})], topics=()) == []
    msgs = by_topic(channels.step(T0 + 3, ScoutState(x_tenth_in=300), topics={TOPIC_PATH, TOPIC_LOG}))
    assert set(msgs) == {TOPIC_PATH}  # no events this step: no log message
    xs = [double(fields(fields(p)[1][0]), 1) for p in fields(msgs[TOPIC_PATH][0].data)[3]]
    assert xs == pytest.approx([0.0, 0.254, 0.508, 0.762])


def test_the_bumper_and_the_monitor_follow_their_changes():
    channels = StandardChannels()
    reading = MonitorReading(distance=10.0, threshold=20.0, alerting=False, unit="in", characteristic_vector=(1.0,))
    seen = []
    for bumper, vector in ((0, (1.0,)), (0, (1.0,)), (0b10, (1.0,)), (0b10, (2.0, 3.0)), (0, (2.0, 3.0))):
        step = channels.step(
            T0,
            ScoutState(bumper=bumper),
            monitor=MonitorReading(**{**reading.__dict__, "characteristic_vector": vector}),
        )
        msgs = {m.topic: json.loads(m.data) for m in step if m.topic in (TOPIC_BUMPER, TOPIC_MONITOR)}
        seen.append((msgs[TOPIC_BUMPER]["zones"][1], msgs[TOPIC_MONITOR]["characteristic_vector"]))
        assert msgs[TOPIC_MONITOR]["distance"] == pytest.approx(0.254) and msgs[TOPIC_MONITOR]["unit"] == "m"
    assert seen == [
        (False, [0.0254]),
        (False, [0.0254]),
        (True, [0.0254]),
        (True, pytest.approx([0.0508, 0.0762])),
        (False, pytest.approx([0.0508, 0.0762])),
    ]


def test_the_bumper_can_go_on_a_change_and_otherwise_every_few_steps():
    channels = StandardChannels(bumper_every=10)
    sent = []
    for i in range(26):
        msgs = by_topic(channels.step(T0 + i, ScoutState(bumper=0b1 if 13 <= i < 15 else 0)))
        if TOPIC_BUMPER in msgs:
            sent.append((i, json.loads(msgs[TOPIC_BUMPER][0].data)["pressed"]))
    assert sent == [(0, False), (10, False), (13, True), (15, False), (25, False)]
    with pytest.raises(ValueError, match="bumper_every"):
        StandardChannels(bumper_every=0)
