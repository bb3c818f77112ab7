"""The characteristic vector (paper §2.1): key sensors and their characteristic readings.

Owns: the standard deviation of each sensor across time, the choice of key sensors (absolute
threshold, threshold relative to the median deviation, or the k most consistent), and the
fullest-bin histogram mean of each key sensor. Must never: read files, look at labels, or let a
sensor that carries no information (always no-echo, constant) become a key sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scoutd.learning.errors import LearningError
from scoutd.learning.views import ViewReadings

#: Default rule: key sensor if its deviation is at most this multiple of the smallest
#: deviation among the informative sensors (docs/learning.md says why 1.5).
DEFAULT_RELATIVE_RATIO = 1.5
#: "median" rule: key sensor if its deviation is at most this fraction of the median.
DEFAULT_MEDIAN_FRACTION = 0.5
DEFAULT_BINS = 20
_NEEDS_THRESHOLD = "absolute key-sensor mode needs a threshold > 0 (e.g. --key-threshold 3)"
_NEEDS_K = "count key-sensor mode needs k >= 1 (e.g. --key-sensors 1)"


@dataclass(frozen=True)
class KeySensorRule:
    """How key sensors are chosen; exactly one of the four modes is in force.

    Deviations are compared among the informative sensors only.
    mode "relative": deviation <= relative_ratio x the smallest deviation.
    mode "median": deviation <= median_fraction x the median deviation.
    mode "absolute": deviation <= threshold (sensor units: inches, or in/s for rates).
    mode "count": the k sensors with the smallest deviation.
    mode "named": exactly the sensors in ``names`` (e.g. the key sensor ``--view auto`` chose on
    the single beams, measured over its arc); each must be an informative sensor of the view.
    """

    mode: str = "relative"
    relative_ratio: float = DEFAULT_RELATIVE_RATIO
    median_fraction: float = DEFAULT_MEDIAN_FRACTION
    threshold: float | None = None
    k: int | None = None
    bins: int = DEFAULT_BINS
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("relative", "median", "absolute", "count", "named"):
            raise LearningError(
                f"key-sensor mode must be relative, median, absolute, count or named, got {self.mode!r}"
            )
        if self.mode == "named" and not self.names:
            raise LearningError("named key-sensor mode needs at least one sensor name")
        if self.mode == "absolute" and (self.threshold is None or self.threshold <= 0):
            raise LearningError(_NEEDS_THRESHOLD)
        if self.mode == "count" and (self.k is None or self.k < 1):
            raise LearningError(_NEEDS_K)
        if not self.relative_ratio >= 1.0:
            raise LearningError(f"relative_ratio must be >= 1, got {self.relative_ratio}")
        if not self.median_fraction > 0:
            raise LearningError(f"median_fraction must be > 0, got {self.median_fraction}")
        if self.bins < 1:
            raise LearningError(f"histogram bins must be >= 1, got {self.bins}")

    @staticmethod
    def from_options(
        threshold: float | None = None,
        k: int | None = None,
        relative_ratio: float | None = None,
        bins: int = DEFAULT_BINS,
    ) -> KeySensorRule:
        """The rule a command line gives: a threshold or k wins over the relative default."""
        if threshold is not None and k is not None:
            raise LearningError("give either a key-sensor threshold or a key-sensor count, not both")
        if threshold is not None:
            return KeySensorRule(mode="absolute", threshold=threshold, bins=bins)
        if k is not None:
            return KeySensorRule(mode="count", k=k, bins=bins)
        return KeySensorRule(relative_ratio=relative_ratio or DEFAULT_RELATIVE_RATIO, bins=bins)

    def count_k(self) -> int:
        """k of a "count" rule (construction refuses a count rule without one)."""
        if self.k is None:
            raise LearningError(_NEEDS_K)
        return self.k

    def absolute_threshold(self) -> float:
        """The threshold of an "absolute" rule (construction refuses one without it)."""
        if self.threshold is None:
            raise LearningError(_NEEDS_THRESHOLD)
        return float(self.threshold)

    def describe(self) -> str:
        if self.mode == "absolute":
            return f"deviation <= {self.threshold:g}"
        if self.mode == "count":
            return f"the {self.k} most consistent sensors"
        if self.mode == "named":
            return f"the sensors {', '.join(self.names)}"
        if self.mode == "median":
            return f"deviation <= {self.median_fraction:g} x median deviation"
        return f"deviation <= {self.relative_ratio:g} x smallest deviation"


@dataclass(frozen=True)
class Characteristic:
    """Key sensors of one view and their characteristic readings."""

    deviations: np.ndarray  # (S,) standard deviation of every sensor of the view
    key_indices: tuple[int, ...]  # columns of the view, in view order
    key_names: tuple[str, ...]
    characteristic_vector: np.ndarray  # (K,) reading per key sensor
    threshold_used: float  # the deviation cut in force (k-th deviation in count mode)
    bin_edges: tuple[np.ndarray, ...]  # per key sensor
    bin_counts: tuple[np.ndarray, ...]


def fullest_bin_mean(readings: np.ndarray, bins: int = DEFAULT_BINS) -> tuple[float, np.ndarray, np.ndarray]:
    """Mean of the readings in the fullest histogram bin (ties: the lowest such bin).

    Bins span [min, max] of the readings evenly; the top edge is inclusive, as numpy's.
    """
    readings = np.asarray(readings, dtype=np.float64)
    if readings.size == 0:
        raise LearningError("no readings to build a histogram from")
    counts, edges = np.histogram(readings, bins=bins)
    fullest = int(np.argmax(counts))
    low, high = edges[fullest], edges[fullest + 1]
    last = fullest == len(counts) - 1
    inside = (readings >= low) & ((readings <= high) if last else (readings < high))
    return float(readings[inside].mean()), counts, edges


def find_characteristic(readings: ViewReadings, rule: KeySensorRule | None = None) -> Characteristic:
    """Key sensors and characteristic vector of a view's readings.

    Raises:
        LearningError: no sensor is informative, or none passes the rule (the message says
            which deviations were seen and what to change).
    """
    rule = rule or KeySensorRule()
    values = readings.values
    if values.shape[0] < 2:
        raise LearningError("a demonstration needs at least 2 steps to measure sensor consistency")
    deviations = values.std(axis=0)
    informative = ~readings.uninformative
    if not informative.any():
        raise LearningError(
            f"every sensor of view {readings.view!r} is uninformative (no echo or constant): "
            "check that the sonars were switched on, or lower no_echo_fraction"
        )
    candidates = np.flatnonzero(informative)
    if rule.mode == "named":
        unknown = [n for n in rule.names if n not in readings.sensor_names]
        if unknown:
            raise LearningError(
                f"view {readings.view!r} has no sensor {', '.join(unknown)}: name sensors of "
                f"that view, e.g. {readings.sensor_names[0]}"
            )
        key = np.array(sorted(readings.sensor_names.index(n) for n in rule.names))
        blind = [readings.sensor_names[i] for i in key if not informative[i]]
        if blind:
            raise LearningError(
                f"key sensor {', '.join(blind)} of view {readings.view!r} is uninformative "
                "(no echo or constant): choose another view or key sensor"
            )
        cut = float(deviations[key].max())
    elif rule.mode == "count":
        k = min(rule.count_k(), candidates.size)
        order = candidates[np.argsort(deviations[candidates], kind="stable")]
        key = np.sort(order[:k])
        cut = float(deviations[order[k - 1]])
    else:
        if rule.mode == "absolute":
            cut = rule.absolute_threshold()
        elif rule.mode == "median":
            cut = float(rule.median_fraction * np.median(deviations[candidates]))
        else:
            cut = float(rule.relative_ratio * np.min(deviations[candidates]))
        key = candidates[deviations[candidates] <= cut]
    if key.size == 0:
        best = candidates[np.argsort(deviations[candidates])[:3]]
        seen = ", ".join(f"{readings.sensor_names[i]}={deviations[i]:.3g}" for i in best)
        raise LearningError(
            f"no key sensor in view {readings.view!r} with {rule.describe()} (cut {cut:.3g}); "
            f"most consistent were {seen}: raise the threshold, or pick the k most consistent "
            "with --key-sensors k"
        )
    characteristic, all_edges, all_counts = [], [], []
    for i in key:
        value, counts, edges = fullest_bin_mean(values[:, i], rule.bins)
        characteristic.append(value)
        all_edges.append(edges)
        all_counts.append(counts)
    return Characteristic(
        deviations=deviations,
        key_indices=tuple(int(i) for i in key),
        key_names=tuple(readings.sensor_names[i] for i in key),
        characteristic_vector=np.array(characteristic),
        threshold_used=cut,
        bin_edges=tuple(all_edges),
        bin_counts=tuple(all_counts),
    )
