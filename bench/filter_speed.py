"""Bench: the selection filter on 36,000 steps x 16 sonars, against a per-step pure-Python baseline.

Owns: a synthetic demonstration of that size, the vectorised timing (median of several runs,
one core) of both methods, and a straightforward per-step Python implementation of each (distance,
centred moving average, centred least-squares slope, threshold or hysteresis, the two-pass
rule's edges and its reach back to the turn command's onset) to compare with
and to check the masks against. Prints the
figures and writes bench/results/filter_speed.json. Must never: assert a speed.

    .venv/bin/python bench/filter_speed.py
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.dataset import DemoArrays  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.selection import (  # noqa: E402  (bench scripts run from a checkout)
    ONSET_TURN_CHANGE_QUANTILE,
    select,
)
from scoutd.learning.views import make_view  # noqa: E402  (bench scripts run from a checkout)

STEPS = 36_000
EPISODES = 10
RUNS = 7


def synthetic_demo(steps: int = STEPS, episodes: int = EPISODES, seed: int = 0) -> DemoArrays:
    """Left wall following at 10 Hz: sonar 4 tracks the wall with noise, with excursions."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.1
    offset = np.zeros(steps)
    excursions = rng.integers(0, steps - 150, size=steps // 300)
    for start in excursions:
        offset[start : start + 50] += np.linspace(0, 20, 50)
        offset[start + 50 : start + 150] += np.linspace(20, 0, 100)
    # The turn command (right minus left wheel): a small wobble, and the stick swung away from
    # the wall for a second before each excursion's offset starts to grow.
    turn = rng.normal(0.0, 2.0, steps)
    for start in excursions:
        turn[max(start - 10, 0) : start] -= 80.0
    # And the last 0.8 s of each episode: a drive-out its end cuts off before the echo moves.
    length = steps // episodes
    for end in range(length, steps + 1, length):
        turn[end - 8 : end] -= 80.0
    sonar = np.full((steps, 16), 255.0)
    for i, base in ((3, 20.0), (4, 18.0), (5, 20.0), (2, 26.0), (6, 26.0)):
        sonar[:, i] = np.round(base + offset * (1.0 if i in (3, 4, 5) else 1.4) + rng.normal(0, 0.7, steps))
    # The 45-degree sonars lose their echo often at oblique incidence, as real ones do.
    for i in (2, 6):
        sonar[rng.random(steps) < 0.3, i] = 255.0
    episode = np.repeat(np.arange(episodes), steps // episodes)
    cmd = np.stack((100.0 + turn / 2.0, 100.0 - turn / 2.0), axis=1)
    return DemoArrays(sonar_in=sonar, cmd=cmd, episode=episode, t=t + episode * 1000.0)


def python_baseline(
    sonar,
    cmd,
    t,
    episode,
    key,
    characteristic,
    smooth_window,
    slope_window,
    tolerance,
    release=None,
    refined=None,
    least=None,
):
    """The same method, one step at a time in plain Python (lists, no numpy).

    ``least``: the fewest steps a slope window keeps at an episode's edges (default the whole
    window, which then shifts inward; the filter's ``edge_window_fraction`` x the window).

    ``release`` None is the paper's threshold; a number adds the hysteresis pass: a stretch of
    slopes above ``release`` is dropped when one of them exceeds ``tolerance``. ``refined`` =
    (rise_fraction, peak_fraction, lead_steps, reach_steps, change_steps, to_end) adds the
    two-pass rule's climb test, edges, reach back to the turn command's onset (its change over
    ``change_steps`` steps) and, with ``to_end``, the drop of a swing held to an episode's end."""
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
        distance.append(math.sqrt(sum((row[k] - c) ** 2 for k, c in zip(key, characteristic, strict=True))))
    before = (smooth_window - 1) // 2
    after = smooth_window - 1 - before
    smoothed = []
    for i in range(n):
        lo, hi = max(i - before, start[i]), min(i + after + 1, end[i])
        smoothed.append(sum(distance[lo:hi]) / (hi - lo))
    slopes = []
    least = slope_window if least is None else least
    for i in range(n):
        lo = max(i - (slope_window - 1) // 2, start[i])
        hi = min(i - (slope_window - 1) // 2 + slope_window, end[i])
        if hi - lo < least:  # at an edge: keep ``least`` steps, shifted inward
            lo, hi = (start[i], start[i] + least) if lo == start[i] else (end[i] - least, end[i])
        xs, ys = times[lo:hi], smoothed[lo:hi]
        mx, my = sum(xs) / (hi - lo), sum(ys) / (hi - lo)
        sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
        sxx = sum((x - mx) ** 2 for x in xs)
        slopes.append(sxy / sxx)
    if release is None:
        return [s <= tolerance for s in slopes]
    release = min(release, tolerance)
    stretches = []  # (first, one past last) of each run of slopes above the release
    i = 0
    while i < n:
        if slopes[i] <= release:
            i += 1
            continue
        j = i
        while j < n and slopes[j] > release and eps[j] == eps[i]:
            j += 1
        stretches.append((i, j))
        i = j
    keep = [True] * n
    if refined is None:
        for i, j in stretches:
            if max(slopes[i:j]) > tolerance:
                keep[i:j] = [False] * (j - i)
        return keep
    rise_fraction, peak_fraction, lead, onset, span, to_end = refined
    climbs = [max(smoothed[i:j]) - min(smoothed[i:j]) for i, j in stretches]
    confirmed = [max(slopes[i:j]) > tolerance for i, j in stretches]
    sure = sorted(c for c, ok in zip(climbs, confirmed, strict=True) if ok)
    middle = len(sure) // 2
    median = (sure[middle] if len(sure) % 2 else (sure[middle - 1] + sure[middle]) / 2) if sure else math.inf
    for (i, j), climb, ok in zip(stretches, climbs, confirmed, strict=True):
        if not (ok or (rise_fraction > 0 and climb >= rise_fraction * median)):
            continue
        top = max(slopes[i:j])
        steepest = i + slopes[i:j].index(top)
        first, last = steepest, steepest
        while first > i and slopes[first - 1] > peak_fraction * top:
            first -= 1
        while last + 1 < j and slopes[last + 1] > peak_fraction * top:
            last += 1
        first = max(first - lead, start[i])
        keep[first : last + 1] = [False] * (last + 1 - first)
    if onset <= 0:
        return keep
    turns = [right - left for right, left in cmd.tolist()]
    changes = [abs(turns[i] - turns[max(i - span, start[i])]) for i in range(n)]
    begins = [b for b in range(n) if not keep[b] and b != start[b] and keep[b - 1]]
    searched = [False] * n  # the steps the reach searches ("clear": not in the onset limit's reference)
    for b in begins:
        for j in range(max(b - onset, start[b]), b):
            searched[j] = True
    if to_end:  # and each episode's last ``onset`` steps
        for j in range(n):
            searched[j] = searched[j] or j >= end[j] - onset
    reference = [k and abs(s) <= tolerance and not w for k, s, w in zip(keep, slopes, searched, strict=True)]
    steady = sorted(c for c, r in zip(changes, reference, strict=True) if r)
    if not steady:
        return keep
    at = ONSET_TURN_CHANGE_QUANTILE * (len(steady) - 1)  # numpy's default (linear) quantile
    low = int(math.floor(at))
    limit = steady[low] + (steady[min(low + 1, len(steady) - 1)] - steady[low]) * (at - low)

    def swing_onset(i):
        """The onset of the latest swing at or before step i (None if none): walk back to the
        latest step over the limit, then along its chain (steps less than ``span`` apart), then to
        the first step of the chain's first window that moves the stick the window's way by half
        its mean step."""
        j = i
        while j >= start[i] and changes[j] <= limit:
            j -= 1
        if j < start[i]:
            return None
        first = j
        while True:
            earlier = [k for k in range(max(first - span + 1, start[i]), first) if changes[k] > limit]
            if not earlier:
                break
            first = earlier[0]
        if span == 1:
            return first
        before = max(first - span, start[i])
        swing = turns[first] - turns[before]
        for k in range(before + 1, first + 1):
            if math.copysign(1.0, swing) * (turns[k] - turns[k - 1]) >= abs(swing) / (2 * span) and swing != 0:
                return k
        return first

    for b in begins:
        j = swing_onset(b - 1)
        if j is not None and b - j <= onset and all(keep[j:b]):
            keep[j:b] = [False] * (b - j)
    if to_end:
        levels = sorted(t for t, r in zip(turns, reference, strict=True) if r)
        middle = len(levels) // 2
        centre = levels[middle] if len(levels) % 2 else (levels[middle - 1] + levels[middle]) / 2
        for e in sorted({end[i] - 1 for i in range(n)}):
            j = swing_onset(e) if keep[e] else None
            held = j is not None and abs(turns[e] - centre) - abs(turns[max(j - 1, start[e])] - centre) > limit
            if held and e + 1 - j <= onset and all(keep[j : e + 1]):
                keep[j : e + 1] = [False] * (e + 1 - j)
    return keep


def timed(demo, **overrides):
    select(demo, **overrides)  # warm caches and imports
    times = []
    for _ in range(RUNS):
        begin = time.perf_counter()
        result = select(demo, **overrides)
        times.append(time.perf_counter() - begin)
    return result, times


def main() -> None:
    demo = synthetic_demo()
    figures = {"steps": STEPS, "sonars": 16, "episodes": EPISODES, "runs": RUNS, "target_s": 0.035, "methods": {}}
    # The view is given (raw, the paper's, and nearest, the one --view auto filters wall following
    # in): the target is the filter's; --view auto adds view_choice's cost, on its own line below.
    for view, method in (("raw", "paper"), ("raw", "hysteresis"), ("nearest", "hysteresis"), ("nearest", "refined")):
        result, times = timed(demo, view=view, method=method)
        vector_s = statistics.median(times)
        # The baseline is given the view's values, the characteristic and tolerance found above:
        # it repeats only the per-step part, where a loop hurts, on every step (nothing scaled).
        values = make_view(view).compute(demo.sonar_in, demo.t, demo.episode)
        begin = time.perf_counter()
        keep = python_baseline(
            values,
            demo.cmd,
            demo.t,
            demo.episode,
            result.key_indices,
            result.characteristic_vector.tolist(),
            result.params["smooth_window"],
            result.params["slope_window"],
            result.tolerance,
            None if method == "paper" else result.params["release_k"] * result.slope_noise,
            (
                (
                    result.params["rise_fraction"],
                    result.params["peak_fraction"],
                    round(result.params["lead_s"] / 0.1),
                    round(result.params["onset_s"] / 0.1),
                    result.params["onset_steps"],
                    result.params["onset_to_end"],
                )
                if method == "refined"
                else None
            ),
            max(2, round(result.params["edge_window_fraction"] * result.params["slope_window"])),
        )
        baseline_s = time.perf_counter() - begin
        agree = float(np.mean(np.array(keep) == result.keep))
        figures["methods"][f"{method} [{view}]"] = {
            "vectorised_median_s": vector_s,
            "vectorised_min_s": min(times),
            "python_baseline_s": baseline_s,
            "speedup": baseline_s / vector_s,
            "mask_agreement": agree,
            "masks_identical": agree == 1.0,
            "key_sensors": result.key_names,
            "kept_fraction": result.kept_fraction,
        }
        print(
            f"filter {STEPS} x 16, view {view}, method {method}: median {vector_s * 1e3:.1f} ms "
            f"(min {min(times) * 1e3:.1f} ms, target 35 ms); per-step Python {baseline_s * 1e3:.0f} ms; "
            f"speedup x{baseline_s / vector_s:.0f}; masks agree on {agree:.4%} of steps"
        )
    refined = figures["methods"]["refined [nearest]"]
    # The default against the rule without each of its newest parts, timed in the same run.
    for key, without_what, settings in (
        ("onset_off", "without the reach to the turn command's onset (onset_s 0)", {"onset_s": 0.0}),
        (
            "onset_one_step",
            "with the one-step onset and no drop to an episode's end (onset_steps 1, onset_to_end false, "
            "the default before)",
            {"onset_steps": 1, "onset_to_end": False},
        ),
        (
            "onset_steady",
            "with the onset limit from every steady step (onset_reference steady, the default before)",
            {"onset_reference": "steady"},
        ),
    ):
        variant, times = timed(demo, view="nearest", method="refined", **settings)
        refined[f"{key}_median_s"] = statistics.median(times)
        refined[f"{key}_steps_dropped_less"] = int(np.sum(variant.keep)) - int(round(refined["kept_fraction"] * STEPS))
        print(
            f"refined [nearest] {without_what}: median {refined[f'{key}_median_s'] * 1e3:.1f} ms in the same run "
            f"(the default {refined['vectorised_median_s'] * 1e3:.1f} ms; "
            f"{refined[f'{key}_steps_dropped_less']} steps fewer dropped than by the default)"
        )
    _, times = timed(demo)
    figures["view_auto_median_s"] = statistics.median(times)
    print(
        f"with --view auto (three views scored, on all and on half of the data): median "
        f"{figures['view_auto_median_s'] * 1e3:.1f} ms"
    )
    figures["python_baseline_excludes"] = "deviations, histogram, tolerance calibration, view choice"
    print(f"wrote {write_result('filter_speed', figures)}")


if __name__ == "__main__":
    main()
