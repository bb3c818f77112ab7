"""The paper's performance metrics of a run (§3.1.2), as plain functions of arrays.

Owns: mean vector difference from the characteristic vector, standard deviation of the key
sensors, positional error, and failure detection (no forward progress). Must never: read
files or know where the arrays came from. All distances in the view's units (inches for raw
sonar), positions in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scoutd.learning.views import make_view


@dataclass(frozen=True)
class RunMetrics:
    steps: int
    mean_vector_difference: float
    key_sensor_std: float
    positional_error_m: float
    positional_error_kind: str
    failed: bool
    progress_m: float
    collisions: int
    alerts: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def vector_differences(sonar_in: np.ndarray, view: str, key_indices, characteristic_vector) -> np.ndarray:
    values = make_view(view).compute(np.asarray(sonar_in, dtype=np.float64))
    key = values[:, list(key_indices)]
    return np.sqrt(((key - np.asarray(characteristic_vector)) ** 2).sum(axis=1))


def forward_progress_failed(along_m: np.ndarray, t: np.ndarray, window_s: float, min_progress_m: float) -> bool:
    """True if, in some window of ``window_s`` seconds, progress along the path was below
    ``min_progress_m`` (the paper: the robot "did not make forward progress")."""
    if along_m.size < 2 or t[-1] - t[0] < window_s:
        return bool(along_m.size and along_m[-1] - along_m[0] < min_progress_m)
    j = np.searchsorted(t, t + window_s)
    valid = j < t.size
    gained = along_m[j[valid]] - along_m[np.flatnonzero(valid)]
    return bool(gained.size and gained.min() < min_progress_m)


def run_metrics(sonar_in: np.ndarray, *, view: str, key_indices, characteristic_vector,
                positional_error_m: np.ndarray, positional_error_kind: str, along_m: np.ndarray,
                t: np.ndarray, collisions: int, alerts: int, failure_window_s: float = 20.0,
                failure_min_progress_m: float = 0.3) -> RunMetrics:
    diffs = vector_differences(sonar_in, view, key_indices, characteristic_vector)
    key = make_view(view).compute(np.asarray(sonar_in, dtype=np.float64))[:, list(key_indices)]
    return RunMetrics(
        steps=int(len(sonar_in)),
        mean_vector_difference=float(diffs.mean()) if diffs.size else float("nan"),
        key_sensor_std=float(key.std(axis=0).mean()) if key.size else float("nan"),
        positional_error_m=float(np.mean(np.abs(positional_error_m))) if positional_error_m.size else float("nan"),
        positional_error_kind=positional_error_kind,
        failed=forward_progress_failed(np.asarray(along_m), np.asarray(t), failure_window_s, failure_min_progress_m),
        progress_m=float(along_m[-1] - along_m[0]) if len(along_m) else 0.0,
        collisions=int(collisions),
        alerts=int(alerts),
    )
