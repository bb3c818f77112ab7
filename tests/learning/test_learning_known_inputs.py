"""Appended steps at inputs the base demonstrations already show (``scoutd.learning.known_inputs``),
and what training does with them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from test_learning_synthetic import wall_following

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.known_inputs import KnownInputsRule, known_inputs, nearest_base_steps
from scoutd.learning.selection import select
from scoutd.learning.train import train


def test_the_nearest_base_steps_are_those_of_the_full_distance_matrix():
    rng = np.random.default_rng(3)
    base, query = rng.normal(size=(300, 4)), rng.normal(size=(1100, 4))  # more than one block of queries
    scale = np.array([1.0, 2.0, 0.5, 3.0])
    index, distance = nearest_base_steps(base, query, 7, scale)
    full = np.linalg.norm((query[:, None, :] - base[None, :, :]) / scale, axis=2)
    expected = np.sort(full, axis=1)[:, :7]
    assert np.allclose(np.sort(distance, axis=1), expected, atol=1e-9)
    assert np.allclose(np.take_along_axis(full, index, axis=1), distance, atol=1e-9)
    # a base smaller than the neighbours asked for: every base step is a neighbour
    index, distance = nearest_base_steps(base[:3], query[:5], 10, scale)
    assert index.shape == (5, 3) and sorted(index[0]) == [0, 1, 2]


def test_a_step_at_base_like_inputs_is_known_and_one_at_new_inputs_is_not():
    rng = np.random.default_rng(0)
    # the base: a cloud around (0, 100) whose second input spreads 100 times wider than the first
    base = np.column_stack([rng.normal(0.0, 1.0, 400), rng.normal(100.0, 100.0, 400)])
    command = np.column_stack([np.full(400, 50.0), np.full(400, 70.0)])
    command[:200] += 10.0  # neighbours differ: the mean command is of the nearest ones only
    query = np.array(
        [
            [0.1, 130.0],  # inside the cloud: 30 in the wide input is 0.3 of its spread
            [0.1, 100.0 + 30.0 * 100.0],  # the wide input 30 spreads out: new
            [8.0, 100.0],  # the narrow input 8 spreads out: new, though 8 is small in the raw units
        ]
    )
    found = known_inputs(base, command, query, KnownInputsRule(radius=1.0, neighbours=10))
    assert found.known.tolist() == [True, False, False]
    assert found.mean_distance[0] < 1.0 < found.mean_distance[2] < found.mean_distance[1]
    # the base command is the mean of the ten nearest base steps' commands
    index, _ = nearest_base_steps(base, query[:1], 10, base.std(axis=0))
    assert np.allclose(found.base_command[0], command[index[0]].mean(axis=0))
    assert found.summary() == {
        "radius": 1.0,
        "neighbours": 10,
        "at_known": "drop",
        "appended_steps": 3,
        "known_steps": 1,
    }
    # a wider radius takes in the narrow input's outlier too
    assert known_inputs(base, command, query, KnownInputsRule(radius=20.0)).known.tolist() == [True, False, True]


@pytest.mark.parametrize(
    ("changes", "said"),
    [
        ({"radius": 0.0}, "radius must be a number above 0"),
        ({"radius": float("nan")}, "radius must be a number above 0"),
        ({"neighbours": 0}, "neighbours must be a whole number of at least 1"),
        ({"at_known": "ignore"}, "use one of drop, base-command"),
    ],
)
def test_a_bad_known_inputs_rule_is_refused(changes, said):
    with pytest.raises(LearningError, match=said):
        KnownInputsRule(**changes)


def test_known_inputs_need_base_steps_of_the_same_width():
    with pytest.raises(LearningError, match="no base step"):
        known_inputs(np.zeros((0, 2)), np.zeros((0, 2)), np.ones((3, 2)), KnownInputsRule())
    with pytest.raises(LearningError, match="one width"):
        known_inputs(np.zeros((4, 2)), np.zeros((4, 2)), np.ones((3, 3)), KnownInputsRule())


def _predict(result, demo: DemoArrays) -> np.ndarray:
    """The best network's wheel commands (0.1 in/s) at every step of ``demo``."""
    norm = result.normalisation
    x = torch.from_numpy(
        (result.inputs.compute(demo.sonar_in, demo.t, demo.episode) - norm["input_mean"]) / norm["input_std"]
    )
    with torch.no_grad():
        return result.best(x).numpy() * norm["output_std"] + norm["output_mean"]


@pytest.fixture(scope="module")
def base_then_repeat_and_new():
    """Two base episodes, then two appended: a repeat of the base's first episode with other
    commands (the same inputs, a conflicting answer) and an episode 40 in farther from the wall
    (new inputs). No repositionings: they would spread the base over the whole room."""
    base = wall_following(episodes=2, steps=300, repositionings=0)
    first = slice(0, 300)
    repeat = DemoArrays(
        sonar_in=base.sonar_in[first].copy(),
        cmd=base.cmd[first] + np.array([40.0, -40.0]),
        episode=np.zeros(300, dtype=np.int64),
        t=base.t[first].copy(),
    )
    far = wall_following(episodes=1, steps=300, seed=5, repositionings=0)
    far = replace(far, sonar_in=np.where(far.sonar_in < 255, np.minimum(far.sonar_in + 40.0, 254.0), 255.0))
    demo = DemoArrays.concatenate([replace(base, label=None, pose=None), repeat, replace(far, label=None, pose=None)])
    return demo, select(demo), base.steps


def test_training_drops_the_appended_steps_at_base_inputs_and_keeps_the_new_ones(base_then_repeat_and_new):
    demo, selection, base_steps = base_then_repeat_and_new
    common = {"selection": "none", "seeds": [0], "epochs": 2, "progress": False, "val_parts": (base_steps,)}
    plain = train(demo, selection, **common)
    dropped = train(demo, selection, base_steps=base_steps, known_inputs_rule=KnownInputsRule(), **common)
    usable = plain.train_mask | plain.val_mask
    kept = dropped.train_mask | dropped.val_mask
    repeat, new = slice(base_steps, base_steps + 300), slice(base_steps + 300, demo.steps)
    assert usable.all() and kept[:base_steps].all()  # the base itself is never judged
    assert kept[repeat].mean() < 0.1  # the repeat of the base is (nearly all) dropped
    assert kept[new].all()  # the steps 40 in farther out are new, and all train
    summary = dropped.summary()["known_inputs"]
    assert summary["at_known"] == "drop" and summary["appended_steps"] == demo.steps - base_steps
    assert summary["known_steps"] == int((~kept).sum())
    assert "known_inputs" not in plain.summary()


def test_with_base_command_the_steps_at_base_inputs_train_with_the_bases_answer(base_then_repeat_and_new):
    demo, selection, base_steps = base_then_repeat_and_new
    common = {"selection": "none", "seeds": [0], "epochs": 40, "progress": False, "val_parts": (base_steps,)}
    plain = train(demo, selection, **common)
    answered = train(
        demo, selection, base_steps=base_steps, known_inputs_rule=KnownInputsRule(at_known="base-command"), **common
    )
    # no step is left out, and the conflicting answer is gone: at the repeated inputs the plain
    # network learns the mean of the two answers, (+20, -20) off the base's; with the base's
    # command in its place, the base's
    assert np.array_equal(answered.train_mask, plain.train_mask)
    assert answered.summary()["known_inputs"]["known_steps"] > 270
    repeat = slice(base_steps, base_steps + 300)
    base_cmd = demo.cmd[:300]
    plain_offset = (_predict(plain, demo)[repeat] - base_cmd).mean(axis=0)
    answered_offset = (_predict(answered, demo)[repeat] - base_cmd).mean(axis=0)
    assert plain_offset[0] > 10 and plain_offset[1] < -10
    assert np.abs(answered_offset).max() < 5
    with pytest.raises(LearningError, match="judging appended steps against the base demonstrations"):
        train(demo, selection, base_steps=demo.steps, known_inputs_rule=KnownInputsRule(), **common)
