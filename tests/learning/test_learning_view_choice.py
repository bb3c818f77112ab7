"""``--view auto``: the view chosen from the recording, with its reason, runner-up and margin."""

from __future__ import annotations

import numpy as np
import pytest
from test_learning_synthetic import midline_traversal, wall_following

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.selection import drop_separation, load_sidecar, save_sidecar, select
from scoutd.learning.view_choice import (
    AUTO_VIEWS,
    FILTER_FORM,
    _more_data,
    arc_counterpart,
    choose_view,
    filter_form,
)


def test_auto_picks_raw_for_wall_following_and_pairs_for_the_midline_and_filters_them_over_arcs():
    wall, midline = choose_view(wall_following()), choose_view(midline_traversal())
    assert (wall.scored_view, wall.view, wall.key_sensor) == ("raw", "nearest", "nearest_4")
    assert (midline.scored_view, midline.view) == ("pairs", "opposite")
    single_beam_key = midline.scores[0].key_sensor  # e.g. sonar_2-sonar_10, an opposite pair
    assert midline.key_sensor == arc_counterpart(single_beam_key, "opposite") is not None
    assert f"{single_beam_key} (measured as {midline.key_sensor})" in midline.reason


def test_the_key_sensor_chosen_on_single_beams_is_the_one_filtered_in_the_arc_form():
    demo = midline_traversal()
    result = select(demo)
    chosen = result.extra["view_choice"]["key_sensor"]
    assert result.view == "opposite" and result.key_names == [chosen]
    # An explicit key rule is the user's: the choice gives the view only.
    counted = select(demo, key_count=2)
    assert counted.view == "opposite" and len(counted.key_names) == 2


def test_a_single_beam_key_without_an_arc_form_keeps_its_own_view():
    assert arc_counterpart("sonar_4", "nearest") == "nearest_4"
    assert arc_counterpart("sonar_4-sonar_12", "opposite") == "nearest_4-nearest_12"
    assert arc_counterpart("sonar_4-sonar_6", "opposite") is None  # overlapping arcs share echoes


def test_the_choice_names_its_reason_runner_up_and_margin_and_scores_every_candidate():
    choice = choose_view(midline_traversal())
    assert choice.runner_up in AUTO_VIEWS and choice.runner_up != choice.view
    assert choice.margin > 0 and sorted(s.view for s in choice.scores) == sorted(AUTO_VIEWS)
    assert "runner-up" in choice.reason and choice.view in choice.reason


def test_auto_is_the_default_and_its_choice_is_kept_in_the_sidecar(tmp_path):
    demo = midline_traversal()
    result = select(demo)
    assert result.params["view"] == "auto" and result.view == "opposite"
    chosen = (result.extra["view_choice"]["key_sensor"],)
    np.testing.assert_array_equal(
        result.keep, select(demo, view="opposite", key_mode="named", key_sensor_names=chosen).keep
    )
    back = load_sidecar(save_sidecar(result, tmp_path / "demo.mcap"))
    assert back.extra["view_choice"]["view"] == "opposite"
    assert back.extra["view_choice"]["runner_up"] == result.extra["view_choice"]["runner_up"]


def close_call():
    """A synthetic midline traversal on which pairs leads rates by 45 % only (unsettled)."""
    return midline_traversal(seed=4)


def test_a_close_call_is_warned_about_with_what_would_settle_it():
    choice = choose_view(close_call())
    assert choice.scored_view == "pairs" and choice.runner_up == "rates" and choice.margin < 0.5
    assert "unsettled" in choice.warning and "--view opposite" in choice.warning
    # Its margin was wider on the first half of each episode, so more data is not the cure.
    assert choice.half_data_margin > choice.margin and "did not grow" in choice.warning


def test_a_margin_that_grows_with_data_is_extrapolated_to_the_demonstration_that_would_settle_it():
    demo = wall_following()
    recorded_s = sum(float(demo.t[p.stop - 1] - demo.t[p.start]) for _, p in demo.episode_slices())
    # Margin 0.1 on half the data, 0.2 on all: log(1.5/1.2) / log(1.2/1.1) = 2.56 more doublings.
    text = _more_data(demo, 0.2, 0.1, 0.5)
    expected = recorded_s * (2.0 ** (np.log(1.5 / 1.2) / np.log(1.2 / 1.1)) - 1.0)
    assert f"about {expected:.0f} s more demonstration" in text


def test_an_unsettled_choice_is_settled_by_filtering_in_both_leading_candidates():
    # pairs leads rates by 45 % only, so both are filtered and the one whose drops stand further
    # out of its kept steps is used (here the opposite pair's nearest echoes).
    demo = close_call()
    choice = choose_view(demo)
    assert choice.margin < 0.5 and [s.view for s in choice.scores[:2]] == ["pairs", "rates"]
    result = select(demo)
    settled_choice = result.extra["view_choice"]
    first, second = (filter_form(s) for s in choice.scores[:2])
    candidates = [select(demo, view=v, key_mode="named", key_sensor_names=(k,)) for v, k in (first, second)]
    # Judged on the sensor readings alone: without the reach back to the turn command's onset,
    # which adds steps whose distance has not moved yet (here it changes both separations).
    judged = [select(demo, view=v, key_mode="named", key_sensor_names=(k,), onset_s=0.0) for v, k in (first, second)]
    separations = [drop_separation(c) for c in judged]
    assert separations != [drop_separation(c) for c in candidates]
    assert settled_choice["separations"] == separations and separations[0] > separations[1]
    assert "settled by filtering in both" in settled_choice["reason"]
    np.testing.assert_array_equal(result.keep, candidates[0].keep)
    assert result.scores["recall"] > candidates[1].scores["recall"]


def test_settling_can_overturn_the_scores_and_says_so(monkeypatch):
    import scoutd.learning.selection as selection

    # The runner-up's drops stand further out: its view is used, named in reason and warning.
    demo = close_call()
    monkeypatch.setattr(selection, "drop_separation", lambda r: 1.0 if r.view == "rates" else 0.5)
    result = select(demo)
    choice = result.extra["view_choice"]
    assert (result.view, choice["view"], choice["scored_view"]) == ("rates", "rates", "rates")
    assert choice["runner_up"] == "pairs"
    assert choice["separations"] == [0.5, 1.0] and "so view rates" in choice["reason"]
    assert "--view rates" in choice["warning"]


def test_a_settled_choice_is_not_filtered_twice():
    # Margin >= 50 %: the choice stands as scored, no separations are measured.
    result = select(midline_traversal())
    assert result.extra["view_choice"]["margin"] >= 0.5 and result.extra["view_choice"]["separations"] == []


def test_drop_separation_is_zero_for_drops_no_further_out_and_minus_inf_for_none():
    from scoutd.learning.selection import SelectionResult

    def result(smoothed, keep):
        n = len(keep)
        return SelectionResult(
            {}, "raw", [], np.zeros(1), np.zeros(1, bool), [0], ["sonar_4"], 0.0, np.zeros(1),
            np.asarray(smoothed, float), np.asarray(smoothed, float), np.zeros(n), np.asarray(keep),
            0.0, 0.0, [0], {0: 1.0}, "",
        )  # fmt: skip

    level = np.r_[np.zeros(80), np.full(20, 10.0)]
    assert drop_separation(result(level, np.r_[np.ones(80, bool), np.zeros(20, bool)])) == pytest.approx(1.0)
    mixed = np.ones(100, bool)
    mixed[::5] = False  # drops spread evenly over the same levels
    assert drop_separation(result(level, mixed)) == pytest.approx(0.0)
    assert drop_separation(result(level, np.ones(100, bool))) == -np.inf


def test_the_view_is_judged_with_the_two_pass_rule_whatever_the_method():
    # The paper rule drops only the steepest middle of each repositioning: too little to judge a
    # view by, so the choice is settled as the default settles it, then filtered with the paper rule.
    demo = close_call()
    default, paper = select(demo), select(demo, method="paper")
    assert paper.extra["view_choice"]["separations"] == default.extra["view_choice"]["separations"]
    assert paper.view == default.view and paper.params["method"] == "paper"
    np.testing.assert_array_equal(paper.keep, paper.slope <= paper.tolerance)


def test_masks_and_the_settled_choice_are_deterministic():
    demo = close_call()
    first, second = select(demo), select(demo)
    np.testing.assert_array_equal(first.keep, second.keep)
    assert first.extra["view_choice"] == second.extra["view_choice"]


def test_a_pair_of_sonars_that_are_not_opposite_is_never_a_candidates_key():
    # On the synthetic wall following the adjacent pair sonar_4-sonar_6 (overlapping beams, no arc
    # form) came within 16 % of raw; in the demonstrator sweep such keys (sonar_4-sonar_14,
    # sonar_4-sonar_6, sonar_10-sonar_12) won and filtered at precision 0.40-0.58.
    for demo in (wall_following(), midline_traversal(), close_call()):
        for scored in choose_view(demo).scores:
            form = FILTER_FORM.get(scored.view)
            assert form is None or arc_counterpart(scored.key_sensor, form) is not None, scored
            assert form is None or arc_counterpart(scored.key_runner_up, form) is not None, scored
    assert [s.view for s in choose_view(wall_following()).scores] == ["raw", "rates"]  # no opposite pair echoes


def far_side_now_and_then(far_in: float) -> DemoArrays:
    """Synthetic left wall following whose right-hand sonar 12 sees a far wall (``far_in``) on
    about 10 % of the steps, in stretches of 2 s, and nothing on the rest."""
    demo = wall_following()
    blocks = np.random.default_rng(0).random(demo.steps // 20 + 1) < 0.1
    demo.sonar_in[np.repeat(blocks, 20)[: demo.steps], 12] = far_in
    return demo


@pytest.mark.parametrize("far_in", [200.0, 250.0])
def test_a_key_made_of_no_echo_readings_on_most_steps_is_never_chosen(far_in):
    # At 200 in the pair sonar_4-sonar_12 (sonar 4 minus the sentinel on 90 % of the steps) won,
    # at 250 in sonar 12 itself (it sits at its "reading", no echo, 90 % of the time: score 0);
    # each filtered at precision 0.13-0.50, against 0.87 / 0.99 for sonar 4's nearest echo.
    demo = far_side_now_and_then(far_in)
    result = select(demo)
    assert (result.view, result.key_names) == ("nearest", ["nearest_4"])
    assert result.scores["precision"] > 0.8 and result.scores["recall"] > 0.9
    for scored in result.extra["view_choice"]["scores"]:
        assert "12" not in scored["key_sensor"], scored
