"""Sensor views: shapes, names, composition, rates within episodes, the uninformative trap."""

from __future__ import annotations

import numpy as np
import pytest

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.views import InformativeRule, make_view


def _demo(sonar, t=None, episode=None):
    steps = sonar.shape[0]
    return DemoArrays(
        sonar_in=sonar, cmd=np.zeros((steps, 2)),
        episode=np.zeros(steps, dtype=np.int64) if episode is None else episode,
        t=np.arange(steps) * 0.1 if t is None else t,
    )


def test_raw_pairs_and_rates_have_documented_shapes_and_names():
    sonar = np.random.default_rng(0).uniform(10, 100, (50, 16))
    raw = make_view("raw").compute(sonar)
    pairs_view = make_view("pairs")
    pairs = pairs_view.compute(sonar)
    assert raw.shape == (50, 16) and make_view("raw").sensor_names[0] == "sonar_0"
    assert pairs.shape == (50, 28)
    assert "sonar_2-sonar_6" in pairs_view.sensor_names
    k = pairs_view.sensor_names.index("sonar_2-sonar_6")
    np.testing.assert_allclose(pairs[:, k], sonar[:, 2] - sonar[:, 6])
    assert all(int(n.split("-")[0][6:]) % 2 == 0 for n in pairs_view.sensor_names)
    assert make_view("rates").sensor_names[4] == "rate_sonar_4"


def test_views_compose_in_order():
    view = make_view("raw+pairs")
    assert view.name == "raw+pairs"
    assert len(view.sensor_names) == 44
    assert view.sensor_names[16] == "sonar_0-sonar_2"


def test_unknown_view_name_lists_the_known_ones():
    with pytest.raises(LearningError, match="raw, pairs, rates"):
        make_view("raw+sonarz")
    with pytest.raises(LearningError, match="twice"):
        make_view("raw+raw")


def test_rates_are_per_second_and_never_cross_an_episode_boundary():
    sonar = np.full((6, 16), 50.0)
    sonar[:, 4] = [10, 12, 14, 100, 101, 102]  # the jump 14 -> 100 is an episode change
    episode = np.array([0, 0, 0, 1, 1, 1])
    t = np.array([0.0, 0.5, 1.0, 7.0, 7.25, 7.5])
    rates = make_view("rates").compute(sonar, t, episode)[:, 4]
    # First step of each episode takes its episode's forward difference.
    np.testing.assert_allclose(rates, [4.0, 4.0, 4.0, 4.0, 4.0, 4.0])


def test_rates_reject_time_that_does_not_advance():
    sonar = np.full((3, 16), 50.0)
    with pytest.raises(LearningError, match="strictly increasing"):
        make_view("rates").compute(sonar, np.array([0.0, 0.0, 1.0]))


def test_wrong_sonar_count_is_a_clear_error():
    with pytest.raises(LearningError, match=r"\(steps, 16\)"):
        make_view("raw").compute(np.zeros((5, 8)))


def test_no_echo_and_switched_off_sonars_are_uninformative():
    rng = np.random.default_rng(1)
    sonar = rng.normal(40, 5, (200, 16))
    sonar[:, 12] = 255.0  # never an echo
    sonar[:, 10] = 33.0  # switched off, holding its last reading
    sonar[:5, 8] = 60.0
    sonar[5:, 8] = 255.0  # almost always no echo
    readings = make_view("raw")(_demo(sonar))
    assert set(np.flatnonzero(readings.uninformative)) == {8, 10, 12}
    assert "no echo" in readings.uninformative_reasons[12]
    assert "constant" in readings.uninformative_reasons[10]


def test_derived_sensors_of_uninformative_sonars_are_flagged():
    rng = np.random.default_rng(2)
    sonar = rng.normal(40, 5, (200, 16))
    sonar[:, 12] = 255.0
    sonar[:, 8] = 255.0
    pairs = make_view("pairs")(_demo(sonar))
    flagged = {n for n, f in zip(pairs.sensor_names, pairs.uninformative) if f}
    assert "sonar_8-sonar_12" in flagged  # depends only on dead sonars
    assert "sonar_4-sonar_12" in flagged  # default rule "any"
    assert "sonar_2-sonar_4" not in flagged
    lenient = make_view("pairs", InformativeRule(derived="all"))(_demo(sonar))
    lenient_flagged = {n for n, f in zip(lenient.sensor_names, lenient.uninformative) if f}
    assert lenient_flagged == {"sonar_8-sonar_12"}
