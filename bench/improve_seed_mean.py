"""Bench: a round of the ask-for-help loop driven by the mean of its seeds instead of the kept one
(docs/learning.md §7, thirteenth pass; tried, not built).

Owns: reading a finished loop's folder (``scoutctl experiment improve --out DIR``), building the
mean of round N's seed networks (``models/round-N-seed-S.safetensors``) as one network of the
same form (the first layers stacked, the last layers side by side over their count: the mean of
their commands, to rounding), and driving both it and the round's kept network the way the loop
drives a round, on the loop's own emulator seeds: ``runs_per_round`` runs in the changed world
with the scripted hand-over and lift-clear, ``original_runs`` on the original task. Prints, per
loop, the alerts in the changed region, the original task's error as a multiple of round 0's and
the error in the changed region, for both, and writes bench/results/improve_seed_mean.json.
Must never: train anything, or write into the loop's folder (its runs write into a temporary one).

    .venv/bin/scoutctl experiment improve --world wall-end-round --first-sim-seed 7 --out /tmp/l7
    .venv/bin/python bench/improve_seed_mean.py /tmp/l7 [more loop folders] [--round 1] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)


def mean_network(bundles: list[dict]) -> dict:
    """One bundle whose network computes the mean of ``bundles``' commands (same inputs and
    scaling, checked): block-diagonal hidden layers, the output layer averaged."""
    first = dict(bundles[0])
    for other in bundles[1:]:
        for key, value in first["normalisation"].items():
            if not np.array_equal(other["normalisation"][key], value):
                raise ValueError(f"the seeds' {key} differ: they were not trained on one set")
    count, depth = len(bundles), len(first["weights"])
    layers = []
    for i in range(depth):
        weights = [b["weights"][i]["weight"] for b in bundles]
        biases = [b["weights"][i]["bias"] for b in bundles]
        if i == depth - 1:
            weight, bias = np.concatenate(weights, axis=1) / count, np.mean(biases, axis=0)
        elif i == 0:
            weight, bias = np.concatenate(weights, axis=0), np.concatenate(biases)
        else:
            rows = sum(w.shape[0] for w in weights)
            weight = np.zeros((rows, sum(w.shape[1] for w in weights)))
            r = c = 0
            for w in weights:
                weight[r : r + w.shape[0], c : c + w.shape[1]] = w
                r, c = r + w.shape[0], c + w.shape[1]
            bias = np.concatenate(biases)
        layers.append({"weight": weight, "bias": bias})
    first["weights"] = layers
    first["layer_sizes"] = [layers[0]["weight"].shape[1]] + [layer["weight"].shape[0] for layer in layers]
    return first


def drive_round(loop: str, round_n: int, model: str) -> dict:
    """``model`` driven as the loop drove round ``round_n`` (its plan's seeds and times)."""
    from scoutd.jobs.common import RobotChoice
    from scoutd.jobs.improve import BASE_WORLD, TASK, ChangedRegion, round_figures
    from scoutd.jobs.policy_run import RunRequest, run_policy
    from scoutd.userdata import DataLayout
    from sim_backend.world import World

    report = json.loads((Path(loop) / "report.json").read_text())
    plan = report["plan"]
    with tempfile.TemporaryDirectory(prefix="seed-mean-") as scratch:
        data = DataLayout(Path(scratch))
        common = dict(model=model, task=TASK, duration=plan["run_time_s"], rate=plan["rate_hz"])
        handover = dict(
            on_alert="stop",
            requests=str(data.requests),
            handover="scripted",
            handover_time=plan["handover_time_s"],
            record=str(Path(scratch) / "interventions"),
            lift_clear=True,
        )
        seed = plan["first_sim_seed"]
        runs = [
            run_policy(
                RunRequest(**common, **handover), RobotChoice(sim=True, world=plan["world"], seed=seed + k), data=data
            )
            for k in range(plan["runs_per_round"])
        ]
        original = [
            run_policy(
                RunRequest(**common, on_alert="continue"),
                RobotChoice(sim=True, world=BASE_WORLD, seed=seed + k),
                data=data,
            )
            for k in range(plan["original_runs"])
        ]
        world = World.load(plan["world"])
        row = round_figures(round_n, runs, original, ChangedRegion(world, World.load(BASE_WORLD)), world)
    base_m = report["rounds"][0]["original_task"]["positional_error_m"]
    return {
        "alerts_changed_region": row["alerts"]["changed_region"],
        "original_task_ratio": row["original_task"]["positional_error_m"] / base_m,
        "error_changed_region_m": row["changed_region"]["positional_error_m"],
        "collisions": row["collisions"]["total"],
    }


def one_loop(loop: str, round_n: int) -> dict:
    from scoutd.learning.bundle import load_bundle, write_bundle

    models = Path(loop) / "models"
    seeds = sorted(models.glob(f"round-{round_n}-seed-*.safetensors"))
    if len(seeds) < 2:
        raise SystemExit(
            f"{loop}: round {round_n} kept fewer than two seed bundles; run the loop with --seeds 2 or more"
        )
    report = json.loads((Path(loop) / "report.json").read_text())
    with tempfile.TemporaryDirectory(prefix="seed-mean-model-") as scratch:
        mean = write_bundle(Path(scratch) / "mean.safetensors", mean_network([load_bundle(p) for p in seeds]))
        return {
            "loop": str(loop),
            "world": report["plan"]["world"],
            "first_sim_seed": report["plan"]["first_sim_seed"],
            "round_0_alerts_changed_region": report["rounds"][0]["alerts"]["changed_region"],
            "kept_seed": drive_round(loop, round_n, str(models / f"round-{round_n}.safetensors")),
            "mean_of_seeds": drive_round(loop, round_n, str(mean)),
            "seeds": len(seeds),
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("loops", nargs="+", help="folders of finished `scoutctl experiment improve` loops")
    parser.add_argument("--round", type=int, default=1, help="the round whose seeds are averaged (default 1)")
    parser.add_argument("--workers", type=int, default=2, help="loops driven at once (default 2)")
    args = parser.parse_args()
    for loop in args.loops:
        if not (Path(loop) / "report.json").is_file():
            parser.error(f"{loop}: no report.json; give the --out folder of a finished improve loop")
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = list(pool.map(one_loop, args.loops, [args.round] * len(args.loops)))
    halved = {"kept_seed": 0, "mean_of_seeds": 0}
    print(f"round {args.round}: alerts in the changed region / original task x round 0 / error in the region (m)")
    for row in rows:
        before = row["round_0_alerts_changed_region"]
        cells = []
        for name in ("kept_seed", "mean_of_seeds"):
            r = row[name]
            halved[name] += r["alerts_changed_region"] <= before / 2
            cells.append(
                f"{name} {r['alerts_changed_region']:.2f} / {r['original_task_ratio']:.2f} x / "
                f"{r['error_changed_region_m']:.3f} m"
            )
        print(f"  {row['world']} N = {row['first_sim_seed']}: round 0 {before:.2f}; " + "; ".join(cells))
    print(f"halved after the round: kept seed {halved['kept_seed']} of {len(rows)}, mean {halved['mean_of_seeds']}")
    path = write_result("improve_seed_mean", {"round": args.round, "loops": rows, "halved": halved})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
