"""The train job's result is typed and frozen, and its JSON form is the summary both front ends
give (``scoutctl train --json`` and the daemon's reply)."""

from __future__ import annotations

import dataclasses
import json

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
