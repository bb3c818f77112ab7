"""End-to-end simulated demonstration sessions (virtual time): what is recorded, labels,
episode control, and the scoutctl verbs around recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scoutd import cli
from scoutd.robot import open_robot, sim_url
from scoutd.runtime.demo import DemoPlan, DemoSession, RecordingListener
from scoutd.runtime.loop import ControlLoop, SourceOutput
from scoutd.runtime.recorder import Recorder
from scoutd.runtime.recording import load_demo_arrays, open_recording, summarize
from scoutd.runtime.safety import SafetyLayer, WheelCommand


def run_cli(*argv, capsys=None) -> tuple[int, str]:
    code = cli.main(list(argv))
    out = capsys.readouterr().out if capsys is not None else ""
    return code, out


def test_scripted_session_records_content_and_ground_truth(tmp_path, capsys):
    code, out = run_cli(
        "demo",
        "--sim",
        "--task",
        "wall-follow-left",
        "--episodes",
        "2",
        "--episode-time",
        "30",
        "--reset-time",
        "1",
        "--out",
        str(tmp_path),
        "--seed",
        "4",
        "--json",
        capsys=capsys,
    )
    assert code == 0
    summary = json.loads(out)
    path = summary["file"]
    assert [e["status"] for e in summary["episodes"]] == ["complete", "complete"]

    rec = open_recording(path)
    assert not rec.torn
    meta = rec.meta
    assert meta["task"] == "wall-follow-left" and meta["sonar"]["rate_4ms"] == 15
    assert meta["loop_rate_hz"] == 10.0 and meta["software_version"]

    demo = load_demo_arrays([path])
    assert demo.steps == 2 * 300  # 30 s at 10 Hz
    assert demo.label is not None and demo.pose is not None
    fraction = demo.label.mean()
    assert 0.05 < fraction < 0.5, fraction
    # several separate repositioning phases
    starts = np.flatnonzero(np.diff(demo.label.astype(int)) == 1)
    assert len(starts) >= 2
    # the true path stays near the wall (0 < distance < 1.5 m, robot radius 0.2 m)
    assert np.all(demo.pose[:, 1] < -0.2) and np.all(demo.pose[:, 1] > -1.6)
    # the left sonar (4, at 90 deg CCW) sees the wall; it is consistent while demonstrating
    demonstrating = ~demo.label
    assert np.std(demo.sonar_in[demonstrating, 4]) < np.std(demo.sonar_in[demo.label, 4]) + 10

    s = summarize(path)
    for episode in s["episodes"]:
        assert episode["achieved_rate_hz"] == pytest.approx(10.0, abs=0.1)
        assert episode["late_ticks"] == 0


def test_every_step_records_state_command_source_joystick_and_pose(tmp_path):
    robot = open_robot(sim_url("straight-wall", seed=1, link="demo-content"))
    try:
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock)

        class Steady:
            def restart(self):
                pass

            def poll(self, now_s, state):
                return SourceOutput(
                    WheelCommand(40, 40, "human"),
                    {"forward": 0.2, "deadman": True},
                    {"true_pose": list(robot.true_pose()), "label": False},
                )

        recorder = Recorder(tmp_path / "s.mcap", {"task": "test"}, clock=robot.clock.now)
        DemoSession(loop, Steady(), RecordingListener(recorder), DemoPlan(1, 2.0, 0.0)).run()
    finally:
        robot.close()
    rec = open_recording(tmp_path / "s.mcap")
    steps = rec.episodes[0].steps
    assert len(steps) == 20
    first = steps[1]
    for key in ("controller_time_ms", "host_monotonic_s", "state", "cmd", "source", "joystick", "true_pose"):
        assert first[key] is not None, key
    assert first["source"] == "human" and steps[-1]["cmd"] == {"right": 40, "left": 40}
    assert len(first["state"]["sonar_ranges_in"]) == 16
    times = [s["host_monotonic_s"] for s in steps]
    assert times == sorted(times)


def test_rerecord_discards_the_episode_and_records_it_again(tmp_path):
    robot = open_robot(sim_url("straight-wall", seed=2, link="demo-rerecord"))
    try:
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock)

        class Person:
            def __init__(self):
                self.episode = -1
                self.t0 = None

            def restart(self):
                self.episode += 1
                self.t0 = None

            def poll(self, now_s, state):
                if self.t0 is None:
                    self.t0 = now_s
                control = frozenset({"rerecord"}) if self.episode == 0 and now_s - self.t0 > 1.0 else frozenset()
                return SourceOutput(WheelCommand(30, 30, "human"), {"deadman": True}, {}, control)

        recorder = Recorder(tmp_path / "r.mcap", {}, clock=robot.clock.now)
        reports = DemoSession(loop, Person(), RecordingListener(recorder), DemoPlan(1, 3.0, 0.5)).run()
    finally:
        robot.close()
    assert [r.status for r in reports] == ["discarded", "complete"]
    demo = load_demo_arrays([tmp_path / "r.mcap"])
    assert demo.steps == 30  # only the re-recorded episode is used
    assert [e.status for e in open_recording(tmp_path / "r.mcap").episodes.values()] == ["discarded", "complete"]


def test_demos_verbs_show_export_import(tmp_path, capsys):
    code, out = run_cli(
        "demo",
        "--sim",
        "--episodes",
        "1",
        "--episode-time",
        "5",
        "--reset-time",
        "0",
        "--out",
        str(tmp_path),
        "--json",
        capsys=capsys,
    )
    path = json.loads(out)["file"]
    code, out = run_cli("demos", "show", path, "--json", capsys=capsys)
    assert code == 0 and json.loads(out)["totals"]["steps"] == 50
    code, out = run_cli("demos", "list", str(tmp_path), capsys=capsys)
    assert path in out
    csv = tmp_path / "x.csv"
    assert run_cli("demos", "export", path, "--csv", str(csv), capsys=capsys)[0] == 0
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:4] == ["episode", "t", "sonar_0", "sonar_1"] and "cmd_right" in header and "cmd_left" in header
    back = tmp_path / "back.mcap"
    assert run_cli("demos", "import", str(csv), "--out", str(back), capsys=capsys)[0] == 0
    a, b = load_demo_arrays([path]), load_demo_arrays([back])
    assert np.array_equal(a.sonar_in, b.sonar_in) and np.array_equal(a.cmd, b.cmd)
    png = tmp_path / "p.png"
    assert run_cli("demos", "plot", path, "--out", str(png), capsys=capsys)[0] == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scripted_input_on_a_real_robot_is_refused_with_a_clear_message(tmp_path, capsys):
    code = cli.main(["demo", "--robot", "/dev/does-not-exist", "--input", "scripted", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code != 0
    assert "/dev/does-not-exist" in err or "scripted" in err
    assert not list(tmp_path.glob("*.mcap"))


class _CtrlCAfter:
    """A person who drives steadily, then presses Ctrl-C after ``ticks`` ticks of episode 2."""

    def __init__(self, ticks: int) -> None:
        self.ticks = ticks
        self.episode = -1
        self.polls = 0

    def restart(self):
        self.episode += 1

    def poll(self, now_s, state):
        if self.episode == 1:
            self.polls += 1
            if self.polls > self.ticks:
                raise KeyboardInterrupt
        return SourceOutput(WheelCommand(30, 30, "human"), {"deadman": True}, {})


def test_ctrl_c_mid_episode_marks_the_cut_episode_interrupted(tmp_path):
    robot = open_robot(sim_url("straight-wall", seed=3, link="demo-ctrl-c"))
    session = None
    try:
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock)
        recorder = Recorder(tmp_path / "c.mcap", {}, clock=robot.clock.now)
        session = DemoSession(loop, _CtrlCAfter(12), RecordingListener(recorder), DemoPlan(3, 2.0, 0.0))
        with pytest.raises(KeyboardInterrupt):
            session.run()
    finally:
        robot.close()
    assert session.interrupted
    assert [(r.status, r.steps) for r in session.reports] == [("complete", 20), ("interrupted", 12)]
    rec = open_recording(tmp_path / "c.mcap")
    assert not rec.torn
    assert [e.status for e in rec.episodes.values()] == ["complete", "interrupted"]
    # its steps are valid: kept by default, dropped on request
    assert load_demo_arrays([tmp_path / "c.mcap"]).steps == 32
    assert load_demo_arrays([tmp_path / "c.mcap"], exclude_cut_short=True).steps == 20


class _PressAfter:
    """A person who drives steadily and, ``ticks`` ticks into episode 2, either presses the
    stop button (``press``) or has the session cancelled under them (an operator's stop)."""

    def __init__(self, ticks: int, press: bool) -> None:
        self.ticks, self.press = ticks, press
        self.episode = -1
        self.polls = 0
        self.session: DemoSession | None = None

    def restart(self):
        self.episode += 1

    def poll(self, now_s, state):
        control: frozenset[str] = frozenset()
        if self.episode == 1:
            self.polls += 1
            if self.polls == self.ticks:
                if self.press:
                    control = frozenset({"stop"})
                else:
                    self.session.cancel()
        return SourceOutput(WheelCommand(30, 30, "human"), {"deadman": True}, {}, control=control)


@pytest.mark.parametrize("press, status", [(True, "complete"), (False, "interrupted")])
def test_an_episode_cancelled_from_outside_is_interrupted_and_the_persons_stop_ends_it_whole(tmp_path, press, status):
    """Found by a user: an episode cut short by `scoutctl stop` or SIGTERM read as complete, so
    `train --exclude-interrupted` kept it."""
    robot = open_robot(sim_url("straight-wall", seed=3, link=f"demo-cancel-{press}"))
    person = _PressAfter(12, press)
    try:
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock)
        recorder = Recorder(tmp_path / "c.mcap", {}, clock=robot.clock.now)
        session = person.session = DemoSession(loop, person, RecordingListener(recorder), DemoPlan(3, 2.0, 0.0))
        session.run()
    finally:
        robot.close()
    assert session.stopped_by_user and not session.interrupted
    assert [r.status for r in session.reports] == ["complete", status]
    assert [e.status for e in open_recording(tmp_path / "c.mcap").episodes.values()] == ["complete", status]
