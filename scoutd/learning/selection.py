"""Training-data selection (paper §2.2): keep the steps that move toward the characteristic pose.

Owns: the per-step distance to the characteristic vector, its smoothing (centred moving average,
or a Kalman filter + RTS smoother), the least-squares slope over a centred window that never
crosses an episode boundary, the tolerance calibrated from the data's own slope noise,
the reach of each dropped stretch back to the recorded turn command's onset (``onset_s``,
a swing seen over ``onset_steps`` steps) and the drop of a drive-out an episode's end cut off
(``onset_to_end``),
settling an unsettled ``--view auto`` choice by filtering in both leading candidates
(``drop_separation``), the ``SelectionResult`` that keeps every parameter and intermediate
series, and its JSON sidecar beside the demonstration. Must never: rewrite or open the
demonstration file, read labels to decide (labels are only scored against), or loop in Python
per step on the default path.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from scoutd.durable import atomic_write
from scoutd.learning.characteristic import Characteristic, KeySensorRule, find_characteristic
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.views import InformativeRule, make_view

SIDECAR_SUFFIX = ".selection.json"
SIDECAR_FORMAT = "superscout-selection"
SIDECAR_VERSION = 1
#: Consistency constant that makes the median absolute deviation estimate a Gaussian sigma.
MAD_TO_SIGMA = 1.4826

__all__ = [
    "LearningError",
    "SelectionParams",
    "SelectionResult",
    "select",
    "save_sidecar",
    "load_sidecar",
    "sidecar_path",
    "demo_sha256",
    "episode_bounds",
    "median_step_s",
    "moving_average",
    "window_slopes",
    "kalman_level_slope",
    "calibrate_tolerance",
    "key_distance",
    "score_against_labels",
    "hysteresis_keep",
    "refined_keep",
    "turn_change",
    "extend_to_command_onset",
    "drop_cut_off_drive_outs",
    "turn_command",
    "ONSET_TURN_CHANGE_QUANTILE",
    "ONSET_REFERENCES",
    "drop_separation",
    "SELECTION_METHODS",
    "DEFAULT_SLOPE_WINDOW_S",
]

#: "paper": drop a step when its slope exceeds the tolerance (§2.2 as written). "hysteresis":
#: a drop starts there but lasts while the slope stays above a lower release level, so the slow
#: start and end of a repositioning are dropped with its fast middle. "refined" (default): two
#: passes (``refined_keep``): the stretches of "hysteresis", plus those that climb far however
#: slowly, each then cut to where its slope stays above a fraction of its own peak.
SELECTION_METHODS = ("refined", "hysteresis", "paper")
#: Slope window of each method when ``slope_window_s`` is not given. 3 s for the one-pass rules
#: (their settings were chosen at 3 s, and "paper" stays the paper's baseline); 4 s for
#: "refined", whose second pass narrows the edges the longer window blurs (docs/learning.md).
DEFAULT_SLOPE_WINDOW_S = {"refined": 4.0, "hysteresis": 3.0, "paper": 3.0}
#: "refined" with ``onset_s`` > 0: a change of the turn command over the last ``onset_steps``
#: steps marks a manoeuvre's onset when it is larger than this quantile of the changes over as
#: many steps on the steady steps (kept by the sensor rule, |slope| within the tolerance) of the
#: same demonstration.
ONSET_TURN_CHANGE_QUANTILE = 0.99
#: Which steady steps set that quantile. "clear" (default): those not within ``onset_s`` before a
#: dropped stretch, i.e. outside the windows the reach searches, so the onsets it looks for do not
#: set its own limit. "steady": every steady step (before issue 13 §3's share-40 round: a person
#: who repositions every 3-5 s has more than 1 % of the steady steps at a drive-out's onset, so
#: the 99 % quantile was the onsets' own size and the reach missed a third of them).
ONSET_REFERENCES = ("clear", "steady")


@dataclass(frozen=True)
class SelectionParams:
    """Every knob of the filter; defaults are argued in docs/learning.md."""

    #: "auto" (default): chosen from the recording by view_choice.choose_view, with its reasons
    #: kept in the result's ``extra["view_choice"]``; or a view name such as raw, pairs, raw+rates.
    view: str = "auto"
    # key sensors (characteristic.KeySensorRule): the single most consistent one, as the paper
    # found ("Sonar 4 was the only one falling below the threshold"); measured best on the
    # simulator recordings (docs/learning.md)
    key_mode: str = "count"
    key_ratio: float = 1.5  # mode "relative": x the smallest deviation
    key_fraction: float = 0.5  # mode "median": x the median deviation
    key_threshold: float | None = None
    key_count: int | None = 1
    #: key_mode "named": exactly these sensors of the view. With view "auto" and the default single
    #: key sensor, the choice's key sensor is used this way (view_choice.ViewChoice.key_sensor).
    key_sensor_names: tuple[str, ...] = ()
    bins: int = 20
    # uninformative sonars (views.InformativeRule)
    no_echo_fraction: float = 0.95
    constant_tol_in: float = 0.0
    derived_exclude: str = "any"
    # smoothing of the distance series
    smoothing: str = "moving_average"  # or "kalman" or "none"
    smooth_window_s: float = 0.5  # centred; truncated at episode edges
    kalman_q: float = 4.0  # white-noise "acceleration" of the distance, in^2/s^3
    kalman_r: float | None = None  # measurement variance in^2; None = from the data
    # slope
    #: Centred; shifted inward at episode edges. None = the method's (DEFAULT_SLOPE_WINDOW_S).
    slope_window_s: float | None = None
    slope_source: str = "window"  # or "kalman" (the smoother's slope state)
    #: Window lengths in steps; None = from the seconds above and the demonstration's median
    #: step time, so a different control rate filters the same. A result records the steps used.
    smooth_window: int | None = None
    slope_window: int | None = None
    # tolerance on the slope, inches of distance per second
    tolerance: float | None = None  # None = calibrated from the data
    tolerance_method: str = "core"  # or "mad" or "quantile"
    tolerance_k: float = 1.25
    core_quantile: float = 0.25  # quantile of |slope| that estimates the noise (method "core")
    tolerance_quantile: float = 0.5  # of the positive slopes (method "quantile")
    # how a dropped stretch is decided from the slope (SELECTION_METHODS)
    method: str = "refined"
    #: Release level of "hysteresis" and "refined", x the slope-noise sigma (never above the
    #: tolerance): 0.25 with the nearest-echo views, chosen on seeds 1-6 of both tasks and both
    #: persons by the worst of precision and recall (docs/learning.md).
    release_k: float = 0.25
    #: "refined", first pass: a stretch whose slope never reaches the tolerance is still dropped
    #: when its smoothed distance climbs at least this fraction of the median climb of the
    #: stretches that do (a slow drive-out by a person whose slopes are all gentle). 0 = off.
    rise_fraction: float = 0.25
    #: "refined", second pass: each dropped stretch keeps only the steps around its steepest one
    #: whose slope stays above this fraction of that peak (the window's blur at the edges goes).
    peak_fraction: float = 0.2
    #: "refined": each dropped stretch starts this much earlier, seconds. The key sonar refreshes
    #: about once a second, so it shows the start of a drive-out late (0.5 s on average).
    lead_s: float = 0.2
    #: "refined", third pass, beyond the paper (it filters on sensor readings only): each dropped
    #: stretch reaches back to the most recent abrupt change of the recorded turn command
    #: (``turn_change`` above ``ONSET_TURN_CHANGE_QUANTILE`` of the steady steps' changes) at most
    #: this many seconds before it. The person swings the stick when a drive-out begins, and the
    #: robot turns for up to 1.5 s before the nearest echo moves. 0 = off (sensors only).
    #: 1.5 s was chosen on seeds 1-6 (worst of the eight figures 0.899 -> 0.909; docs/learning.md).
    onset_s: float = 1.5
    #: The steady steps whose turn changes set the onset limit (``ONSET_REFERENCES``).
    onset_reference: str = "clear"
    #: The steps over which a change of the turn command counts toward an onset: 1 = from one
    #: step to the next (before issue 13 §3's drive-out-brisk round); more sees a swing the
    #: person spreads over a few steps, each step's part of it under the limit. The limit is the
    #: same quantile of the reference steps' changes over as many steps, and a swing's onset is
    #: the first step of it that moves the stick its way by half its mean step (``_latest_onsets``).
    #: 2 was chosen on seeds 1-6 (worst of the eight figures 0.9083 -> 0.9086; 3: 0.9084,
    #: 4: 0.9059, 5: 0.9071; docs/learning.md).
    onset_steps: int = 2
    #: A drive-out the recording cut off before the sensors saw it: a swing of the turn command
    #: within ``onset_s`` of an episode's end, with no drop after it, that took the stick away
    #: from the steady command and holds it there at the end, is dropped from its onset to the end
    #: (``drop_cut_off_drive_outs``). False = off. On seeds 1-6 it drops 13 steps at 2 episode
    #: ends, all labelled (worst figure unchanged; docs/learning.md).
    onset_to_end: bool = True
    #: At an episode's first and last half-window the slope window is cut to the episode, but
    #: to no less than this fraction of its length (then it shifts inward). 1 = it always shifts
    #: whole (before issue 13 §1 again): a drive-out begun in an episode's last 2 s then shared the
    #: slope of a window that was mostly steady and was missed. 0.75 was chosen on seeds 1-6
    #: (worst of the eight figures 0.894 -> 0.899; 0.6: 0.898, 0.5: 0.898; docs/learning.md).
    edge_window_fraction: float = 0.75

    def __post_init__(self) -> None:
        if self.method not in SELECTION_METHODS:
            raise LearningError(f"method must be one of {', '.join(SELECTION_METHODS)}, got {self.method!r}")
        if not self.release_k >= 0.0:
            raise LearningError(f"release_k must be >= 0, got {self.release_k}")
        if not 0.0 <= self.rise_fraction <= 1.0:
            raise LearningError(f"rise_fraction must be in [0, 1], got {self.rise_fraction}")
        if not 0.0 <= self.peak_fraction < 1.0:
            raise LearningError(f"peak_fraction must be in [0, 1), got {self.peak_fraction}")
        if not 0.0 < self.edge_window_fraction <= 1.0:
            raise LearningError(
                f"edge_window_fraction must be in (0, 1] (the share of the slope window kept at an "
                f"episode's edges), got {self.edge_window_fraction}"
            )
        if not self.lead_s >= 0.0:
            raise LearningError(f"lead_s must be >= 0 s, got {self.lead_s}")
        if not (self.onset_s >= 0.0 and np.isfinite(self.onset_s)):
            raise LearningError(
                f"onset_s must be a number of seconds, 0 or more (how far a drop may reach back to the turn "
                f"command's onset; 0 turns it off), got {self.onset_s}"
            )
        whole = isinstance(self.onset_steps, (int, np.integer)) and not isinstance(self.onset_steps, bool)
        if not (whole and self.onset_steps >= 1):
            raise LearningError(
                f"onset_steps must be a whole number of steps, 1 or more (the steps over which a change of the "
                f"turn command counts toward an onset; 1 = from one step to the next), got {self.onset_steps!r}"
            )
        if not isinstance(self.onset_to_end, (bool, np.bool_)):
            raise LearningError(
                f"onset_to_end must be true or false (whether a swing of the turn command held to an episode's "
                f"end is dropped to the end; false turns it off), got {self.onset_to_end!r}"
            )
        if self.onset_reference not in ONSET_REFERENCES:
            raise LearningError(
                f"onset_reference must be one of {', '.join(ONSET_REFERENCES)} (the steady steps that set the "
                f"turn command's onset limit), got {self.onset_reference!r}"
            )
        if self.smoothing not in ("moving_average", "kalman", "none"):
            raise LearningError(f"smoothing must be moving_average, kalman or none, got {self.smoothing!r}")
        if self.slope_source not in ("window", "kalman"):
            raise LearningError(f"slope_source must be window or kalman, got {self.slope_source!r}")
        if self.slope_source == "kalman" and self.smoothing != "kalman":
            raise LearningError("slope_source='kalman' needs smoothing='kalman'")
        if self.smooth_window is not None and self.smooth_window < 1:
            raise LearningError(f"smooth_window must be >= 1 step, got {self.smooth_window}")
        if self.slope_window is not None and self.slope_window < 2:
            raise LearningError(f"slope_window must be >= 2 steps to fit a line, got {self.slope_window}")
        if not self.smooth_window_s >= 0.0:
            raise LearningError(f"smooth_window_s must be >= 0 s, got {self.smooth_window_s}")
        if self.slope_window_s is not None and not self.slope_window_s > 0.0:
            raise LearningError(f"slope_window_s must be > 0 s, got {self.slope_window_s}")
        if not self.tolerance_k >= 0.0:
            raise LearningError(f"tolerance_k must be >= 0, got {self.tolerance_k}")
        if self.tolerance_method not in ("core", "mad", "quantile"):
            raise LearningError(f"tolerance_method must be core, mad or quantile, got {self.tolerance_method!r}")
        if not 0.0 < self.core_quantile < 1.0:
            raise LearningError(f"core_quantile must be in (0, 1), got {self.core_quantile}")
        if self.tolerance is not None and self.tolerance < 0:
            raise LearningError(f"tolerance must be >= 0 in/s, got {self.tolerance}")
        if not 0.0 < self.tolerance_quantile < 1.0:
            raise LearningError(f"tolerance_quantile must be in (0, 1), got {self.tolerance_quantile}")
        if self.kalman_q <= 0 or (self.kalman_r is not None and self.kalman_r <= 0):
            raise LearningError("kalman_q and kalman_r must be > 0")

    def in_steps(self, step_s: float) -> SelectionParams:
        """These parameters with both windows in steps for a step time of ``step_s`` seconds.

        A window of W seconds spans round(W / step_s) steps, made odd (rounding up) so that it
        is centred on its step; windows already given in steps are kept.
        """

        def steps(seconds: float, least: int) -> int:
            count = max(least, int(round(seconds / step_s)))
            return count if count % 2 else count + 1

        return replace(
            self,
            smooth_window=self.smooth_window or steps(self.smooth_window_s, 1),
            slope_window=self.slope_window or steps(self.slope_window_seconds, 2),
        )

    @property
    def slope_window_seconds(self) -> float:
        """The slope window in seconds: the one given, else the method's default."""
        return DEFAULT_SLOPE_WINDOW_S[self.method] if self.slope_window_s is None else self.slope_window_s

    def window_steps(self) -> tuple[int, int]:
        """(smoothing, slope) windows in steps, once both are in steps (see ``in_steps``)."""
        if self.smooth_window is None or self.slope_window is None:
            raise LearningError("the selection windows are still in seconds: convert them with in_steps first")
        return self.smooth_window, self.slope_window

    def key_rule(self) -> KeySensorRule:
        return KeySensorRule(
            mode=self.key_mode,
            relative_ratio=self.key_ratio,
            median_fraction=self.key_fraction,
            threshold=self.key_threshold,
            k=self.key_count,
            bins=self.bins,
            names=tuple(self.key_sensor_names),
        )

    def informative_rule(self) -> InformativeRule:
        return InformativeRule(
            no_echo_fraction=self.no_echo_fraction, constant_tol_in=self.constant_tol_in, derived=self.derived_exclude
        )


@dataclass
class SelectionResult:
    """Everything the filter computed, so a mask can be explained and reproduced."""

    params: dict
    view: str
    sensor_names: list[str]
    deviations: np.ndarray
    uninformative: np.ndarray
    key_indices: list[int]
    key_names: list[str]
    key_cut: float
    characteristic_vector: np.ndarray
    distance: np.ndarray  # (T,) inches (view units)
    smoothed: np.ndarray  # (T,)
    slope: np.ndarray  # (T,) per second
    keep: np.ndarray  # (T,) bool
    tolerance: float
    slope_noise: float  # robust sigma of the slope distribution around zero
    episode_ids: list[int]
    episode_kept_fraction: dict[int, float]
    data_sha256: str
    source: str = ""
    scores: dict | None = None  # precision/recall of dropped steps vs labels, if labelled
    extra: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.keep.shape[0])

    @property
    def kept_fraction(self) -> float:
        return float(self.keep.mean()) if self.steps else 0.0

    def to_json_dict(self) -> dict:
        out = {"format": SIDECAR_FORMAT, "format_version": SIDECAR_VERSION}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif f.name == "episode_kept_fraction":
                value = {str(k): v for k, v in value.items()}
            out[f.name] = value
        return out

    @staticmethod
    def from_json_dict(data: dict, where: str = "sidecar") -> SelectionResult:
        if data.get("format") != SIDECAR_FORMAT or data.get("format_version") != SIDECAR_VERSION:
            raise LearningError(
                f"{where}: not a selection sidecar of format {SIDECAR_FORMAT} v{SIDECAR_VERSION}; "
                "re-run the selection to regenerate it"
            )
        arrays = {
            "deviations": float,
            "characteristic_vector": float,
            "distance": float,
            "smoothed": float,
            "slope": float,
            "keep": bool,
            "uninformative": bool,
        }
        kwargs: dict[str, Any] = {}
        try:
            for f in fields(SelectionResult):
                value: Any = data[f.name] if f.name not in ("source", "scores", "extra") else data.get(f.name)
                if f.name in arrays:
                    value = np.asarray(value, dtype=arrays[f.name])
                elif f.name == "episode_kept_fraction":
                    value = {int(k): float(v) for k, v in value.items()}
                kwargs[f.name] = value
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise LearningError(f"{where}: sidecar is incomplete or malformed ({exc}); re-run the selection") from exc
        kwargs["extra"] = kwargs["extra"] or {}
        kwargs["source"] = kwargs["source"] or ""
        return SelectionResult(**kwargs)


# --- series helpers (all vectorised; windows never cross an episode boundary) -------------


def episode_bounds(episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step: index of the first step of its episode run and one past its last."""
    episode = np.asarray(episode)
    steps = episode.shape[0]
    change = np.flatnonzero(episode[1:] != episode[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [steps]))
    run = np.repeat(np.arange(starts.size), ends - starts)
    return starts[run], ends[run]


def moving_average(values: np.ndarray, window: int, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Centred moving average; near an episode edge it averages only the steps inside."""
    half_before = (window - 1) // 2
    half_after = window - 1 - half_before
    index = np.arange(values.shape[0])
    lo = np.maximum(index - half_before, start)
    hi = np.minimum(index + half_after + 1, end)
    csum = np.concatenate(([0.0], np.cumsum(values, dtype=np.float64)))
    return (csum[hi] - csum[lo]) / (hi - lo)


def window_slopes(
    values: np.ndarray, t: np.ndarray, window: int, start: np.ndarray, end: np.ndarray, least: int | None = None
) -> np.ndarray:
    """Least-squares slope (units per second) over a centred window of ``window`` steps.

    At episode edges the centred window is cut to the episode, but never below ``least`` steps
    (default ``window``): below that it shifts inward, so the first and last steps of each
    episode share the slope of the nearest window of ``least`` steps that fits; a window shrinking
    to the edge would fit a line through one point there. The caller makes sure every episode
    holds at least ``window`` steps.

    Window sums come from prefix sums (O(T), no (T, window) gather), time taken relative to its
    episode's first step; the result matches a per-window centred fit to ~1e-10 in/s.
    """
    values = np.asarray(values, dtype=np.float64)
    index = np.arange(values.shape[0])
    least = window if least is None else min(max(int(least), 2), window)
    lo = np.maximum(index - (window - 1) // 2, start)
    hi = np.minimum(index - (window - 1) // 2 + window, end)
    hi = np.minimum(np.maximum(hi, lo + least), end)  # at an episode's start: at least ``least``
    lo = np.maximum(np.minimum(lo, hi - least), start)  # at its end
    count = (hi - lo).astype(np.float64)
    x = np.asarray(t, dtype=np.float64) - np.asarray(t, dtype=np.float64)[start]

    def window_sum(series: np.ndarray) -> np.ndarray:
        # Extended precision for the running sums only: a window's sum is a difference of two
        # prefixes ~1e9 apart, which in float64 would cost ~1e-7 in/s of slope.
        prefix = np.zeros(series.shape[0] + 1, dtype=np.longdouble)
        np.cumsum(series, dtype=np.longdouble, out=prefix[1:])
        return (prefix[hi] - prefix[lo]).astype(np.float64)

    sx, sy = window_sum(x), window_sum(values)
    mean_x, mean_y = sx / count, sy / count
    sxx = window_sum(x * x) - sx * mean_x
    sxy = window_sum(x * values) - sx * mean_y
    if np.any(sxx <= 1e-12 * np.maximum(1.0, mean_x * mean_x) * count):
        bad = int(np.flatnonzero(sxx <= 1e-12 * np.maximum(1.0, mean_x * mean_x) * count)[0])
        raise LearningError(f"timestamps do not advance inside the slope window at step {bad}: check t")
    return sxy / sxx


def robust_noise_sigma(values: np.ndarray) -> float:
    """Gaussian-equivalent sigma of a series' step-to-step noise (MAD of first differences)."""
    if values.size < 2:
        return 0.0
    return float(MAD_TO_SIGMA * np.median(np.abs(np.diff(values))) / np.sqrt(2.0))


def kalman_level_slope(
    values: np.ndarray, t: np.ndarray, start: np.ndarray, end: np.ndarray, q: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Level and slope of the distance by a constant-velocity Kalman filter + RTS smoother.

    State (level, slope per second); process noise is white "acceleration" of spectral density
    ``q``; ``r`` is the measurement variance. Run per episode, so nothing leaks across. Uses
    filterpy's update-first ordering so that F[k] maps step k to k+1 in both the filter and
    the smoother (filterpy's predict-first ordering would shift F by one step between them).
    """
    from filterpy.kalman import KalmanFilter

    level = np.empty_like(values)
    slope = np.empty_like(values)
    for s in np.unique(start):
        e = int(end[s])
        z = values[s:e]
        dt = np.diff(t[s:e], append=t[e - 1] + (t[e - 1] - t[s]) / max(e - s - 1, 1))
        fs = np.zeros((e - s, 2, 2))
        fs[:, 0, 0] = fs[:, 1, 1] = 1.0
        fs[:, 0, 1] = dt
        qs = np.empty((e - s, 2, 2))
        qs[:, 0, 0] = q * dt**3 / 3.0
        qs[:, 0, 1] = qs[:, 1, 0] = q * dt**2 / 2.0
        qs[:, 1, 1] = q * dt
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([z[0], 0.0])
        kf.P = np.diag([r, 1e4])
        kf.H = np.array([[1.0, 0.0]])
        kf.R = np.array([[r]])
        means, covs, _, _ = kf.batch_filter(z, Fs=list(fs), Qs=list(qs), update_first=True)
        smoothed, _, _, _ = kf.rts_smoother(means, covs, Fs=list(fs), Qs=list(qs))
        level[s:e] = smoothed[:, 0]
        slope[s:e] = smoothed[:, 1]
    return level, slope


def _half_normal_quantile(q: float) -> float:
    """z such that P(|N(0,1)| <= z) = q, i.e. the (1+q)/2 quantile of the standard normal."""
    from statistics import NormalDist

    return NormalDist().inv_cdf((1.0 + q) / 2.0)


def calibrate_tolerance(
    slopes: np.ndarray, method: str = "core", k: float = 3.0, core_quantile: float = 0.25, quantile: float = 0.5
) -> tuple[float, float]:
    """(tolerance, noise sigma) from the slope distribution itself.

    The slopes of a demonstration are a sharp peak of noise around zero (steady steps) plus
    broad tails (repositioning > 0, corrections < 0). Each method estimates the sigma of that
    peak and sets tolerance = k x sigma, except "quantile":
    "core" (default): the ``core_quantile`` of |slope| over the same quantile of a half-normal
    (right while about 1.5 x that fraction of the steps is steady); "mad": 1.4826 x median
    |slope| (needs most steps steady); "quantile": tolerance = that quantile of the positive
    slopes.
    """
    slopes = np.asarray(slopes, dtype=np.float64)
    absolute = np.abs(slopes)
    if method == "mad":
        sigma = float(MAD_TO_SIGMA * np.median(absolute))
    else:
        sigma = float(np.quantile(absolute, core_quantile) / _half_normal_quantile(core_quantile))
    if method != "quantile":
        return k * sigma, sigma
    positive = slopes[slopes > 0]
    return (float(np.quantile(positive, quantile)) if positive.size else 0.0), sigma


def _slope_runs(slope: np.ndarray, release: float, episode: np.ndarray):
    """The stretches of steps on one side of ``release``, never across an episode boundary:
    per step whether its slope is above, whether it starts an episode and a stretch, and its
    stretch's index; per stretch its first step and its peak slope. ``slope`` is not empty."""
    above = slope > release
    new_episode = _new_episode(episode)
    new_run = new_episode | np.concatenate(([False], above[1:] != above[:-1]))
    firsts = np.flatnonzero(new_run)
    run = np.cumsum(new_run) - 1
    peak = np.maximum.reduceat(slope, firsts)
    return above, new_episode, new_run, firsts, run, peak


def hysteresis_keep(slope: np.ndarray, tolerance: float, release: float, episode: np.ndarray) -> np.ndarray:
    """Keep mask: drop each stretch whose slope stays above ``release`` and somewhere exceeds
    ``tolerance``; stretches never cross an episode boundary. ``release`` >= ``tolerance`` is
    the paper's plain threshold."""
    slope = np.asarray(slope, dtype=np.float64)
    if slope.size == 0:
        return np.ones(0, dtype=bool)
    above, _, _, _, run, peak = _slope_runs(slope, min(release, tolerance), np.asarray(episode))
    return ~(above & (peak[run] > tolerance))


def refined_keep(
    slope: np.ndarray,
    smoothed: np.ndarray,
    tolerance: float,
    release: float,
    episode: np.ndarray,
    *,
    rise_fraction: float = 0.25,
    peak_fraction: float = 0.2,
    lead_steps: int = 0,
    turn: np.ndarray | None = None,
    reach_steps: int = 0,
    onset_reference: str = "clear",
    change_steps: int = 1,
    to_end: bool = False,
) -> np.ndarray:
    """Keep mask of the two-pass rule ("refined"); stretches never cross an episode boundary.

    First pass: the stretches whose slope stays above ``release`` (as ``hysteresis_keep``). One
    is a repositioning when its slope somewhere exceeds ``tolerance``, or when its smoothed
    distance climbs (max - min over the stretch) at least ``rise_fraction`` x the median climb
    of those confirmed by the slope. The climb needs no noise estimate, so a person whose
    repositionings are all gentle, and whose slope noise is overestimated, loses none of them.
    Second pass: each repositioning keeps only the run of steps around its steepest one whose
    slope exceeds ``peak_fraction`` x that peak, and starts ``lead_steps`` earlier (inside its
    episode). Third pass (the turn command ``turn`` given and ``reach_steps`` > 0): each stretch
    reaches back to the turn command's onset (``extend_to_command_onset``; a change over
    ``change_steps`` steps), the limit set by the steady steps ``onset_reference`` names
    (``ONSET_REFERENCES``); with ``to_end``, a late swing at an episode's end that the person
    still holds there is dropped to the end too (``drop_cut_off_drive_outs``). With
    rise_fraction 0, peak_fraction 0, lead 0 and no third pass this is ``hysteresis_keep``.
    """
    slope = np.asarray(slope, dtype=np.float64)
    smoothed = np.asarray(smoothed, dtype=np.float64)
    steps = slope.size
    if steps == 0:
        return np.ones(0, dtype=bool)
    episode = np.asarray(episode)
    above, new_episode, new_run, firsts, run, peak = _slope_runs(slope, min(release, tolerance), episode)
    climb = np.maximum.reduceat(smoothed, firsts) - np.minimum.reduceat(smoothed, firsts)
    is_up = above[firsts]
    repositioning = is_up & (peak > tolerance)
    if rise_fraction > 0.0 and repositioning.any():
        repositioning |= is_up & (climb >= rise_fraction * float(np.median(climb[repositioning])))
    if peak_fraction > 0.0:
        # The run of steps above the cut that holds the stretch's steepest step (its first, on a tie).
        high = above & (slope > peak_fraction * peak[run])
        new_part = np.concatenate(([True], high[1:] != high[:-1])) | new_run
        part = np.cumsum(new_part) - 1
        steepest = np.flatnonzero(above & (slope == peak[run]))
        runs_of, first_at = np.unique(run[steepest], return_index=True)
        steepest_part = np.full(firsts.size, -1)
        steepest_part[runs_of] = part[steepest[first_at]]
        dropped = repositioning[run] & high & (part == steepest_part[run])
    else:
        dropped = repositioning[run] & above
    if lead_steps > 0 and dropped.any():
        dropped |= _steps_before_drops(dropped, lead_steps, episode)
    if turn is not None and reach_steps > 0 and dropped.any():
        turn = np.asarray(turn, dtype=np.float64)
        changes = _turn_change(turn, episode, change_steps)
        steady = ~dropped & (np.abs(slope) <= tolerance)
        if onset_reference == "clear":
            steady &= ~_steps_before_drops(dropped, reach_steps, episode)
            if to_end:  # the end rule searches each episode's last reach_steps too
                steady &= ~_steps_before_ends(reach_steps, episode)
        if steady.any():
            limit = float(np.quantile(changes[steady], ONSET_TURN_CHANGE_QUANTILE))
            onsets = _latest_onsets(changes, limit, change_steps, episode, turn)
            dropped = _reach_to_onsets(dropped, onsets, reach_steps, episode)
            if to_end:
                centre = float(np.median(turn[steady]))  # the steady command
                dropped = _drop_to_ends(dropped, turn, onsets, limit, reach_steps, episode, centre)
    return ~dropped


def _new_episode(episode: np.ndarray) -> np.ndarray:
    """Per step: True where an episode begins."""
    return np.concatenate(([True], episode[1:] != episode[:-1]))


def _stretch_begins(dropped: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """The first step of each dropped stretch (a stretch never crosses an episode boundary)."""
    return np.flatnonzero(dropped & (_new_episode(episode) | ~np.concatenate(([False], dropped[:-1]))))


def whole_windows(mask: np.ndarray, episode: np.ndarray, window: int) -> np.ndarray:
    """Per step: True where ``mask`` holds over the whole centred window of ``window`` steps
    around it (as ``window_slopes`` centres it), within one stretch of ``mask`` that never
    crosses an episode boundary."""
    mask = np.asarray(mask, dtype=bool)
    episode = np.asarray(episode)
    out = np.zeros(mask.shape, dtype=bool)
    if not mask.any():
        return out
    begins = _stretch_begins(mask, episode)
    starts_here = np.zeros(mask.shape, dtype=bool)
    starts_here[begins] = True
    stretch = np.cumsum(starts_here) - 1  # per step: the stretch begun last at or before it (-1: none)
    # Summed from one stretch's first step to the next one's, the steps between are False.
    lengths = np.add.reduceat(mask.astype(np.int64), begins)
    before, after = (window - 1) // 2, window - 1 - (window - 1) // 2
    position = np.arange(mask.size) - begins[np.maximum(stretch, 0)]
    inside = mask & (position >= before) & (lengths[np.maximum(stretch, 0)] - 1 - position >= after)
    out[inside] = True
    return out


def _marked(firsts: np.ndarray, stops: np.ndarray, steps: int) -> np.ndarray:
    """Per step: True inside any interval [first, stop) (the intervals may overlap)."""
    change = np.zeros(steps + 1, dtype=np.int64)
    np.add.at(change, firsts, 1)
    np.add.at(change, stops, -1)
    return np.cumsum(change[:-1]) > 0


def _steps_before_drops(dropped: np.ndarray, width: int, episode: np.ndarray) -> np.ndarray:
    """The up to ``width`` steps before each dropped stretch, inside its episode."""
    begins = _stretch_begins(dropped, episode)
    episode_start, _ = episode_bounds(episode)
    return _marked(np.maximum(begins - width, episode_start[begins]), begins, dropped.size)


def _steps_before_ends(width: int, episode: np.ndarray) -> np.ndarray:
    """Each episode's last ``width`` steps (all of a shorter one)."""
    episode_start, episode_end = episode_bounds(episode)
    return np.arange(episode.size) >= np.maximum(episode_end - width, episode_start)


def turn_command(cmd: np.ndarray) -> np.ndarray:
    """Per step: the turn command, right minus left wheel command, in the command's units."""
    cmd = np.asarray(cmd, dtype=np.float64)
    return cmd[:, 0] - cmd[:, 1] if cmd.shape[0] else np.zeros(0)


def _turn_change(turn: np.ndarray, episode: np.ndarray, steps: int) -> np.ndarray:
    episode = np.asarray(episode)
    if turn.size == 0:
        return np.zeros(0)
    episode_start, _ = episode_bounds(episode)
    return np.abs(turn - turn[np.maximum(np.arange(turn.size) - steps, episode_start)])


def turn_change(cmd: np.ndarray, episode: np.ndarray, steps: int = 1) -> np.ndarray:
    """Per step: how much the turn command (``turn_command``) changed over the last ``steps``
    steps (since the episode's first step, nearer its start), in the command's units; 0 at each
    episode's first step."""
    return _turn_change(turn_command(cmd), episode, steps)


def _latest_onsets(
    turn_changes: np.ndarray, limit: float, change_steps: int, episode: np.ndarray, turn: np.ndarray | None = None
) -> np.ndarray:
    """Per step i: the onset of the latest swing of the turn command at or before i, -1 if none.

    A swing is a chain of steps whose change over ``change_steps`` steps (``turn_changes``)
    exceeds ``limit``, each less than ``change_steps`` after the one before in the same episode
    (their windows overlap). Its onset is the first step of its first window (inside the
    episode) that moves the turn command ``turn`` the window's way by at least half the
    window's mean step, else that window's last step: where the stick began to move, not the
    steady steps the window also spans. With one step a swing is a single step, its own onset
    (and ``turn`` is not needed)."""
    episode = np.asarray(episode)
    jumps = np.flatnonzero(np.asarray(turn_changes) > limit)
    latest = np.full(episode.size, -1)
    if jumps.size == 0:
        return latest
    new_chain = np.concatenate(([True], (np.diff(jumps) >= change_steps) | (episode[jumps[1:]] != episode[jumps[:-1]])))
    firsts = jumps[new_chain][np.cumsum(new_chain) - 1]
    if change_steps > 1:
        if turn is None:
            raise LearningError("a turn change over more than one step needs the turn command too, to find its onset")
        turn = np.asarray(turn, dtype=np.float64)
        episode_start, _ = episode_bounds(episode)
        lo = np.maximum(firsts - change_steps, episode_start[firsts])  # the step before each window
        swing = turn[firsts] - turn[lo]
        least = np.abs(swing) / (2.0 * change_steps)
        onset = firsts.copy()
        found = np.zeros(firsts.size, dtype=bool)
        for offset in range(1, change_steps + 1):  # a few steps, each over every swing at once
            at = np.minimum(lo + offset, firsts)
            moves = ~found & (at > lo) & (np.sign(swing) * (turn[at] - turn[at - 1]) >= least)
            onset[moves], found = at[moves], found | moves
        firsts = onset
    latest[jumps] = firsts
    return np.maximum.accumulate(latest)


def extend_to_command_onset(
    dropped: np.ndarray,
    turn_changes: np.ndarray,
    limit: float,
    reach_steps: int,
    episode: np.ndarray,
    change_steps: int = 1,
    turn: np.ndarray | None = None,
) -> np.ndarray:
    """``dropped`` with each stretch begun at step b reaching back to the onset j of the latest
    swing of the turn command before b (``_latest_onsets``: its change over ``change_steps``
    steps, ``turn_changes``, above ``limit``), when j lies in [b - reach_steps, b) of b's episode
    and no step from j on is dropped already: steps j .. b-1 are dropped too. A stretch with no
    such swing before it is left as it is. With ``change_steps`` 1, j is the latest step whose
    change from the step before exceeds the limit; more needs the turn command ``turn`` too."""
    episode = np.asarray(episode)
    onsets = _latest_onsets(turn_changes, limit, change_steps, episode, turn)
    return _reach_to_onsets(np.asarray(dropped, dtype=bool), onsets, reach_steps, episode)


def drop_cut_off_drive_outs(
    dropped: np.ndarray,
    turn: np.ndarray,
    turn_changes: np.ndarray,
    limit: float,
    reach_steps: int,
    episode: np.ndarray,
    change_steps: int = 1,
    centre: float = 0.0,
) -> np.ndarray:
    """``dropped`` with each drive-out the recording cut off dropped: in an episode whose last
    step e is not dropped, the steps from the onset j of the latest swing of the turn command
    ``turn`` (as ``extend_to_command_onset`` finds it) to e, when j lies within the last
    ``reach_steps`` steps, no step from j on is dropped, and the swing took the stick away from
    the steady command ``centre`` and holds it there at e: |turn[e] - centre| exceeds
    |turn[j - 1] - centre| by more than ``limit`` (a swing back toward it, a correction, is
    not a drive-out). The sensors never saw this drive-out (the episode ended before the echo
    moved), so no stretch begins after it to reach back from."""
    episode = np.asarray(episode)
    turn = np.asarray(turn, dtype=np.float64)
    onsets = _latest_onsets(turn_changes, limit, change_steps, episode, turn)
    return _drop_to_ends(np.asarray(dropped, dtype=bool), turn, onsets, limit, reach_steps, episode, float(centre))


def _reach_to_onsets(dropped: np.ndarray, onsets: np.ndarray, reach_steps: int, episode: np.ndarray) -> np.ndarray:
    begins = _stretch_begins(dropped, episode)
    begins = begins[~_new_episode(episode)[begins]]
    if begins.size == 0:
        return dropped
    return dropped | _reached(dropped, onsets[begins - 1], begins, reach_steps, episode)


def _drop_to_ends(
    dropped: np.ndarray,
    turn: np.ndarray,
    onsets: np.ndarray,
    limit: float,
    reach_steps: int,
    episode: np.ndarray,
    centre: float,
) -> np.ndarray:
    """``drop_cut_off_drive_outs`` with the onsets found; ``centre`` the steady command."""
    if dropped.size == 0:
        return dropped
    ends = np.flatnonzero(np.concatenate((episode[1:] != episode[:-1], [True])))
    onset = onsets[ends]
    ends, onset = ends[(onset >= 0) & ~dropped[ends]], onset[(onset >= 0) & ~dropped[ends]]
    if ends.size == 0:
        return dropped
    # the command before the swing: the step before its onset, or the onset at an episode's start
    before = np.where(_new_episode(episode)[onset], onset, np.maximum(onset - 1, 0))
    held = np.abs(turn[ends] - centre) - np.abs(turn[before] - centre) > limit
    return dropped | _reached(dropped, onset[held], ends[held] + 1, reach_steps, episode)


def _reached(dropped: np.ndarray, onset: np.ndarray, stops: np.ndarray, reach_steps: int, episode: np.ndarray):
    """Per step: inside [onset, stop) for each onset in stop - 1's episode, at most
    ``reach_steps`` before stop, with no dropped step in [onset, stop)."""
    index = np.arange(dropped.size)
    last_dropped = np.maximum.accumulate(np.where(dropped, index, -1))
    episode_start, _ = episode_bounds(episode)
    ok = (onset >= episode_start[stops - 1]) & (stops - onset <= reach_steps) & (last_dropped[stops - 1] < onset)
    return _marked(onset[ok], stops[ok], dropped.size)


def key_distance(values: np.ndarray, key_indices, characteristic_vector: np.ndarray) -> np.ndarray:
    """Euclidean distance v(t) between key-sensor readings and the characteristic vector."""
    diff = values[:, list(key_indices)] - np.asarray(characteristic_vector)[None, :]
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


def score_against_labels(keep: np.ndarray, label: np.ndarray) -> dict:
    """Precision and recall of the dropped steps against "repositioning" labels."""
    dropped = ~np.asarray(keep, dtype=bool)
    truth = np.asarray(label, dtype=bool)
    hits = int(np.sum(dropped & truth))
    precision = hits / int(dropped.sum()) if dropped.any() else 1.0
    recall = hits / int(truth.sum()) if truth.any() else 1.0
    return {
        "precision": precision,
        "recall": recall,
        "dropped": int(dropped.sum()),
        "labelled_repositioning": int(truth.sum()),
        "true_drops": hits,
    }


def demo_sha256(demo: DemoArrays) -> str:
    """Hash of what the filter and trainer read (sonar, commands, episodes, time)."""
    digest = hashlib.sha256()
    for name, dtype in (("sonar_in", np.float64), ("cmd", np.float64), ("episode", np.int64), ("t", np.float64)):
        array = np.ascontiguousarray(getattr(demo, name), dtype=dtype)
        digest.update(f"{name}{array.shape}".encode())
        digest.update(array.data.cast("B"))  # the buffer itself: no copy
    return digest.hexdigest()


# --- the method ---------------------------------------------------------------------------


def median_step_s(demo: DemoArrays) -> float:
    """Median time between consecutive steps of the same episode (the control period)."""
    t = np.asarray(demo.t, dtype=np.float64)
    same = demo.episode[1:] == demo.episode[:-1]
    dt = np.diff(t)[same]
    dt = dt[dt > 0.0]
    if dt.size == 0:
        raise LearningError(
            f"{demo.source or 'demonstration'}: time never advances within an episode, so windows in "
            "seconds cannot be converted to steps: check t, or give the windows in steps"
        )
    return float(np.median(dt))


def _check_demo(demo: DemoArrays) -> None:
    where = demo.source or "demonstration"
    if demo.steps == 0:
        raise LearningError(f"{where}: no steps to select from")
    for name in ("sonar_in", "t"):
        bad = ~np.isfinite(getattr(demo, name))
        if bad.any():
            step = int(np.flatnonzero(bad.reshape(demo.steps, -1).any(axis=1))[0])
            raise LearningError(
                f"{where}: {name} has NaN or infinite values (first at step {step}); repair or "
                "drop those steps before selecting (255 is the no-echo value, not NaN)"
            )


def min_episode_steps(params: SelectionParams) -> int:
    """The fewest steps an episode needs to be filtered with ``params`` (windows in steps, see
    ``SelectionParams.in_steps``): one slope window."""
    return max(params.window_steps()[1], 2)


def _check_episode_lengths(demo: DemoArrays, params: SelectionParams) -> None:
    where = demo.source or "demonstration"
    need = min_episode_steps(params)
    for episode_id, part in demo.episode_slices():
        length = part.stop - part.start
        if length < need:
            raise LearningError(
                f"{where}: episode {episode_id} has {length} steps, shorter than the slope window "
                f"of {need} steps: lower slope_window (or slope_window_s) or drop that episode"
            )


def select(demo: DemoArrays, params: SelectionParams | None = None, **overrides) -> SelectionResult:
    """Filter a demonstration: which steps move toward the characteristic behaviour.

    Raises:
        LearningError: NaN readings, an episode shorter than the slope window, no key sensor,
            or a selection that keeps nothing.
    """
    given = replace(params or SelectionParams(), **overrides)
    _check_demo(demo)
    params = given
    if params.smooth_window is None or params.slope_window is None:
        params = params.in_steps(median_step_s(demo))
    _check_episode_lengths(demo, params)
    key_rule = params.key_rule()
    if params.view != "auto":
        return _select_in(demo, params, params.view, key_rule)
    from scoutd.learning.view_choice import SMALL_MARGIN, choose_view, filter_form, settled

    choice = choose_view(demo, key_rule, params.informative_rule())
    single_key = key_rule.mode == "count" and key_rule.k == 1
    candidates = []
    for scored in choice.scores[: 2 if choice.margin < SMALL_MARGIN else 1]:
        view_spec, key_sensor = filter_form(scored)
        # The default single key sensor: the one the choice made, in the view it chose.
        candidates.append((view_spec, replace(key_rule, mode="named", names=(key_sensor,)) if single_key else key_rule))
    if len(candidates) > 1:
        # An unsettled choice (view_choice.SMALL_MARGIN): filter in both leading candidates and
        # keep the one whose drops stand further out of the kept steps. Judged with the default
        # two-pass rule whatever the method: the paper rule drops only the steepest middle of
        # each repositioning, too little to judge a view by (it flipped hallway seed 11 to a
        # single beam, 0.63 / 0.20, docs/learning.md). And on the sensor readings alone
        # (``onset_s`` 0): the reach back to the turn command's onset adds steps whose distance
        # has not moved yet, most in the view that shows the onset latest, which then looks the
        # better separated (it flipped a midline share-40 sweep set to nearest_4, 0.52 / 0.55).
        if given.method == "refined":
            judge = params if params.onset_s == 0.0 else replace(params, onset_s=0.0)
        else:
            judge = _in_steps(demo, replace(given, method="refined", onset_s=0.0)) or params
        separations = [-np.inf, -np.inf]
        results: list[SelectionResult | None] = [None, None]
        for index, (view_spec, rule) in enumerate(candidates):
            try:
                judged = _select_in(demo, judge, view_spec, rule)
            except LearningError:
                continue  # e.g. keeps nothing in that view: it cannot win
            results[index], separations[index] = judged, drop_separation(judged)
        if any(r is not None for r in results):
            winner = int(separations[1] > separations[0])
            choice = settled(choice, (separations[0], separations[1]), winner)
            candidates = [candidates[winner]]
            if judge is params and (result := results[winner]) is not None:
                result.extra["view_choice"] = choice.to_dict()
                return result
    result = _select_in(demo, params, *candidates[0])
    result.extra["view_choice"] = choice.to_dict()
    return result


def _in_steps(demo: DemoArrays, params: SelectionParams) -> SelectionParams | None:
    """``params`` with windows in steps for ``demo``, or None when an episode is shorter than
    its slope window."""
    params = params.in_steps(median_step_s(demo))
    try:
        _check_episode_lengths(demo, params)
    except LearningError:
        return None
    return params


def drop_separation(result: SelectionResult) -> float:
    """How far the dropped steps stand out of the kept ones: the median smoothed distance of the
    dropped steps minus that of the kept, over the 10-90 % range of the whole smoothed distance.

    Label-free and scale-free. About 0 for a view whose drops sit no further from the
    characteristic vector than its kept steps (it separates nothing); -inf when nothing is
    dropped. The range, not the kept steps' own spread, is the yardstick: a sensor that barely
    moves while kept would otherwise make any drop look far (on the synthetic wall following an
    adjacent pair then beat the nearest echo, F1 0.46 against 0.92; docs/learning.md).
    """
    dropped = ~result.keep
    if not dropped.any():
        return -np.inf
    low, high = np.quantile(result.smoothed, (0.1, 0.9))
    shift = float(np.median(result.smoothed[dropped]) - np.median(result.smoothed[result.keep]))
    return shift / float(high - low) if high > low else 0.0


def _select_in(demo: DemoArrays, params: SelectionParams, view_spec: str, key_rule: KeySensorRule) -> SelectionResult:
    """``select`` in a given view with a given key-sensor rule (``params`` already in steps)."""
    smooth_window, slope_window = params.window_steps()
    view = make_view(view_spec, params.informative_rule())
    readings = view(demo)
    character: Characteristic = find_characteristic(readings, key_rule)
    distance = key_distance(readings.values, character.key_indices, character.characteristic_vector)
    t = np.asarray(demo.t, dtype=np.float64)
    start, end = episode_bounds(demo.episode)

    slope: np.ndarray | None = None  # set here only by the Kalman smoother's slope state
    if params.smoothing == "moving_average":
        smoothed = moving_average(distance, smooth_window, start, end)
    elif params.smoothing == "kalman":
        r = params.kalman_r or max(robust_noise_sigma(distance) ** 2, 1e-6)
        smoothed, kalman_slope = kalman_level_slope(distance, t, start, end, params.kalman_q, r)
        if params.slope_source == "kalman":
            slope = kalman_slope
    else:
        smoothed = distance.copy()
    if slope is None:  # slope_source "window" (SelectionParams allows "kalman" only with its smoother)
        least = max(2, int(round(params.edge_window_fraction * slope_window)))
        slope = window_slopes(smoothed, t, slope_window, start, end, least)

    if params.tolerance is None:
        tolerance, noise = calibrate_tolerance(
            slope, params.tolerance_method, params.tolerance_k, params.core_quantile, params.tolerance_quantile
        )
    else:
        tolerance = float(params.tolerance)
        noise = calibrate_tolerance(slope, core_quantile=params.core_quantile)[1]
    if params.method == "paper":
        keep = slope <= tolerance
    elif params.method == "hysteresis":
        keep = hysteresis_keep(slope, tolerance, params.release_k * noise, demo.episode)
    else:
        keep = refined_keep(
            slope,
            smoothed,
            tolerance,
            params.release_k * noise,
            demo.episode,
            rise_fraction=params.rise_fraction,
            peak_fraction=params.peak_fraction,
            lead_steps=int(round(params.lead_s / median_step_s(demo))) if params.lead_s > 0 else 0,
            turn=turn_command(demo.cmd) if params.onset_s > 0 else None,
            reach_steps=int(round(params.onset_s / median_step_s(demo))) if params.onset_s > 0 else 0,
            onset_reference=params.onset_reference,
            change_steps=params.onset_steps,
            to_end=params.onset_to_end,
        )
    if not keep.any():
        raise LearningError(
            f"{demo.source or 'demonstration'}: the selection keeps no step (tolerance "
            f"{tolerance:.3g}/s): raise the tolerance or tolerance_k, or check the key sensors "
            f"{list(character.key_names)}"
        )
    per_episode = {eid: float(keep[part].mean()) for eid, part in demo.episode_slices()}
    return SelectionResult(
        params={k: list(v) if isinstance(v, tuple) else v for k, v in asdict(params).items()},  # as JSON reads back
        view=view.name,
        sensor_names=list(readings.sensor_names),
        deviations=character.deviations,
        uninformative=readings.uninformative,
        key_indices=list(character.key_indices),
        key_names=list(character.key_names),
        key_cut=character.threshold_used,
        characteristic_vector=character.characteristic_vector,
        distance=distance,
        smoothed=smoothed,
        slope=slope,
        keep=keep,
        tolerance=float(tolerance),
        slope_noise=float(noise),
        episode_ids=[eid for eid, _ in demo.episode_slices()],
        episode_kept_fraction=per_episode,
        data_sha256=demo_sha256(demo),
        source=demo.source,
        scores=score_against_labels(keep, demo.label) if demo.label is not None else None,
    )


# --- sidecar ------------------------------------------------------------------------------


def sidecar_path(demo_path: str | os.PathLike) -> Path:
    demo_path = Path(demo_path)
    return demo_path.with_name(demo_path.name + SIDECAR_SUFFIX)


def save_sidecar(result: SelectionResult, demo_path: str | os.PathLike) -> Path:
    """Write ``<demo>.selection.json`` atomically beside the demonstration; never opens the demo."""
    target = sidecar_path(demo_path)
    payload = json.dumps(result.to_json_dict(), separators=(",", ":")).encode()
    atomic_write(target, lambda stream: stream.write(payload))
    return target


def load_sidecar(path: str | os.PathLike) -> SelectionResult:
    """Read a sidecar (either the sidecar path or the demonstration path beside it).

    Raises:
        LearningError: missing, not JSON, or not a selection sidecar.
    """
    path = Path(path)
    if not path.name.endswith(SIDECAR_SUFFIX):
        path = sidecar_path(path)
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError as exc:
        raise LearningError(f"{path}: no selection sidecar; run the selection first") from exc
    except (OSError, ValueError) as exc:
        raise LearningError(f"{path}: unreadable selection sidecar ({exc}); re-run the selection") from exc
    if not isinstance(data, dict):
        raise LearningError(f"{path}: not a selection sidecar; re-run the selection")
    return SelectionResult.from_json_dict(data, where=str(path))
