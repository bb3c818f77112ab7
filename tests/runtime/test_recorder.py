"""The session writer: what it puts in the file, and how it fails."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
from _record_worker import SESSION_META, realistic_step
from mcap.reader import make_reader

from scoutd.live.channels import CHANNELS as STANDARD_CHANNELS
from scoutd.runtime import recorder as recorder_module
from scoutd.runtime.recorder import CHANNEL_SCHEMAS, EPISODE_TOPIC, Recorder, RecordingError
from scoutd.runtime.recording import load_demo_arrays, open_recording, summarize


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def read_messages(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        # our own channels; the standard Foxglove ones beside them are protobuf
        return [
            (channel.topic, json.loads(message.data))
            for _, channel, message in reader.iter_messages(topics=list(CHANNEL_SCHEMAS))
        ]


def record_session(path, episodes=((5, ("a",)), (3, ("b",)), (4, ("a", "c")))):
    clock = FakeClock()
    with Recorder(path, SESSION_META, clock=clock) as recorder:
        index = 0
        for steps, tags in episodes:
            recorder.begin_episode(tags=tags)
            for step in range(steps):
                clock.now_s += 0.01
                recorder.write_step(realistic_step(index) | {"host_monotonic_s": clock.now_s})
                recorder.write_label(step, step % 2 == 0)
                index += 1
            recorder.write_event("safety.bumper", {"bumper": 1})
            recorder.end_episode({"loop_rate_hz": 100.0, "late_ticks": 2})
    return clock


def test_round_trip_of_several_episodes(tmp_path):
    path = tmp_path / "s.mcap"
    record_session(path)
    recording = open_recording(path)
    assert not recording.torn and recording.torn_at is None
    assert recording.meta == SESSION_META
    assert recording.started_host_monotonic_s == 100.0
    assert list(recording.episodes) == [0, 1, 2]
    assert [len(e.steps) for e in recording.episodes.values()] == [5, 3, 4]
    assert [e.tags for e in recording.episodes.values()] == [("a",), ("b",), ("a", "c")]
    assert all(e.status == "complete" for e in recording.episodes.values())
    second = recording.episodes[1]
    assert [s["step"] for s in second.steps] == [0, 1, 2]
    assert second.steps[0]["state"] == realistic_step(5)["state"]
    assert second.steps[0]["cmd"] == realistic_step(5)["cmd"]
    assert second.labels == {0: True, 1: False, 2: True}
    assert second.stats == {
        "steps": 3,
        "duration_s": pytest.approx(0.02),
        "safety_events": 1,
        "loop_rate_hz": 100.0,
        "late_ticks": 2,
    }
    assert [e["kind"] for e in recording.events] == ["safety.bumper"] * 3


def test_file_is_plain_mcap_with_a_schema_per_channel_and_session_first(tmp_path):
    path = tmp_path / "s.mcap"
    record_session(path)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary.statistics.chunk_count == 0
        topics = {c.topic: c for c in summary.channels.values()}
        # today's channels, plus the standard Foxglove ones (tests/live checks those)
        assert set(topics) == set(CHANNEL_SCHEMAS) | set(STANDARD_CHANNELS)
        for topic, spec in STANDARD_CHANNELS.items():
            schema = summary.schemas[topics[topic].schema_id]
            assert (schema.name, schema.encoding) == (spec.schema_name, spec.schema_encoding)
        for topic in CHANNEL_SCHEMAS:
            channel = topics[topic]
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert json.loads(schema.data) == CHANNEL_SCHEMAS[topic]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert json.loads(metadata["session"]["json"])["meta"] == SESSION_META
    messages = read_messages(path)
    assert messages[0][0] == "/session"
    step = next(value for topic, value in messages if topic == "/step")
    assert set(step) == set(CHANNEL_SCHEMAS["/step"]["required"])


def test_discarded_episode_is_marked_and_its_messages_kept(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as recorder:
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
        recorder.end_episode()
        recorder.begin_episode()
        recorder.write_step(realistic_step(1))
        recorder.write_step(realistic_step(2))
        recorder.discard_episode()
        assert recorder.episode is None
        recorder.begin_episode()
        recorder.write_step(realistic_step(3))
        recorder.end_episode()
        recorder.discard_episode(0)
    recording = open_recording(path)
    assert [e.status for e in recording.episodes.values()] == ["discarded", "discarded", "complete"]
    assert [e.episode for e in recording.usable_episodes()] == [2]
    steps_on_disk = [v for topic, v in read_messages(path) if topic == "/step"]
    assert [s["controller_time_ms"] for s in steps_on_disk] == [0, 10, 20, 30]


def test_close_ends_an_open_episode_as_interrupted(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as recorder:
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
        recorder.end_episode()
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
    first, cut = open_recording(path).episodes.values()
    assert first.status == "complete" and not first.cut_short
    assert cut.status == "interrupted" and cut.cut_short and cut.stats["ended_by_close"] is True


def test_an_end_marker_without_a_status_reads_as_complete(tmp_path):
    """Files written before episodes had an end status keep reading as they did."""
    path = tmp_path / "old.mcap"
    with Recorder(path, {}) as recorder:
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
        # what end_episode() wrote before the field existed
        recorder._write(
            EPISODE_TOPIC, json.dumps({"episode": 0, "phase": "end", "tags": [], "stats": {"steps": 1}}).encode(), 0.0
        )
        recorder._episode = None
    assert open_recording(path).episodes[0].status == "complete"


def test_end_episode_refuses_an_unknown_status(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as recorder:
        recorder.begin_episode()
        with pytest.raises(ValueError, match="interrupted"):
            recorder.end_episode(status="aborted")


def test_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "s.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="already exists"):
        Recorder(path, {})
    assert path.read_bytes() == b"precious"


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        Recorder(tmp_path / "nowhere" / "s.mcap", {})


def test_fsync_error_is_fatal_and_never_retried(tmp_path, monkeypatch):
    clock = FakeClock()
    recorder = Recorder(tmp_path / "s.mcap", {}, clock=clock, fsync_interval_s=1.0)
    recorder.begin_episode()
    calls = []

    def failing_fsync(fd):
        calls.append(fd)
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(recorder_module.os, "fsync", failing_fsync)
    recorder.write_step(realistic_step(0))  # within the interval: no fsync yet
    assert calls == []
    clock.now_s += 1.0
    with pytest.raises(RecordingError, match="fsync"):
        recorder.write_step(realistic_step(1))
    assert len(calls) == 1
    for action in (
        lambda: recorder.write_step(realistic_step(2)),
        lambda: recorder.write_event("x"),
        lambda: recorder.end_episode(),
    ):
        with pytest.raises(RecordingError, match="earlier write error"):
            action()
    recorder.close()  # closes the descriptor without a footer, raises nothing more
    assert len(calls) == 1
    recording = open_recording(tmp_path / "s.mcap")
    assert recording.torn
    assert len(recording.episodes[0].steps) == 2


def test_episode_end_always_fsyncs(tmp_path, monkeypatch):
    recorder = Recorder(tmp_path / "s.mcap", {}, clock=FakeClock())
    recorder.begin_episode()
    recorder.write_step(realistic_step(0))
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(recorder_module.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    recorder.end_episode()
    assert len(synced) == 1
    recorder.close()


def test_write_error_is_fatal(tmp_path, monkeypatch):
    recorder = Recorder(tmp_path / "s.mcap", {})
    recorder.begin_episode()

    def failing_write(fd, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder_module.os, "write", failing_write)
    with pytest.raises(RecordingError, match="No space left"):
        recorder.write_step(realistic_step(0))
    monkeypatch.undo()
    with pytest.raises(RecordingError, match="earlier write error"):
        recorder.write_step(realistic_step(1))
    recorder.close()


def test_bad_steps_are_refused_with_what_is_wrong(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as recorder:
        with pytest.raises(RecordingError, match="no open episode"):
            recorder.write_step(realistic_step(0))
        recorder.begin_episode()
        with pytest.raises(ValueError, match="missing 'cmd'"):
            recorder.write_step({"state": {}, "source": "human"})
        with pytest.raises(ValueError, match="source must be one of"):
            recorder.write_step(realistic_step(0) | {"source": "ghost"})
        with pytest.raises(ValueError, match="recorder is at episode 0 step 0"):
            recorder.write_step(realistic_step(0) | {"step": 4})
        with pytest.raises(ValueError, match="JSON"):
            recorder.write_step(realistic_step(0) | {"true_pose": [float("nan"), 0.0, 0.0]})
        with pytest.raises(RecordingError, match="still open"):
            recorder.begin_episode()
        recorder.write_step(realistic_step(0))
    with pytest.raises(RecordingError, match="closed"):
        recorder.begin_episode()
    assert len(open_recording(tmp_path / "s.mcap").episodes[0].steps) == 1


def test_a_file_being_recorded_is_read_as_live_not_recovered(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as recorder:
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
        recording = open_recording(path)
        assert recording.live and not recording.torn
        assert recording.torn_at is not None
        assert len(recording.episodes[0].steps) == 1
        assert recording.episodes[0].status == "open"
    assert not (tmp_path / "s.recovered.mcap").exists()


# -- time -------------------------------------------------------------------------------


def _log_times(path):
    with open(path, "rb") as stream:
        return [
            (channel.topic, message.log_time, message.publish_time, json.loads(message.data))
            for _, channel, message in make_reader(stream).iter_messages(
                topics=list(CHANNEL_SCHEMAS), log_time_order=False
            )
        ]


def test_log_time_is_unix_nanoseconds_on_the_sessions_monotonic_clock(tmp_path):
    path = tmp_path / "s.mcap"
    record_session(path)  # monotonic clock starts at 100 s, steps 0.01 s apart
    messages = _log_times(path)
    session = messages[0][3]
    start_ns = round(session["started_unix_s"] * 1e9)
    assert abs(start_ns - time.time_ns()) < 60e9, "log_time must be Unix time, not monotonic"
    for topic, log_time, publish_time, value in messages:
        assert publish_time == log_time, topic
        assert abs(log_time - time.time_ns()) < 60e9, topic
        # Every record keeps its monotonic time as a field; log_time is that time on the epoch.
        host_s = value.get("host_monotonic_s", value.get("started_host_monotonic_s"))
        assert host_s is not None, f"{topic} record has no monotonic time field"
        assert log_time - start_ns == pytest.approx((host_s - 100.0) * 1e9, abs=2000), topic
    steps = [log_time for topic, log_time, _, _ in messages if topic == "/step"]
    assert steps == sorted(steps) and steps[1] - steps[0] == pytest.approx(10_000_000, abs=2000)


def test_a_stepped_wall_clock_does_not_move_log_times(tmp_path, monkeypatch):
    path = tmp_path / "s.mcap"
    clock = FakeClock()
    with Recorder(path, SESSION_META, clock=clock) as recorder:
        monkeypatch.setattr(recorder_module.time, "time_ns", lambda: 0)  # wall clock jumps back
        recorder.begin_episode()
        clock.now_s += 1.0
        recorder.write_step(realistic_step(0) | {"host_monotonic_s": clock.now_s})
    log_times = [log_time for _, log_time, _, _ in _log_times(path)]
    assert log_times == sorted(log_times)
    assert log_times[-1] - log_times[0] == pytest.approx(1e9, abs=2000)


def _rewrite_as_old_format(new_path, old_path):
    """The same session as files written before log_time became Unix time: log_time and
    publish_time the monotonic time in ns, and no monotonic field on labels and markers."""
    from mcap.writer import CompressionType, IndexType, Writer

    with open(new_path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(topics=list(CHANNEL_SCHEMAS), log_time_order=False))
    with open(old_path, "wb") as out:
        writer = Writer(
            out,
            use_chunking=False,
            compression=CompressionType.NONE,
            index_types=IndexType.ATTACHMENT | IndexType.METADATA,
        )
        writer.start(profile="superscout")
        channel_ids = {}
        for channel in summary.channels.values():
            if channel.topic not in CHANNEL_SCHEMAS:
                continue  # old files had no standard channels
            schema = summary.schemas[channel.schema_id]
            schema_id = writer.register_schema(schema.name, schema.encoding, schema.data)
            channel_ids[channel.id] = writer.register_channel(channel.topic, "json", schema_id)
        for record in metadata:
            writer.add_metadata(record.name, dict(record.metadata))
        host_s = 0.0
        for _, channel, message in messages:
            value = json.loads(message.data)
            host_s = value.get("host_monotonic_s", value.get("started_host_monotonic_s", host_s))
            if channel.topic in ("/label", "/episode"):
                value.pop("host_monotonic_s")
            old_ns = int(host_s * 1e9)
            writer.add_message(channel_ids[channel.id], old_ns, json.dumps(value).encode(), old_ns, message.sequence)
        writer.finish()


def test_files_with_monotonic_log_times_read_the_same(tmp_path):
    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    record_session(new)
    _rewrite_as_old_format(new, old)
    assert max(log_time for _, log_time, _, _ in _log_times(old)) < 1e12  # 1970, as before

    def episodes_as_read(recording):
        return {
            number: (e.status, e.tags, e.stats, e.steps, e.labels, e.events) for number, e in recording.episodes.items()
        }

    assert episodes_as_read(open_recording(old)) == episodes_as_read(open_recording(new))
    old_summary, new_summary = summarize(old), summarize(new)
    assert old_summary | {"path": ""} == new_summary | {"path": ""}
    old_arrays, new_arrays = load_demo_arrays(old), load_demo_arrays(new)
    for name in ("t", "sonar_in", "cmd", "episode"):
        np.testing.assert_array_equal(getattr(old_arrays, name), getattr(new_arrays, name))
