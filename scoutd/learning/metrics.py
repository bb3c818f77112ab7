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
    #: The failure criterion: less than ``failure_min_progress_m`` in some ``failure_window_s``.
    failure_window_s: float = 20.0
    failure_min_progress_m: float = 0.3
    #: Where it failed: the step that starts the first window without progress (None if none).
    failure_step: int | None = None
    #: That step's time, seconds from the first step, and the progress made in its window.
    failure_t_s: float | None = None
    failure_progress_m: float | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    def failure_text(self) -> str:
        """The criterion, and where it failed: "less than 0.30 m in a 20 s window: 0.05 m from t=31.2 s"."""
        criterion = f"less than {self.failure_min_progress_m:.2f} m in a {self.failure_window_s:g} s window"
        if not self.failed:
            return f"ok (fails on {criterion})"
        return f"FAILED: {criterion}; {self.failure_progress_m:.2f} m in the window from t={self.failure_t_s:.1f} s"


def vector_differences(sonar_in: np.ndarray, view: str, key_indices, characteristic_vector) -> np.ndarray:
    values = make_view(view).compute(np.asarray(sonar_in, dtype=np.float64))
    key = values[:, list(key_indices)]
    return np.sqrt(((key - np.asarray(characteristic_vector)) ** 2).sum(axis=1))


def forward_progress_failure(
    along_m: np.ndarray, t: np.ndarray, window_s: float, min_progress_m: float
) -> tuple[int, float] | None:
    """The first window of ``window_s`` seconds in which progress along the path was below
    ``min_progress_m`` (the paper: the robot "did not make forward progress"), as (index of
    its first step, progress in it); None if every window made progress. A run shorter than
    one window is judged on its whole length at the same rate: ``min_progress_m`` scaled by its
    duration over ``window_s`` (a healthy 2 s run made 0.26 m and was called failed against 0.3 m)."""
    if not along_m.size:
        return None
    if along_m.size < 2 or t[-1] - t[0] < window_s:
        gained = float(along_m[-1] - along_m[0])
        needed_m = min_progress_m * float(t[-1] - t[0]) / window_s
        return (0, gained) if gained < needed_m else None
    j = np.searchsorted(t, t + window_s)
    starts = np.flatnonzero(j < t.size)
    gained = along_m[j[starts]] - along_m[starts]
    short = np.flatnonzero(gained < min_progress_m)
    if not short.size:
        return None
    return int(starts[short[0]]), float(gained[short[0]])


def run_metrics(
    sonar_in: np.ndarray,
    *,
    view: str,
    key_indices,
    characteristic_vector,
    positional_error_m: np.ndarray,
    positional_error_kind: str,
    along_m: np.ndarray,
    t: np.ndarray,
    collisions: int,
    alerts: int,
    failure_window_s: float = 20.0,
    failure_min_progress_m: float = 0.3,
) -> RunMetrics:
    diffs = vector_differences(sonar_in, view, key_indices, characteristic_vector)
    along_m, t = np.asarray(along_m), np.asarray(t)
    failure = forward_progress_failure(along_m, t, failure_window_s, failure_min_progress_m)
    key = make_view(view).compute(np.asarray(sonar_in, dtype=np.float64))[:, list(key_indices)]
    return RunMetrics(
        steps=int(len(sonar_in)),
        mean_vector_difference=float(diffs.mean()) if diffs.size else float("nan"),
        key_sensor_std=float(key.std(axis=0).mean()) if key.size else float("nan"),
        positional_error_m=float(np.mean(np.abs(positional_error_m))) if positional_error_m.size else float("nan"),
        positional_error_kind=positional_error_kind,
        failed=failure is not None,
        progress_m=float(along_m[-1] - along_m[0]) if len(along_m) else 0.0,
        collisions=int(collisions),
        alerts=int(alerts),
        failure_window_s=float(failure_window_s),
        failure_min_progress_m=float(failure_min_progress_m),
        failure_step=None if failure is None else failure[0],
        failure_t_s=None if failure is None else float(t[failure[0]] - t[0]),
        failure_progress_m=None if failure is None else failure[1],
    )
