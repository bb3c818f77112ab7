"""Run metrics: the forward-progress failure says its criterion and where it failed."""

from __future__ import annotations

import numpy as np

from scoutd.learning.metrics import forward_progress_failure, run_metrics


def _metrics(along_m, t):
    sonar = np.full((len(t), 16), 40.0)
    return run_metrics(
        sonar,
        view="raw",
        key_indices=[4],
        characteristic_vector=[40.0],
        positional_error_m=np.zeros(len(t)),
        positional_error_kind="test",
        along_m=along_m,
        t=t,
        collisions=0,
        alerts=0,
        failure_window_s=20.0,
        failure_min_progress_m=0.3,
    )


def test_progress_everywhere_is_no_failure_and_says_the_criterion():
    t = np.arange(0, 60, 0.1)
    m = _metrics(0.1 * t, t)
    assert not m.failed and m.failure_step is None
    assert m.failure_text() == "ok (fails on less than 0.30 m in a 20 s window)"


def test_a_stall_is_found_where_it_starts():
    t = np.arange(0, 60, 0.1)
    along = np.minimum(0.1 * t, 3.0)  # stops at t = 30 s
    first, gained = forward_progress_failure(along, t, 20.0, 0.3)
    assert abs(t[first] - 27.0) < 0.15 and gained < 0.3
    m = _metrics(along, t)
    assert m.failed and m.failure_step == first
    assert m.failure_text().startswith("FAILED: less than 0.30 m in a 20 s window; ")
    assert f"from t={t[first]:.1f} s" in m.failure_text()


def test_a_run_shorter_than_the_window_is_judged_on_its_length():
    t = np.arange(0, 5, 0.1)
    assert forward_progress_failure(np.zeros(t.size), t, 20.0, 0.3) == (0, 0.0)
    assert forward_progress_failure(np.linspace(0, 1, t.size), t, 20.0, 0.3) is None
    # at the window's rate: a healthy 2 s run (0.26 m) is not failed, a stalled one is
    t = np.arange(0, 2.05, 0.1)
    assert forward_progress_failure(np.linspace(0, 0.26, t.size), t, 20.0, 0.3) is None
    assert forward_progress_failure(np.linspace(0, 0.01, t.size), t, 20.0, 0.3) == (0, 0.01)


def test_the_run_summary_says_where_progress_stopped():
    from scoutd.verbs.run import Trace, _failure_place

    t = np.arange(0, 60, 0.1)
    along = np.minimum(0.1 * t, 3.0)
    m = _metrics(along, t)
    trace = Trace(t=list(t), odometry=[(a, 0.0, 0.0) for a in along], truth=[None] * t.size)
    assert _failure_place(trace, m) == f" at x={along[m.failure_step]:+.2f} m y=+0.00 m (odometry)"
    trace.truth = [(a + 1.0, 2.0, 0.0) for a in along]
    assert _failure_place(trace, m).endswith("m y=+2.00 m (true pose, simulation)")
