"""Cost of recording one control tick: microseconds and bytes per step, fsync cost.

Owns: the figures for the recorder's per-step cost with a realistic step dict (the shape the
control loop writes), on the real filesystem in a temporary directory. Must never: assert a
speed (it prints and writes bench/results/recorder_cost.json).

Run: .venv/bin/python bench/recorder_cost.py [--steps N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "runtime"))

from _record_worker import SESSION_META, realistic_step  # noqa: E402  (bench scripts run from a checkout)

from scoutd.runtime.recorder import Recorder  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.recording import open_recording  # noqa: E402  (bench scripts run from a checkout)


def measure(steps: int, directory: Path, *, label: bool) -> dict:
    path = directory / f"bench-{'label' if label else 'step'}.mcap"
    prepared = [realistic_step(i) for i in range(steps)]
    per_step_s = []
    with Recorder(path, SESSION_META) as recorder:
        recorder.begin_episode()
        start_bytes = path.stat().st_size
        started_s = time.perf_counter()
        for index, step in enumerate(prepared):
            before_s = time.perf_counter()
            recorder.write_step(step)
            if label:
                recorder.write_label(index, index % 10 == 0)
            per_step_s.append(time.perf_counter() - before_s)
        total_s = time.perf_counter() - started_s
        step_bytes = path.stat().st_size - start_bytes
        end_started_s = time.perf_counter()
        recorder.end_episode({"loop_rate_hz": 100.0, "late_ticks": 0})
        end_episode_s = time.perf_counter() - end_started_s
    read_started_s = time.perf_counter()
    recording = open_recording(path)
    read_s = time.perf_counter() - read_started_s
    assert len(recording.episodes[0].steps) == steps
    per_step_us = sorted(1e6 * s for s in per_step_s)
    return {
        "steps": steps,
        "with_label": label,
        "mean_us_per_step": 1e6 * total_s / steps,
        "median_us_per_step": statistics.median(per_step_us),
        "p99_us_per_step": per_step_us[int(0.99 * (steps - 1))],
        "max_us_per_step": per_step_us[-1],
        "bytes_per_step": step_bytes / steps,
        "end_episode_ms": 1e3 * end_episode_s,
        "read_us_per_step": 1e6 * read_s / steps,
        "share_of_100hz_tick": total_s / steps / 0.01,
    }


def fsync_cost(directory: Path, repeats: int = 20) -> dict:
    path = directory / "fsync.bin"
    times_ms = []
    with open(path, "wb") as stream:
        for _ in range(repeats):
            stream.write(os.urandom(64 * 1024))
            stream.flush()
            started_s = time.perf_counter()
            os.fsync(stream.fileno())
            times_ms.append(1e3 * (time.perf_counter() - started_s))
    return {"median_ms": statistics.median(times_ms), "max_ms": max(times_ms), "bytes_between_fsyncs": 64 * 1024}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="steps per run (default 20000)")
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temporary directory)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as directory:
        directory = Path(directory)
        results = {
            "step_only": measure(args.steps, directory, label=False),
            "step_and_label": measure(args.steps, directory, label=True),
            "fsync_64k": fsync_cost(directory),
            "filesystem_dir": str(directory),
        }
    for name in ("step_only", "step_and_label"):
        r = results[name]
        print(
            f"{name:15s} {r['mean_us_per_step']:7.1f} us/step mean, "
            f"{r['median_us_per_step']:6.1f} median, {r['p99_us_per_step']:7.1f} p99, "
            f"{r['max_us_per_step']:8.1f} max (includes the once-a-second fsync); "
            f"{r['bytes_per_step']:6.0f} B/step; {100 * r['share_of_100hz_tick']:.2f} % "
            f"of a 100 Hz tick; read back {r['read_us_per_step']:.1f} us/step"
        )
    f = results["fsync_64k"]
    print(f"fsync of 64 KiB: {f['median_ms']:.2f} ms median, {f['max_ms']:.2f} ms max ({results['filesystem_dir']})")
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "recorder_cost.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out / 'recorder_cost.json'}")


if __name__ == "__main__":
    main()
