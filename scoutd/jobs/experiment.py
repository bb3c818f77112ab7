"""The experiment job: the paper's experiments (§3.1 wall-following, §3.2 midline), in
simulation, end to end.

Owns: the protocol (demonstration sets recorded by the scripted demonstrator; each set used
unfiltered, filtered and ground-truth filtered; each trained with several initial weight
seeds; each network run autonomously), the report in the form of Tables 1 and 2 (markdown,
JSON, PNG) and the check against the targets. Must never: change the method to fit the
targets; it reports what it measured. It prints nothing: progress goes to listeners.
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from scoutd.jobs.events import Listeners
from scoutd.jobs.request import JobRequest, check_at_least, check_choice
from scoutd.learning.views import view_for_task

if TYPE_CHECKING:  # imported where the experiment runs: the emulator is loaded only then
    from scoutd.robot import RobotHandle
    from sim_backend.protocol_scoutsim import Serial as EmulatorPort
    from sim_backend.world import Pose

SELECTIONS = ("none", "auto", "truth")
SELECTION_TITLES = {"none": "non-filtered", "auto": "filtered", "truth": "hand filtered"}


@dataclass(frozen=True)
class ExperimentPlan:
    task: str
    demo_world: str
    test_world: str
    view: str
    sets: int = 3
    seeds: int = 5
    episodes: int = 3
    episode_time_s: float = 60.0
    epochs: int = 100
    run_time_s: float = 60.0
    #: Overrides of the scripted demonstrator's DemonstratorParams for the demonstrations.
    demonstrator: tuple[tuple[str, object], ...] = ()

    #: What ``--quick`` changes: the smaller version for CI.
    QUICK: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {"sets": 2, "seeds": 2, "episodes": 2, "episode_time_s": 40.0, "epochs": 40, "run_time_s": 30.0}
    )

    @classmethod
    def default(cls, name: str) -> Any:
        """The full experiment's ``name`` (the verb's --help shows it)."""
        return cls.__dataclass_fields__[name].default

    @staticmethod
    def for_task(task: str, *, quick: bool, seeds: int | None, sets: int | None) -> ExperimentPlan:
        paper_task, demo_world, test_world = {
            "wall-follow": ("wall-follow-left", "straight-wall", "straight-wall"),
            "midline": ("midline", "hallway", "hallway"),
        }[task]
        # the view is the one filter and train choose for this task
        plan = ExperimentPlan(
            paper_task, demo_world, test_world, view_for_task(paper_task), **(ExperimentPlan.QUICK if quick else {})
        )
        if seeds is not None:
            plan = replace(plan, seeds=seeds)
        if sets is not None:
            plan = replace(plan, sets=sets)
        return plan


@dataclass(frozen=True)
class ExperimentResult:
    """What an experiment measured: the report of Tables 1 and 2, and where its files are."""

    plan: ExperimentPlan
    #: Per demonstration set: each metric for the non-filtered and the filtered networks.
    table1: tuple[dict, ...]
    #: Per training set ("none", "auto", "truth"): each metric, failures, networks and collisions.
    table2: dict
    #: Each target with its measured value and whether it was met.
    targets: dict
    #: Per demonstration set: the filter's precision and recall against the ground truth.
    filter_scores: tuple[dict, ...]
    #: Every network run: its set, training set, seed, model and metrics.
    runs: tuple[dict, ...]
    seconds: float
    out_dir: Path
    #: The trajectories figure.
    plot: str

    def to_json(self, *, runs: bool = False) -> dict[str, Any]:
        """The report (``scoutctl experiment --json``); ``runs``: every run too, as report.json has."""
        out = {
            "plan": dict(self.plan.__dict__),
            "table1": list(self.table1),
            "table2": self.table2,
            "targets": self.targets,
            "filter_scores": list(self.filter_scores),
            "seconds": self.seconds,
            "plot": self.plot,
        }
        if runs:
            out["runs"] = list(self.runs)
        return out


def _emulator(robot: RobotHandle) -> EmulatorPort:
    """The emulator behind ``robot``: the experiment runs in simulation only."""
    if robot.sim is None:
        raise RuntimeError(f"{robot.url} is not an emulated robot: the experiment runs in simulation")
    return robot.sim


def _true_pose(robot: RobotHandle) -> Pose:
    """The emulated robot's true pose: how the scripted person sees it."""
    from sim_backend.world import Pose

    pose = robot.true_pose()
    if pose is None:
        raise RuntimeError(f"{robot.url} is not an emulated robot: a scripted person needs its true pose")
    return Pose(*pose)


def _mean(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def run_experiment(plan: ExperimentPlan, out_dir: Path, *, listeners: Listeners | None = None) -> ExperimentResult:
    """Record, filter, train and run as ``plan`` says, into ``out_dir`` (report.md, report.json,
    trajectories.png, the recordings and models). Each demonstration set and training set done
    is a ``set`` event."""
    from scoutd.jobs.demo import DemoRequest, record_session
    from scoutd.jobs.policy_run import PolicyRun, RunOptions
    from scoutd.learning.bundle import BUNDLE_SUFFIX, load_bundle, save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.selection import SelectionParams, save_sidecar, select
    from scoutd.learning.train import train
    from scoutd.reports.run_plots import RunPath, plot_comparison
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.loop import ConnectSettings, ControlLoop
    from scoutd.runtime.recording import load_demo_arrays
    from scoutd.runtime.safety import SafetyLayer
    from scoutd.runtime.sources import ScriptedSource
    from sim_backend.demonstrators import JoystickDemonstrator, make_demonstrator
    from sim_backend.world import World

    listeners = listeners or Listeners()
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "demos").mkdir(exist_ok=True)
    (out_dir / "models").mkdir(exist_ok=True)
    demo_world = World.load(plan.demo_world)
    test_world = World.load(plan.test_world)
    results = []
    selection_scores = []
    paths_by_selection: dict[str, list[RunPath]] = {s: [] for s in SELECTIONS}
    overrides: dict[str, Any] = dict(plan.demonstrator)  # make_demonstrator checks each against its field

    def demonstrator(set_index: int, episode: int) -> JoystickDemonstrator:
        return make_demonstrator(plan.task, demo_world, 1000 * (set_index + 1) + episode, **overrides)

    for set_index in range(plan.sets):
        robot = open_robot(sim_url(plan.demo_world, seed=100 + set_index))
        try:
            start = demo_world.task_start(plan.task)
            source = ScriptedSource(functools.partial(demonstrator, set_index), functools.partial(_true_pose, robot))
            demo_path = record_session(
                robot,
                source,
                DemoRequest(
                    task=plan.task, episodes=plan.episodes, episode_time=plan.episode_time_s, reset_time=1.0, rate=10.0
                ),
                out_dir=out_dir / "demos",
                input_name="scripted",
                world_name=plan.demo_world,
                reset_hook=lambda _e, robot=robot, start=start: _emulator(robot).robot.place(start),
            ).file
        finally:
            robot.close()
        demo = load_demo_arrays([demo_path])
        selection = select(demo, SelectionParams(view=plan.view))
        save_sidecar(selection, demo_path)
        scores = selection.scores
        if scores is None:
            raise RuntimeError(f"{demo_path}: the recording has no ground-truth labels to score the filter against")
        selection_scores.append({"set": set_index, **scores, "key_sensors": selection.key_names})
        listeners.emit(
            "set",
            f"set {set_index}: {demo.steps} steps recorded, key sensors {selection.key_names}, "
            f"precision {scores['precision']:.2f} recall {scores['recall']:.2f}",
            set=set_index,
        )
        for sel in SELECTIONS:
            trained = train(
                demo, selection, selection=sel, seeds=list(range(plan.seeds)), epochs=plan.epochs, progress=False
            )
            calibration = calibrate_monitor(selection, trained.train_mask | trained.val_mask, demo=demo)
            for index, seed_info in enumerate(trained.per_seed):
                model_path = out_dir / "models" / f"set{set_index}-{sel}-seed{seed_info['seed']}{BUNDLE_SUFFIX}"
                save_bundle(model_path, trained, selection, calibration, network_index=index)
                bundle = load_bundle(model_path)
                robot = open_robot(sim_url(plan.test_world, seed=7))
                try:
                    _emulator(robot).robot.place(test_world.task_start(plan.task))
                    loop = ControlLoop(
                        robot.driver, SafetyLayer(), clock=robot.clock, connect=ConnectSettings(zero_odometry=True)
                    )
                    run = PolicyRun(
                        loop,
                        bundle,
                        str(model_path),
                        RunOptions(duration_s=plan.run_time_s, on_alert="continue", task=plan.task),
                        true_pose=robot.true_pose,
                    )
                    trace = run.run()
                    metrics = run.metrics(test_world)
                finally:
                    robot.close()
                xy = np.asarray([p for p in trace.truth if p is not None])[:, :2] if trace.truth else np.zeros((0, 2))
                results.append(
                    {
                        "set": set_index,
                        "selection": sel,
                        "seed": seed_info["seed"],
                        "model": str(model_path),
                        **metrics.to_dict(),
                    }
                )
                paths_by_selection[sel].append(
                    RunPath(
                        xy,
                        set_index,
                        seed_info["seed"],
                        failed=bool(metrics.failed),
                        collisions=int(metrics.collisions),
                    )
                )
            listeners.emit(
                "set",
                f"set {set_index} {SELECTION_TITLES[sel]:>13}: "
                + ", ".join(
                    f"mvd {r['mean_vector_difference']:.1f}{' FAIL' if r['failed'] else ''}"
                    for r in results
                    if r["set"] == set_index and r["selection"] == sel
                ),
                set=set_index,
                selection=sel,
            )
    report = summarise(plan, results, selection_scores)
    report["seconds"] = round(time.monotonic() - started, 1)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (out_dir / "report.md").write_text(markdown(report))
    ideal = test_world.task(plan.task).ideal_path
    report["plot"] = str(
        plot_comparison(
            {SELECTION_TITLES[s]: paths_by_selection[s] for s in SELECTIONS},
            out_dir / "trajectories.png",
            title=plan.task,
            world=test_world,
            ideal_path=ideal,
        )
    )
    result = ExperimentResult(
        plan,
        tuple(report["table1"]),
        report["table2"],
        report["targets"],
        tuple(report["filter_scores"]),
        tuple(results),
        report["seconds"],
        out_dir,
        report["plot"],
    )
    (out_dir / "report.json").write_text(json.dumps(result.to_json(runs=True), indent=2, default=float) + "\n")
    return result


METRICS = (
    ("mean_vector_difference", "mean vector difference"),
    ("key_sensor_std", "standard deviation"),
    ("positional_error_m", "positional error (m)"),
)


def summarise(plan: ExperimentPlan, results: list[dict], selection_scores: list[dict]) -> dict:
    table1 = []
    for set_index in range(plan.sets):
        row: dict[str, Any] = {"set": set_index}
        for sel in ("none", "auto"):
            ok = [r for r in results if r["set"] == set_index and r["selection"] == sel and not r["failed"]]
            row[sel] = {key: _mean(r[key] for r in ok) for key, _ in METRICS} | {"networks": len(ok)}
        table1.append(row)
    table2 = {}
    for sel in SELECTIONS:
        runs = [r for r in results if r["selection"] == sel]
        ok = [r for r in runs if not r["failed"]]
        table2[sel] = {key: _mean(r[key] for r in ok) for key, _ in METRICS}
        table2[sel].update(
            failures=sum(r["failed"] for r in runs), networks=len(runs), collisions=sum(r["collisions"] for r in runs)
        )
    mvd = {s: table2[s]["mean_vector_difference"] for s in SELECTIONS}
    targets: dict[str, dict[str, Any]] = {
        "filtered_vs_unfiltered_mvd": {
            "ratio": mvd["auto"] / mvd["none"] if mvd["none"] else float("nan"),
            "target": "<= 0.25",
            "paper": 0.245,
        },
        "filtered_vs_hand_filtered_mvd": {
            "ratio": mvd["auto"] / mvd["truth"] if mvd["truth"] else float("nan"),
            "target": "<= 1.5",
            "paper": 3.1,
        },
        "failures": {
            "filtered": table2["auto"]["failures"],
            "unfiltered": table2["none"]["failures"],
            "target": "filtered <= unfiltered",
        },
    }
    targets["filtered_vs_unfiltered_mvd"]["met"] = bool(targets["filtered_vs_unfiltered_mvd"]["ratio"] <= 0.25)
    targets["filtered_vs_hand_filtered_mvd"]["met"] = bool(targets["filtered_vs_hand_filtered_mvd"]["ratio"] <= 1.5)
    targets["failures"]["met"] = bool(table2["auto"]["failures"] <= table2["none"]["failures"])
    return {
        "plan": plan.__dict__,
        "table1": table1,
        "table2": table2,
        "targets": targets,
        "filter_scores": selection_scores,
        "runs": results,
    }


def markdown(report: dict) -> str:
    plan = report["plan"]
    lines = [
        f"# Experiment: {plan['task']} (simulation)",
        "",
        (
            f"{plan['sets']} demonstration sets x 3 training sets x {plan['seeds']} seeds = "
            f"{plan['sets'] * 3 * plan['seeds']} networks; "
            f"each run {plan['run_time_s']:g} s in `{plan['test_world']}`. "
            "Failed networks (no forward progress) are left out of the averages, as in the paper."
        ),
        "",
        "## Table 1: per demonstration set (mean over its networks)",
        "",
        "| set | metric | non-filtered | filtered |",
        "|---|---|---|---|",
    ]
    for row in report["table1"]:
        for key, title in METRICS:
            lines.append(
                f"| {chr(ord('A') + row['set'])} | {title} | {row['none'][key]:.2f} | {row['auto'][key]:.2f} |"
            )
    lines += [
        "",
        "## Table 2: average over all networks",
        "",
        "| metric | non-filtered | filtered | hand filtered |",
        "|---|---|---|---|",
    ]
    t2 = report["table2"]
    for key, title in METRICS:
        lines.append(f"| {title} | {t2['none'][key]:.2f} | {t2['auto'][key]:.2f} | {t2['truth'][key]:.2f} |")
    lines.append(f"| failures | {t2['none']['failures']} | {t2['auto']['failures']} | {t2['truth']['failures']} |")
    lines.append(
        f"| collisions | {t2['none']['collisions']} | {t2['auto']['collisions']} | {t2['truth']['collisions']} |"
    )
    lines += ["", "## Targets", ""]
    for name, t in report["targets"].items():
        value = t.get("ratio", f"{t.get('filtered')} vs {t.get('unfiltered')}")
        shown = f"{value:.3f}" if isinstance(value, float) else value
        lines.append(
            f"- {name}: {shown} (target {t['target']}{', paper ' + str(t['paper']) if 'paper' in t else ''}) "
            f"— {'met' if t['met'] else 'NOT met'}"
        )
    lines += ["", "## Filter quality against the demonstrator's ground truth", ""]
    for s in report["filter_scores"]:
        lines.append(
            f"- set {chr(ord('A') + s['set'])}: precision {s.get('precision', float('nan')):.2f}, "
            f"recall {s.get('recall', float('nan')):.2f}, key sensors {', '.join(s['key_sensors'])}"
        )
    return "\n".join(lines) + "\n"


def check_experiment_out(out: Path, *, force: bool) -> None:
    """Before any work: ``out`` is new, or holds an earlier experiment (replaced only with
    ``force``); no file of another kind is ever written over."""
    from scoutd.learning.bundle import BUNDLE_SUFFIX
    from scoutd.outputs import OutputRefusedError, check_output, is_kind

    if out.exists() and not out.is_dir():
        raise OutputRefusedError(f"{out} is a file, not a folder; give --out a folder for the experiment")
    report = check_output(out / "report.json", "report", force=force)
    if (out / "report.md").exists() and not is_kind(report, "report"):
        raise OutputRefusedError(
            f"{out / 'report.md'} exists and is not an experiment report of ours; "
            "refusing to replace it, give --out another folder"
        )
    check_output(out / "trajectories.png", "figure")
    for model in sorted((out / "models").glob(f"*{BUNDLE_SUFFIX}")):
        check_output(model, "model", force=force)


EXPERIMENTS = ("wall-follow", "midline")


@dataclass(frozen=True)
class ExperimentRequest(JobRequest):
    which: str
    quick: bool = False
    #: None: the plan's (ExperimentPlan's default, or its QUICK one).
    seeds: int | None = None
    #: None: the plan's (ExperimentPlan's default, or its QUICK one).
    sets: int | None = None
    #: None: DATA/experiments/WHICH.
    out: str | None = None
    force: bool = False

    def validate(self) -> None:
        check_choice("which", self.which, EXPERIMENTS)
        for name in ("seeds", "sets"):
            if getattr(self, name) is not None:
                check_at_least(name, getattr(self, name), 1)

    def plan(self) -> ExperimentPlan:
        return ExperimentPlan.for_task(self.which, quick=self.quick, seeds=self.seeds, sets=self.sets)
