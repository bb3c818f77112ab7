"""On-line monitor (paper §4): alerts on drifting away, quiet when clean, no alert storms."""

from __future__ import annotations

import re

import numpy as np
import pytest
from test_learning_synthetic import SYNTHETIC_FILTER, wall_following

from scoutd.learning.errors import LearningError
from scoutd.learning.monitor import (
    DEGRADING,
    ENVELOPE,
    OUT_OF_RANGE,
    RECOVERED,
    OnlineMonitor,
    calibrate_monitor,
    replay,
)
from scoutd.learning.selection import select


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
    with pytest.raises(LearningError, match="both input_low and input_high, or neither"):
        OnlineMonitor([18.0], [4], threshold=5.0, input_low=[0.0] * 9)


def _envelope_low(calibration, name):
    return calibration["envelope"]["low"][calibration["input_names"].index(name)]


def test_an_input_held_outside_its_envelope_is_the_envelope_rules_alert(calibration):
    # Sonar 6 is a base input, no key sensor's nearest echo (sonar 4 is nearer): a reading
    # inside its whole training range but below what the kept steps held it at is seen only
    # by the envelope rule, once it has lasted the dwell.
    low = _envelope_low(calibration, "sonar_6")
    range_low = calibration["input_low"][calibration["input_names"].index("sonar_6")]
    closer = low - 3.0
    assert range_low < closer
    monitor = OnlineMonitor.from_calibration(calibration)
    stream = _steady_stream(steps=120)
    stream[40:80, 6] = closer
    [alert] = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    assert alert.kind == ENVELOPE and alert.inputs_out == ("sonar_6",)
    assert alert.step == 40 + calibration["envelope"]["dwell"] - 1
    line = alert.describe()
    assert line.startswith("envelope (an input held outside the envelope of its trained values)")
    assert f"sonar 6 {closer:.1f} in is below the bound {low:.1f} in" in line


def test_the_envelope_rule_is_quiet_inside_the_envelope_and_for_a_glitch_shorter_than_its_dwell(calibration):
    low = _envelope_low(calibration, "sonar_6")
    dwell = calibration["envelope"]["dwell"]
    stream = _steady_stream(steps=200)
    stream[20:120, 6] = low + 1.0  # near the edge of what training held, for 10 s
    stream[140 : 140 + dwell - 1, 6] = low - 3.0  # outside, one step short of the dwell
    assert replay(OnlineMonitor.from_calibration(calibration), stream, np.arange(len(stream)) * 0.1) == []


def test_the_envelope_rule_is_a_setting_of_the_calibration_with_one_clear_error_per_bad_value():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    off = calibrate_monitor(selection, demo=demo, envelope=False)
    assert "envelope" not in off and off["settings"]["envelope"] is False
    stream = _steady_stream(steps=120)
    stream[40:80, 6] = _envelope_low(calibrate_monitor(selection, demo=demo), "sonar_6") - 3.0  # fires it when on
    assert replay(OnlineMonitor.from_calibration(off), stream, np.arange(len(stream)) * 0.1) == []
    wide = calibrate_monitor(selection, demo=demo, envelope_margin=10.0)
    narrow = calibrate_monitor(selection, demo=demo, envelope_margin=0.0)
    assert np.allclose(np.subtract(narrow["envelope"]["low"], wide["envelope"]["low"]), 10.0)
    for setting, value, said in [
        ("envelope", "yes", "envelope must be true (the rule on) or false (off)"),
        ("envelope_margin", -1.0, "envelope margin must be a number >= 0"),
        ("envelope_margin", float("nan"), "envelope margin must be a number >= 0"),
        ("envelope_quantile", 0.5, "envelope quantile must lie in [0, 0.5)"),
        ("envelope_dwell", 0, "envelope dwell must be a whole number of steps >= 1"),
        ("envelope_dwell", 2.5, "envelope dwell must be a whole number of steps >= 1"),
    ]:
        with pytest.raises(LearningError, match=re.escape(said)):
            calibrate_monitor(selection, demo=demo, **{setting: value})


def test_a_bundles_bad_envelope_is_one_clear_error(calibration):
    for envelope, said in [
        ({**calibration["envelope"], "dwell": 0}, "envelope dwell"),
        ({**calibration["envelope"], "low": calibration["envelope"]["low"][:-1]}, "one low and one high bound"),
        ({k: v for k, v in calibration["envelope"].items() if k != "high"}, "lacks 'high'"),
        ({**calibration["envelope"], "low": [300.0] * len(calibration["envelope"]["low"])}, "low <= high"),
    ]:
        with pytest.raises(LearningError, match=re.escape(said)):
            OnlineMonitor.from_calibration({**calibration, "envelope": envelope})


def test_a_calibration_without_an_envelope_builds_a_monitor_without_the_rule(calibration):
    old = {k: v for k, v in calibration.items() if k != "envelope"}
    assert OnlineMonitor.from_calibration(old).envelope is None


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


@pytest.mark.parametrize(
    ("name", "label"),
    [
        ("sonar_3", "sonar 3"),
        ("key:sonar_4", "key sensor sonar 4"),
        ("key:sonar_2-sonar_4", "key sensor pair 2-4"),
        ("key:rate_sonar_5", "key sensor rate of sonar 5"),
    ],
)
def test_inputs_are_named_as_people_say_them(name, label):
    from scoutd.learning.monitor import input_label

    assert input_label(name) == label


# -- the trend rule (paper §4) and the threshold from the settled steps --------------------------


def _trend_monitor(slope_tol=0.5, **settings):
    return OnlineMonitor([16.0], [4], "raw", threshold=4.0, clear_level=2.0, slope_tol=slope_tol, **settings)


def _flat_noisy(seed, steps=600, level_in=16.0, noise_in=0.7):
    rng = np.random.default_rng(seed)
    stream = np.full((steps, 16), 255.0)
    stream[:, 4] = np.round(level_in + rng.normal(0.0, noise_in, steps))
    return stream


def test_the_trend_rule_fires_on_a_gradual_rise_one_window_after_it_crosses_the_threshold():
    stream = _flat_noisy(seed=3)
    rise_in_per_s = 1.0  # slow: 0.1 in per step, well inside what the range guard would allow
    start = 200
    stream[start:, 4] += np.clip(np.arange(len(stream) - start) * rise_in_per_s * 0.1, 0.0, 15.0)
    monitor = _trend_monitor()
    [alert] = replay(monitor, stream, np.arange(len(stream)) * 0.1)
    crossing = start + int(4.0 / (rise_in_per_s * 0.1))  # where the ramp alone reaches the threshold
    assert alert.kind == DEGRADING and alert.slope > 0.5
    assert crossing <= alert.step <= crossing + monitor.window + 10  # the window fills above it, noise aside


def test_the_trend_rule_stays_quiet_on_a_flat_noisy_series_even_just_under_the_threshold():
    for seed in range(5):
        stream = _flat_noisy(seed, level_in=18.5, noise_in=1.0)  # 2.5 in off, noise reaching past 4 in
        assert replay(_trend_monitor(), stream, np.arange(len(stream)) * 0.1) == [], seed


def test_settled_steps_leave_out_the_apex_of_a_repositioning_held_away_from_the_path():
    from types import SimpleNamespace

    from scoutd.learning.monitor import settled_steps

    # on the path (1 in), driven out (dropped), rolled 3 s at 20 in (flat, kept), corrected back
    # with a pause half-way, then on the path again
    distance = np.concatenate(
        [
            np.full(50, 1.0),
            np.linspace(1, 20, 20),
            np.full(30, 20.0),
            np.linspace(20, 10, 10),
            np.full(20, 10.0),
            np.linspace(10, 1, 10),
            np.full(60, 1.0),
        ]
    )
    slope = np.gradient(distance, 0.1)
    keep = np.ones(distance.size, dtype=bool)
    keep[50:70] = False
    selection = SimpleNamespace(smoothed=distance, distance=distance, slope=slope, tolerance=1.0)
    settled = settled_steps(selection, keep)
    flat = np.abs(slope) <= 1.0
    assert flat[70:100].all() and flat[110:130].all()  # the apex and the pause are flat ...
    assert not settled[70:140].any()  # ... but not settled
    assert settled[:50].all() and settled[141:].all()


def test_calibration_takes_the_threshold_from_the_settled_steps_not_the_apexes():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    calibration = calibrate_monitor(selection, demo=demo)
    from scoutd.learning.monitor import settled_steps

    settled = settled_steps(selection, selection.keep, demo.episode)
    steady = selection.keep & (np.abs(selection.slope) <= selection.tolerance)
    away = np.abs(demo.pose[:, 1]) > 0.3  # truth, for the test only: held far from the path
    assert (steady & away).any() and not (settled & away).any()
    assert calibration["threshold_basis"] == "settled"
    assert calibration["threshold"] == pytest.approx(1.5 * np.quantile(selection.distance[settled], 0.95))
    assert calibration["threshold"] < 1.5 * np.quantile(selection.distance[steady], 0.95)


def test_calibration_without_enough_settled_steps_falls_back_to_the_steady_ones():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    keep = selection.keep.copy()
    keep[:] = False
    keep[:10] = True  # fewer than one window of kept steps
    calibration = calibrate_monitor(selection, keep)
    assert calibration["threshold_basis"] in ("steady", "kept")


def test_a_calibration_without_the_new_keys_still_builds_a_monitor(calibration):
    old = {k: v for k, v in calibration.items() if k not in ("settled_quantiles", "threshold_basis", "settled_steps")}
    old["settings"] = {k: v for k, v in old["settings"].items() if k != "return_fraction"}
    monitor = OnlineMonitor.from_calibration(old)
    assert monitor.threshold == calibration["threshold"]


# -- the trend rule's slope fitted over its own window ---------------------------------------------


def _rise_to_a_plateau(seed=5, steps=300, start=100, rise_in=6.0, rise_steps=10, noise_in=0.3):
    """Sonar 4 at 16 in, then a quick rise of ``rise_in`` (past the 4 in threshold) and a plateau."""
    stream = _flat_noisy(seed, steps=steps, noise_in=0.0)
    rng = np.random.default_rng(seed)
    ramp = np.clip((np.arange(steps) - start) / rise_steps, 0.0, 1.0) * rise_in
    stream[:, 4] = 16.0 + ramp + rng.normal(0.0, noise_in, steps)
    return stream


def test_a_slope_fitted_over_a_longer_window_sees_the_rise_into_a_plateau():
    stream, t = _rise_to_a_plateau(), np.arange(300) * 0.1
    # Fitted over the level window alone, the slope is flat by the time the whole window is
    # above the threshold: the plateau is "far but not worsening" and the trend rule stays quiet.
    assert replay(_trend_monitor(), stream, t) == []
    # Fitted over 40 steps it still holds the rise: one alert, as soon as the level window fills.
    monitor = _trend_monitor(slope_window=40)
    [alert] = replay(monitor, stream, t)
    assert alert.kind == DEGRADING and alert.slope > 0.5
    crossing = 100 + int(np.ceil(4.0 / 6.0 * 10))  # where the rise passes the threshold
    assert crossing + monitor.window - 1 <= alert.step <= crossing + monitor.window + 3


def test_a_longer_slope_window_stays_quiet_far_but_not_worsening():
    for seed in range(5):
        stream = _flat_noisy(seed, level_in=22.0, noise_in=1.0)  # 6 in off from the first step
        assert replay(_trend_monitor(slope_window=40), stream, np.arange(len(stream)) * 0.1) == [], seed


def test_bad_slope_window_is_rejected():
    with pytest.raises(LearningError, match="slope window"):
        _trend_monitor(slope_window=1)


def test_calibration_fits_the_slope_tolerance_over_the_slope_window_and_ships_it():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    level_only = calibrate_monitor(selection, demo=demo)
    longer = calibrate_monitor(selection, demo=demo, slope_window=40)
    assert level_only["slope_window"] == level_only["window"] == 20 and longer["slope_window"] == 40
    # a slope over twice the steps is less noisy per second, so its 4-sigma tolerance is lower
    assert 0 < longer["slope_tol"] < level_only["slope_tol"]
    assert OnlineMonitor.from_calibration(longer).slope_window == 40
    old = {k: v for k, v in longer.items() if k != "slope_window"}  # a bundle from before the setting
    assert OnlineMonitor.from_calibration(old).slope_window == old["window"]


# -- the trend rule's distance smoothed over a sonar ring ------------------------------------------


def _held_readings(seed, steps=600, level_in=22.0, noise_in=0.5, rise_in_per_s=0.0, start=300, ring_steps=10):
    """Sonar 4 as the robot reports it: a noisy whole-inch reading once a ring (every 10 steps at
    10 Hz), held until its transducer fires again; from ``start`` a rise of ``rise_in_per_s``."""
    rng = np.random.default_rng(seed)
    stream = np.full((steps, 16), 255.0)
    true_in = level_in + np.clip(np.arange(steps) - start, 0, None) * rise_in_per_s * 0.1
    fired = np.arange(steps) // ring_steps * ring_steps  # the step each held reading was taken at
    stream[:, 4] = np.round(true_in[fired] + rng.normal(0.0, noise_in, steps)[fired])
    return stream


def test_a_distance_smoothed_over_a_ring_keeps_a_flat_held_high_distance_quiet():
    t = np.arange(600) * 0.1
    streams = [_held_readings(seed) for seed in range(20)]  # 6 in off: level test holds throughout
    # Fitted over the raw held readings, a 20-step slope is a jump between two or three readings:
    # at this tolerance one reading's noise lifts it past in most of these 60 s series.
    raw = sum(bool(replay(_trend_monitor(slope_tol=1.45), s, t)) for s in streams)
    assert raw >= 5
    # Smoothed over one ring the held readings become a line between them: quiet in every series.
    assert [replay(_trend_monitor(slope_tol=1.45, smooth_steps=10), s, t) for s in streams] == [[]] * 20


def test_a_distance_smoothed_over_a_ring_still_catches_a_slow_noisy_rise_soon_after_the_threshold():
    t = np.arange(600) * 0.1
    crossing = 300 + int(np.ceil(4.0 / 0.15))  # 16 in + 1.5 in/s passes the 4 in threshold here
    for seed in range(20):
        stream = _held_readings(seed, level_in=16.0, rise_in_per_s=1.5)
        [alert] = replay(_trend_monitor(slope_tol=1.45, smooth_steps=10), stream, t)
        assert alert.kind == DEGRADING and alert.slope > 1.45
        # one level window (20 steps), the ring's hold and the mean's lag (10 each), noise aside
        assert crossing <= alert.step <= crossing + 50, seed


def test_calibration_fits_the_slope_tolerance_on_the_smoothed_distance_and_ships_the_smoothing():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    raw = calibrate_monitor(selection, demo=demo)
    smoothed = calibrate_monitor(selection, demo=demo, smooth_steps=10)
    assert raw["smooth_steps"] == 1 and smoothed["smooth_steps"] == smoothed["settings"]["smooth_steps"] == 10
    # the same steps' noise, averaged: a lower 4-sigma tolerance; the threshold is the raw one
    assert 0 < smoothed["slope_tol"] < raw["slope_tol"]
    assert smoothed["threshold"] == raw["threshold"]
    assert OnlineMonitor.from_calibration(smoothed).smooth_steps == 10
    old = {k: v for k, v in smoothed.items() if k != "smooth_steps"}  # a bundle from before the setting
    assert OnlineMonitor.from_calibration(old).smooth_steps == 1


BAD_TREND_SETTINGS = [
    *(("smooth_steps", v, "smooth_steps must be a whole number of steps >= 1 (1 = the raw distance)")
      for v in (0, -3, 2.5, True, "10")),
    *(("level_test", v, "level_test must be one of every, median") for v in ("mean", "", None, 0.5, "Median")),
]  # fmt: skip


@pytest.mark.parametrize(("setting", "value", "said"), BAD_TREND_SETTINGS)
def test_a_bad_trend_setting_is_one_clear_error_naming_it(setting, value, said):
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    with pytest.raises(LearningError, match=re.escape(said)):
        calibrate_monitor(selection, demo=demo, **{setting: value})
    with pytest.raises(LearningError, match=re.escape(said)):
        _trend_monitor(**{setting: value})


def test_the_median_level_test_is_not_restarted_by_one_held_reading_under_the_threshold():
    # 16 in trained, threshold 4 in: from step 100 the reading sits 6 in off, except that every
    # tenth step (one held reading a ring) it falls back to 1 in off, as a noisy sonar's would.
    t = np.arange(300) * 0.1
    stream = np.full((300, 16), 255.0)
    stream[:, 4] = 16.0
    stream[100:, 4] = 22.0 + np.arange(200) * 0.02  # rising slowly: the slope test holds throughout
    stream[105::10, 4] = 17.0
    assert replay(_trend_monitor(slope_tol=0.0), stream, t) == []  # "every" waits for a clean window
    [alert] = replay(_trend_monitor(slope_tol=0.0, level_test="median"), stream, t)
    assert alert.kind == DEGRADING
    assert 110 <= alert.step <= 120  # half a window above the threshold, then the window is full


def test_the_level_test_ships_in_the_calibration_and_old_bundles_test_every_distance():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    every = calibrate_monitor(selection, demo=demo)
    median = calibrate_monitor(selection, demo=demo, level_test="median")
    assert every["level_test"] == "every" and median["level_test"] == median["settings"]["level_test"] == "median"
    # the test changes nothing the calibration computes
    assert (median["threshold"], median["slope_tol"]) == (every["threshold"], every["slope_tol"])
    assert OnlineMonitor.from_calibration(median).level_test == "median"
    old = {k: v for k, v in median.items() if k != "level_test"}  # a bundle from before the setting
    assert OnlineMonitor.from_calibration(old).level_test == "every"


def _held_integer_readings(sonar, ring_steps=10):
    """Readings as the driver delivers them: whole inches, each held until its sonar fires again."""
    return np.round(sonar)[(np.arange(len(sonar)) // ring_steps) * ring_steps]


def test_the_slope_noise_is_read_above_the_windows_whose_held_reading_never_changed():
    # Quiet sonars (0.3 in noise) read in whole inches and held for a ring: many 2 s windows of
    # the settled steps hold a single reading, and their slope is exactly 0.
    demo = wall_following(noise_in=0.3)
    demo = type(demo)(**{**demo.__dict__, "sonar_in": _held_integer_readings(demo.sonar_in)})
    selection = select(demo, **SYNTHETIC_FILTER)
    quarter = calibrate_monitor(selection, demo=demo, slope_noise_quantile=0.25)
    shipped = calibrate_monitor(selection, demo=demo)
    # the filter's 0.25 quantile falls among those zeros: no tolerance left, any rise is a trend
    assert quarter["slope_tol"] < 0.01
    # read at 0.75, over windows wholly inside settled stretches, the noise is there
    assert shipped["slope_tol"] > 0.5 and shipped["slope_basis"] == "whole windows"
    assert shipped["settings"]["slope_noise_quantile"] == 0.75 and shipped["settings"]["slope_k"] == 4.0
    # the threshold does not depend on it
    assert shipped["threshold"] == quarter["threshold"]


@pytest.mark.parametrize(
    ("setting", "value", "said"),
    [
        ("slope_k", -1.0, "slope_k must be a number >= 0"),
        ("slope_k", float("nan"), "slope_k must be a number >= 0"),
        ("slope_k", True, "slope_k must be a number >= 0"),
        ("slope_noise_quantile", 0.0, "slope_noise_quantile must be a number between 0 and 1"),
        ("slope_noise_quantile", 1.0, "slope_noise_quantile must be a number between 0 and 1"),
        ("slope_noise_quantile", "0.75", "slope_noise_quantile must be a number between 0 and 1"),
    ],
)
def test_a_bad_slope_noise_setting_is_one_clear_error_naming_it(setting, value, said):
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    with pytest.raises(LearningError, match=re.escape(said)):
        calibrate_monitor(selection, demo=demo, **{setting: value})


def test_with_settled_stretches_shorter_than_the_slope_window_every_settled_steps_slope_counts():
    demo = wall_following()
    selection = select(demo, **SYNTHETIC_FILTER)
    # a 200-step slope window: no settled stretch of the synthetic demonstration is that long
    calibration = calibrate_monitor(selection, demo=demo, slope_window=200)
    assert calibration["slope_basis"] == "settled steps" and calibration["slope_tol"] > 0
