"""The per-tick inference path: ``Policy.step`` gives what torch and the public pieces give."""

from __future__ import annotations

import numpy as np
import pytest

from scoutd.learning.errors import LearningError
from scoutd.learning.model import Policy, PolicyInputs
from scoutd.learning.views import make_view


def random_policy(
    view: str, key_names: tuple[str, ...], seed: int = 0, hidden: int = 6, activation: str = "tanh"
) -> Policy:
    names = make_view(view).sensor_names
    inputs = PolicyInputs(view=view, key_indices=tuple(names.index(n) for n in key_names), key_names=key_names)
    rng = np.random.default_rng(seed)
    n = inputs.count
    weights = [
        (rng.normal(0, 0.5, (hidden, n)), rng.normal(0, 0.5, hidden)),
        (rng.normal(0, 0.5, (2, hidden)), rng.normal(0, 0.5, 2)),
    ]
    return Policy(
        weights,
        activation,
        inputs,
        input_mean=rng.uniform(20, 200, n),
        input_std=rng.uniform(5, 60, n),
        output_mean=np.array([100.0, 95.0]),
        output_std=np.array([30.0, 25.0]),
    )


def sonar_stream(steps: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.integers(6, 255, (steps, 16)).astype(float)
    rows[rng.random((steps, 16)) < 0.2] = 255.0  # no echo, as the ring reports it
    return rows


def composed_step(policy: Policy, stream: np.ndarray, times) -> np.ndarray:
    """What one tick means, from the public pieces: the view over (previous, current), last row."""
    out = []
    for i in range(len(stream)):
        lo = max(0, i - 1)
        # Without times the policy counts ticks from 0 s, 1 s apart.
        t = np.arange(lo, i + 1, dtype=float) if times is None else np.asarray(times[lo : i + 1], float)
        out.append(policy.forward_numpy(policy.inputs.compute(stream[lo : i + 1], t)[-1:])[0])
    return np.array(out)


CASES = [
    ("raw", ("sonar_4",)),
    ("raw", ("sonar_3", "sonar_4", "sonar_5")),
    ("pairs", ("sonar_2-sonar_14", "sonar_4-sonar_12")),
    ("raw+rates", ("sonar_4", "rate_sonar_4")),
]


@pytest.mark.parametrize("view,keys", CASES)
def test_step_and_numpy_match_torch_on_random_inputs(view, keys):
    policy = random_policy(view, keys)
    stream = sonar_stream(300)
    times = 0.1 * np.arange(len(stream))
    stepped = np.array([policy.step(row, t) for row, t in zip(stream, times, strict=True)])
    inputs = policy.inputs.compute(stream, times)
    torch_out = policy.forward_torch(inputs)
    np.testing.assert_allclose(policy.forward_numpy(inputs), torch_out, atol=1e-6, rtol=0)
    # The first step has no previous reading: rates are 0 there on-line, so compare from step 1.
    np.testing.assert_allclose(stepped[1:], torch_out[1:], atol=1e-6, rtol=0)
    assert np.ptp(stepped, axis=0).min() > 1.0  # the random policy responds to its inputs


@pytest.mark.parametrize("view,keys", CASES)
@pytest.mark.parametrize("with_time", [True, False])
def test_step_is_bit_identical_to_the_view_over_previous_and_current(view, keys, with_time):
    policy = random_policy(view, keys, seed=3)
    stream = sonar_stream(120, seed=4)
    times = np.cumsum(np.random.default_rng(5).uniform(0.05, 0.15, len(stream))) if with_time else None
    stepped = np.array([policy.step(row, None if times is None else times[i]) for i, row in enumerate(stream)])
    np.testing.assert_array_equal(stepped, composed_step(policy, stream, times))


def test_reset_forgets_the_previous_reading():
    policy = random_policy("raw+rates", ("sonar_4", "rate_sonar_4"))
    stream = sonar_stream(5)
    fresh = policy.step(stream[3], 0.3)
    policy.reset()
    policy.step(stream[0], 0.0)
    policy.step(stream[1], 0.1)
    policy.reset()
    np.testing.assert_array_equal(policy.step(stream[3], 0.3), fresh)


def test_returned_commands_are_not_overwritten_by_the_next_tick():
    policy = random_policy("raw", ("sonar_4",))
    stream = sonar_stream(2)
    first = policy.step(stream[0], 0.0)
    kept = first.copy()
    policy.step(stream[1], 0.1)
    np.testing.assert_array_equal(first, kept)


def test_a_reading_of_the_wrong_size_is_one_clear_error():
    policy = random_policy("raw", ("sonar_4",))
    with pytest.raises(LearningError, match="16 ranges in inches, got shape \\(8,\\)"):
        policy.step(np.full(8, 30.0), 0.0)


def test_time_that_does_not_increase_is_refused_by_a_rates_policy():
    policy = random_policy("raw+rates", ("sonar_4", "rate_sonar_4"))
    stream = sonar_stream(2)
    policy.step(stream[0], 1.0)
    with pytest.raises(LearningError, match="time does not increase"):
        policy.step(stream[1], 1.0)
