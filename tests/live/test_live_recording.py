"""Standard channels in recordings: new files carry them beside today's channels, older files
are exported with them, and an MCAP reader sees the standard schemas with Unix log_time."""

from __future__ import annotations

import json
import math
import time

import pytest
from foxglove_client import double, fields, packed_doubles
from mcap.reader import make_reader

from firmware_proto.state import ScoutState
from scoutd.live.channels import CHANNELS, SONAR_RING_RADIUS_M
from scoutd.outputs import OutputRefusedError
from scoutd.runtime.recorder import CHANNEL_SCHEMAS, Recorder
from scoutd.runtime.recording import export_foxglove, load_demo_arrays, open_recording

META = {"robot": {"url": "scoutsim://", "simulated": True, "world": "straight-wall"}, "task": "wall-follow-left"}


class Clock:
    def __init__(self) -> None:
        self.now_s = 50.0

    def __call__(self) -> float:
        return self.now_s


def record(path, *, standard_channels=True, steps=6):
    clock = Clock()
    with Recorder(path, META, clock=clock, standard_channels=standard_channels) as recorder:
        recorder.begin_episode()
        for i in range(steps):
            clock.now_s += 0.1
            state = ScoutState(sonar_ranges_in=(20 + i,) * 15 + (255,), x_tenth_in=10 * i)
            recorder.write_step(
                {
                    "host_monotonic_s": clock.now_s,
                    "state": state.to_dict(),
                    "cmd": {"right": 40, "left": 40},
                    "source": "human",
                    "true_pose": [0.1 * i, 0.0, 0.0],
                }
            )
        recorder.write_event("safety.bumper_latched", {"bumper": 1})
        recorder.end_episode()


def read(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        messages = [(channel.topic, message.log_time, message.data) for _, channel, message in reader.iter_messages()]
    return schemas, messages


def check_standard(path, steps):
    schemas, messages = read(path)
    assert schemas["/sonar/scan"] == "foxglove.LaserScan"
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    assert schemas["/log"] == "foxglove.Log"
    assert schemas["/sim/world"] == "foxglove.SceneUpdate"
    assert schemas["/odom/path"] == "foxglove.PosesInFrame"
    scans = [(t, data) for topic, t, data in messages if topic == "/sonar/scan"]
    assert len(scans) == steps
    ranges = packed_doubles(fields(scans[-1][1])[6][0])
    assert ranges[0] == pytest.approx((20 + steps - 1) * 0.0254 + SONAR_RING_RADIUS_M)
    assert ranges[15] == math.inf
    logs = [fields(data) for topic, _, data in messages if topic == "/log"]
    assert [log[3][0] for log in logs] == [b'bumper_latched {"bumper": 1}'] and double(logs[0], 2) == 4
    assert sum(topic == "/sim/world" for topic, _, _ in messages) == 1
    return schemas, messages


def test_new_recording_carries_the_standard_channels_with_unix_log_time(tmp_path):
    path = tmp_path / "new.mcap"
    record(path)
    schemas, messages = check_standard(path, steps=6)
    assert set(CHANNELS) <= set(schemas) and set(CHANNEL_SCHEMAS) <= set(schemas)
    for topic, log_time, _ in messages:
        assert abs(log_time - time.time_ns()) < 60e9, topic
    scan_times = [t for topic, t, _ in messages if topic == "/sonar/scan"]
    step_times = [t for topic, t, _ in messages if topic == "/step"]
    assert scan_times == step_times  # the scan of a step is stamped with the step


def test_old_readers_read_a_new_file_exactly_as_an_old_one(tmp_path):
    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    record(new)
    record(old, standard_channels=False)
    a, b = open_recording(new), open_recording(old)
    assert [s["state"] for s in a.episodes[0].steps] == [s["state"] for s in b.episodes[0].steps]
    assert [e["kind"] for e in a.events] == [e["kind"] for e in b.events]
    assert (load_demo_arrays(new).sonar_in == load_demo_arrays(old).sonar_in).all()


def test_export_adds_the_standard_channels_to_an_older_recording(tmp_path):
    old, out = tmp_path / "old.mcap", tmp_path / "fox.mcap"
    record(old, standard_channels=False)
    before = old.read_bytes()
    assert not set(CHANNELS) & set(read(old)[0])
    added = export_foxglove(old, out)
    assert added > 0 and old.read_bytes() == before
    schemas, messages = check_standard(out, steps=6)
    # today's channels are copied as they were
    assert [d for t, _, d in messages if t == "/step"] == [d for t, _, d in read(old)[1] if t == "/step"]
    assert [json.loads(d)["episode"] for t, _, d in messages if t == "/step"] == [0] * 6
    assert len(open_recording(out).episodes[0].steps) == 6
    with pytest.raises(OutputRefusedError):
        export_foxglove(old, out)  # an existing recording needs force
    assert export_foxglove(out, tmp_path / "again.mcap") == 0  # already standard: copied as is


def test_the_shipped_layout_names_only_channels_that_exist():
    from pathlib import Path

    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    assert {"3D!scout", "RosOut!log", "Teleop!drive"} <= set(panels)
    assert set(panels["3D!scout"]["topics"]) <= set(CHANNELS)
    for name in ("Plot!wheels", "Plot!monitor"):
        for path in panels[name]["paths"]:
            topic, field = path["value"].split(".", 1)
            from scoutd.live.channels import JSON_SCHEMAS

            assert field in JSON_SCHEMAS[topic]["properties"], path
