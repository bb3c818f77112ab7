"""Key sensors and the characteristic vector (paper §2.1)."""

from __future__ import annotations

import numpy as np
import pytest
from test_learning_synthetic import TARGET_LEFT_IN, midline_traversal, wall_following

from scoutd.learning.characteristic import KeySensorRule, find_characteristic, fullest_bin_mean
from scoutd.learning.errors import LearningError
from scoutd.learning.views import make_view


def test_fullest_bin_mean_on_a_hand_example():
    # Two bins over [0, 10]: [0, 5) holds 1, 2, 3 (fullest), [5, 10] holds 9, 10.
    value, counts, edges = fullest_bin_mean(np.array([1.0, 2.0, 3.0, 9.0, 10.0]), bins=2)
    assert list(counts) == [3, 2]
    assert value == pytest.approx(2.0)


def test_fullest_bin_mean_includes_the_top_edge_of_the_last_bin():
    value, _, _ = fullest_bin_mean(np.array([0.0, 9.0, 10.0, 10.0]), bins=2)
    assert value == pytest.approx(29.0 / 3.0)


def test_left_wall_following_finds_the_left_sonars_with_defaults():
    demo = wall_following()
    character = find_characteristic(make_view("raw")(demo))
    assert 4 in character.key_indices
    assert set(character.key_indices) <= {3, 4, 5}
    k = character.key_indices.index(4)
    assert abs(character.characteristic_vector[k] - TARGET_LEFT_IN) < 1.5


def test_the_255_trap_never_makes_a_dead_sonar_key():
    demo = wall_following(dead_sonar=10)
    readings = make_view("raw")(demo)
    assert readings.values[:, 12].std() == 0.0  # tiny deviation, but nothing seen
    character = find_characteristic(readings, KeySensorRule(mode="count", k=3))
    assert 10 not in character.key_indices and 12 not in character.key_indices
    assert 4 in character.key_indices


def test_midline_traversal_finds_symmetric_pairs_with_the_pairs_view():
    demo = midline_traversal()
    character = find_characteristic(make_view("pairs")(demo))
    assert "sonar_4-sonar_12" in character.key_names
    for name in character.key_names:
        a, b = (int(part[6:]) for part in name.split("-"))
        assert (a + b) % 16 == 0 or abs(a - b) == 8  # left/right mirror images


def test_count_and_absolute_modes():
    readings = make_view("raw")(wall_following(episodes=1))
    assert find_characteristic(readings, KeySensorRule(mode="count", k=1)).key_names == ("sonar_4",)
    absolute = find_characteristic(readings, KeySensorRule(mode="absolute", threshold=1000.0))
    assert not set(absolute.key_indices) & set(np.flatnonzero(readings.uninformative))


def test_no_key_sensor_says_what_to_change():
    readings = make_view("raw")(wall_following(episodes=1))
    with pytest.raises(LearningError, match="raise the threshold.*--key-sensors"):
        find_characteristic(readings, KeySensorRule(mode="absolute", threshold=0.01))


def test_all_sonars_dead_is_a_clear_error():
    from test_learning_views import _demo

    readings = make_view("raw")(_demo(np.full((50, 16), 255.0)))
    with pytest.raises(LearningError, match="uninformative"):
        find_characteristic(readings)


def test_bad_rule_options_are_rejected():
    with pytest.raises(LearningError, match="threshold"):
        KeySensorRule(mode="absolute")
    with pytest.raises(LearningError, match="either"):
        KeySensorRule.from_options(threshold=2.0, k=1)
    assert KeySensorRule.from_options(k=2).mode == "count"


def test_named_key_sensors_are_taken_as_given_and_a_wrong_name_says_what_to_name():
    readings = make_view("raw")(wall_following(episodes=1))
    named = find_characteristic(readings, KeySensorRule(mode="named", names=("sonar_7",)))
    assert named.key_names == ("sonar_7",) and named.threshold_used == named.deviations[7]
    with pytest.raises(LearningError, match="no sensor nearest_4.*e.g. sonar_0"):
        find_characteristic(readings, KeySensorRule(mode="named", names=("nearest_4",)))
    with pytest.raises(LearningError, match="at least one sensor name"):
        KeySensorRule(mode="named")
