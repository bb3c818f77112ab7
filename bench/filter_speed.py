"""Bench: the selection filter on 36,000 steps x 16 sonars, against a per-step pure-Python baseline.

Owns: a synthetic demonstration of that size, the vectorised timing (median of several runs,
one core), and a straightforward per-step Python implementation of the same method (distance,
centred moving average, centred least-squares slope, threshold) to compare with. Prints the
figures and writes bench/results/filter_speed.json. Must never: assert a speed.

    .venv/bin/python bench/filter_speed.py
"""

from __future__ import annotations

import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scoutd.learning.dataset import DemoArrays  # noqa: E402
from scoutd.learning.selection import select  # noqa: E402

STEPS = 36_000
EPISODES = 10
RUNS = 7


def synthetic_demo(steps: int = STEPS, episodes: int = EPISODES, seed: int = 0) -> DemoArrays:
    """Left wall following at 10 Hz: sonar 4 tracks the wall with noise, with excursions."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.1
    offset = np.zeros(steps)
    for start in rng.integers(0, steps - 150, size=steps // 300):
        offset[start:start + 50] += np.linspace(0, 20, 50)
        offset[start + 50:start + 150] += np.linspace(20, 0, 100)
    sonar = np.full((steps, 16), 255.0)
    for i, base in ((3, 20.0), (4, 18.0), (5, 20.0), (2, 26.0), (6, 26.0)):
        sonar[:, i] = np.round(base + offset * (1.0 if i in (3, 4, 5) else 1.4) + rng.normal(0, 0.7, steps))
    # The 45-degree sonars lose their echo often at oblique incidence, as real ones do.
    for i in (2, 6):
        sonar[rng.random(steps) < 0.3, i] = 255.0
    episode = np.repeat(np.arange(episodes), steps // episodes)
    return DemoArrays(sonar_in=sonar, cmd=np.zeros((steps, 2)), episode=episode, t=t + episode * 1000.0)


def python_baseline(sonar, t, episode, key, characteristic, smooth_window, slope_window, tolerance):
    """The same method, one step at a time in plain Python (lists, no numpy)."""
    rows = sonar.tolist()
    times = t.tolist()
    eps = episode.tolist()
    n = len(rows)
    start, end = [0] * n, [0] * n
    s = 0
    for i in range(1, n + 1):
        if i == n or eps[i] != eps[i - 1]:
            for j in range(s, i):
                start[j], end[j] = s, i
            s = i
    distance = []
    for row in rows:
        distance.append(math.sqrt(sum((row[k] - c) ** 2 for k, c in zip(key, characteristic))))
    before = (smooth_window - 1) // 2
    after = smooth_window - 1 - before
    smoothed = []
    for i in range(n):
        lo, hi = max(i - before, start[i]), min(i + after + 1, end[i])
        smoothed.append(sum(distance[lo:hi]) / (hi - lo))
    keep = []
    for i in range(n):
        lo = min(max(i - (slope_window - 1) // 2, start[i]), end[i] - slope_window)
        xs, ys = times[lo:lo + slope_window], smoothed[lo:lo + slope_window]
        mx, my = sum(xs) / slope_window, sum(ys) / slope_window
        sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys))
        sxx = sum((x - mx) ** 2 for x in xs)
        keep.append(sxy / sxx <= tolerance)
    return keep


def main() -> None:
    demo = synthetic_demo()
    select(demo)  # warm caches and imports
    times = []
    for _ in range(RUNS):
        begin = time.perf_counter()
        result = select(demo)
        times.append(time.perf_counter() - begin)
    vector_s = statistics.median(times)

    # The baseline is given the characteristic and tolerance found above: it repeats only the
    # per-step part, which is where a loop hurts. It is fast enough to run on every step, so
    # nothing is scaled (lower slice_steps to time a slice and scale linearly).
    slice_steps = STEPS
    part = slice(0, slice_steps)
    begin = time.perf_counter()
    keep = python_baseline(demo.sonar_in[part], demo.t[part], demo.episode[part], result.key_indices,
                           result.characteristic_vector.tolist(), result.params["smooth_window"],
                           result.params["slope_window"], result.tolerance)
    baseline_s = (time.perf_counter() - begin) * STEPS / slice_steps
    agree = float(np.mean(np.array(keep) == result.keep[part]))

    figures = {
        "steps": STEPS, "sonars": 16, "episodes": EPISODES, "runs": RUNS,
        "vectorised_median_s": vector_s, "vectorised_min_s": min(times),
        "python_baseline_s": baseline_s, "python_baseline_steps_timed": slice_steps,
        "python_baseline_excludes": "deviations, histogram, tolerance calibration",
        "speedup": baseline_s / vector_s, "target_s": 0.050, "mask_agreement": agree,
        "key_sensors": result.key_names, "kept_fraction": result.kept_fraction,
    }
    print(f"filter {STEPS} x 16: median {vector_s * 1e3:.1f} ms (min {min(times) * 1e3:.1f} ms, "
          f"target 50 ms); per-step Python {baseline_s * 1e3:.0f} ms; speedup x{figures['speedup']:.0f}; "
          f"masks agree on {agree:.4%} of steps")
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "filter_speed.json").write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
