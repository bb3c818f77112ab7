"""Bench: per-tick latency of the trained 9-6-2 policy on one 16-sonar reading, against 1 ms.

Owns: timing, one call at a time, the ways the runtime could evaluate the network a bundle
holds, after training a small model in-process on a synthetic wall-following demonstration
(so the bench needs no recordings):

* torch, ``torch.inference_mode()``, on the network rebuilt from the bundle: the bare module
  call on a ready normalised tensor, and the whole step from the 9 inputs to wheel commands
  (tensor from numpy, normalise, network, back to numpy, de-normalise);
* numpy ``Policy.forward_numpy`` on the 9 inputs;
* ``Policy.step`` on a 16-sonar reading, what ``PolicySource`` calls every control tick
  (input check, sensor view, network, output check), and the same step composed from the
  public pieces (``PolicyInputs.compute`` over the previous and current reading, then
  ``forward_numpy``), which is how ``step`` was written before its fast path.

p50 / p99 / max in microseconds and each as a fraction of the 1 ms target; outputs checked
against each other (max abs difference, 0.1 in/s). Printed and written to
bench/results/inference_latency.json. Must never: assert a speed.

    .venv/bin/python bench/inference_latency.py [--iterations 20000]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.bundle import load_bundle, save_bundle  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.dataset import DemoArrays  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.model import Policy, build_mlp  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.selection import select  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.train import train  # noqa: E402  (bench scripts run from a checkout)

TARGET_US = 1000.0
WARM_UP = 500
#: The loop ticks at 10 Hz; the stream fed to ``step`` advances by one tick per call.
TICK_S = 0.1


def wall_following_demo(steps: int = 3000, seed: int = 0) -> DemoArrays:
    """A person following a wall on the left: wheel commands steer by the left sonars."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * TICK_S
    lateral_in = 6.0 * np.sin(t / 7.0) + rng.normal(0, 0.5, steps)
    sonar = np.full((steps, 16), 255.0)
    sonar[:, 4] = 24.0 + lateral_in
    sonar[:, 3] = sonar[:, 5] = 26.0 + 1.08 * lateral_in + rng.normal(0, 0.7, steps)
    sonar[:, 2] = np.where(rng.random(steps) < 0.3, 255.0, 34.0 + 1.4 * lateral_in)
    sonar[:, 0] = np.where(rng.random(steps) < 0.1, 120.0 + rng.normal(0, 5, steps), 255.0)
    steer = -4.0 * lateral_in
    cmd = np.stack([100.0 + steer, 100.0 - steer], axis=1) + rng.normal(0, 3, (steps, 2))
    return DemoArrays(sonar_in=np.round(sonar), cmd=cmd, episode=np.repeat(np.arange(3), -(-steps // 3))[:steps], t=t)


def trained_bundle(work: Path, demo: DemoArrays) -> dict:
    """9-6-2: every other sonar plus the one most consistent key sensor, saved and loaded back."""
    selection = select(demo, key_mode="count", key_count=1)
    result = train(demo, selection, seeds=[0], epochs=30, progress=False)
    return load_bundle(save_bundle(work / "bench.policy", result, selection))


def torch_network(bundle: dict) -> torch.nn.Sequential:
    net = build_mlp(bundle["layer_sizes"], bundle["activation"])
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for module, layer in zip(linear, bundle["weights"], strict=True):
            module.weight.copy_(torch.from_numpy(layer["weight"]))
            module.bias.copy_(torch.from_numpy(layer["bias"]))
    return net.eval()


def latencies_us(call, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and thread CPU time of each call; ``call(i)`` is given the iteration number.

    Wall time is what the loop waits; CPU time leaves out the moments another process had the
    core, which on a shared machine is most of the tail.
    """
    for i in range(WARM_UP):
        call(i)
    wall = np.empty(iterations)
    cpu = np.empty(iterations)
    wall_clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for i in range(iterations):
        begin_cpu = cpu_clock()
        begin = wall_clock()
        call(i)
        wall[i] = wall_clock() - begin
        cpu[i] = cpu_clock() - begin_cpu
    return wall / 1000.0, cpu / 1000.0


def summary(us: np.ndarray, cpu_us: np.ndarray) -> dict:
    p50, p99 = np.percentile(us, [50, 99])
    cpu50, cpu99 = np.percentile(cpu_us, [50, 99])
    return {
        "p50_us": float(p50),
        "p99_us": float(p99),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
        "p50_of_target": float(p50 / TARGET_US),
        "p99_of_target": float(p99 / TARGET_US),
        "max_of_target": float(us.max() / TARGET_US),
        "over_target": int((us > TARGET_US).sum()),
        "cpu_p50_us": float(cpu50),
        "cpu_p99_us": float(cpu99),
        "cpu_max_us": float(cpu_us.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=20_000)
    args = parser.parse_args()
    n = args.iterations
    demo = wall_following_demo()
    with tempfile.TemporaryDirectory(prefix="inference-latency-") as tmp:
        bundle = trained_bundle(Path(tmp), demo)
    policy = Policy.from_bundle(bundle)
    net = torch_network(bundle)
    norm = dict(bundle["normalisation"])
    norm_t = {k: torch.from_numpy(v.copy()) for k, v in bundle["normalisation"].items()}

    # Readings cycle through the demonstration so every call sees a different row, as on the robot.
    sonar_rows = [row.copy() for row in demo.sonar_in]
    input_rows = policy.inputs.compute(demo.sonar_in, demo.t, demo.episode)
    inputs_1 = [row.reshape(1, -1).copy() for row in input_rows]
    rows = len(sonar_rows)
    normalised_t = [torch.from_numpy((x - norm["input_mean"]) / norm["input_std"]) for x in inputs_1]

    def torch_module(i):
        with torch.inference_mode():
            return net(normalised_t[i % rows])

    def torch_step(i):
        with torch.inference_mode():
            x = (torch.from_numpy(inputs_1[i % rows]) - norm_t["input_mean"]) / norm_t["input_std"]
            y = net(x).numpy()
        return y * norm["output_std"] + norm["output_mean"]

    def numpy_forward(i):
        return policy.forward_numpy(inputs_1[i % rows])

    def policy_step(i):
        return policy.step(sonar_rows[i % rows], i * TICK_S)

    reference_previous: list = []

    def composed_step(i):
        row = sonar_rows[i % rows].reshape(1, -1)
        now = i * TICK_S
        if reference_previous:
            stack, times = np.vstack([reference_previous[0], row]), np.array([reference_previous[1], now])
        else:
            stack, times = row, np.array([now])
        reference_previous[:] = [row, now]
        return policy.forward_numpy(policy.inputs.compute(stack, times)[-1:])[0]

    load_before = os.getloadavg()
    timings = {}
    for name, call in (
        ("torch_module", torch_module),
        ("torch_step", torch_step),
        ("numpy_forward", numpy_forward),
        ("policy_step", policy_step),
        ("composed_step", composed_step),
    ):
        policy.reset()
        reference_previous.clear()
        gc.collect()
        timings[name] = summary(*latencies_us(call, n))

    # Agreement: the same readings through every path, from a fresh start.
    policy.reset()
    reference_previous.clear()
    check = min(rows, 2000)
    stepped = np.array([policy_step(i) for i in range(check)])
    composed = np.array([composed_step(i) for i in range(check)])
    with torch.inference_mode():
        y = net(torch.from_numpy((input_rows[:check] - norm["input_mean"]) / norm["input_std"])).numpy()
    by_torch = y * norm["output_std"] + norm["output_mean"]
    by_numpy = policy.forward_numpy(input_rows[:check])
    agreement = {
        "rows": check,
        "numpy_vs_torch": float(np.abs(by_numpy - by_torch).max()),
        "step_vs_torch": float(np.abs(stepped - by_torch).max()),
        "step_vs_composed": float(np.abs(stepped - composed).max()),
    }
    load_after = os.getloadavg()

    torch_p50 = timings["torch_step"]["p50_us"]
    numpy_p50 = timings["numpy_forward"]["p50_us"]
    print(
        f"{'-'.join(map(str, bundle['layer_sizes']))} {bundle['activation']} network, inputs "
        f"{', '.join(bundle['input_names'])}; {n} calls each, torch threads {torch.get_num_threads()}, "
        f"load average {load_before[0]:.1f}"
    )
    print(f"{'path':34} {'p50 us':>8} {'p99 us':>8} {'max us':>9}  p50/1ms  p99/1ms  >1ms   cpu p50  cpu p99")
    titles = {
        "torch_module": "torch module only (inference_mode)",
        "torch_step": "torch, 9 inputs -> wheels",
        "numpy_forward": "numpy Policy.forward_numpy",
        "policy_step": "Policy.step (the loop's call)",
        "composed_step": "step as before its fast path",
    }
    for name, s in timings.items():
        print(
            f"{titles[name]:34} {s['p50_us']:8.1f} {s['p99_us']:8.1f} {s['max_us']:9.1f}  {s['p50_of_target']:7.3f}"
            f"  {s['p99_of_target']:7.3f}  {s['over_target']:4d}  {s['cpu_p50_us']:8.1f} {s['cpu_p99_us']:8.1f}"
        )
    print(
        f"max abs difference (0.1 in/s) over {check} rows: numpy vs torch {agreement['numpy_vs_torch']:.2e}, "
        f"step vs torch {agreement['step_vs_torch']:.2e}, step vs composed {agreement['step_vs_composed']:.2e}"
    )
    verdict = "torch is faster than numpy" if torch_p50 < numpy_p50 else "numpy is faster than torch"
    print(
        f"the control loop calls Policy.step (numpy, p50 {timings['policy_step']['p50_us']:.1f} us); from the same "
        f"9 inputs {verdict} (p50 {numpy_p50:.1f} us numpy vs {torch_p50:.1f} us torch)"
    )
    path = write_result(
        "inference_latency",
        {
            "network": {
                "layer_sizes": bundle["layer_sizes"],
                "activation": bundle["activation"],
                "inputs": bundle["input_names"],
                "dtype": "float64",
            },
            "iterations": n,
            "warm_up": WARM_UP,
            "target_us": TARGET_US,
            "torch_threads": torch.get_num_threads(),
            "load_average": {"before": load_before[0], "after": load_after[0]},
            "cpus": os.cpu_count(),
            "timings": timings,
            "agreement_max_abs_tenth_in_s": agreement,
            "loop_uses": "numpy via Policy.step (scoutd.runtime.policy_source.PolicySource)",
            "torch_faster_than_numpy": bool(torch_p50 < numpy_p50),
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
