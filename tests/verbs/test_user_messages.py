"""Messages that send the user the right way: a binary file given as CSV is named, Ctrl-C
speaks of the robot only where a verb drives one, -v adds output, headings print alike."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from scoutd import cli
from scoutd.verbs import demo as demo_verb
from scoutd.verbs.helpers import heading_deg


@pytest.fixture
def binary_csv(tmp_path):
    path = tmp_path / "photo.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + np.random.default_rng(2).bytes(2048))
    return path


@pytest.mark.parametrize("verb", ["demos import", "filter", "train"])
def test_a_binary_file_given_as_csv_is_named_and_said_not_to_be_text(verb, binary_csv, run_cli, tmp_path):
    argv = {
        "demos import": ["demos", "import", binary_csv, "--out", tmp_path / "x.mcap"],
        "filter": ["filter", binary_csv],
        "train": ["train", binary_csv, "--out", tmp_path / "m.pt"],
    }[verb]
    code, _, err = run_cli(*argv)
    assert code != 0
    assert f"{binary_csv}: not a CSV text file" in err and "codec" not in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize(
    ("verb", "robot"),
    [
        ("train", False),
        ("filter", False),
        ("monitor", False),
        ("demos", False),
        ("requests", False),
        ("drive", True),
        ("demo", True),
        ("run", True),
    ],
)
def test_ctrl_c_speaks_of_a_robot_only_where_the_verb_drives_one(verb, robot, monkeypatch, capsys, tmp_path):
    def interrupted(args):
        raise KeyboardInterrupt

    argv = {
        "train": ["train", "x.mcap", "--out", tmp_path / "m.pt"],
        "filter": ["filter", "x.mcap"],
        "monitor": ["monitor", "x.mcap", "--model", "m.pt"],
        "demos": ["demos", "list"],
        "requests": ["requests"],
        "drive": ["drive", "--sim"],
        "demo": ["demo", "--sim"],
        "run": ["run", "m.pt", "--sim"],
    }[verb]
    args = cli.build_parser().parse_args([str(a) for a in argv])
    monkeypatch.setattr(cli, "build_parser", lambda: _Fixed(args, interrupted))
    assert cli.main([]) == 130
    err = capsys.readouterr().err
    assert err.startswith(f"scoutctl {verb}: interrupted")
    assert ("robot" in err) == robot, err
    if verb == "train":
        assert "no model was written" in err


class _Fixed:
    """A parser stand-in that returns parsed ``args`` whose verb function raises Ctrl-C."""

    def __init__(self, args, func) -> None:
        args.func = func
        self.args = args

    def parse_known_args(self, argv):
        return self.args, []


def test_drive_prints_headings_alike_and_labels_them_and_v_adds_ticks(run_cli):
    code, quiet, err = run_cli("drive", "--sim")
    assert code == 0, err
    code, verbose, err = run_cli("drive", "--sim", "-v")
    assert code == 0, err
    assert "tick " not in quiet and "link counters" not in quiet
    assert len(re.findall(r"^  tick ", verbose, re.MULTILINE)) > 50 and "link counters: transactions" in verbose
    assert "true pose (simulation, world frame)" in quiet and "odometry x=" in quiet
    headings = [float(h) for h in re.findall(r"heading=\s*([-+]?\d+\.\d)", quiet)]
    assert headings and all(-180.0 <= h <= 180.0 for h in headings)
    # after the right turn both say about -90: the same convention, counter-clockwise positive
    after_turn = [float(h) for h in re.findall(r"heading=\s*([-+]?\d+\.\d)", quiet.split("after turn right")[1])[:2]]
    assert all(abs(h + 90) < 15 for h in after_turn), after_turn


def test_v_on_run_adds_a_line_per_tick_and_the_loop_and_link_figures(wall_model, run_cli):
    code, quiet, err = run_cli("run", wall_model, "--sim", "--duration", "5")
    assert code == 0, err
    code, verbose, err = run_cli("run", wall_model, "--sim", "--duration", "5", "-v")
    assert code == 0, err
    assert "  tick " not in quiet and "link counters" not in quiet
    ticks = re.findall(r"^  tick +\d+ t=.* (policy|idle|safety)", verbose, re.MULTILINE)
    assert len(ticks) >= 40, verbose[:2000]  # 5 s at 10 Hz
    assert re.search(r"^  loop: \d+ ticks, \d+ late", verbose, re.MULTILINE)
    assert "link counters: transactions" in verbose


@pytest.mark.parametrize(
    ("rad", "deg"),
    [
        (0.0, 0.0),
        (3 * math.pi / 2, -90.0),
        (-math.pi / 2, -90.0),
        (math.radians(359.0), -1.0),
        (math.radians(181.0), -179.0),
    ],
)
def test_headings_print_in_minus_180_to_180(rad, deg):
    assert heading_deg(rad) == pytest.approx(deg)


class _StatusRecorder:
    """Stands in for the terminal's status line and keeps every line it was given."""

    lines: list[str]

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __call__(self, text: str) -> None:
        self.lines.append(text)

    def done(self) -> None:
        pass


def test_episodes_are_counted_from_1_in_the_status_line_and_the_summary(run_cli, monkeypatch, tmp_path):
    _StatusRecorder.lines = []
    monkeypatch.setattr(demo_verb, "StatusLine", _StatusRecorder)
    code, out, err = run_cli(
        "demo", "--sim", "--episodes", "2", "--episode-time", "2", "--reset-time", "0.5", "--out", tmp_path
    )
    assert code == 0, err
    in_status = sorted({int(m) for line in _StatusRecorder.lines for m in re.findall(r"^episode (\d+)/2", line)})
    in_summary = [int(m) for m in re.findall(r"^episode (\d+)/2: complete", out, re.MULTILINE)]
    assert in_status == in_summary == [1, 2]


def test_keyboard_teleop_shows_its_keys_when_it_starts(run_cli, monkeypatch, tmp_path):
    import os
    import sys

    from drivers.keyboard import KEY_HELP

    controller, device = os.openpty()
    terminal = os.fdopen(device, "r")
    monkeypatch.setattr(sys, "stdin", terminal)
    try:
        code, _, err = run_cli(
            "demo",
            "--sim",
            "--input",
            "keyboard",
            "--episodes",
            "1",
            "--episode-time",
            "1",
            "--reset-time",
            "0",
            "--out",
            tmp_path,
        )
    finally:
        terminal.close()
        os.close(controller)
    assert code == 0, err
    assert KEY_HELP in err and "deadman" in KEY_HELP and "re-record" in KEY_HELP


def test_a_fresh_data_folder_has_no_recordings_yet_which_is_no_error(tmp_path, run_cli):
    """Found by a user: `demos list` on a new machine said "not a directory of recordings"."""
    code, out, err = run_cli("--state-dir", tmp_path / "new", "demos", "list")
    assert code == 0 and "no recordings yet; record some with `scoutctl demo`" in out and err == ""
    code, out, err = run_cli("--state-dir", tmp_path / "new", "demos", "list", "--json")
    assert code == 0 and '"recordings": []' in out
    code, out, err = run_cli("demos", "list", tmp_path / "named-but-missing")  # a folder the user named
    assert code != 0 and "not a directory of recordings" in err


@pytest.mark.parametrize(
    "view, says", [("", "unknown sensor view ''"), ("raw+raw", "sensor view 'raw+raw' names a component twice")]
)
def test_a_view_no_filter_has_is_refused_before_any_file_is_read(view, says, run_cli, tmp_path):
    code, out, err = run_cli("filter", tmp_path / "not-read.mcap", "--view", view)
    assert code != 0 and f"--view: {says}" in err and "or auto (the default" in err


def test_an_mcap_file_another_program_wrote_is_named_as_such_not_shown_empty(tmp_path, run_cli):
    """Found by a user: `demos show` said "0 episodes, 0 steps" (exit 0), export wrote an empty CSV."""
    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema(name="x", encoding="jsonschema", data=b"{}")
        channel = writer.register_channel(topic="/x", message_encoding="json", schema_id=schema)
        writer.add_message(channel, log_time=1, data=b"{}", publish_time=1)
        writer.finish()
    for argv in (["demos", "show", foreign], ["demos", "export", foreign, "--csv", tmp_path / "f.csv"]):
        code, out, err = run_cli(*argv)
        assert code != 0 and "not a recording superscout wrote (it holds no session)" in err, argv
    assert not (tmp_path / "f.csv").exists()


def test_a_figure_named_other_than_png_is_refused(tmp_path, run_cli, wall_demo):
    code, out, err = run_cli("demos", "plot", wall_demo, "--out", tmp_path / "figure.txt")
    assert code != 0 and "the figure is a PNG image; name it .png" in err and not (tmp_path / "figure.txt").exists()
