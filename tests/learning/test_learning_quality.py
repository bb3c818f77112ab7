"""Filter quality on real simulator recordings: the defaults keep a floor well above tolerance 0.

Records two short scripted sessions (virtual time, through the CLI as a user would) and scores
the default filter against the demonstrator's labels. The floors (precision 0.90, recall 0.90)
sit below what the default two-pass rule measures on held-out seeds 7-12 of the brisk person
(precision 0.91-0.93, recall 0.95-0.97, bench/filter_quality.py) and on these sessions (0.93-0.96 /
0.96), with margin. The one-pass hysteresis default before it measured 0.88 precision on the
hallway session here (0.85-0.88 held out), so it fails them, as do the former synthetic-tuned
defaults.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_learning_synthetic import wall_following

from scoutd.cli import main as scoutctl
from scoutd.learning.selection import select
from scoutd.runtime.recording import load_demo_arrays

PRECISION_FLOOR = 0.90
RECALL_FLOOR = 0.90


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    def record(task: str, seed: int):
        out = tmp_path_factory.mktemp(task)
        with contextlib.redirect_stdout(io.StringIO()):
            code = scoutctl(
                [
                    "demo",
                    "--sim",
                    "--task",
                    task,
                    "--seed",
                    str(seed),
                    "--episodes",
                    "2",
                    "--episode-time",
                    "40",
                    "--out",
                    str(out),
                ]
            )
        assert code == 0
        return load_demo_arrays(sorted(Path(out).glob("*.mcap")))

    return {"wall-follow-left": record("wall-follow-left", 3), "midline": record("midline", 3)}


@pytest.mark.parametrize(
    "task, view, key_sensor",
    [("wall-follow-left", "nearest", "nearest_4"), ("midline", "opposite", "nearest_4-nearest_12")],
)
def test_default_filter_drops_the_repositioning_of_a_recorded_session(recorded, task, view, key_sensor):
    demo = recorded[task]
    assert demo.label is not None and 0.1 < demo.label.mean() < 0.4
    result = select(demo)  # every default, the view included (auto)
    assert result.view == view and result.key_names == [key_sensor]
    assert result.scores["precision"] >= PRECISION_FLOOR and result.scores["recall"] >= RECALL_FLOOR, result.scores


@pytest.mark.parametrize("task, view", [("wall-follow-left", "nearest"), ("midline", "opposite")])
def test_zero_tolerance_drops_about_half_of_the_steady_steps_and_the_calibrated_one_almost_none(recorded, task, view):
    # The paper's plain threshold: a step is dropped exactly when its own slope is too steep.
    demo = recorded[task]
    calibrated = select(demo, view=view, method="paper")
    strict = select(demo, view=view, tolerance=0.0, method="paper")
    steady = ~demo.label & (np.abs(calibrated.slope) <= calibrated.tolerance)
    assert 0.3 < np.mean(~strict.keep[steady]) < 0.7
    assert not np.any(~calibrated.keep[steady])
    assert calibrated.scores["precision"] > strict.scores["precision"] + 0.2


def test_the_former_one_second_window_misses_most_of_the_recorded_repositioning(recorded):
    # Each sonar refreshes about once a second, so a 1 s window sees at most one fresh reading.
    result = select(
        recorded["wall-follow-left"], key_mode="relative", smooth_window=5, slope_window=11, tolerance_k=3.0
    )
    assert result.scores["recall"] < RECALL_FLOOR


def test_windows_in_seconds_give_the_same_span_at_another_control_rate():
    demo = wall_following(episodes=1)
    at_10_hz = select(demo)
    at_20_hz = select(replace(demo, t=demo.t / 2.0))
    assert (at_10_hz.params["smooth_window"], at_10_hz.params["slope_window"]) == (5, 41)
    assert (at_20_hz.params["smooth_window"], at_20_hz.params["slope_window"]) == (11, 81)
    fixed = select(demo, slope_window=21)
    assert fixed.params["slope_window"] == 21
