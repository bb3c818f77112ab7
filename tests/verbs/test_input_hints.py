"""Every hint names an option that works where it is given: each refusal of an input (no
terminal for the keyboard, no gamepad, the scripted demonstrator on a real robot) suggests
other inputs, and each suggestion, typed into the same command, gets past that refusal."""

from __future__ import annotations

import os
import re
import sys

import pytest

from drivers import joystick
from sim_backend.pty_server import EmulatorThread

#: What each refusal says, so a re-run can be checked to have got past it.
REFUSALS = {"keyboard": "needs a terminal", "gamepad": "no gamepad", "scripted": "drives the simulated robot only"}
QUICK_DEMO = ["--episodes", "1", "--episode-time", "2", "--reset-time", "0"]


@pytest.fixture
def no_terminal_and_no_gamepad(monkeypatch):
    """Standard input is not a terminal, and no gamepad is plugged in."""
    real = joystick.Gamepad
    monkeypatch.setattr(joystick, "Gamepad", lambda **kw: real(list_devices=list, **kw))
    with open(os.devnull) as stdin:
        monkeypatch.setattr(sys, "stdin", stdin)
        yield


@pytest.fixture(scope="module")
def real_robot():
    """The emulator behind a pseudo-terminal: to scoutctl a real robot (no true pose, no sim)."""
    with EmulatorThread(world="straight-wall", seed=3) as emulator:
        yield emulator.link_path


def _hints(message: str, option: str) -> list[str]:
    return re.findall(rf"{option} (\w+)", message.split(";", 1)[-1])


def _rerun(run_cli, argv: list[str], option: str, value: str, *, sim_instead_of_robot: bool = False):
    argv = list(argv)
    argv[argv.index(option) + 1] = value
    if sim_instead_of_robot:
        i = argv.index("--robot")
        argv[i : i + 2] = ["--sim"]
    return run_cli(*argv)


def _check_every_hint(run_cli, argv, option, failed, tmp_path):
    code, _, err = run_cli(*argv)
    assert code != 0 and REFUSALS[failed] in err, err
    hints = _hints(err, option)
    assert hints, f"no {option} hint in: {err}"
    for value in hints:
        code, _, err2 = _rerun(run_cli, argv, option, value)
        assert "usage:" not in err2 and "invalid choice" not in err2, f"{option} {value} is not accepted: {err2}"
        assert REFUSALS[failed] not in err2 and REFUSALS["scripted"] not in err2, (
            f"the hint {option} {value} fails the same way: {err2}"
        )
    return err, hints


def test_keyboard_without_a_terminal_on_the_simulator(run_cli, tmp_path, no_terminal_and_no_gamepad):
    argv = ["demo", "--sim", "--input", "keyboard", *QUICK_DEMO, "--out", tmp_path / "d"]
    err, hints = _check_every_hint(run_cli, argv, "--input", "keyboard", tmp_path)
    assert sorted(hints) == ["gamepad", "scripted"] and "joystick" not in err
    assert list((tmp_path / "d").glob("*.mcap"))  # the scripted hint really recorded


def test_no_gamepad_on_the_simulator(run_cli, tmp_path, no_terminal_and_no_gamepad):
    argv = ["demo", "--sim", "--input", "gamepad", *QUICK_DEMO, "--out", tmp_path / "d"]
    _, hints = _check_every_hint(run_cli, argv, "--input", "gamepad", tmp_path)
    assert sorted(hints) == ["keyboard", "scripted"]


def test_no_gamepad_on_a_real_robot_never_suggests_the_scripted_demonstrator(
    run_cli, tmp_path, real_robot, no_terminal_and_no_gamepad
):
    argv = ["demo", "--robot", real_robot, "--input", "gamepad", *QUICK_DEMO, "--out", tmp_path / "d"]
    err, hints = _check_every_hint(run_cli, argv, "--input", "gamepad", tmp_path)
    assert hints == ["keyboard"] and "scripted" not in err


def test_scripted_on_a_real_robot_suggests_what_works_there(run_cli, tmp_path, real_robot, no_terminal_and_no_gamepad):
    argv = ["demo", "--robot", real_robot, "--input", "scripted", *QUICK_DEMO, "--out", tmp_path / "d"]
    err, hints = _check_every_hint(run_cli, argv, "--input", "scripted", tmp_path)
    assert sorted(hints) == ["gamepad", "keyboard"]
    assert "--sim instead of --robot" in err
    code, _, err = _rerun(run_cli, argv, "--input", "scripted", sim_instead_of_robot=True)
    assert code == 0, err


def test_a_run_hands_over_with_the_option_it_has(run_cli, tmp_path, wall_model, real_robot, no_terminal_and_no_gamepad):
    argv = [
        "run",
        wall_model,
        "--robot",
        real_robot,
        "--handover",
        "scripted",
        "--duration",
        "1",
        "--requests",
        tmp_path / "r.jsonl",
        "--record",
        tmp_path / "i",
    ]
    err, hints = _check_every_hint(run_cli, argv, "--handover", "scripted", tmp_path)
    assert sorted(hints) == ["gamepad", "keyboard"] and "--input" not in err
