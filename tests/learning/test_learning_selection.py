"""Training-data selection (paper §2.2): distance, smoothing, slope, tolerance, sidecar, errors."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from test_learning_synthetic import SYNTHETIC_FILTER, midline_traversal, wall_following

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import (
    calibrate_tolerance,
    drop_cut_off_drive_outs,
    episode_bounds,
    extend_to_command_onset,
    hysteresis_keep,
    load_sidecar,
    moving_average,
    refined_keep,
    save_sidecar,
    select,
    sidecar_path,
    turn_change,
    whole_windows,
    window_slopes,
)


def test_slope_of_a_linear_ramp_is_exact_everywhere_including_edges():
    t = np.arange(40) * 0.1
    ramp = 3.0 + 2.5 * t
    start, end = episode_bounds(np.zeros(40, dtype=int))
    np.testing.assert_allclose(window_slopes(ramp, t, 11, start, end), 2.5)


def test_prefix_sum_slopes_equal_a_per_window_fit_on_long_noisy_data_far_from_time_zero():
    rng = np.random.default_rng(5)
    episode = np.repeat(np.arange(4), 2500)
    t = 5000.0 + np.arange(10_000) * 0.1 + rng.uniform(0, 0.01, 10_000) + episode * 900.0
    values = np.cumsum(rng.normal(0, 1, 10_000)) + 200.0
    start, end = episode_bounds(episode)
    window = 41
    lo = np.clip(np.arange(10_000) - 20, start, end - window)
    members = lo[:, None] + np.arange(window)
    x = t[members] - t[members].mean(axis=1, keepdims=True)
    y = values[members] - values[members].mean(axis=1, keepdims=True)
    direct = (x * y).sum(axis=1) / (x * x).sum(axis=1)
    np.testing.assert_allclose(window_slopes(values, t, window, start, end), direct, rtol=0, atol=1e-8)


def test_hysteresis_drops_the_slow_shoulders_of_a_steep_stretch_but_never_a_merely_slow_one():
    slope = np.array([0.0, 0.5, 0.8, 2.0, 0.8, 0.5, 0.0, 0.6, 0.8, 0.6, 0.0])
    episode = np.zeros(11, dtype=int)
    keep = hysteresis_keep(slope, tolerance=1.0, release=0.4, episode=episode)
    assert keep.tolist() == [True, False, False, False, False, False, True, True, True, True, True]
    # A release at or above the tolerance is the paper's plain threshold.
    np.testing.assert_array_equal(hysteresis_keep(slope, 1.0, 5.0, episode), slope <= 1.0)
    # A stretch never continues into the next episode.
    split = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    assert hysteresis_keep(slope, 1.0, 0.4, split)[4:6].tolist() == [True, True]


def test_refined_cuts_each_stretch_to_where_its_slope_stays_above_a_fraction_of_its_peak():
    # One repositioning: a long shallow shoulder (the slope window's blur) around a steep middle.
    slope = np.array([0.0, 0.5, 0.6, 1.5, 4.0, 10.0, 6.0, 1.5, 0.6, 0.5, 0.0])
    smoothed = np.cumsum(slope)
    episode = np.zeros(11, dtype=int)
    wide = hysteresis_keep(slope, tolerance=2.0, release=0.4, episode=episode)
    assert (~wide).sum() == 9
    keep = refined_keep(slope, smoothed, 2.0, 0.4, episode, rise_fraction=0.0, peak_fraction=0.2, lead_steps=0)
    # Above 0.2 x 10 = 2.0: the steep middle only.
    assert keep.tolist() == [True, True, True, True, False, False, False, True, True, True, True]
    # With nothing to cut it is the one-pass rule.
    np.testing.assert_array_equal(
        refined_keep(slope, smoothed, 2.0, 0.4, episode, rise_fraction=0.0, peak_fraction=0.0, lead_steps=0), wide
    )


def test_refined_drops_a_slow_climb_as_far_as_the_steep_ones_which_hysteresis_keeps():
    # Two steep repositionings climbing 10 each, then one that climbs 10 as slowly as the slope
    # noise: its slope never reaches the tolerance, its climb is as large as theirs.
    steep = [0.0, 5.0, 5.0, 0.0]
    slow = [0.0] + [1.0] * 10 + [0.0]
    wobble = [0.0, 1.0, 0.0]  # climbs 1: noise, kept
    slope = np.array(steep + steep + slow + wobble, dtype=float)
    dt_s = 1.0
    smoothed = np.cumsum(slope) * dt_s
    episode = np.zeros(slope.size, dtype=int)
    one_pass = hysteresis_keep(slope, tolerance=2.0, release=0.5, episode=episode)
    assert one_pass[8:20].all()
    keep = refined_keep(slope, smoothed, 2.0, 0.5, episode, rise_fraction=0.25, peak_fraction=0.0, lead_steps=0)
    assert not keep[9:19].any() and keep[20:].all()
    assert not keep[1:3].any() and not keep[5:7].any()


def test_refined_starts_each_drop_earlier_by_the_lead_but_never_before_its_episode():
    slope = np.array([0.0, 0.0, 0.0, 5.0, 5.0, 0.0, 5.0, 5.0, 0.0])
    smoothed = np.cumsum(slope)
    episode = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1])
    keep = refined_keep(slope, smoothed, 2.0, 0.5, episode, rise_fraction=0.0, peak_fraction=0.2, lead_steps=2)
    assert keep.tolist() == [True, False, False, False, False, True, False, False, True]


def test_refined_parameters_are_checked():
    for bad in (
        {"rise_fraction": -0.1},
        {"peak_fraction": 1.0},
        {"lead_s": -1.0},
        {"slope_window_s": 0.0},
        {"onset_s": -0.5},
        {"onset_s": float("nan")},
        {"onset_reference": "kept"},
        {"onset_steps": 0},
        {"onset_steps": 1.5},
        {"onset_steps": True},
        {"onset_to_end": "yes"},
        {"onset_to_end": 1},
    ):
        with pytest.raises(LearningError, match=next(iter(bad))) as caught:
            select(wall_following(episodes=1), **bad)
        assert "\n" not in str(caught.value)
    with pytest.raises(LearningError, match=r"onset_s must be a number of seconds, 0 or more .*0 turns it off"):
        select(wall_following(episodes=1), onset_s=-0.5)
    with pytest.raises(LearningError, match=r"onset_reference must be one of clear, steady .*got 'kept'"):
        select(wall_following(episodes=1), onset_reference="kept")
    with pytest.raises(LearningError, match=r"onset_steps must be a whole number of steps, 1 or more .*got 0"):
        select(wall_following(episodes=1), onset_steps=0)
    with pytest.raises(LearningError, match=r"onset_to_end must be true or false .*got 'yes'"):
        select(wall_following(episodes=1), onset_to_end="yes")


def drive_outs_whose_echo_moves_late(
    episodes: int = 2,
    steps: int = 600,
    seed: int = 3,
    starts: tuple[int, ...] = (100, 300, 480),
    swings: tuple[float, ...] = (80.0,),
    back_steps: int = 40,
    swing_steps: int = 1,
    flicks: float = 0.0,
    end_swings: tuple[str, ...] = (),
) -> DemoArrays:
    """Left wall following at 10 Hz whose person swings the stick to start each drive-out 1.2 s
    before the side sonars' reading starts to grow (the robot turns first, then moves off). Each
    sonar holds its reading for a second between refreshes, as the ring does. Drive-out k of an
    episode begins at step ``starts[k]`` with a swing of ``swings[k % len(swings)]``, spread
    evenly over ``swing_steps`` steps; the correction brings the reading back in ``back_steps``.
    ``flicks``: the share of steps at which the hand flicks the stick by 45 for one step.
    ``end_swings[e]``: how episode e ends, "held" (a drive-out begun 0.8 s before its end, the
    stick swung by 80 and held, labelled; the echo never moves), "back" (the stick swung by 80 and
    brought back within its last second, not labelled) or "" (steady)."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    turn = rng.normal(0.0, 2.0, n)  # the hand's small wobble on the turn command
    near = 20.0 + rng.normal(0.0, 0.5, n)
    label = np.zeros(n, dtype=bool)
    for episode in range(episodes):
        for k, start in enumerate(starts):
            at = episode * steps + start
            ramp = np.minimum(1.0, np.arange(1, 11) / swing_steps)
            turn[at : at + 10] -= swings[k % len(swings)] * ramp  # turning away from the wall
            label[at : at + 52] = True
            near[at + 12 : at + 52] += np.linspace(0.0, 15.0, 40)
            near[at + 52 : at + 52 + back_steps] += np.linspace(15.0, 0.0, back_steps)
    sonar = np.full((n, 16), 255.0)
    step = np.arange(n)
    for order, index in enumerate((3, 4, 5)):
        fresh = np.round(near + rng.normal(0.0, 0.3, n))
        sonar[:, index] = fresh[np.maximum(step - (step + 3 * order) % 10, 0)]  # held between refreshes
    if flicks > 0.0:
        flicked = rng.random(n) < flicks
        turn[flicked] += np.where(rng.random(int(flicked.sum())) < 0.5, -45.0, 45.0)
    for episode, how in enumerate(end_swings):
        end = (episode + 1) * steps
        if how == "held":
            turn[end - 8 : end] -= 80.0
            label[end - 8 : end] = True
        elif how == "back":
            turn[end - 9 : end - 5] -= 80.0
    episode_ids = np.repeat(np.arange(episodes), steps)
    return DemoArrays(
        sonar_in=sonar,
        cmd=np.stack((100.0 + turn / 2.0, 100.0 - turn / 2.0), axis=1),
        episode=episode_ids,
        t=np.tile(np.arange(steps) * 0.1, episodes) + 1000.0 * episode_ids,
        label=label,
        source="synthetic-late-echo",
    )


def test_a_drive_out_whose_command_starts_before_the_echo_moves_has_its_first_steps_dropped():
    demo = drive_outs_whose_echo_moves_late()
    starts = np.flatnonzero(demo.label & ~np.concatenate(([False], demo.label[:-1])))
    first_second = np.concatenate([np.arange(s, s + 10) for s in starts])
    just_before = np.concatenate([np.arange(s - 5, s) for s in starts])
    sensors_only = select(demo, view="raw", onset_s=0.0)
    assert sensors_only.keep[first_second].mean() > 0.5  # the echo has not moved yet
    result = select(demo, view="raw")
    assert result.params["onset_s"] == 1.5
    assert not result.keep[first_second].any()  # the stick swung: dropped from its first step
    assert result.keep[just_before].all()  # and not a step before it
    assert not np.any(~result.keep & sensors_only.keep & ~demo.label)  # no new false drop
    assert result.scores["recall"] > sensors_only.scores["recall"]
    np.testing.assert_array_equal(select(demo, view="raw").keep, result.keep)  # deterministic


def test_frequent_drive_outs_do_not_set_the_onset_limit_that_should_find_them():
    # A drive-out every 11 s, half the time repositioning: its onsets are more than 1 % of the
    # steady steps (the sensors have not seen them yet), so with every steady step as the
    # reference the 99 % quantile is the size of the onsets themselves and the smaller swings
    # are not reached for.
    demo = drive_outs_whose_echo_moves_late(starts=(40, 150, 260, 370, 480), swings=(45.0, 60.0, 75.0, 90.0))
    starts = np.flatnonzero(demo.label & ~np.concatenate(([False], demo.label[:-1])))
    first_second = np.concatenate([np.arange(s, s + 10) for s in starts])
    just_before = np.concatenate([np.arange(s - 5, s) for s in starts])
    every_steady = select(demo, view="raw", onset_reference="steady")
    assert every_steady.keep[first_second].sum() >= 10  # at least one drive-out's first second kept
    result = select(demo, view="raw")
    assert result.params["onset_reference"] == "clear"
    assert not result.keep[first_second].any()
    assert result.keep[just_before].all()
    assert not np.any(~result.keep & every_steady.keep & ~demo.label)  # no new false drop
    assert result.scores["recall"] > every_steady.scores["recall"]
    np.testing.assert_array_equal(select(demo, view="raw").keep, result.keep)  # deterministic
    # the default's occasional drive-outs filter as before with the one-step change the
    # reference was chosen with; with the default two-step change the clear reference drops no
    # step the steady one keeps that is not a drive-out's
    sparse = drive_outs_whose_echo_moves_late()
    one_step = {"onset_steps": 1, "onset_to_end": False}
    np.testing.assert_array_equal(
        select(sparse, view="raw", **one_step).keep,
        select(sparse, view="raw", onset_reference="steady", **one_step).keep,
    )
    clear, steady = select(sparse, view="raw"), select(sparse, view="raw", onset_reference="steady")
    assert not np.any(~clear.keep & steady.keep & ~sparse.label)


def first_seconds_and_steps_before(demo: DemoArrays) -> tuple[np.ndarray, np.ndarray]:
    """The first second of each labelled drive-out (not at an episode's end) and the 0.5 s before."""
    starts = np.flatnonzero(demo.label & ~np.concatenate(([False], demo.label[:-1])))
    starts = starts[np.asarray(demo.episode)[np.minimum(starts + 10, demo.label.size - 1)] == demo.episode[starts]]
    return (
        np.concatenate([np.arange(s, s + 10) for s in starts]),
        np.concatenate([np.arange(s - 5, s) for s in starts]),
    )


def test_a_swing_spread_over_three_steps_under_the_one_step_limit_is_found_with_onset_steps_3():
    # The hand flicks the stick by 45 for one step on 3 % of the steps, so the one-step limit is
    # about that size; each drive-out's swing of 80 comes in three steps of 27, each under it.
    demo = drive_outs_whose_echo_moves_late(swing_steps=3, flicks=0.03)
    first_second, just_before = first_seconds_and_steps_before(demo)
    one_step = select(demo, view="raw", onset_steps=1, onset_to_end=False)
    assert one_step.keep[first_second].sum() >= 20  # the swing is not seen: most drive-outs' starts kept
    result = select(demo, view="raw", onset_steps=3, onset_to_end=False)
    assert not result.keep[first_second].any()  # seen over three steps: dropped from its first step
    assert result.keep[just_before].all()  # and not a step before it
    assert not np.any(~result.keep & one_step.keep & ~demo.label)  # no new false drop
    assert result.scores["recall"] > one_step.scores["recall"]
    np.testing.assert_array_equal(select(demo, view="raw", onset_steps=3, onset_to_end=False).keep, result.keep)
    # a swing made in one step is found over three steps as over one
    sudden = drive_outs_whose_echo_moves_late()
    first_second, just_before = first_seconds_and_steps_before(sudden)
    spread = select(sudden, view="raw", onset_steps=3)
    assert not spread.keep[first_second].any() and spread.keep[just_before].all()


def test_a_drive_out_cut_off_by_an_episodes_end_is_dropped_to_the_end_and_a_steady_end_is_not():
    # Episode 0 ends 0.8 s into a drive-out (the stick swung and held, the echo not moved yet);
    # episode 1 ends with the stick swung and brought back (a wobble); episode 2 ends steady.
    demo = drive_outs_whose_echo_moves_late(episodes=3, end_swings=("held", "back", ""))
    without = select(demo, view="raw", onset_to_end=False)
    assert without.keep[592:600].all()  # no sensor drop after it to reach back from
    result = select(demo, view="raw")
    assert result.params["onset_to_end"] is True
    assert not result.keep[592:600].any()  # dropped from the swing to the end
    assert result.keep[585:592].all()  # and not a step before the swing
    assert result.keep[1185:1200].all() and result.keep[1785:1800].all()  # the wobble and the steady end
    assert not np.any(~result.keep & without.keep & ~demo.label)  # no new false drop anywhere
    assert result.scores["recall"] > without.scores["recall"]


def test_the_drop_to_an_episodes_end_needs_a_held_swing_within_the_reach_and_no_drop_after_it():
    episode = np.array([0] * 10 + [1] * 10 + [2] * 10 + [3] * 10)
    turn = np.zeros(40)
    turn[6:10] = 50.0  # held to episode 0's end
    turn[12:14] = 50.0  # episode 1: swung and brought back
    turn[22:30] = 50.0  # episode 2: held, but swung 8 steps before the end
    turn[36:40] = 50.0  # episode 3: held, with a drop after the swing
    dropped = np.zeros(40, dtype=bool)
    dropped[38] = True
    changes = turn_change(np.stack((turn, np.zeros(40)), axis=1), episode)
    out = drop_cut_off_drive_outs(dropped, turn, changes, 10.0, 5, episode)
    assert np.flatnonzero(out).tolist() == [6, 7, 8, 9, 38]
    assert np.flatnonzero(drop_cut_off_drive_outs(dropped, turn, changes, 10.0, 8, episode)).tolist() == [
        6,
        7,
        8,
        9,
        22,
        23,
        24,
        25,
        26,
        27,
        28,
        29,
        38,
    ]
    # over two steps the swing's onset is where the stick began to move, not the window's start
    ramp = np.zeros(10)
    ramp[6:] = (20.0, 40.0, 40.0, 40.0)
    two = turn_change(np.stack((ramp, np.zeros(10)), axis=1), np.zeros(10, dtype=int), steps=2)
    assert two.tolist() == [0, 0, 0, 0, 0, 0, 20, 40, 20, 0]
    held = drop_cut_off_drive_outs(np.zeros(10, dtype=bool), ramp, two, 30.0, 5, np.zeros(10, dtype=int), 2)
    assert np.flatnonzero(held).tolist() == [6, 7, 8, 9]


def test_the_reach_to_the_command_onset_stays_in_its_episode_its_window_and_before_other_drops():
    episode = np.array([0] * 13 + [1] * 3)
    dropped = np.zeros(16, dtype=bool)
    dropped[[5, 6, 11, 12, 14]] = True
    changes = np.zeros(16)
    changes[[2, 8, 12]] = 50.0  # onsets 3 steps before the first two stretches, one in episode 0's end
    wide = extend_to_command_onset(dropped, changes, 10.0, 3, episode)
    assert np.flatnonzero(wide).tolist() == [2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 14]
    # 3 steps back is beyond a 2-step reach; an onset above the limit only counts
    assert np.array_equal(extend_to_command_onset(dropped, changes, 10.0, 2, episode), dropped)
    assert np.array_equal(extend_to_command_onset(dropped, changes, 60.0, 3, episode), dropped)
    # a change inside an earlier drop is not an onset for the next stretch
    changes[[2, 8]] = 0.0
    changes[6] = 50.0
    assert np.array_equal(extend_to_command_onset(dropped, changes, 10.0, 6, episode), dropped)
    # the turn command is right minus left; its change is 0 at each episode's first step
    cmd = np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 10.0], [0.0, 40.0]])
    assert turn_change(cmd, np.array([0, 0, 0, 1])).tolist() == [0.0, 20.0, 0.0, 0.0]


def test_method_paper_is_the_plain_threshold_and_an_unknown_method_is_refused():
    demo = wall_following(episodes=1)
    paper = select(demo, method="paper")
    np.testing.assert_array_equal(paper.keep, paper.slope <= paper.tolerance)
    one_pass = select(demo, method="hysteresis")
    assert not np.any(one_pass.keep & ~paper.keep)
    assert select(demo).params["method"] == "refined"
    with pytest.raises(LearningError, match="method"):
        select(demo, method="edges")


def test_edge_windows_are_cut_to_the_episode_down_to_the_least_length_then_shift():
    t = np.arange(60) * 0.1
    start, end = episode_bounds(np.zeros(60, dtype=int))
    # exact on a ramp whatever the window's length at the edges
    np.testing.assert_allclose(window_slopes(3.0 + 2.5 * t, t, 41, start, end, least=31), 2.5)
    # a rise begun in the episode's last second: a whole window shifted inward hardly sees it
    late = np.where(t > 4.9, 20.0 * (t - 4.9), 0.0)
    whole = window_slopes(late, t, 41, start, end)
    cut = window_slopes(late, t, 41, start, end, least=31)
    np.testing.assert_array_equal(whole, window_slopes(late, t, 41, start, end, least=41))
    assert np.all(whole[-21:] == whole[-21]) and np.all(cut[-11:] == cut[-1]) and cut[-1] > 1.5 * whole[-1]
    np.testing.assert_allclose(cut[20:40], whole[20:40])  # full windows inside are unchanged
    # the first steps likewise: the window keeps at least 31 steps, so steps 0-10 share one slope
    early = window_slopes(late[::-1], t, 41, start, end, least=31)
    assert np.all(early[:11] == early[0]) and early[11] != early[0]


def test_the_edge_window_fraction_is_used_and_checked():
    demo = wall_following(episodes=1)
    cut, whole = select(demo, view="raw"), select(demo, view="raw", edge_window_fraction=1.0)
    assert cut.params["edge_window_fraction"] == 0.75
    assert not np.array_equal(cut.slope, whole.slope)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(LearningError, match=r"edge_window_fraction must be in \(0, 1\]"):
            select(demo, edge_window_fraction=bad)


def test_slope_uses_time_not_step_count():
    t = np.cumsum(np.r_[0.0, np.full(29, 0.2)])
    start, end = episode_bounds(np.zeros(30, dtype=int))
    np.testing.assert_allclose(window_slopes(4.0 * t, t, 7, start, end), 4.0)


def test_windows_never_cross_an_episode_boundary():
    # Episode 0 rises, episode 1 falls; any window straddling the change would mix the signs.
    t = np.r_[np.arange(20) * 0.1, 100 + np.arange(20) * 0.1]
    episode = np.r_[np.zeros(20, int), np.ones(20, int)]
    series = np.r_[np.arange(20) * 1.0, 50 - np.arange(20) * 1.0]
    start, end = episode_bounds(episode)
    slopes = window_slopes(series, t, 11, start, end)
    np.testing.assert_allclose(slopes[:20], 10.0)
    np.testing.assert_allclose(slopes[20:], -10.0)
    smoothed = moving_average(series, 5, start, end)
    assert smoothed[19] == pytest.approx(np.mean(series[17:20]))
    assert smoothed[20] == pytest.approx(np.mean(series[20:23]))


def test_tolerance_comes_from_the_noise_not_the_tails():
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.5, 6000)
    tails = np.r_[rng.uniform(3, 8, 2000), rng.uniform(-8, -3, 2000)]
    tolerance, sigma = calibrate_tolerance(noise, "core", k=3.0)
    assert sigma == pytest.approx(0.5, rel=0.1)
    # With 40 % of the steps in the tails the estimate inflates (documented), but the
    # tolerance stays below the slopes of real repositioning.
    tolerance, sigma = calibrate_tolerance(np.r_[noise, tails], "core", k=3.0)
    assert 0.5 < sigma < 1.0
    assert tolerance < 3.0


@pytest.mark.parametrize("make, view", [(wall_following, "raw"), (midline_traversal, "pairs")])
@pytest.mark.parametrize("smoothing", ["moving_average", "kalman"])
def test_dropped_steps_match_the_repositioning_labels(make, view, smoothing):
    demo = make()
    overrides = {"slope_source": "kalman"} if smoothing == "kalman" else {}
    result = select(demo, view=view, smoothing=smoothing, **SYNTHETIC_FILTER, **overrides)
    # The Kalman smoother rounds the turn-arounds more, costing some precision (docs).
    wanted_precision = 0.9 if smoothing == "moving_average" else 0.85
    assert result.scores["precision"] >= wanted_precision
    assert result.scores["recall"] >= 0.9


def test_zero_tolerance_drops_about_half_of_the_steady_steps():
    demo = wall_following()
    calibrated = select(demo, **SYNTHETIC_FILTER)
    # Steady: labelled as holding the task and not moving either way beyond the noise.
    steady = ~demo.label & (np.abs(calibrated.slope) <= calibrated.tolerance)
    strict = select(demo, **SYNTHETIC_FILTER, tolerance=0.0)
    assert 0.3 < np.mean(~strict.keep[steady]) < 0.7
    assert np.mean(~calibrated.keep[steady]) < 0.1


def test_result_keeps_every_intermediate_and_per_episode_fractions():
    demo = wall_following()
    result = select(demo)
    assert result.view == "nearest" and len(result.sensor_names) == 16
    for series in (result.distance, result.smoothed, result.slope, result.keep):
        assert series.shape == (demo.steps,)
    assert set(result.episode_kept_fraction) == {0, 1, 2}
    # The default method's 4 s slope window and 0.5 s smoothing, in steps at this 10 Hz demonstration.
    assert result.params["slope_window"] == 41 and result.params["smooth_window"] == 5
    # The one-pass rules keep the 3 s their settings were chosen at.
    assert select(demo, method="paper").params["slope_window"] == 31
    assert result.tolerance > 0
    assert all(0.5 < f < 1.0 for f in result.episode_kept_fraction.values())


def test_sidecar_round_trip_is_atomic_and_leaves_the_demo_alone(tmp_path):
    demo_file = tmp_path / "session.mcap"
    demo_file.write_bytes(b"raw demonstration bytes")
    result = select(wall_following(episodes=2))
    written = save_sidecar(result, demo_file)
    assert written == sidecar_path(demo_file) == tmp_path / "session.mcap.selection.json"
    assert demo_file.read_bytes() == b"raw demonstration bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session.mcap", "session.mcap.selection.json"]
    loaded = load_sidecar(demo_file)
    np.testing.assert_array_equal(loaded.keep, result.keep)
    np.testing.assert_allclose(loaded.slope, result.slope)
    np.testing.assert_allclose(loaded.characteristic_vector, result.characteristic_vector)
    assert loaded.key_names == result.key_names and loaded.params == result.params
    assert loaded.episode_kept_fraction == result.episode_kept_fraction
    assert json.loads(written.read_text())["format"] == "superscout-selection"


def test_bad_sidecars_are_clear_errors(tmp_path):
    with pytest.raises(LearningError, match="no selection sidecar"):
        load_sidecar(tmp_path / "missing.mcap")
    bad = tmp_path / "x.mcap.selection.json"
    bad.write_text("{not json")
    with pytest.raises(LearningError, match="unreadable"):
        load_sidecar(bad)
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(LearningError, match="not a selection sidecar"):
        load_sidecar(bad)
    good = tmp_path / "good.mcap"
    data = json.loads(save_sidecar(select(wall_following(episodes=1)), good).read_text())
    data["episode_kept_fraction"] = [0.9]  # a list where the per-episode table belongs
    bad.write_text(json.dumps(data))
    with pytest.raises(LearningError, match="sidecar is incomplete or malformed"):
        load_sidecar(bad)


def test_nan_readings_are_a_clear_error():
    demo = wall_following(episodes=1)
    sonar = demo.sonar_in.copy()
    sonar[37, 4] = np.nan
    with pytest.raises(LearningError, match="NaN.*step 37"):
        select(replace(demo, sonar_in=sonar))


def test_episode_shorter_than_the_slope_window_is_a_clear_error():
    demo = wall_following(episodes=1)
    short = DemoArrays.concatenate(
        [
            demo,
            DemoArrays(
                sonar_in=demo.sonar_in[:5],
                cmd=demo.cmd[:5],
                episode=np.zeros(5, int),
                t=demo.t[:5],
                label=demo.label[:5],
            ),
        ]
    )
    with pytest.raises(LearningError, match="episode 1 has 5 steps.*lower slope_window"):
        select(short)


def test_a_selection_that_keeps_nothing_is_a_clear_error():
    t = np.arange(100) * 0.1
    sonar = np.full((100, 16), 255.0)
    sonar[:, 4] = 10.0 + np.abs(t - 5.0) * 0 + t * 3.0  # always moving away from the wall
    sonar[:, 4] += np.where(np.arange(100) % 2, 0.4, 0.0)  # not exactly constant anywhere
    demo = DemoArrays(sonar_in=sonar, cmd=np.zeros((100, 2)), episode=np.zeros(100, int), t=t)
    with pytest.raises(LearningError, match="keeps no step.*raise the tolerance"):
        select(demo, view="raw", tolerance=0.5, key_mode="count", key_count=1)


def test_bad_parameters_are_rejected_with_the_name():
    with pytest.raises(LearningError, match="smoothing"):
        select(wall_following(episodes=1), smoothing="median")
    with pytest.raises(LearningError, match="slope_window"):
        select(wall_following(episodes=1), slope_window=1)


def test_whole_windows_are_the_steps_whose_centred_window_lies_in_one_stretch_of_one_episode():
    mask = np.array([1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1], dtype=bool)
    episode = np.array([0] * 10 + [1] * 4)
    # window 4 centres as window_slopes does: one step before, two after
    assert whole_windows(mask, episode, 4).astype(int).tolist() == [0, 1, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0]
    assert not whole_windows(mask, episode, 6).any()  # no stretch is 6 steps long in one episode
    assert not whole_windows(np.zeros(5, dtype=bool), np.zeros(5, dtype=int), 2).any()
    rng = np.random.default_rng(3)
    for _ in range(200):  # against a step-by-step check of each window
        n, window = int(rng.integers(1, 60)), int(rng.integers(1, 9))
        mask, episode = rng.random(n) < 0.7, np.sort(rng.integers(0, 3, n))
        firsts = [i - (window - 1) // 2 for i in range(n)]
        want = [
            first >= 0
            and first + window <= n
            and mask[first : first + window].all()
            and len(set(episode[first : first + window])) == 1
            for first in firsts
        ]
        assert whole_windows(mask, episode, window).tolist() == want
