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
        sonar_in=sonar,
        cmd=np.zeros((steps, 2)),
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
    flagged = {n for n, f in zip(pairs.sensor_names, pairs.uninformative, strict=True) if f}
    assert "sonar_8-sonar_12" in flagged  # depends only on dead sonars
    assert "sonar_4-sonar_12" in flagged  # default rule "any"
    assert "sonar_2-sonar_4" not in flagged
    lenient = make_view("pairs", InformativeRule(derived="all"))(_demo(sonar))
    lenient_flagged = {n for n, f in zip(lenient.sensor_names, lenient.uninformative, strict=True) if f}
    assert lenient_flagged == {"sonar_8-sonar_12"}


def test_a_pair_of_sonars_that_never_both_echo_is_uninformative_though_each_echoes_now_and_then():
    # Each of sonars 10 and 14 sees nothing on 92 % of the steps, never at the same time as the
    # other echoes: their difference is made of the 255 sentinel at every step, constant 0 most
    # of the time, and must not win the key sensor (the improve loop's round-1 networks did).
    rng = np.random.default_rng(5)
    sonar = rng.normal(40, 5, (200, 16))
    sonar[:, [10, 14]] = 255.0
    sonar[:16, 10] = 30.0
    sonar[16:32, 14] = 30.0
    pairs = make_view("pairs")(_demo(sonar))
    flags = dict(zip(pairs.sensor_names, pairs.uninformative, strict=True))
    assert flags["sonar_10-sonar_14"] and not flags["sonar_2-sonar_4"]
    reason = pairs.uninformative_reasons[pairs.sensor_names.index("sonar_10-sonar_14")]
    assert "no-echo" in reason and "100%" in reason
    raw = make_view("raw")(_demo(sonar))
    assert not raw.uninformative[10] and not raw.uninformative[14]  # one by one they do see


def _beside_a_wall(perpendicular_in: float, headings_deg: np.ndarray) -> np.ndarray:
    """Sonar ranges of a robot beside a wall on its left, turned by each heading (CCW positive):
    a beam at angle a from the wall's normal reads the perpendicular range / cos a; beams that
    point away from the wall get no echo."""
    beam_deg = np.arange(16) * 22.5
    off_normal = np.radians(beam_deg[None, :] + headings_deg[:, None] - 90.0)
    with np.errstate(divide="ignore"):
        ranges = perpendicular_in / np.cos(off_normal)
    return np.where((np.cos(off_normal) > 0.2) & (ranges < 255.0), ranges, 255.0)


def test_the_nearest_echo_over_an_arc_does_not_grow_while_the_robot_only_turns():
    # The oblique-incidence trap: one beam's range grows as 1/cos of the heading, so a robot
    # turning back towards its path looks as if it were driven further away.
    headings = np.linspace(0.0, 30.0, 31)
    sonar = _beside_a_wall(20.0, headings)
    single = make_view("raw").compute(sonar)[:, 4]
    nearest_view = make_view("nearest")
    nearest = nearest_view.compute(sonar)[:, nearest_view.sensor_names.index("nearest_4")]
    assert single[-1] > 1.15 * single[0]
    assert np.all(np.abs(nearest - 20.0) <= 20.0 * (1.0 / np.cos(np.radians(11.25)) - 1.0) + 1e-9)
    np.testing.assert_allclose(nearest, np.min(sonar[:, [3, 4, 5]], axis=1))


def test_every_nearest_echo_is_the_minimum_over_its_arc_round_the_ring():
    sonar = np.random.default_rng(5).integers(6, 256, (30, 16)).astype(float)
    sonar[7, 15] = np.nan  # a torn reading stays visible in every arc that holds it
    view = make_view("nearest")
    values = view.compute(sonar)
    for i in range(16):
        arc = [(i - 1) % 16, i, (i + 1) % 16]
        np.testing.assert_array_equal(values[:, i], sonar[:, arc].min(axis=1))
    assert [i for i in range(16) if np.isnan(values[7, i])] == [0, 14, 15]


def test_opposite_pairs_are_left_minus_right_style_differences_of_disjoint_arcs():
    view = make_view("opposite")
    assert view.sensor_names == (
        "nearest_0-nearest_8",
        "nearest_2-nearest_10",
        "nearest_4-nearest_12",
        "nearest_6-nearest_14",
    )
    sonar = np.random.default_rng(3).uniform(10, 100, (40, 16))
    values = view.compute(sonar)
    np.testing.assert_allclose(values[:, 2], sonar[:, [3, 4, 5]].min(axis=1) - sonar[:, [11, 12, 13]].min(axis=1))
    for src in view.sources:
        assert len(src) == 6  # two arcs of three beams, sharing none


def test_a_blind_beam_does_not_blind_its_arc_but_a_blind_arc_is_uninformative():
    rng = np.random.default_rng(4)
    sonar = rng.normal(40, 5, (200, 16))
    sonar[:, 5] = 255.0  # one beam of arcs 4, 5 and 6 never echoes
    sonar[:, [11, 12, 13]] = 255.0  # the whole arc of sonar 12
    nearest = make_view("nearest")(_demo(sonar))
    flagged = {n for n, f in zip(nearest.sensor_names, nearest.uninformative, strict=True) if f}
    assert flagged == {"nearest_12"}
    opposite = make_view("opposite")(_demo(sonar))
    assert {n for n, f in zip(opposite.sensor_names, opposite.uninformative, strict=True) if f} == {
        "nearest_4-nearest_12"
    }


def test_ranges_and_their_differences_are_inches_rates_are_inches_per_second():
    from scoutd.learning.views import view_unit

    assert [view_unit(v) for v in ("raw", "pairs", "nearest", "opposite", "nearest+raw")] == ["in"] * 5
    assert view_unit("rates") == "in/s" and view_unit("raw+rates") == "view units"
