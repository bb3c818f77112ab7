"""Bench: the floor under an experiment's mean vector difference (MVD), and how much of each
training set's MVD lies above it.

Owns: scoring, the way the experiment scores a network, (1) the key sensor read on the task's
ideal path with a noise-free sonar ring (the world's geometry and the whole-inch readings
alone), (2) a noiseless person (no hand noise, no reaction delay) and (3) the default person
driving the test run without ever repositioning, each against every demonstration set's
characteristic vector of an experiment folder; then that experiment's unfiltered, filtered and
hand-filtered MVD with their ratios to the person's, and the ratio the hand filter would reach
if its networks drove as well as the person. Prints the figures and writes
bench/results/mvd_floor-TASK.json. Must never: train or tune anything, or change the metric.

    .venv/bin/python bench/mvd_floor.py midline DATA/experiments/midline   # ~1 min
    .venv/bin/python bench/mvd_floor.py wall-follow /tmp/exp/wall
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)

#: The person never starts a repositioning within the run.
NEVER_REPOSITION = (("reposition_interval_s", (1e9, 1e9)), ("first_reposition_after_s", (1e9, 1e9)))
PEOPLE = {
    "person": NEVER_REPOSITION,
    "noiseless person": NEVER_REPOSITION + (("stick_noise", 0.0), ("reaction_delay_s", 0.0)),
}
#: Points along the ideal path at which the noise-free ring is read.
PATH_STEP_M = 0.02


def ideal_path_key(world, task: str, view: str, key_indices, length_m: float) -> np.ndarray:
    """The key sensors' values on the first ``length_m`` of the ideal path (the stretch a test
    run covers), heading along it, with a noise-free ring."""
    from scoutd.learning.views import make_view
    from sim_backend.sonar import SONAR_COUNT, SonarRing
    from sim_backend.world import PathGeometry, Pose

    path = PathGeometry(world.task(task).ideal_path)
    ring = SonarRing()
    rows = []
    for s in np.arange(0.0, min(length_m, path.length), PATH_STEP_M):
        x, y = path.point_at(float(s))
        pose = Pose(float(x), float(y), float(path.heading_at(float(s))))
        rows.append([ring.measure_in(i, pose, world) for i in range(SONAR_COUNT)])
    return make_view(view).compute(np.asarray(rows, dtype=np.float64))[:, list(key_indices)]


def main() -> int:
    from scoutd.jobs.experiment import ExperimentPlan, record_set
    from scoutd.learning.metrics import vector_differences
    from scoutd.learning.selection import load_sidecar
    from scoutd.runtime.recording import load_demo_arrays
    from sim_backend.world import World

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task", choices=("wall-follow", "midline"))
    parser.add_argument("experiment", type=Path, help="a `scoutctl experiment TASK --out` folder (full size)")
    args = parser.parse_args()
    report_path = args.experiment / "report.json"
    sidecars = sorted((args.experiment / "demos").glob("*.selection.json"))
    if not report_path.is_file() or not sidecars:
        print(f"{args.experiment}: no report.json or recordings: run `scoutctl experiment {args.task} --out DIR` first")
        return 2
    report = json.loads(report_path.read_text())
    plan = ExperimentPlan.for_task(args.task, quick=False, seeds=None, sets=None)
    world = World.load(plan.test_world)
    selections = [load_sidecar(p) for p in sidecars]
    figures: dict = {"task": args.task, "experiment": str(args.experiment), "sets": []}
    for index, sel in enumerate(selections):
        row = {
            "set": index,
            "view": sel.view,
            "key_sensors": list(sel.key_names),
            "characteristic_vector": [float(c) for c in sel.characteristic_vector],
            "mvd": {},
            "positional_error_cm": {},
        }
        covered_m = 0.0
        for name, overrides in PEOPLE.items():
            person_plan = replace(plan, demonstrator=overrides, episodes=1, episode_time_s=plan.run_time_s)
            with tempfile.TemporaryDirectory() as tmp:
                demo = load_demo_arrays([record_set(person_plan, index, Path(tmp))])
            diffs = vector_differences(demo.sonar_in, sel.view, sel.key_indices, sel.characteristic_vector)
            error = [world.distance_to_ideal_path(plan.task, x, y) for x, y, _ in demo.pose]
            row["mvd"][name] = float(diffs.mean())
            row["positional_error_cm"][name] = float(100 * np.mean(np.abs(error)))
            covered_m = max(covered_m, max(world.along_ideal_path(plan.task, x, y) for x, y, _ in demo.pose))
        key = ideal_path_key(world, plan.task, sel.view, sel.key_indices, covered_m)
        row["ideal_path_key_median"] = [float(m) for m in np.median(key, axis=0)]
        row["mvd"]["ideal path, noise-free ring"] = float(
            np.sqrt(((key - np.asarray(sel.characteristic_vector)) ** 2).sum(axis=1)).mean()
        )
        nets = [r for r in report["runs"] if r["set"] == index and not r["failed"]]
        for sel_name in ("none", "auto", "truth"):
            row["mvd"][f"networks {sel_name}"] = float(
                np.mean([r["mean_vector_difference"] for r in nets if r["selection"] == sel_name])
            )
        figures["sets"].append(row)
        print(
            f"set {index} (cv {row['characteristic_vector']}, ideal-path median {row['ideal_path_key_median']}): "
            + ", ".join(f"{k} {v:.2f}" for k, v in row["mvd"].items()),
            flush=True,
        )
    t2 = report["table2"]
    mvd = {s: t2[s]["mean_vector_difference"] for s in ("none", "auto", "truth")}
    person = float(np.mean([r["mvd"]["person"] for r in figures["sets"]]))
    noiseless = float(np.mean([r["mvd"]["noiseless person"] for r in figures["sets"]]))
    geometry = float(np.mean([r["mvd"]["ideal path, noise-free ring"] for r in figures["sets"]]))
    figures["summary"] = {
        "mvd_unfiltered": mvd["none"],
        "mvd_filtered": mvd["auto"],
        "mvd_hand_filtered": mvd["truth"],
        "mvd_person": person,
        "mvd_noiseless_person": noiseless,
        "mvd_ideal_path_noise_free": geometry,
        "person_vs_unfiltered": person / mvd["none"],
        "filtered_vs_unfiltered": mvd["auto"] / mvd["none"],
        "hand_filtered_vs_unfiltered": mvd["truth"] / mvd["none"],
        "hand_filtered_above_person": mvd["truth"] - person,
        "filtered_above_person": mvd["auto"] - person,
        "room_under_0.25_goal_above_person": 0.25 * mvd["none"] - person,
    }
    s = figures["summary"]
    print(
        f"{args.task}: MVD unfiltered {mvd['none']:.2f}, filtered {mvd['auto']:.2f}, hand-filtered "
        f"{mvd['truth']:.2f}; the person without repositioning {person:.2f} (noiseless {noiseless:.2f}, "
        f"ideal path with a noise-free ring {geometry:.2f})\n"
        f"  person/unfiltered {s['person_vs_unfiltered']:.3f} (a network as good as the person); "
        f"filtered/unfiltered {s['filtered_vs_unfiltered']:.3f}; "
        f"hand/unfiltered {s['hand_filtered_vs_unfiltered']:.3f}\n"
        f"  above the person: hand-filtered {s['hand_filtered_above_person']:.2f}, filtered "
        f"{s['filtered_above_person']:.2f}; the 0.25 goal leaves {s['room_under_0.25_goal_above_person']:.2f}"
    )
    print(f"wrote {write_result(f'mvd_floor-{args.task}', figures)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
