"""On-line monitor (paper §4): alerts on drifting away, quiet when clean, no alert storms."""

from __future__ import annotations

import numpy as np
import pytest

from scoutd.learning.errors import LearningError
from scoutd.learning.monitor import (
    DEGRADING, OUT_OF_RANGE, RECOVERED, OnlineMonitor, calibrate_monitor, replay,
)
from scoutd.learning.selection import select
from test_learning_synthetic import SYNTHETIC_FILTER, wall_following


@pytest.fixture(scope="module")
def calibration():
    demo = wall_following()
    return calibrate_monitor(select(demo, **SYNTHETIC_FILTER), demo=demo)


def _steady_stream(seed=7, steps=300):
    return wall_following(episodes=1, seed=seed, steps=steps, repositionings=0).sonar_in


def _drifting(stream, start, rate_in_per_step=0.25, sonars=(3, 4, 5), most_in=20.0):
    """Key sonars drift away from the wall, staying within what training has seen."""
    drifted = stream.copy()
    ramp = np.minimum(np.clip(np.arange(len(stream)) - start, 0, None) * rate_in_per_step, most_in)
    drifted[:, list(sonars)] += ramp[:, None]
    return drifted


def test_calibration_describes_the_kept_steps(calibration):
    assert calibration["clear_level"] < calibration["threshold"]
    assert calibration["quantiles"]["q50"] <= calibration["quantiles"]["q95"]
    assert len(calibration["input_low"]) == len(calibration["input_names"]) == 8 + len(calibration["key_indices"])
    assert calibration["slope_tol"] > 0


def test_quiet_on_a_clean_stream(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _steady_stream()
    assert replay(monitor, stream, np.arange(len(stream)) * 0.1) == []


def test_fires_once_on_a_stream_drifting_away(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _drifting(_steady_stream(), start=100)
    alerts = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    assert [a.kind for a in alerts] == [DEGRADING]
    assert 100 < alerts[0].step < 160 and alerts[0].slope > 0


def test_far_but_not_worsening_does_not_fire(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _steady_stream()
    stream[:, [3, 4, 5]] += 8.0  # parked too far from the wall, but holding still
    assert [a.kind for a in replay(monitor, stream, np.arange(len(stream)) * 0.1)] == []


def test_one_alert_per_bad_stretch_and_a_recovery(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    clean = _steady_stream(steps=120)
    away = _drifting(clean, start=0, rate_in_per_step=0.3)
    back = away[::-1]
    stream = np.vstack([clean, away, back, clean, away, back, clean])
    verdicts = replay(monitor, stream, np.arange(len(stream)) * 0.1, include_recovered=True)
    # Noise on the way out and back must not re-trigger: one alert, one recovery per stretch.
    assert [v.kind for v in verdicts] == [DEGRADING, RECOVERED, DEGRADING, RECOVERED]


def test_readings_far_outside_training_range_are_their_own_verdict(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _steady_stream(steps=100)
    stream[40:60, 12] = 30.0  # an obstacle on the right, never seen in training
    alerts = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    assert [a.kind for a in alerts] == [OUT_OF_RANGE]
    assert alerts[0].step == 40 and alerts[0].inputs_out == ("sonar_12",)


def test_bad_monitor_settings_are_rejected(calibration):
    with pytest.raises(LearningError, match="clear level"):
        OnlineMonitor([18.0], [4], threshold=5.0, clear_level=6.0)
    with pytest.raises(LearningError, match="window"):
        OnlineMonitor([18.0], [4], threshold=5.0, window=1)
    with pytest.raises(LearningError, match="one characteristic reading per key sensor"):
        OnlineMonitor([18.0, 3.0], [4], threshold=5.0)


def test_an_out_of_range_alert_names_the_rule_the_input_its_value_and_the_bound(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _steady_stream(steps=60)
    stream[40:, 12] = 30.0  # an obstacle where training only ever saw no echo
    [alert] = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    line = alert.describe()
    low = calibration["input_low"][calibration["input_names"].index("sonar_12")]
    assert line.startswith("out_of_range (an input outside its training range)")
    assert f"sonar 12 30.0 in is below the bound {low:.1f} in" in line
    assert "distance" not in line  # the range rule is not about the distance


def test_a_degrading_alert_names_the_distance_with_unit_and_the_threshold(calibration):
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _drifting(_steady_stream(), start=100)
    [alert] = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    line = alert.describe()
    assert line.startswith("degrading (moving away from the demonstrations)")
    assert f"{alert.distance:.2f} in is above the threshold {alert.threshold:.2f} in" in line


@pytest.mark.parametrize(("name", "label"), [
    ("sonar_3", "sonar 3"), ("key:sonar_4", "key sensor sonar 4"),
    ("key:sonar_2-sonar_4", "key sensor pair 2-4"), ("key:rate_sonar_5", "key sensor rate of sonar 5"),
])
def test_inputs_are_named_as_people_say_them(name, label):
    from scoutd.learning.monitor import input_label

    assert input_label(name) == label
