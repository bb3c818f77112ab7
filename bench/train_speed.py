"""Bench: 100 epochs of the default 9-6-2 network on 10,000 samples, on the machine's 2 cores.

Owns: timing one training run per batch size (full batch, large and default minibatches)
with torch given 1 and 2 threads, and two seeds run side by side in 2 processes (how
``train`` with several seeds can use 2 cores). Prints the figures and writes
bench/results/train_speed.json. Must never: assert a speed.

    .venv/bin/python bench/train_speed.py
"""

from __future__ import annotations

import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scoutd.learning.dataset import DemoArrays  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.selection import select  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.train import train  # noqa: E402  (bench scripts run from a checkout)

SAMPLES = 10_000


def demo(samples: int = SAMPLES) -> DemoArrays:
    """Wall following where the wheel commands are a noisy function of the left sonars."""
    rng = np.random.default_rng(0)
    t = np.arange(samples) * 0.1
    lateral = 6.0 * np.sin(t / 7.0) + rng.normal(0, 0.5, samples)
    sonar = np.full((samples, 16), 255.0)
    sonar[:, 4] = 18.0 + lateral
    sonar[:, 3] = sonar[:, 5] = 19.5 + lateral * 1.08 + rng.normal(0, 0.7, samples)
    sonar[:, 2] = np.where(rng.random(samples) < 0.3, 255.0, 25.0 + 1.4 * lateral)
    steer = -4.0 * lateral
    cmd = np.stack([100.0 + steer, 100.0 - steer], axis=1) + rng.normal(0, 3, (samples, 2))
    return DemoArrays(sonar_in=sonar, cmd=cmd, episode=np.repeat(np.arange(5), samples // 5), t=t)


def timed(data, selection, batch_size, threads, seeds=(0,)):
    begin = time.perf_counter()
    out = train(
        data,
        selection,
        seeds=seeds,
        epochs=100,
        batch_size=batch_size,
        threads=threads,
        progress=False,
        val_fraction=0.2,
    )
    return time.perf_counter() - begin, out


def _one_seed(seed):
    data = demo()
    return timed(data, select(data, key_mode="count", key_count=1), 256, 1, seeds=(seed,))[0]


def main() -> None:
    data = demo()
    selection = select(data, key_mode="count", key_count=1)
    timed(data, selection, 256, 1)  # warm-up
    rows = []
    for batch_size in (8000, 1024, 256):
        for threads in (1, 2):
            seconds, out = timed(data, selection, batch_size, threads)
            entry = out.per_seed[0]
            rows.append(
                {
                    "batch_size": batch_size,
                    "threads": threads,
                    "seconds": seconds,
                    "train_steps": int(out.train_mask.sum()),
                    "layer_sizes": out.layer_sizes,
                    "val_loss": entry["val_loss"],
                    "val_rmse_tenth_in_s": entry["val_rmse_tenth_in_s"],
                }
            )
            print(
                f"batch {batch_size:5d} threads {threads}: {seconds:6.2f} s, val loss "
                f"{entry['val_loss']:.4f}, val rmse {entry['val_rmse_tenth_in_s']:.2f} (0.1 in/s)"
            )
    begin = time.perf_counter()
    # spawn, not fork: a forked child of a process whose torch thread pool is running can hang.
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_one_seed, (0, 1)))
    parallel = time.perf_counter() - begin
    print(f"two seeds in 2 processes (1 thread each, batch 256, incl. process start): {parallel:.2f} s")
    figures = {
        "samples": SAMPLES,
        "epochs": 100,
        "network": "9-6-2 tanh, Adam lr 0.01, float64",
        "runs": rows,
        "two_seeds_two_processes_s": parallel,
    }
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "train_speed.json").write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
