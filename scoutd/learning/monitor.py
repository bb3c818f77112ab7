"""On-line performance analysis (paper §4): is the robot drifting away from its task?

Owns: ``OnlineMonitor``, a pure function of the stream of sonar readings that keeps a history
window of distances to the characteristic vector and raises one alert per bad stretch (the
distance stays above a threshold over the whole window, or for most of it with the
``median`` level test, and its least-squares slope is positive: the trend rule, for changes
that come gradually), a second guard for readings far
outside the training range (for abrupt ones), ``InputEnvelopeGuard`` (beyond the paper: every
policy input, key or not, held outside the envelope of its kept training values for a while;
the key sensors alone can stay near the characteristic vector in a situation never taught),
the calibration of all three from the steps at which the demonstration held the task, and
``replay`` for offline use. Every verdict names its rule.
Must never: command the robot, read files, or alert again for a stretch it already reported.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import (
    SelectionResult,
    calibrate_tolerance,
    episode_bounds,
    moving_average,
    whole_windows,
    window_slopes,
)
from scoutd.learning.views import EVERY_OTHER_SONAR, make_view

DEGRADING = "degrading"
OUT_OF_RANGE = "out_of_range"
ENVELOPE = "envelope"
RECOVERED = "recovered"
#: What ``AlertLatch.step`` says when a rule's stretch begins (each rule names its own verdict).
ALERT = "alert"
ALERT_KINDS = (DEGRADING, OUT_OF_RANGE, ENVELOPE)
#: What each verdict means, for the line a person reads.
RULES = {
    DEGRADING: "moving away from the demonstrations",
    OUT_OF_RANGE: "an input outside its training range",
    ENVELOPE: "an input held outside the envelope of its trained values",
    RECOVERED: "back near the demonstrations",
}

DEFAULT_WINDOW = 20
#: Steps the trend rule's slope is fitted over (None: the level window).
DEFAULT_SLOPE_WINDOW: int | None = None
DEFAULT_MIN_DWELL = 10
#: Steps of the trailing mean the trend rule's distance is smoothed over before both of its
#: tests (1 = the raw distance).
DEFAULT_SMOOTH_STEPS = 1
#: The trend rule's level test over its window: "every" distance above the threshold (the
#: paper's "continually stays above"), or the window's "median" above it (at least half the
#: window: one held noisy reading under the threshold does not restart the wait). The
#: choice and the figures: docs/learning.md §6, "the trend rule over several trained networks".
LEVEL_TESTS = ("every", "median")
#: The slope tolerance is ``slope_k`` x the noise sigma of the window slopes on the settled
#: steps, estimated from this quantile of |slope| (over the same quantile of a half-normal,
#: ``selection.calibrate_tolerance``'s "core" estimate). The sonar is read in whole inches once
#: a ring and held, so a window often holds one reading and its slope is exactly 0: at the
#: filter's 0.25 the estimate measured the share of such windows, not the noise, and on one of
#: four trained wall networks came out at 0.14 in/s (the others 0.91-2.53), 14 false alarms an
#: hour on clean driving. At 0.75 it lies above those zeros; only windows wholly inside settled
#: stretches count, so no tail of a repositioning reaches it (``selection.whole_windows``).
#: docs/learning.md §6, "the trend rule over several trained networks".
DEFAULT_SLOPE_NOISE_QUANTILE = 0.75
#: 4 sigma: at 3 a robot held still 8 in too far from the wall alerts within 30 s of synthetic
#: noise on most seeds (tests/learning/test_learning_monitor.py), the slope test being what keeps
#: "far but not worsening" quiet.
DEFAULT_SLOPE_K = 4.0
DEFAULT_LEVEL_TEST = "every"
DEFAULT_QUANTILE = 0.95
DEFAULT_MARGIN = 1.5
DEFAULT_CLEAR_QUANTILE = 0.75
#: A correction has brought the robot back once its smoothed distance has fallen this far from
#: the excursion's peak towards the level the excursion began at (0 = at the peak, 1 = all the
#: way back). A quarter of the height is left as room for the noise of the level it returns to.
DEFAULT_RETURN_FRACTION = 0.75
#: The envelope guard (beyond the paper). Each input's envelope runs from this quantile of its
#: kept training values to one minus it (the rarest 1 % either side are the tails of noise and
#: misses, not the task), widened by the margin, in the input's units (inches; in/s for rates):
#: a little over the emulator's sonar noise.
DEFAULT_ENVELOPE_QUANTILE = 0.01
DEFAULT_ENVELOPE_MARGIN = 4.0
#: Steps an input must stay outside before the guard speaks: 2 s at 10 Hz. A sonar fires once a
#: ring (16 firings x 60 ms, about 1 s), so a single miss or stray echo is held for about 10
#: steps; two rings of the same picture are a situation, not a glitch.
DEFAULT_ENVELOPE_DWELL = 20
#: Fewer settled steps than this share of the kept ones (or than one window) describe no
#: holding; the threshold then falls back to the steady steps.
MIN_SETTLED_FRACTION = 0.1


@dataclass(frozen=True)
class MonitorVerdict:
    """What the monitor saw at one step."""

    kind: str  # "degrading", "out_of_range" or "recovered"
    step: int
    t: float
    distance: float
    slope: float
    threshold: float
    inputs_out: tuple[str, ...] = ()
    #: For out_of_range: each named input's value and the range it left, in the input's units.
    values_out: tuple[float, ...] = ()
    low_out: tuple[float, ...] = ()
    high_out: tuple[float, ...] = ()
    #: Unit of ``distance`` and ``threshold`` (the view's: inches for raw and pairs).
    distance_unit: str = "in"

    @property
    def is_alert(self) -> bool:
        return self.kind in ALERT_KINDS

    def describe(self) -> str:
        """One line naming the rule, the input, its value with unit, and the bound it crossed."""
        rule = f"{self.kind} ({RULES[self.kind]})"
        if self.kind in (OUT_OF_RANGE, ENVELOPE) and self.inputs_out:
            parts = []
            for name, value, low, high in zip(
                self.inputs_out, self.values_out, self.low_out, self.high_out, strict=True
            ):
                unit = input_unit(name)
                bound = f"above the bound {high:.1f} {unit}" if value > high else f"below the bound {low:.1f} {unit}"
                parts.append(f"{input_label(name)} {value:.1f} {unit} is {bound}")
            return f"{rule}: " + "; ".join(parts)
        unit = self.distance_unit
        relation = "above" if self.distance > self.threshold else "at or below"
        return (
            f"{rule}: distance of the key sensors to the characteristic vector {self.distance:.2f} {unit} is "
            f"{relation} the threshold {self.threshold:.2f} {unit}, slope {self.slope:+.3f} {unit}/s"
        )


def input_label(name: str) -> str:
    """A policy input's name as people say it: ``key:sonar_2-sonar_4`` -> ``key sensor pair 2-4``."""
    key = name.startswith("key:")
    bare = name.removeprefix("key:")
    if bare.startswith("rate_sonar_"):
        label = f"rate of sonar {bare.removeprefix('rate_sonar_')}"
    elif bare.count("sonar_") == 2 and "-" in bare:
        first, second = bare.split("-", 1)
        label = f"pair {first.removeprefix('sonar_')}-{second.removeprefix('sonar_')}"
    else:
        label = bare.replace("sonar_", "sonar ")
    return f"key sensor {label}" if key else label


def input_unit(name: str) -> str:
    return "in/s" if "rate_" in name else "in"


def _ls_slope(x: np.ndarray, y: np.ndarray) -> float:
    x = x - x.mean()
    sxx = float(x @ x)
    return float(x @ (y - y.mean()) / sxx) if sxx > 0 else 0.0


def check_smooth_steps(smooth_steps) -> None:
    """One clear error for a bad smoothing of the trend rule's distance."""
    if isinstance(smooth_steps, bool) or not isinstance(smooth_steps, (int, np.integer)) or smooth_steps < 1:
        raise LearningError(
            f"smooth_steps must be a whole number of steps >= 1 (1 = the raw distance), got {smooth_steps!r}"
        )


def check_level_test(level_test) -> None:
    """One clear error for a level test the trend rule does not know."""
    if not isinstance(level_test, str) or level_test not in LEVEL_TESTS:
        raise LearningError(
            f"level_test must be one of {', '.join(LEVEL_TESTS)} (every distance in the window above the "
            f"threshold, or the window's median above it), got {level_test!r}"
        )


def check_slope_noise(slope_k, slope_noise_quantile) -> None:
    """One clear error for a slope tolerance the calibration cannot compute."""
    if not (_is_number(slope_k) and slope_k >= 0):
        raise LearningError(f"slope_k must be a number >= 0 (0 = the paper's bare positive slope), got {slope_k!r}")
    if not (_is_number(slope_noise_quantile) and 0 < slope_noise_quantile < 1):
        raise LearningError(
            f"slope_noise_quantile must be a number between 0 and 1 (the quantile of |slope| the noise sigma is "
            f"read from; default {DEFAULT_SLOPE_NOISE_QUANTILE}), got {slope_noise_quantile!r}"
        )


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and bool(np.isfinite(value))


class AlertLatch:
    """One rule's alert state, the same for every rule: it speaks once when its condition holds,
    then stays quiet until ``min_dwell`` steps in a row have been calm by that rule's measure."""

    def __init__(self, min_dwell: int) -> None:
        self.min_dwell = int(min_dwell)
        self.reset()

    def reset(self) -> None:
        self.alerting = False
        self._calm_steps = 0

    def step(self, fires: bool, calm: bool) -> str | None:
        """Take one step: ``ALERT`` when a stretch begins, ``RECOVERED`` when an alert has been
        calm for ``min_dwell`` steps, else None."""
        if self.alerting:
            self._calm_steps = self._calm_steps + 1 if calm else 0
            if self._calm_steps >= self.min_dwell:
                self.alerting = False
                return RECOVERED
            return None
        if fires:
            self.alerting = True
            self._calm_steps = 0
            return ALERT
        return None


class InputEnvelopeGuard:
    """The envelope rule (beyond the paper): an input held outside its trained envelope.

    The trend rule and the range guard look at the key sensors' distance and at each input's
    whole training range (misses and repositionings included, so nearly 0 to 255 in for most
    sonars). A network can then meet a situation it was never taught while both stay quiet: round
    a wall's free end the key sensor still sees the end, and no reading leaves the whole range.
    This guard watches every policy input (base sonars and key sensors alike) against the
    envelope of its kept training values (``low`` / ``high``, quantiles with the margin already
    applied) and speaks once an input has stayed outside for ``dwell`` consecutive steps; it is
    quiet again after ``min_dwell`` steps with every input inside.
    """

    def __init__(self, low, high, dwell: int = DEFAULT_ENVELOPE_DWELL, min_dwell: int = DEFAULT_MIN_DWELL):
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        if self.low.ndim != 1 or self.low.shape != self.high.shape or not self.low.size:
            raise LearningError("the monitor's envelope needs one low and one high bound per policy input")
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))) or np.any(self.low > self.high):
            raise LearningError("the monitor's envelope bounds must be finite with low <= high; retrain the model")
        _check_envelope_dwell(dwell)
        self.dwell = int(dwell)
        self.min_dwell = int(min_dwell)
        self.reset()

    @staticmethod
    def from_calibration(envelope: dict | None) -> InputEnvelopeGuard | None:
        """The guard a calibration's ``envelope`` entry describes (None or absent: rule off)."""
        if not envelope:
            return None
        try:
            return InputEnvelopeGuard(envelope["low"], envelope["high"], envelope["dwell"])
        except KeyError as exc:
            raise LearningError(f"the monitor's envelope lacks {exc.args[0]!r}; retrain the model") from None

    def reset(self) -> None:
        self._outside_steps = np.zeros(self.low.size, dtype=np.int64)
        self._latch = AlertLatch(self.min_dwell)

    def update(self, inputs: np.ndarray) -> np.ndarray | None:
        """Take one step's policy inputs; the indices of the inputs held outside when the guard
        speaks (once per stretch), else None."""
        outside = (inputs < self.low) | (inputs > self.high)
        self._outside_steps = np.where(outside, self._outside_steps + 1, 0)
        held = self._outside_steps >= self.dwell
        if self._latch.step(fires=bool(held.any()), calm=not outside.any()) == ALERT:
            return np.flatnonzero(held)
        return None

    @property
    def alerting(self) -> bool:
        """True between the guard's alert and the end of its calm stretch."""
        return self._latch.alerting


def envelope_from_values(values: np.ndarray, *, quantile: float, margin: float, dwell: int) -> dict:
    """The envelope entry of a calibration from the kept steps' policy inputs (T, inputs)."""
    values = np.asarray(values, dtype=np.float64)
    low, high = np.quantile(values, quantile, axis=0), np.quantile(values, 1.0 - quantile, axis=0)
    return {
        "low": (low - margin).tolist(),
        "high": (high + margin).tolist(),
        "dwell": int(dwell),
        "quantile": float(quantile),
        "margin": float(margin),
    }


def check_envelope_settings(envelope, quantile, margin, dwell) -> None:
    """One clear error for a bad envelope setting (the rule's on/off, margin, quantile, dwell)."""
    if not isinstance(envelope, bool):
        raise LearningError(f"envelope must be true (the rule on) or false (off), got {envelope!r}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not (np.isfinite(margin) and margin >= 0):
        raise LearningError(f"envelope margin must be a number >= 0 in the input's units (inches), got {margin!r}")
    if isinstance(quantile, bool) or not isinstance(quantile, (int, float)) or not 0.0 <= quantile < 0.5:
        raise LearningError(f"envelope quantile must lie in [0, 0.5) (0 = the whole trained range), got {quantile!r}")
    _check_envelope_dwell(dwell)


def _check_envelope_dwell(dwell) -> None:
    if isinstance(dwell, bool) or not isinstance(dwell, (int, np.integer)) or dwell < 1:
        raise LearningError(f"envelope dwell must be a whole number of steps >= 1, got {dwell!r}")


class OnlineMonitor:
    """Feed it one sonar reading per control tick with ``update``.

    threshold / clear_level: distance (view units) above which the window counts as bad, and
        below which it must stay for ``min_dwell`` steps before a new alert is possible.
    window: the level window in steps (every distance in it above the threshold).
    slope_window: the steps the least-squares slope is fitted over, ending at the newest (None =
        ``window``); longer than the window it also sees the rise into the threshold, with less
        noise per second. smooth_steps: the trailing mean the distance of both tests is taken
        over (1 = raw; 10 = one sonar ring, which turns held readings into a line between them;
        the calm test after an alert stays on the raw distance). level_test: "every" distance of
        the level window above the threshold, or its "median" (``LEVEL_TESTS``). slope_tol: that slope (per
        second when times are given, else per step) must exceed this. input_low / input_high:
        allowed range of each policy input (base sonars then key sensors), margins already applied; None = no guard.
    envelope: the envelope rule over the same inputs (``InputEnvelopeGuard``); None = off.
    """

    def __init__(
        self,
        characteristic_vector,
        key_indices,
        view: str = "raw",
        *,
        threshold: float,
        window: int = DEFAULT_WINDOW,
        clear_level: float | None = None,
        min_dwell: int = DEFAULT_MIN_DWELL,
        slope_tol: float = 0.0,
        slope_window: int | None = None,
        smooth_steps: int = DEFAULT_SMOOTH_STEPS,
        level_test: str = DEFAULT_LEVEL_TEST,
        input_low=None,
        input_high=None,
        base_sonars=EVERY_OTHER_SONAR,
        input_names=None,
        envelope: InputEnvelopeGuard | None = None,
    ):
        self.characteristic_vector = np.asarray(characteristic_vector, dtype=np.float64)
        self.key_indices = [int(i) for i in key_indices]
        if len(self.key_indices) != self.characteristic_vector.size or not self.key_indices:
            raise LearningError("monitor needs one characteristic reading per key sensor (at least one)")
        if window < 2:
            raise LearningError(f"monitor window must be >= 2 steps to fit a slope, got {window}")
        slope_window = window if slope_window is None else slope_window
        if slope_window < 2:
            raise LearningError(f"monitor slope window must be >= 2 steps to fit a slope, got {slope_window}")
        if min_dwell < 1:
            raise LearningError(f"min_dwell must be >= 1 step, got {min_dwell}")
        check_smooth_steps(smooth_steps)
        check_level_test(level_test)
        clear_level = threshold if clear_level is None else clear_level
        if clear_level > threshold:
            raise LearningError(f"clear level {clear_level:g} must not exceed the threshold {threshold:g}")
        self.view = make_view(view)
        parts = set(str(view).split("+"))
        # rates are in in/s, raw and pairs in inches; a mix of both has no one unit
        self.distance_unit = "in/s" if parts == {"rates"} else "view units" if "rates" in parts else "in"
        self.threshold = float(threshold)
        self.clear_level = float(clear_level)
        self.window = int(window)
        self.slope_window = int(slope_window)
        self.min_dwell = int(min_dwell)
        self.slope_tol = float(slope_tol)
        self.smooth_steps = int(smooth_steps)
        self.level_test = level_test
        # the level the window holds: its lowest distance ("every" above) or its median
        self._level_of = np.min if level_test == "every" else np.median
        self.base_sonars = list(base_sonars)
        self.input_low = None if input_low is None else np.asarray(input_low, dtype=np.float64)
        self.input_high = None if input_high is None else np.asarray(input_high, dtype=np.float64)
        count = len(self.base_sonars) + len(self.key_indices)
        if (self.input_low is None) != (self.input_high is None):
            raise LearningError("monitor input range needs both input_low and input_high, or neither")
        if (
            self.input_low is not None
            and self.input_high is not None
            and (self.input_low.shape != (count,) or self.input_high.shape != (count,))
        ):
            raise LearningError(f"input range must have {count} entries (base sonars then key sensors)")
        self.input_names = (
            list(input_names)
            if input_names
            else ([f"sonar_{i}" for i in self.base_sonars] + [f"key_{i}" for i in self.key_indices])
        )
        if envelope is not None and envelope.low.shape != (count,):
            raise LearningError(f"the monitor's envelope must have {count} entries (base sonars then key sensors)")
        self.envelope = envelope
        self.reset()

    @staticmethod
    def from_calibration(calibration: dict) -> OnlineMonitor:
        return OnlineMonitor(
            calibration["characteristic_vector"],
            calibration["key_indices"],
            calibration["view"],
            threshold=calibration["threshold"],
            window=calibration["window"],
            clear_level=calibration["clear_level"],
            min_dwell=calibration["min_dwell"],
            slope_tol=calibration["slope_tol"],
            # bundles written before the slope window was its own setting fitted over the window
            slope_window=calibration.get("slope_window", calibration["window"]),
            # bundles written before the smoothing: the raw distance
            smooth_steps=calibration.get("smooth_steps", DEFAULT_SMOOTH_STEPS),
            # bundles written before the level test was a setting: every distance above
            level_test=calibration.get("level_test", DEFAULT_LEVEL_TEST),
            input_low=calibration.get("input_low"),
            input_high=calibration.get("input_high"),
            base_sonars=calibration.get("base_sonars", EVERY_OTHER_SONAR),
            input_names=calibration.get("input_names"),
            envelope=InputEnvelopeGuard.from_calibration(calibration.get("envelope")),
        )

    def reset(self) -> None:
        """Forget the history (a new run or episode begins)."""
        history = max(self.window, self.slope_window)
        self._times: deque[float] = deque(maxlen=history)
        self._distances: deque[float] = deque(maxlen=history)
        self._raw: deque[float] = deque(maxlen=self.smooth_steps)
        self._previous: tuple[np.ndarray, float] | None = None
        self._level: float | None = None
        self._step = -1
        self._trend_latch = AlertLatch(self.min_dwell)
        self._range_latch = AlertLatch(self.min_dwell)
        if self.envelope is not None:
            self.envelope.reset()
        #: The distance and key-sensor values of the last update (None before the first), for
        #: the live view's plots.
        self.last_distance: float | None = None
        self.last_key_values: tuple[float, ...] = ()

    @property
    def alerting(self) -> bool:
        """True between a degrading alert and its recovery."""
        return self._trend_latch.alerting

    def update(self, sonar_in_row, t: float | None = None) -> MonitorVerdict | None:
        """Take one 16-sonar reading (inches); return a verdict when something changes."""
        row = np.asarray(sonar_in_row, dtype=np.float64).reshape(1, -1)
        self._step += 1
        now = float(t) if t is not None else float(self._step)
        if self._previous is None:
            values = self.view.compute(row, np.array([now]))[-1]
        else:
            values = self.view.compute(np.vstack([self._previous[0], row]), np.array([self._previous[1], now]))[-1]
        self._previous = (row, now)
        diff = values[self.key_indices] - self.characteristic_vector
        distance = float(np.sqrt(diff @ diff))
        self.last_distance = distance
        self.last_key_values = tuple(float(v) for v in values[self.key_indices])
        self._raw.append(distance)
        self._times.append(now)
        # The trend rule's distance: the trailing mean over smooth_steps (the raw one at 1).
        self._distances.append(sum(self._raw) / len(self._raw))
        times, distances = np.array(self._times), np.array(self._distances)
        slope = _ls_slope(times[-self.slope_window :], distances[-self.slope_window :]) if len(self._times) > 1 else 0.0
        # Both windows full: a slope fitted over fewer steps than its tolerance was set for is noisier.
        full = len(distances) >= max(self.window, self.slope_window)
        self._level = float(self._level_of(distances[-self.window :])) if full else None

        verdict = self._degradation(distance, slope, now)
        inputs = np.concatenate([row[0, self.base_sonars], values[self.key_indices]])
        if verdict is None and self.input_low is not None:
            verdict = self._range(inputs, distance, slope, now)
        if self.envelope is not None:
            # Always fed, so its count of steps outside runs on while another rule speaks; a
            # stretch another rule is reporting (alerted and not yet calm) is not reported twice.
            held = self.envelope.update(inputs)
            if held is not None and verdict is None and not (self._trend_latch.alerting or self._range_latch.alerting):
                verdict = self._outside(
                    ENVELOPE, held, inputs, self.envelope.low, self.envelope.high, distance, slope, now
                )
        return verdict

    def _outside(self, kind, out, inputs, low, high, distance, slope, now) -> MonitorVerdict:
        return MonitorVerdict(
            kind,
            self._step,
            now,
            distance,
            slope,
            self.threshold,
            tuple(self.input_names[i] for i in out),
            tuple(float(inputs[i]) for i in out),
            tuple(float(low[i]) for i in out),
            tuple(float(high[i]) for i in out),
            self.distance_unit,
        )

    def _degradation(self, distance, slope, now):
        fires = self._level is not None and self._level > self.threshold and slope > self.slope_tol
        news = self._trend_latch.step(fires=fires, calm=distance < self.clear_level)
        if news is None:
            return None
        kind = DEGRADING if news == ALERT else RECOVERED
        return MonitorVerdict(kind, self._step, now, distance, slope, self.threshold, distance_unit=self.distance_unit)

    def _range(self, inputs, distance, slope, now):
        outside = (inputs < self.input_low) | (inputs > self.input_high)
        if self._range_latch.step(fires=bool(outside.any()), calm=not outside.any()) == ALERT:
            return self._outside(
                OUT_OF_RANGE, np.flatnonzero(outside), inputs, self.input_low, self.input_high, distance, slope, now
            )
        return None


def replay(
    monitor: OnlineMonitor, sonar_in: np.ndarray, t: np.ndarray | None = None, *, include_recovered: bool = False
) -> list[MonitorVerdict]:
    """Run a recorded stream through the monitor; the alerts (and recoveries if asked)."""
    sonar_in = np.asarray(sonar_in, dtype=np.float64)
    verdicts = []
    for i in range(sonar_in.shape[0]):
        verdict = monitor.update(sonar_in[i], None if t is None else float(t[i]))
        if verdict is not None and (verdict.is_alert or include_recovered):
            verdicts.append(verdict)
    return verdicts


def settled_steps(
    selection: SelectionResult,
    keep: np.ndarray,
    episode: np.ndarray | None = None,
    *,
    return_fraction: float = DEFAULT_RETURN_FRACTION,
) -> np.ndarray:
    """Mask of the kept steps at which the demonstration was *holding* the task.

    A kept step with a flat slope is not always on the path: at the far end of a repositioning
    the person lets the robot roll at a steady distance for a second or three before the
    correction (the apex), and a correction may pause half-way. Those steps are kept (they do
    not move away), but a threshold that counts them sits as far out as the repositionings go.
    So every dropped stretch opens an *excursion* that lasts, through its apex and the
    correction, until the smoothed distance has come back ``return_fraction`` of the way from
    the excursion's peak to the level it began at (or the episode ends). Settled = kept, |slope|
    within the selection's tolerance, and in no excursion. Uses only the recording's own
    distance and the filter's drops, never labels or poses.
    """
    keep = np.asarray(keep, dtype=bool)
    if not 0.0 < return_fraction <= 1.0:
        raise LearningError(f"return_fraction must lie in (0, 1], got {return_fraction:g}")
    smoothed = np.asarray(selection.smoothed, dtype=np.float64)
    episode = np.zeros(keep.size, dtype=np.int64) if episode is None else np.asarray(episode)
    _, episode_end = episode_bounds(episode)
    dropped = ~keep
    new_run = np.concatenate(([True], (dropped[1:] != dropped[:-1]) | (episode[1:] != episode[:-1])))
    run_starts = np.flatnonzero(new_run)
    run_ends = np.concatenate((run_starts[1:], [keep.size]))
    excursion = np.zeros(keep.size, dtype=bool)
    for a, b in zip(run_starts, run_ends, strict=True):
        if not dropped[a]:
            continue
        end = int(episode_end[a])
        # The drop ends where the rise flattens, so its highest point is (about) the apex; if
        # the apex still creeps up, the return level only comes out lower: a longer excursion.
        begin_level = smoothed[a]
        after = smoothed[b:end]
        peak = float(smoothed[a:b].max())
        back_level = peak - return_fraction * (peak - begin_level)
        back = np.flatnonzero(after <= back_level)
        excursion[a : b + (int(back[0]) if back.size else after.size)] = True
    return keep & (np.abs(selection.slope) <= selection.tolerance) & ~excursion


def calibrate_monitor(
    selection: SelectionResult,
    keep: np.ndarray | None = None,
    *,
    demo: DemoArrays | None = None,
    quantile: float = DEFAULT_QUANTILE,
    margin: float = DEFAULT_MARGIN,
    clear_quantile: float = DEFAULT_CLEAR_QUANTILE,
    window: int = DEFAULT_WINDOW,
    min_dwell: int = DEFAULT_MIN_DWELL,
    slope_k: float = DEFAULT_SLOPE_K,
    slope_noise_quantile: float = DEFAULT_SLOPE_NOISE_QUANTILE,
    slope_window: int | None = DEFAULT_SLOPE_WINDOW,
    smooth_steps: int = DEFAULT_SMOOTH_STEPS,
    level_test: str = DEFAULT_LEVEL_TEST,
    range_margin_in: float = 6.0,
    range_margin_fraction: float = 0.1,
    return_fraction: float = DEFAULT_RETURN_FRACTION,
    envelope: bool = True,
    envelope_quantile: float = DEFAULT_ENVELOPE_QUANTILE,
    envelope_margin: float = DEFAULT_ENVELOPE_MARGIN,
    envelope_dwell: int = DEFAULT_ENVELOPE_DWELL,
) -> dict:
    """Monitor settings from the distances of the training steps at which the person held the task.

    threshold = ``quantile`` of the distances of the *settled* steps (see :func:`settled_steps`:
    kept, flat, and not on the way out to or back from a repositioning) x ``margin``; clear
    level = ``clear_quantile`` of them (capped at 0.9 x threshold). With too few settled steps
    the steady kept steps are used instead (``threshold_basis`` says which). With ``demo`` also:
    the slope tolerance (``slope_k`` x the noise sigma, from the ``slope_noise_quantile`` of
    |slope|, of the slopes of the raw distance fitted over ``slope_window`` steps (None: the
    level window) on the same steps, per second, after the trailing mean over ``smooth_steps``
    the monitor will apply; ``level_test`` is stored for
    it and changes nothing here), the per-input training range widened by max(range_margin_in,
    fraction x span), and (``envelope`` true, the default) the envelope rule's bounds: the
    ``envelope_quantile`` and 1 - it of each input over the kept steps, widened by
    ``envelope_margin`` (input units), held ``envelope_dwell`` steps. Without a demo the slope
    tolerance is 0 (the paper's "positive slope") and there is neither range guard nor
    envelope. ``slope_window`` is read back with the level window as its default, and
    ``level_test`` with "every", so bundles without them build the monitor they always did. Keys
    added since the first bundles (``settled_quantiles``, ``threshold_basis``,
    ``settled_steps``) are reports only: the monitor is built from the keys every bundle has.
    """
    keep = selection.keep if keep is None else np.asarray(keep, dtype=bool)
    if keep.shape != selection.distance.shape or not keep.any():
        raise LearningError("monitor calibration needs a keep mask of the selection's length with kept steps")
    if not (0.0 < clear_quantile <= quantile < 1.0) or margin <= 0:
        raise LearningError("need 0 < clear_quantile <= quantile < 1 and margin > 0")
    check_envelope_settings(envelope, envelope_quantile, envelope_margin, envelope_dwell)
    check_smooth_steps(smooth_steps)
    check_level_test(level_test)
    check_slope_noise(slope_k, slope_noise_quantile)
    kept = selection.distance[keep]
    episode = None if demo is None else np.asarray(demo.episode)
    if episode is not None and episode.shape != keep.shape:
        raise LearningError("demonstration and selection differ in length; recompute the selection")
    settled_mask = settled_steps(selection, keep, episode, return_fraction=return_fraction)
    steady_mask = keep & (np.abs(selection.slope) <= selection.tolerance)
    # Too few settled steps to describe the holding (a demonstration that is nearly all
    # repositioning): fall back to the steady steps, then to every kept step.
    least = max(int(window), int(np.ceil(MIN_SETTLED_FRACTION * keep.sum())))
    if settled_mask.sum() >= least:
        basis, basis_mask = "settled", settled_mask
    elif steady_mask.any():
        basis, basis_mask = "steady", steady_mask
    else:
        basis, basis_mask = "kept", keep
    settled = selection.distance[basis_mask]

    def levels(values):
        return {f"q{int(round(q * 100))}": float(np.quantile(values, q)) for q in (0.5, 0.75, 0.9, 0.95, 0.99)}

    threshold = float(np.quantile(settled, quantile) * margin)
    clear_level = min(float(np.quantile(settled, clear_quantile)), 0.9 * threshold)
    calibration = {
        "view": selection.view,
        "key_indices": list(selection.key_indices),
        "key_names": list(selection.key_names),
        "characteristic_vector": selection.characteristic_vector.tolist(),
        "threshold": threshold,
        "clear_level": clear_level,
        "window": int(window),
        "slope_window": int(window if slope_window is None else slope_window),
        "smooth_steps": int(smooth_steps),
        "level_test": level_test,
        "min_dwell": int(min_dwell),
        "slope_tol": 0.0,
        "quantiles": levels(kept),
        "steady_quantiles": levels(selection.distance[steady_mask] if steady_mask.any() else kept),
        "settled_quantiles": levels(settled),
        "threshold_basis": basis,
        "settled_steps": int(basis_mask.sum()),
        "kept_distances": kept.tolist(),
        "settings": {
            "quantile": quantile,
            "margin": margin,
            "clear_quantile": clear_quantile,
            "slope_k": slope_k,
            "slope_noise_quantile": slope_noise_quantile,
            "slope_window": slope_window,
            "smooth_steps": int(smooth_steps),
            "level_test": level_test,
            "range_margin_in": range_margin_in,
            "range_margin_fraction": range_margin_fraction,
            "return_fraction": return_fraction,
            "envelope": envelope,
            "envelope_quantile": envelope_quantile,
            "envelope_margin": envelope_margin,
            "envelope_dwell": envelope_dwell,
        },
    }
    if demo is None:
        return calibration
    if demo.steps != keep.size:
        raise LearningError("demonstration and selection differ in length; recompute the selection")
    start, end = episode_bounds(demo.episode)
    fit = calibration["slope_window"]
    long_enough = (end - start) >= max(window, fit)
    if long_enough.any():
        # Episodes shorter than the windows never fill them on-line either; leave them out.
        idx = np.flatnonzero(long_enough)
        first, last = np.searchsorted(idx, start[idx]), np.searchsorted(idx, end[idx])
        # The distance the rule sees on-line, smoothed as it will be there (a centred mean has
        # the trailing one's noise; only its lag differs).
        distance = selection.distance[idx]
        if smooth_steps > 1:
            distance = moving_average(distance, int(smooth_steps), first, last)
        slopes = window_slopes(distance, np.asarray(demo.t, float)[idx], fit, first, last)
        # The noise of the window slope while holding the task: the slopes of windows that lie
        # wholly in settled stretches (a trend must stand out of that), not the kept steps',
        # whose corrections widen it, nor those reaching into a repositioning. Too few such
        # windows (short stretches, or a slope window longer than them): every settled step's.
        held = whole_windows(basis_mask[idx], np.asarray(demo.episode)[idx], fit)
        calibration["slope_basis"] = "whole windows" if held.sum() >= window else "settled steps"
        if held.sum() < window:
            held = basis_mask[idx]
        calibration["slope_tol"] = calibrate_tolerance(
            slopes[held], "core", slope_k, core_quantile=slope_noise_quantile
        )[0]
    from scoutd.learning.model import PolicyInputs

    inputs = PolicyInputs(selection.view, tuple(selection.key_indices), tuple(selection.key_names))
    values = inputs.compute(demo.sonar_in, demo.t, demo.episode)[keep]
    low, high = values.min(axis=0), values.max(axis=0)
    pad = np.maximum(range_margin_in, range_margin_fraction * (high - low))
    calibration.update(
        input_low=(low - pad).tolist(),
        input_high=(high + pad).tolist(),
        input_names=inputs.names,
        base_sonars=list(inputs.base_sonars),
    )
    if envelope:
        calibration["envelope"] = envelope_from_values(
            values, quantile=envelope_quantile, margin=envelope_margin, dwell=envelope_dwell
        )
    return calibration
