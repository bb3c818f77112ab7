"""scoutctl demo, train and run on a retrofitted Scout (``--sim --drive odrive-can``): the
scripted person records through the CAN wheels, a model trains on that recording, and the
policy drives the CAN wheels along the wall; small sizes so the chain stays fast. A real robot
with the CAN drive is refused with one sentence, since its wheel settings live in scoutd.toml."""

from __future__ import annotations

import json

from scoutd.cli import EXIT_USAGE


def test_demo_train_and_run_through_the_can_drive(run_cli, tmp_path):
    demos = tmp_path / "demos"
    code, out, err = run_cli(
        "demo",
        "--sim",
        "--drive",
        "odrive-can",
        "--task",
        "wall-follow-left",
        "--episodes",
        "1",
        "--episode-time",
        "30",
        "--reset-time",
        "1",
        "--seed",
        "11",
        "--out",
        demos,
        "--json",
    )
    assert code == 0, err
    summary = json.loads(out)
    assert [r["status"] for r in summary["episodes"]] == ["complete"]
    assert all(r["stats"]["safety_events"] == 0 for r in summary["episodes"])
    recording = next(demos.glob("*.mcap"))
    code, out, err = run_cli("demos", "show", recording, "--json")
    assert code == 0, err
    assert "drive=can" in json.loads(out)["session"]["robot"]["url"]

    model = tmp_path / "wall.pt"
    code, out, err = run_cli("train", recording, "--out", model, "--seeds", "1", "--epochs", "40", "--json")
    assert code == 0 and model.exists(), err

    code, out, err = run_cli(
        "run",
        model,
        "--sim",
        "--drive",
        "odrive-can",
        "--duration",
        "15",
        "--json",
        "--requests",
        tmp_path / "req.jsonl",
    )
    assert code == 0, err
    run = json.loads(out)
    assert "drive=can" in run["robot"]
    metrics = run["metrics"]
    # Only the CAN wheels can move this body (its serial wheel commands are ignored), so
    # progress along the wall is the policy driving them.
    assert metrics["progress_m"] > 1.5 and metrics["collisions"] == 0 and not metrics["failed"]


def test_a_real_robot_with_the_can_drive_is_referred_to_its_configuration(run_cli):
    code, out, err = run_cli("drive", "--robot", "/dev/does-not-exist", "--drive", "odrive-can")
    assert code == EXIT_USAGE
    assert "scoutd.toml" in err and "[drive]" in err and out == ""
