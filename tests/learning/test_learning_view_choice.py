"""``--view auto``: the view chosen from the recording, with its reason, runner-up and margin."""

from __future__ import annotations

import numpy as np
import pytest
from test_learning_synthetic import midline_traversal, wall_following

from scoutd.learning.selection import drop_separation, load_sidecar, save_sidecar, select
from scoutd.learning.view_choice import AUTO_VIEWS, _more_data, arc_counterpart, choose_view, filter_form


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


def test_a_close_call_is_warned_about_with_what_would_settle_it():
    # On the synthetic wall following raw wins, but pairs (sonar 4 against a far sonar) is close.
    choice = choose_view(wall_following())
    assert choice.scored_view == "raw" and choice.margin < 0.5
    assert "unsettled" in choice.warning and "--view nearest" in choice.warning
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
    # Synthetic wall following: raw leads pairs by 16 % only, so both are filtered and the one
    # whose drops stand further out of its kept steps is used (here raw's nearest echo).
    demo = wall_following()
    choice = choose_view(demo)
    assert choice.margin < 0.5 and [s.view for s in choice.scores[:2]] == ["raw", "pairs"]
    result = select(demo)
    settled_choice = result.extra["view_choice"]
    first, second = (filter_form(s) for s in choice.scores[:2])
    candidates = [select(demo, view=v, key_mode="named", key_sensor_names=(k,)) for v, k in (first, second)]
    separations = [drop_separation(c) for c in candidates]
    assert settled_choice["separations"] == separations and separations[0] > separations[1]
    assert "settled by filtering in both" in settled_choice["reason"]
    np.testing.assert_array_equal(result.keep, candidates[0].keep)
    assert result.scores["recall"] > candidates[1].scores["recall"]


def test_settling_can_overturn_the_scores_and_says_so(monkeypatch):
    import scoutd.learning.selection as selection

    # The runner-up's drops stand further out: its view is used, named in reason and warning.
    demo = wall_following()
    monkeypatch.setattr(selection, "drop_separation", lambda r: 1.0 if r.view == "pairs" else 0.5)
    result = select(demo)
    choice = result.extra["view_choice"]
    assert (result.view, choice["view"], choice["scored_view"]) == ("pairs", "pairs", "pairs")
    assert choice["runner_up"] == "raw"
    assert choice["separations"] == [0.5, 1.0] and "so view pairs" in choice["reason"]
    assert "--view pairs" in choice["warning"]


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
    demo = wall_following()
    default, paper = select(demo), select(demo, method="paper")
    assert paper.extra["view_choice"]["separations"] == default.extra["view_choice"]["separations"]
    assert paper.view == default.view and paper.params["method"] == "paper"
    np.testing.assert_array_equal(paper.keep, paper.slope <= paper.tolerance)


def test_masks_and_the_settled_choice_are_deterministic():
    demo = wall_following()
    first, second = select(demo), select(demo)
    np.testing.assert_array_equal(first.keep, second.keep)
    assert first.extra["view_choice"] == second.extra["view_choice"]
