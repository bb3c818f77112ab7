"""Reading sessions back: recovery of torn files, DemoArrays, CSV, summaries, plots."""

from __future__ import annotations

import hashlib
import json
import random
import struct

import numpy as np
import pytest
from _record_worker import SESSION_META, realistic_step
from mcap.reader import make_reader

from scoutd.learning.dataset import DemoArrays
from scoutd.outputs import OutputRefusedError
from scoutd.runtime.demo_plots import plot_demo
from scoutd.runtime.recorder import Recorder, RecordingError
from scoutd.runtime.recording import (
    REQUIRED_COLUMNS,
    CsvFormatError,
    export_csv,
    import_csv,
    list_recordings,
    load_demo_arrays,
    open_recording,
    recover_recording,
    recovered_copy_of,
    summarize,
)

MESSAGE_OPCODE = 0x05
HEADER_OPCODE = 0x01


class StepClock:
    def __init__(self, start_s: float = 50.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s


def record(path, episodes, *, labels=True, true_pose=True, discard=(), first_index=0):
    """``episodes``: list of (steps, tags). Returns the clock the session was written on."""
    clock = StepClock()
    index = first_index
    with Recorder(path, SESSION_META, clock=clock) as recorder:
        for number, (steps, tags) in enumerate(episodes):
            recorder.begin_episode(tags=tags)
            for step in range(steps):
                clock.now_s += 0.1
                recorder.write_step(realistic_step(index, with_pose=true_pose) | {"host_monotonic_s": clock.now_s})
                if labels:
                    recorder.write_label(step, step % 3 == 0)
                index += 1
            if number in discard:
                recorder.discard_episode()
            else:
                recorder.end_episode({"loop_rate_hz": 10.0, "late_ticks": number})
            recorder.write_event("runtime.note", {"after": number})
    return clock


def message_records(data: bytes):
    """An independent walk of the MCAP framing: (opcode, end offset, body) per record."""
    offset, out = 8, []
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        end = offset + 9 + length
        if end > len(data):
            break
        out.append((opcode, end, data[offset + 9 : end]))
        offset = end
    return out


def recovered_messages(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None  # the copy is complete, with its summary
        return [
            (message.sequence, message.log_time, message.data)
            for _, _, message in reader.iter_messages(log_time_order=False)
        ]


# -- recovery -----------------------------------------------------------------------------


def test_random_truncations_recover_every_message_before_the_cut(tmp_path):
    finished = tmp_path / "finished.mcap"
    record(finished, [(6, ("a",)), (4, ()), (5, ("b",))], discard=(1,))
    data = finished.read_bytes()
    records = message_records(data)
    header_end = next(end for opcode, end, _ in records if opcode == HEADER_OPCODE)
    messages = [(end, body) for opcode, end, body in records if opcode == MESSAGE_OPCODE]
    rng = random.Random(12)
    record_ends = [end for _, end, _ in records]
    cuts = rng.sample(range(len(data)), 40) + rng.sample(record_ends, 6) + [header_end - 1, 5]
    mid_record = [c for c in cuts if c not in record_ends]
    assert len(mid_record) >= 30

    for cut in cuts:
        torn = tmp_path / f"cut{cut}.mcap"
        torn.write_bytes(data[:cut])
        before = hashlib.sha256(torn.read_bytes()).hexdigest()
        if cut < header_end:
            with pytest.raises(RecordingError, match="not a readable MCAP"):
                open_recording(torn)
            continue
        recording = open_recording(torn, recover=True)
        assert recording.torn, cut
        assert hashlib.sha256(torn.read_bytes()).hexdigest() == before, "original was changed"
        assert recording.recovered_path == tmp_path / f"cut{cut}.recovered.mcap"
        expected = [body for end, body in messages if end <= cut]
        got = recovered_messages(recording.recovered_path)
        # A message record body is channel(2) sequence(4) log_time(8) publish_time(8) data.
        assert [
            (struct.unpack_from("<I", b, 2)[0], struct.unpack_from("<Q", b, 6)[0], b[22:]) for b in expected
        ] == got, cut
        assert recording.message_count == len(expected)
        again = open_recording(recording.recovered_path)
        assert not again.torn and again.message_count == len(expected)


def test_finished_file_is_not_recovered(tmp_path):
    path = tmp_path / "s.mcap"
    record(path, [(3, ())])
    recording = open_recording(path)
    assert not recording.torn and recording.recovered_path is None
    assert not (tmp_path / "s.recovered.mcap").exists()


def test_reading_a_torn_file_writes_nothing_and_recovery_is_asked_for(tmp_path):
    finished = tmp_path / "finished.mcap"
    record(finished, [(6, ()), (4, ())])
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(finished.read_bytes()[:-300])
    before = sorted(p.name for p in tmp_path.iterdir())
    recording = open_recording(torn)
    summarize(torn)
    load_demo_arrays([torn])
    assert recording.torn and recording.recovered_path is None
    assert sorted(p.name for p in tmp_path.iterdir()) == before

    recovered = recover_recording(torn)
    assert recovered.recovered_path == tmp_path / "torn.recovered.mcap"
    assert open_recording(recovered.recovered_path).message_count == recording.message_count
    assert torn.read_bytes() == finished.read_bytes()[:-300]
    with pytest.raises(RecordingError, match="nothing to recover"):
        recover_recording(finished)


def test_recovery_never_replaces_a_foreign_file_at_the_copys_name(tmp_path):
    finished = tmp_path / "s.mcap"
    record(finished, [(6, ())])
    torn = tmp_path / "t.mcap"
    torn.write_bytes(finished.read_bytes()[:-300])
    notes = tmp_path / "t.recovered.mcap"
    notes.write_text("my notes")
    with pytest.raises(OutputRefusedError, match="not a recovered copy of"):
        recover_recording(torn)
    assert notes.read_text() == "my notes"


def test_recovery_replaces_only_an_earlier_copy_of_the_same_torn_file(tmp_path):
    finished, other = tmp_path / "s.mcap", tmp_path / "o.mcap"
    record(finished, [(6, ()), (4, ())])
    record(other, [(5, ())], first_index=100)
    data = finished.read_bytes()
    torn, copy = tmp_path / "t.mcap", tmp_path / "t.recovered.mcap"
    torn.write_bytes(data[:-300])
    # another torn file's recovered copy, given this one's name
    other_torn = tmp_path / "u.mcap"
    other_torn.write_bytes(other.read_bytes()[:-300])
    other_copy = recover_recording(other_torn).recovered_path
    for victim, what in ((finished, "a recorded session"), (other_copy, "a recovered copy of other data")):
        copy.write_bytes(victim.read_bytes())
        for recover in (recover_recording, lambda path: open_recording(path, recover=True)):
            with pytest.raises(OutputRefusedError, match=f"not a recovered copy of .*{what}.*move or rename it"):
                recover(torn)
            assert copy.read_bytes() == victim.read_bytes()
        assert not recovered_copy_of(copy, torn)
    copy.unlink()

    # an earlier copy of this file is rewritten; so is one from a shorter cut of it
    first = recover_recording(torn)
    assert recovered_copy_of(copy, torn) and recover_recording(torn).message_count == first.message_count
    shorter = tmp_path / "shorter.mcap"
    shorter.write_bytes(data[: len(data) // 2])
    copy.write_bytes(recover_recording(shorter).recovered_path.read_bytes())
    assert recovered_copy_of(copy, torn)
    assert open_recording(copy).message_count < first.message_count
    recover_recording(torn)
    assert open_recording(copy).message_count == first.message_count
    # a copy holding more than the torn file now does would lose data: refused
    torn.write_bytes(data[: len(data) // 2])
    with pytest.raises(OutputRefusedError, match="not a recovered copy of"):
        recover_recording(torn)
    assert open_recording(copy).message_count == first.message_count


def test_zeroed_tail_after_power_loss_is_cut_at_the_tear(tmp_path):
    finished = tmp_path / "finished.mcap"
    record(finished, [(5, ())])
    data = finished.read_bytes()
    messages = [(end, body) for op, end, body in message_records(data) if op == MESSAGE_OPCODE]
    cut = messages[4][0] + 7
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[:cut] + bytes(4096))
    recording = open_recording(torn)
    assert recording.torn and recording.message_count == 5
    assert recording.torn_at == messages[4][0]


def test_not_an_mcap_file_is_a_clear_error(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("these are not the demonstrations you are looking for")
    with pytest.raises(RecordingError, match="notes.mcap: not a readable MCAP recording"):
        open_recording(path)
    with pytest.raises(RecordingError, match="cannot open"):
        open_recording(tmp_path / "missing.mcap")


# -- DemoArrays ---------------------------------------------------------------------------


def test_load_demo_arrays_shapes_order_and_unique_episodes_across_files(tmp_path):
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record(first, [(4, ("x",)), (2, ("y",)), (3, ("x",))], discard=(1,))
    record(second, [(5, ("y",))], labels=False, first_index=100)
    demo = load_demo_arrays([first, second])
    assert isinstance(demo, DemoArrays)
    assert demo.steps == 12
    assert demo.sonar_in.shape == (12, 16) and demo.cmd.shape == (12, 2)
    assert demo.episode.tolist() == [0] * 4 + [1] * 3 + [2] * 5
    kept = [*range(0, 4), *range(6, 9), *range(100, 105)]
    assert demo.sonar_in.tolist() == [realistic_step(i)["state"]["sonar_ranges_in"] for i in kept]
    assert demo.cmd.tolist() == [[realistic_step(i)["cmd"]["right"], realistic_step(i)["cmd"]["left"]] for i in kept]
    for _, steps in demo.episode_slices():
        assert np.all(np.diff(demo.t[steps]) > 0)
    # t counts from the session start, 0.1 s a step; episode 2 of file a follows a discard.
    assert demo.t[:4] == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert demo.t[4] == pytest.approx(0.7)
    assert demo.label[:7].tolist() == [True, False, False, True, True, False, False]
    assert not demo.label[7:].any() and demo.meta["unlabelled_steps"] == 5
    assert demo.meta["pose_source"] == "true"
    assert demo.pose[0].tolist() == realistic_step(0)["true_pose"]
    assert [(e["file"], e["episode"]) for e in demo.meta["episodes"]] == [
        (str(first), 0),
        (str(first), 2),
        (str(second), 0),
    ]


def test_load_demo_arrays_filters_by_tag_and_falls_back_to_odometry(tmp_path):
    path = tmp_path / "a.mcap"
    record(path, [(2, ("x",)), (3, ("y", "z")), (1, ())], labels=False, true_pose=False)
    demo = load_demo_arrays(path, include_tags=["z"])
    assert demo.steps == 3 and demo.episode.tolist() == [0, 0, 0]
    assert demo.label is None
    assert demo.meta["pose_source"] == "odometry"
    state = realistic_step(2)["state"]
    assert demo.pose[0] == pytest.approx(
        [state["x_tenth_in"] * 0.00254, state["y_tenth_in"] * 0.00254, np.deg2rad(state["heading_tenth_deg"] / 10)]
    )
    with pytest.raises(RecordingError, match="no usable steps with tags"):
        load_demo_arrays(path, include_tags=["nope"])


# -- summaries and listing ----------------------------------------------------------------


def test_summarize_reports_episodes_rates_and_recovery(tmp_path):
    path = tmp_path / "s.mcap"
    record(path, [(11, ("a",)), (4, ())], discard=(1,))
    summary = summarize(path)
    json.dumps(summary)  # scoutctl prints it with --json
    assert summary["torn"] is False and summary["session"] == SESSION_META
    first, second = summary["episodes"]
    assert first["status"] == "complete" and second["status"] == "discarded"
    assert first["steps"] == 11 and first["duration_s"] == pytest.approx(1.0)
    assert first["achieved_rate_hz"] == pytest.approx(10.0)
    assert first["loop_rate_hz"] == 10.0 and first["late_ticks"] == 0
    assert summary["totals"] == {
        "episodes": 2,
        "usable_episodes": 1,
        "discarded_episodes": 1,
        "interrupted_episodes": 0,
        "steps": 11,
        "duration_s": pytest.approx(1.0),
        "events": 2,
    }
    assert summary["events_by_kind"] == {"runtime.note": 2}

    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[:-200])
    assert summarize(torn)["torn"] is True
    assert list_recordings(tmp_path) == [path, torn]


# -- CSV ----------------------------------------------------------------------------------


def test_csv_round_trip_keeps_what_training_uses(tmp_path):
    path = tmp_path / "s.mcap"
    record(path, [(4, ()), (3, ()), (5, ())], discard=(1,))
    csv_path = tmp_path / "s.csv"
    assert export_csv(path, csv_path) == 9
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header == [*REQUIRED_COLUMNS, "x", "y", "heading", "bumper", "label"]
    imported = import_csv(csv_path, tmp_path / "imported.mcap")
    original, again = load_demo_arrays(path), load_demo_arrays(imported)
    np.testing.assert_array_equal(again.sonar_in, original.sonar_in)
    np.testing.assert_array_equal(again.cmd, original.cmd)
    np.testing.assert_array_equal(again.episode, original.episode)
    np.testing.assert_array_equal(again.t, original.t)
    np.testing.assert_array_equal(again.label, original.label)
    np.testing.assert_array_equal(again.meta["odometry_pose"], original.meta["odometry_pose"])
    with pytest.raises(OutputRefusedError, match="pass --force"):
        export_csv(path, csv_path)


def test_minimal_csv_imports_without_optional_columns(tmp_path):
    csv_path = tmp_path / "m.csv"
    sonar = ",".join(["40"] * 16)
    csv_path.write_text(
        ",".join(REQUIRED_COLUMNS) + "\n" + f"7,0.0,{sonar},100,90\n7,0.1,{sonar},100.5,90\n\n9,0.0,{sonar},0,0\n"
    )
    demo = load_demo_arrays(import_csv(csv_path, tmp_path / "m.mcap"))
    assert demo.episode.tolist() == [0, 0, 1]
    assert demo.cmd[1].tolist() == [100.5, 90.0]
    assert demo.label is None and demo.pose is None
    assert demo.meta["episodes"][0]["tags"] == ["csv", "csv_episode=7"]


def _csv(tmp_path, header, rows, name="bad.csv"):
    path = tmp_path / name
    path.write_text("\n".join([",".join(header), *(",".join(map(str, r)) for r in rows)]) + "\n")
    return path


def _row(episode=0, t=0.0, sonar=40, right=10, left=10):
    return [episode, t, *([sonar] * 16), right, left]


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (
            [c for c in REQUIRED_COLUMNS if c != "sonar_7"],
            [_row()[:-1]],
            r"line 1 \(header\): missing column\(s\) sonar_7",
        ),
        (
            REQUIRED_COLUMNS,
            [_row(), _row(t=0.1, right="fast")],
            "line 3, column cmd_right: expected a wheel speed in 0.1 in/s .*got 'fast'",
        ),
        (REQUIRED_COLUMNS, [_row(sonar="nan")], "line 2, column sonar_0: expected a range in inches"),
        (REQUIRED_COLUMNS, [_row(t="inf")], "line 2, column t: expected seconds"),
        (REQUIRED_COLUMNS, [_row(sonar=-3)], "line 2, column sonar_0: expected a range in inches from 0 to 255"),
        # Found by a user audit: impossible values were imported, and training then wrote a
        # bundle whose input_std was inf. What a sonar reports and the protocol carries, no more.
        (REQUIRED_COLUMNS, [_row(), _row(t=0.1, sonar=256)], "line 3, column sonar_0: .*0 to 255 .*got '256'"),
        (REQUIRED_COLUMNS, [_row(sonar="1e300")], r"line 2, column sonar_0: .*0 to 255 .*got '1e300'"),
        (REQUIRED_COLUMNS, [_row(right="1e12")], r"line 2, column cmd_right: .*-32767 to 32767 .*got '1e12'"),
        (REQUIRED_COLUMNS, [_row(left=-32768)], "line 2, column cmd_left: .*-32767 to 32767 .*got '-32768'"),
        (REQUIRED_COLUMNS, [_row(episode=1.5)], "line 2, column episode: expected an integer"),
        (REQUIRED_COLUMNS, [_row(), _row(t=-1.0)], "line 3, column t: .* must not decrease"),
        (REQUIRED_COLUMNS, [_row(0), _row(1), _row(0, t=1.0)], "line 4, column episode: episode 0 appeared earlier"),
        (REQUIRED_COLUMNS, [_row()[:-2]], "line 2: 18 fields, the header has 20"),
        ((*REQUIRED_COLUMNS, "sonar16"), [_row() + [1]], r"line 1 \(header\): unknown column\(s\) sonar16"),
        ((*REQUIRED_COLUMNS, "x"), [_row() + [1]], r"line 1 \(header\): x, y and heading go together"),
        ((*REQUIRED_COLUMNS, "label"), [_row() + ["maybe"]], "line 2, column label: expected 0, 1"),
        (REQUIRED_COLUMNS, [], "header only, no data rows"),
    ],
)
def test_bad_csv_gets_one_clear_error_naming_file_line_and_column(tmp_path, header, rows, message):
    path = _csv(tmp_path, header, rows)
    with pytest.raises(CsvFormatError, match=f"bad.csv: {message}"):
        import_csv(path, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_csv_values_at_the_robots_limits_are_imported(tmp_path):
    path = _csv(tmp_path, REQUIRED_COLUMNS, [_row(sonar=0, right=32767, left=-32767), _row(t=0.1, sonar=255)])
    demo = load_demo_arrays(import_csv(path, tmp_path / "out.mcap"))
    assert demo.sonar_in[:, 0].tolist() == [0.0, 255.0] and demo.cmd[0].tolist() == [32767.0, -32767.0]


def test_empty_csv_is_refused(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("")
    with pytest.raises(CsvFormatError, match="bad.csv: empty file"):
        import_csv(path, tmp_path / "out.mcap")


# -- plots --------------------------------------------------------------------------------


def test_plot_demo_writes_a_png_from_a_file_and_from_bare_arrays(tmp_path):
    path = tmp_path / "s.mcap"
    record(path, [(30, ()), (20, ())])
    out = plot_demo(path, tmp_path / "demo.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bare = DemoArrays(
        sonar_in=np.full((5, 16), 40.0), cmd=np.zeros((5, 2)), episode=np.zeros(5, dtype=np.int64), t=np.arange(5) * 0.1
    )
    assert plot_demo(bare, tmp_path / "bare.png").read_bytes()[:4] == b"\x89PNG"
