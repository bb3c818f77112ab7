"""The train job's result is typed and frozen, and its JSON form is the summary both front ends
give (``scoutctl train --json`` and the daemon's reply)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from scoutd.jobs.learning import TrainOutcome, TrainRequest, run_training
from scoutd.jobs.request import RequestError
from scoutd.learning.bundle import load_bundle


@pytest.mark.parametrize(
    "changes, option",
    [
        ({"out": ""}, "--out"),
        ({"seeds": 0}, "--seeds"),
        ({"epochs": 0}, "--epochs"),
        ({"selection": "all"}, "--selection"),
        ({"validate_apart": True}, "--append"),
        ({"append_newest_first": True}, "--append"),
        ({"base_share": 0.5}, "--base-share"),
        ({"base_share": 1.0, "append": "interventions"}, "--base-share"),
        ({"base_share": 0.0, "append": "interventions"}, "--base-share"),
        ({"base_share": float("nan"), "append": "interventions"}, "--base-share"),
        ({"base_share": "half", "append": "interventions"}, "--base-share"),
        ({"known_inputs": "drop"}, "--known-inputs"),
        ({"known_inputs": "forget", "append": "interventions"}, "--known-inputs"),
        ({"known_inputs": "drop", "append": "interventions", "known_radius": 0.0}, "--known-radius"),
        ({"known_inputs": "drop", "append": "interventions", "known_radius": float("inf")}, "--known-radius"),
    ],
)
def test_a_bad_train_request_names_the_option(changes, option):
    with pytest.raises(RequestError) as caught:
        TrainRequest(**{"files": ("d.mcap",), "out": "m.safetensors", **changes})
    assert caught.value.option == option


def test_training_returns_a_frozen_outcome_whose_json_is_the_summary(short_demo, tmp_path):
    out = tmp_path / "m.safetensors"
    outcome = run_training(TrainRequest(files=(str(short_demo),), out=str(out), seeds=1, epochs=2), progress=False)
    assert isinstance(outcome, TrainOutcome) and outcome.path == out and outcome.files == (str(short_demo),)
    with pytest.raises(dataclasses.FrozenInstanceError):
        outcome.path = tmp_path  # type: ignore[misc]  # the point: results are frozen
    summary = json.loads(json.dumps(outcome.to_json(), default=float))
    assert summary["model"] == str(out) and summary["files"] == [str(short_demo)]
    assert {
        "layer_sizes",
        "train_steps",
        "seeds",
        "best_seed",
        "view",
        "view_choice",
        "key_sensors",
        "kept_fraction",
        "recovered_files",
        "excluded_interrupted_episodes",
    } <= set(summary)
    assert summary["key_sensors"] == outcome.selection.key_names and load_bundle(out)


def test_appended_recordings_can_be_validated_apart_from_the_files_given(short_demo, short_demo_again, tmp_path):
    """Without ``validate_apart`` the last episodes, all appended, choose the seed; with it the
    files given hold out their own last episode too (the improve loop's original task)."""
    appended = tmp_path / "interventions"
    appended.mkdir()
    short_demo_again(appended / "again.mcap")
    common = {"files": (str(short_demo),), "append": str(appended), "seeds": 1, "epochs": 1}
    together = run_training(TrainRequest(out=str(tmp_path / "a.safetensors"), **common), progress=False)
    apart = run_training(
        TrainRequest(out=str(tmp_path / "b.safetensors"), validate_apart=True, **common), progress=False
    )
    steps = int(together.trained.val_mask.size)
    assert not together.trained.val_mask[: steps // 2].any()  # 4 episodes: the appended two held out
    assert apart.trained.val_mask[: steps // 2].any() and apart.trained.val_mask[steps // 2 :].any()
    assert apart.trained.split.count("held out of 2") == 2


def test_appended_recordings_newest_first_leave_the_oldest_to_be_held_out(short_demo, tmp_path):
    """The improve loop's order: the newest interventions train, the hold-out takes the oldest."""
    import shutil

    appended = tmp_path / "interventions"
    appended.mkdir()
    for name in ("intervention-20261215-010000.mcap", "intervention-20261215-020000.mcap"):
        shutil.copy(short_demo, appended / name)
    request = TrainRequest(files=(str(short_demo),), out="m.safetensors", append=str(appended))
    oldest, newest = sorted(str(p) for p in appended.iterdir())
    assert request.all_files() == [str(short_demo), oldest, newest]
    assert dataclasses.replace(request, append_newest_first=True).all_files() == [str(short_demo), newest, oldest]


def test_appended_recordings_that_repeat_the_files_given_are_dropped_as_known_inputs(
    short_demo, short_demo_again, tmp_path
):
    """The demonstration recorded again and appended shows nothing new: with
    ``known_inputs="drop"`` its steps leave training (most: a step in a sparse stretch of the
    base is judged new), and the files given keep every usable step."""
    appended = tmp_path / "interventions"
    appended.mkdir()
    short_demo_again(appended / "intervention-20261215-010000.mcap")
    common = {"files": (str(short_demo),), "append": str(appended), "seeds": 1, "epochs": 1}
    plain = run_training(TrainRequest(out=str(tmp_path / "p.safetensors"), **common), progress=False)
    dropped = run_training(
        TrainRequest(out=str(tmp_path / "d.safetensors"), known_inputs="drop", **common), progress=False
    )
    summary = dropped.to_json()["known_inputs"]
    half = plain.trained.train_mask.size // 2
    usable = plain.trained.train_mask | plain.trained.val_mask
    kept = dropped.trained.train_mask | dropped.trained.val_mask
    assert (
        summary["appended_steps"] == int(usable[half:].sum())
        and summary["known_steps"] > 0.8 * summary["appended_steps"]
    )
    assert np.array_equal(kept[:half], usable[:half]) and int((usable & ~kept).sum()) == summary["known_steps"]
    assert "known_inputs" not in plain.to_json()


def test_a_base_share_weighs_the_files_given_against_the_appended_ones_only(short_demo, short_demo_again, tmp_path):
    """With ``--append`` the files given weigh the share set; without appended steps (a folder
    whose recordings hold no episode) the training is the plain one, network for network."""
    appended = tmp_path / "interventions"
    appended.mkdir()
    for hour in (1, 2, 3):
        short_demo_again(appended / f"intervention-20261215-0{hour}0000.mcap")
    common = {"files": (str(short_demo),), "append": str(appended), "seeds": 1, "epochs": 2}
    weighted = run_training(TrainRequest(out=str(tmp_path / "w.safetensors"), base_share=0.5, **common), progress=False)
    summary = weighted.to_json()
    assert summary["loss_weighted"] and summary["base_share"] == 0.5
    assert 0 < summary["base_train_steps"] < summary["train_steps"] / 2  # a third of the steps, half the loss
    plain = run_training(TrainRequest(out=str(tmp_path / "p.safetensors"), **common), progress=False)
    assert "base_share" not in plain.to_json()
    assert weighted.trained.per_seed[0]["train_loss"] != plain.trained.per_seed[0]["train_loss"]
    # no appended steps: nothing to weigh against, the same bundle as plain training
    empty = tmp_path / "empty"
    empty.mkdir()
    alone = {"files": (str(short_demo),), "append": str(empty), "seeds": 1, "epochs": 2}
    a = run_training(TrainRequest(out=str(tmp_path / "a.safetensors"), base_share=0.5, **alone), progress=False)
    b = run_training(
        TrainRequest(files=(str(short_demo),), out=str(tmp_path / "b.safetensors"), seeds=1, epochs=2), progress=False
    )
    assert a.trained.per_seed == b.trained.per_seed and "loss_weighted" not in a.to_json()
    import torch

    assert all(torch.equal(x, y) for x, y in zip(a.trained.best.parameters(), b.trained.best.parameters(), strict=True))


def test_an_appended_episode_too_short_to_filter_is_left_out_and_named(short_demo, short_demo_again, tmp_path):
    """A hand-over a contact ended after a second is recorded as it happened; retraining with
    ``--append`` leaves that episode out and says so, and the files given stay strict."""
    from scoutd.jobs.common import RobotChoice
    from scoutd.jobs.demo import DemoRequest, record_demonstrations
    from scoutd.learning.errors import LearningError
    from scoutd.runtime.recording import load_demo_arrays

    appended = tmp_path / "interventions"
    appended.mkdir()
    short_demo_again(appended / "intervention-20261215-010000.mcap")
    brief = DemoRequest(input="scripted", episodes=1, episode_time=1.0, reset_time=0.0, out=str(appended))
    short = record_demonstrations(brief, RobotChoice(sim=True, seed=6), data=None).file
    short_steps = load_demo_arrays([short]).steps
    assert 2 <= short_steps < 20  # shorter than the default 3 s slope window at 10 Hz
    outcome = run_training(
        TrainRequest(
            files=(str(short_demo),), out=str(tmp_path / "m.safetensors"), append=str(appended), seeds=1, epochs=1
        ),
        progress=False,
    )
    [line] = outcome.skipped_short_episodes
    assert line.startswith(f"{short}: an episode of {short_steps} steps, shorter than the filter's slope window")
    assert outcome.to_json()["skipped_short_episodes"] == [line]
    assert outcome.trained.train_mask.size == 2 * load_demo_arrays([short_demo]).steps
    with pytest.raises(LearningError, match="shorter than the slope window"):
        run_training(
            TrainRequest(files=(str(short_demo), str(short)), out=str(tmp_path / "n.safetensors"), seeds=1, epochs=1),
            progress=False,
        )


def _impossible_recording(path, *, sonar_4=40.0, cmd_right=10.0):
    """A recording whose every third step holds ``sonar_4`` and ``cmd_right``: values no robot
    reports or is sent, written past the import's checks (as a corrupt or foreign file would)."""
    from scoutd.runtime.recorder import Recorder

    with Recorder(path, {"source": "test"}, clock=lambda: 0.0) as recorder:
        recorder.begin_episode(tags=())
        for step in range(300):
            odd = step % 3 == 0
            sonar = [40 + step % 7] * 16
            sonar[4] = sonar_4 if odd else 40
            recorder.write_step(
                {
                    "state": {"sonar_ranges_in": sonar, "controller_time_ms": step * 100},
                    "cmd": {"right": cmd_right if odd else 10, "left": 10},
                    "source": "human",
                    "host_monotonic_s": step * 0.1,
                }
            )
        recorder.end_episode({"loop_rate_hz": None, "late_ticks": None})
    return path


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"sonar_4": 1e300}, r"100 step\(s\) hold sonar ranges outside 0-255 in .* sonar_4 = 1e[+]300"),
        ({"sonar_4": 99999}, r"100 step\(s\) hold sonar ranges outside 0-255 in .* sonar_4 = 99999"),
        ({"cmd_right": 1e12}, r"100 step\(s\) hold wheel commands beyond [+]-32767 0.1 in/s .* cmd_right = 1e[+]12"),
    ],
)
def test_training_and_the_filter_refuse_values_no_robot_reports_and_write_nothing(tmp_path, values, message):
    """Found by a user audit: such a file trained a bundle whose input_std was inf (exit 0)."""
    from scoutd.jobs.learning import FilterRequest, run_filter
    from scoutd.learning.errors import LearningError
    from scoutd.learning.selection import sidecar_path

    path = _impossible_recording(tmp_path / "impossible.mcap", **values)
    out = tmp_path / "m.safetensors"
    with pytest.raises(LearningError, match=f"impossible.mcap: {message}.*leave the file out"):
        run_training(TrainRequest(files=(str(path),), out=str(out), seeds=1, epochs=2), progress=False)
    with pytest.raises(LearningError, match=f"impossible.mcap: {message}"):
        run_filter(FilterRequest(files=(str(path),)))
    assert not out.exists() and not sidecar_path(path).exists()


def test_distinct_recordings_keeps_the_first_of_each_recording_and_names_the_rest(
    short_demo, short_demo_again, tmp_path
):
    from scoutd.jobs.learning import distinct_recordings
    from scoutd.runtime.recording import recover_recording

    torn = tmp_path / "t.mcap"
    torn.write_bytes(short_demo.read_bytes()[:-2000])
    copy = recover_recording(torn).recovered_path
    again = short_demo_again(tmp_path / "a.mcap")
    # a recording of its own that only has a recovered copy's name: a.mcap is not torn
    named_like_a_copy = short_demo_again(tmp_path / "a.recovered.mcap")
    files = [str(p) for p in (short_demo, torn, copy, again, named_like_a_copy, short_demo)]
    keep, notes = distinct_recordings(files)
    assert keep == [0, 1, 3, 4]
    assert notes == (
        f"{copy}: the recovered copy of {torn}, one recording with it; trained on once, from {torn}",
        f"{short_demo}: the same file as {short_demo}, given twice; trained on once, from {short_demo}",
    )
    keep, [note] = distinct_recordings([str(copy), str(torn)])
    assert keep == [0] and note.startswith(f"{torn}: the torn original of {copy}")
    assert distinct_recordings([str(torn), str(short_demo)]) == ([0, 1], ())  # a cut is not a copy
