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
import logging
import logging.handlers
import math
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from scoutd.jobs.events import Listeners
from scoutd.jobs.request import JobRequest, RequestError, check_at_least, check_choice, option_name
from scoutd.learning.selection import SelectionParams

if TYPE_CHECKING:  # imported where the experiment runs: the emulator is loaded only then
    from scoutd.jobs.policy_run import Trace
    from scoutd.learning.metrics import RunMetrics
    from scoutd.robot import RobotHandle
    from sim_backend.protocol_scoutsim import Serial as EmulatorPort
    from sim_backend.world import Pose, World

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
        # filtered as `scoutctl filter` and `train` filter by default (--view auto: the view
        # chosen from each recording, in its nearest-echo form); docs/learning.md §8
        plan = ExperimentPlan(
            paper_task, demo_world, test_world, SelectionParams().view, **(ExperimentPlan.QUICK if quick else {})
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


def record_set(plan: ExperimentPlan, set_index: int, out_dir: Path) -> Path:
    """Demonstration set ``set_index`` of ``plan``, recorded by the scripted person into
    ``out_dir``: its episodes, each from the task's start, on a simulator and a person seeded by
    the set (the same set of the same plan is the same recording)."""
    from scoutd.jobs.demo import DemoRequest, record_session
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.sources import ScriptedSource
    from sim_backend.demonstrators import JoystickDemonstrator, make_demonstrator
    from sim_backend.world import World

    demo_world = World.load(plan.demo_world)
    overrides: dict[str, Any] = dict(plan.demonstrator)  # make_demonstrator checks each against its field

    def demonstrator(episode: int) -> JoystickDemonstrator:
        return make_demonstrator(plan.task, demo_world, 1000 * (set_index + 1) + episode, **overrides)

    robot = open_robot(sim_url(plan.demo_world, seed=100 + set_index))
    try:
        start = demo_world.task_start(plan.task)
        source = ScriptedSource(demonstrator, functools.partial(_true_pose, robot))
        return record_session(
            robot,
            source,
            DemoRequest(
                task=plan.task, episodes=plan.episodes, episode_time=plan.episode_time_s, reset_time=1.0, rate=10.0
            ),
            out_dir=out_dir,
            input_name="scripted",
            world_name=plan.demo_world,
            reset_hook=lambda _e: _emulator(robot).robot.place(start),
        ).file
    finally:
        robot.close()


def drive_network(plan: ExperimentPlan, model_path: Path, test_world: World) -> tuple[RunMetrics, Trace]:
    """The network saved at ``model_path`` driven as the experiment drives it: in
    ``plan.test_world`` from the task's start, on the simulator seeded 7, for ``plan.run_time_s``,
    alerts reported and driven through. Returns its metrics against ``test_world`` and its trace."""
    from scoutd.jobs.policy_run import PolicyRun, RunOptions
    from scoutd.learning.bundle import load_bundle
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.loop import ConnectSettings, ControlLoop
    from scoutd.runtime.safety import SafetyLayer

    bundle = load_bundle(model_path)
    robot = open_robot(sim_url(plan.test_world, seed=7))
    try:
        _emulator(robot).robot.place(test_world.task_start(plan.task))
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock, connect=ConnectSettings(zero_odometry=True))
        run = PolicyRun(
            loop,
            bundle,
            str(model_path),
            RunOptions(duration_s=plan.run_time_s, on_alert="continue", task=plan.task),
            true_pose=robot.true_pose,
        )
        trace = run.run()
        return run.metrics(test_world), trace
    finally:
        robot.close()


def run_experiment(plan: ExperimentPlan, out_dir: Path, *, listeners: Listeners | None = None) -> ExperimentResult:
    """Record, filter, train and run as ``plan`` says, into ``out_dir`` (report.md, report.json,
    trajectories.png, the recordings and models). Each demonstration set and training set done
    is a ``set`` event."""
    from scoutd.learning.bundle import BUNDLE_SUFFIX, save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.selection import save_sidecar, select
    from scoutd.learning.train import train
    from scoutd.reports.run_plots import RunPath, plot_comparison
    from scoutd.runtime.recording import load_demo_arrays
    from sim_backend.world import World

    listeners = listeners or Listeners()
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "demos").mkdir(exist_ok=True)
    (out_dir / "models").mkdir(exist_ok=True)
    test_world = World.load(plan.test_world)
    results = []
    selection_scores = []
    paths_by_selection: dict[str, list[RunPath]] = {s: [] for s in SELECTIONS}

    for set_index in range(plan.sets):
        demo_path = record_set(plan, set_index, out_dir / "demos")
        demo = load_demo_arrays([demo_path])
        selection = select(demo, SelectionParams(view=plan.view))
        save_sidecar(selection, demo_path)
        scores = selection.scores
        if scores is None or demo.label is None:
            raise RuntimeError(f"{demo_path}: the recording has no ground-truth labels to score the filter against")
        selection_scores.append(
            {
                "set": set_index,
                **scores,
                "key_sensors": selection.key_names,
                "view": selection.view,
                "steps": demo.steps,
                # what the person actually did, from the ground truth (a sweep row asks for a share)
                "repositioning_share": float(np.mean(demo.label)),
            }
        )
        listeners.emit(
            "set",
            f"set {set_index}: {demo.steps} steps recorded, view {selection.view}, key sensors {selection.key_names}, "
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
                metrics, trace = drive_network(plan, model_path, test_world)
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


#: Goals of issue 13 §3 (the paper measured filtered/unfiltered 0.245, filtered/hand-filtered 3.1).
#: The default person: filtered within 1.15 x hand-filtered; any sweep row: within 1.3 x.
DEFAULT_HAND_FILTERED_LIMIT = 1.15
SWEEP_HAND_FILTERED_LIMIT = 1.3
UNFILTERED_LIMIT = 0.25


def _ratio(numerator: float, denominator: float) -> float:
    return numerator / denominator if denominator and math.isfinite(denominator) else float("nan")


def check_targets(table2: dict, *, hand_filtered_limit: float, unfiltered_limit: float | None) -> dict:
    """Each goal with its measured value and whether it was met: the mean vector difference of
    the filtered networks against the hand-filtered (<= ``hand_filtered_limit``) and the
    unfiltered ones (<= ``unfiltered_limit``; None: not a goal here, reported only), and no more
    failures or collisions with the filter than without. A ratio that cannot be measured (every
    network of a training set failed) is not met."""
    mvd = {s: table2[s]["mean_vector_difference"] for s in SELECTIONS}
    vs_unfiltered = _ratio(mvd["auto"], mvd["none"])
    vs_hand = _ratio(mvd["auto"], mvd["truth"])
    targets: dict[str, dict[str, Any]] = {
        "filtered_vs_unfiltered_mvd": {
            "ratio": vs_unfiltered,
            "target": f"<= {unfiltered_limit:g}" if unfiltered_limit is not None else "reported only",
            "paper": 0.245,
        },
        "filtered_vs_hand_filtered_mvd": {"ratio": vs_hand, "target": f"<= {hand_filtered_limit:g}", "paper": 3.1},
    }
    if unfiltered_limit is not None:
        targets["filtered_vs_unfiltered_mvd"]["met"] = bool(vs_unfiltered <= unfiltered_limit)
    targets["filtered_vs_hand_filtered_mvd"]["met"] = bool(vs_hand <= hand_filtered_limit)
    for count in ("failures", "collisions"):
        targets[count] = {
            "filtered": table2["auto"][count],
            "unfiltered": table2["none"][count],
            "target": "filtered <= unfiltered",
            "met": bool(table2["auto"][count] <= table2["none"][count]),
        }
    return targets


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
    targets = check_targets(table2, hand_filtered_limit=DEFAULT_HAND_FILTERED_LIMIT, unfiltered_limit=UNFILTERED_LIMIT)
    return {
        "plan": plan.__dict__,
        "table1": table1,
        "table2": table2,
        "targets": targets,
        "filter_scores": selection_scores,
        "runs": results,
    }


def _verdict(target: dict) -> str:
    return "reported only" if "met" not in target else "met" if target["met"] else "NOT met"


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
        lines.append(
            f"- {name}: {_target_value(t)} (target {t['target']}"
            f"{', paper ' + str(t['paper']) if 'paper' in t else ''}) — {_verdict(t)}"
        )
    lines += ["", "## Filter quality against the demonstrator's ground truth", ""]
    for s in report["filter_scores"]:
        lines.append(
            f"- set {chr(ord('A') + s['set'])}: precision {s.get('precision', float('nan')):.2f}, "
            f"recall {s.get('recall', float('nan')):.2f}, view {s.get('view', '?')}, "
            f"key sensors {', '.join(s['key_sensors'])}"
        )
    return "\n".join(lines) + "\n"


def _check_report_folder(out: Path, name: str, kind: str, figure: str, what: str, *, force: bool) -> None:
    """``out`` is new, or holds an earlier ``name``.json/.md of ``kind`` (replaced only with
    ``force``) and the ``figure`` PNG; anything of another kind there is refused."""
    from scoutd.outputs import OutputRefusedError, check_output, is_kind

    if out.exists() and not out.is_dir():
        raise OutputRefusedError(f"{out} is a file, not a folder; give --out a folder for the {what}")
    report = check_output(out / f"{name}.json", kind, force=force)
    if (out / f"{name}.md").exists() and not is_kind(report, kind):
        raise OutputRefusedError(
            f"{out / f'{name}.md'} exists and is not {'an' if what[0] in 'aeiou' else 'a'} {what} report of ours; "
            "refusing to replace it, give --out another folder"
        )
    check_output(out / figure, "figure")


def check_experiment_out(out: Path, *, force: bool) -> None:
    """Before any work: ``out`` is new, or holds an earlier experiment (replaced only with
    ``force``); no file of another kind is ever written over."""
    from scoutd.learning.bundle import BUNDLE_SUFFIX
    from scoutd.outputs import check_output

    _check_report_folder(out, "report", "report", "trajectories.png", "experiment", force=force)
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
    #: None: DATA/experiments/WHICH (WHICH-sweep with ``sweep``).
    out: str | None = None
    force: bool = False
    #: The demonstrator sweep (SWEEP_ROWS, each at SWEEP_SIZE or SWEEP_QUICK) instead of one experiment.
    sweep: bool = False
    #: With ``sweep``: only these rows of SWEEP_ROWS, by name (empty: every row).
    rows: tuple[str, ...] = ()

    def validate(self) -> None:
        check_choice("which", self.which, EXPERIMENTS)
        if self.rows and not self.sweep:
            raise RequestError("--rows", "chooses rows of the demonstrator sweep: add --sweep, or drop --rows")
        names = [row.name for row in SWEEP_ROWS]
        for name in self.rows:
            if name not in names:
                raise RequestError("--rows", f"no sweep row {name!r}: use one or more of {', '.join(names)}")
        for name in ("seeds", "sets"):
            if getattr(self, name) is not None:
                check_at_least(name, getattr(self, name), 1)
                if self.sweep:
                    raise RequestError(
                        option_name(name),
                        f"cannot be combined with --sweep: each sweep row runs {SWEEP_SIZE['sets']} sets x "
                        f"{SWEEP_SIZE['seeds']} seeds ({SWEEP_QUICK['sets']} x {SWEEP_QUICK['seeds']} with --quick); "
                        f"drop {option_name(name)}, or drop --sweep for one experiment of that size",
                    )

    def out_name(self) -> str:
        """The folder under DATA/experiments when ``out`` is not given."""
        return f"{self.which}-sweep" if self.sweep else self.which

    def plan(self) -> ExperimentPlan:
        return ExperimentPlan.for_task(self.which, quick=self.quick, seeds=self.seeds, sets=self.sets)


# ------------------------------------------------------------------------ the demonstrator sweep


@dataclass(frozen=True)
class SweepRow:
    """One way of demonstrating: the scripted person's overrides for one row of the sweep."""

    name: str
    #: What the row changes, in words (the reports' row title).
    varies: str
    #: Overrides of DemonstratorParams, or ("style", NAME) for another person.
    demonstrator: tuple[tuple[str, object], ...] = ()
    #: The share of steps spent repositioning the row asks for (None: the row varies another
    #: thing); the reports give the share measured from the ground-truth labels beside it.
    aimed_share: float | None = None


#: The rows, for both tasks. The default person (sim_backend.demonstrators, style "brisk")
#: repositions about 25 % of the time; a row changes one thing about them. The share rows change
#: only the time between repositionings. The gradual drive-outs take about 2.5 x longer, so that
#: row also spaces them out (18-26 s instead of 8-15 s) to keep the share near the default's:
#: the row then compares the shape of a drive-out, not how much of it there is.
SWEEP_ROWS = (
    SweepRow("share-10", "repositioning ~10 % of the time", (("reposition_interval_s", (35.0, 50.0)),), 0.10),
    SweepRow("share-25", "repositioning ~25 % of the time (the default person)", (), 0.25),
    SweepRow("share-40", "repositioning ~40 % of the time", (("reposition_interval_s", (3.0, 5.0)),), 0.40),
    SweepRow(
        "drive-out-brisk",
        "brisk drive-outs (95 % stick, 45-60 deg)",
        (("reposition_forward", 0.95), ("approach_deg", (45.0, 60.0))),
    ),
    SweepRow(
        "drive-out-gradual",
        "gradual drive-outs (45 % stick, 15-25 deg)",
        (("reposition_forward", 0.45), ("approach_deg", (15.0, 25.0)), ("reposition_interval_s", (18.0, 26.0))),
    ),
    SweepRow(
        "corrections-short",
        "short corrections (cut back 6 rad/m, up to 60 deg)",
        (("cut_back_rad_per_m", 6.0), ("max_cut_back_deg", 60.0)),
    ),
    SweepRow(
        "corrections-long",
        "long corrections (cut back 2 rad/m, up to 25 deg)",
        (("cut_back_rad_per_m", 2.0), ("max_cut_back_deg", 25.0)),
    ),
    SweepRow("deliberate", "the second person (style deliberate)", (("style", "deliberate"),)),
)
#: Each row is a smaller experiment than the full one (3 sets x 5 seeds), so that the eight rows
#: fit 30 minutes on two cores shared with other work: 2 demonstration sets x 2 seeds = 12
#: networks a row (96 in all), with the full experiment's demonstrations (3 x 60 s), training
#: (100 epochs) and runs (60 s). A row costs about 80 CPU-seconds: ~15 s to record each set,
#: ~4 s to train and run each network.
SWEEP_SIZE: Mapping[str, Any] = MappingProxyType({"sets": 2, "seeds": 2})
#: ``--sweep --quick``: one set, one seed, short demonstrations and runs (CI: the rows, the
#: measured shares and the report, not the figures' precision).
SWEEP_QUICK: Mapping[str, Any] = MappingProxyType(
    {"sets": 1, "seeds": 1, "episodes": 2, "episode_time_s": 30.0, "epochs": 20, "run_time_s": 15.0}
)
#: Rows run side by side on this many processes (each trains on one thread).
SWEEP_WORKERS = 2
#: "Filtered/unfiltered <= 0.25 in the rows with 25 % or more repositioning": a row is one of
#: those when its measured share is at least this (the ~25 % row measures 0.2-0.3).
UNFILTERED_GOAL_MIN_SHARE = 0.2


def sweep_plans(which: str, *, quick: bool, rows: tuple[str, ...] = ()) -> tuple[tuple[SweepRow, ExperimentPlan], ...]:
    """Each row of the sweep of experiment ``which`` (those named in ``rows``, in the sweep's
    order; empty: all) with the plan it runs."""
    base = ExperimentPlan.for_task(which, quick=False, seeds=None, sets=None)
    size = SWEEP_QUICK if quick else SWEEP_SIZE
    return tuple(
        (row, replace(base, demonstrator=row.demonstrator, **size))
        for row in SWEEP_ROWS
        if not rows or row.name in rows
    )


def _log_to(queue: Any, level: int) -> None:
    """In a spawned worker: every log record goes to ``queue``, at the starting process's level.
    A spawned process starts with logging unconfigured, so without this a row's runtime warnings
    came out unformatted, past the handlers of the process that started the sweep, and ``-v``
    never reached the rows."""
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(queue)]
    root.setLevel(level)


@contextmanager
def sweep_pool(workers: int) -> Iterator[Any]:
    """A pool of ``workers`` spawned processes (not forked: a fork of a process that has run torch
    may hang in its thread pool) whose log records are handled here, by this process's loggers
    and handlers, as if the rows ran in it."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    context = multiprocessing.get_context("spawn")
    queue = context.Queue()

    def forward() -> None:
        while (record := queue.get()) is not None:
            logging.getLogger(record.name).handle(record)

    forwarder = threading.Thread(target=forward, name="sweep-worker-logs", daemon=True)
    forwarder.start()
    try:
        with ProcessPoolExecutor(
            max_workers=workers,
            mp_context=context,
            initializer=_log_to,
            initargs=(queue, logging.getLogger().getEffectiveLevel()),
        ) as pool:
            yield pool
    finally:
        queue.put(None)
        forwarder.join()
        queue.close()


def _run_sweep_row(plan: ExperimentPlan, out_dir: Path) -> ExperimentResult:
    """One row in a worker process (top level, so that it can be sent there)."""
    return run_experiment(plan, out_dir)


def sweep_row_summary(row: SweepRow, result: ExperimentResult) -> dict[str, Any]:
    """A row's figures: measured share, the filter's precision and recall (mean over its sets),
    each training set's mean vector difference, failures and collisions, the ratios and goals."""
    scores = result.filter_scores
    steps = sum(s["steps"] for s in scores)
    share = sum(s["repositioning_share"] * s["steps"] for s in scores) / steps
    t2 = result.table2
    goals = check_targets(
        t2,
        hand_filtered_limit=SWEEP_HAND_FILTERED_LIMIT,
        unfiltered_limit=UNFILTERED_LIMIT if share >= UNFILTERED_GOAL_MIN_SHARE else None,
    )
    return {
        "row": row.name,
        "varies": row.varies,
        "demonstrator": dict(row.demonstrator),
        "aimed_share": row.aimed_share,
        "measured_share": share,
        "precision": _mean(s["precision"] for s in scores),
        "recall": _mean(s["recall"] for s in scores),
        # per set: the view and key sensors its filter chose (--view auto chooses per recording),
        # the view the set's mean vector differences are measured in
        "views": [s["view"] for s in scores],
        "key_sensors": [list(s["key_sensors"]) for s in scores],
        "mvd": {sel: t2[sel]["mean_vector_difference"] for sel in SELECTIONS},
        # the same in every view: the check that a ratio of mean vector differences is not the unit's
        "positional_error_m": {sel: t2[sel]["positional_error_m"] for sel in SELECTIONS},
        "filtered_vs_hand_filtered": goals["filtered_vs_hand_filtered_mvd"]["ratio"],
        "filtered_vs_unfiltered": goals["filtered_vs_unfiltered_mvd"]["ratio"],
        "failures": {sel: t2[sel]["failures"] for sel in SELECTIONS},
        "collisions": {sel: t2[sel]["collisions"] for sel in SELECTIONS},
        "networks": {sel: t2[sel]["networks"] for sel in SELECTIONS},
        "goals": goals,
        "met": all(g["met"] for g in goals.values() if "met" in g),
        "report": str(result.out_dir / "report.md"),
        "seconds": result.seconds,
    }


@dataclass(frozen=True)
class SweepResult:
    """What a demonstrator sweep measured: a summary per row, the goals over all rows."""

    which: str
    quick: bool
    rows: tuple[dict, ...]
    goals: dict
    seconds: float
    out_dir: Path
    plot: str

    def to_json(self) -> dict[str, Any]:
        size = dict(SWEEP_QUICK if self.quick else SWEEP_SIZE)
        return {
            "sweep": {"which": self.which, "quick": self.quick, "per_row": size, "workers": SWEEP_WORKERS},
            "rows": list(self.rows),
            "goals": self.goals,
            "seconds": self.seconds,
            "plot": self.plot,
        }


def sweep_goals(rows: list[dict]) -> dict[str, Any]:
    """Every row's goals met or not; and the default person's filtered/hand-filtered ratio against
    its own, tighter goal (at the sweep's size: the full experiment measures it with more networks;
    None when the rows run leave share-25 out)."""
    default = next((r for r in rows if r["row"] == "share-25"), None)
    return {
        "every_row": {
            "target": f"filtered <= {SWEEP_HAND_FILTERED_LIMIT:g} x hand-filtered in every row; "
            f"filtered <= {UNFILTERED_LIMIT:g} x unfiltered where >= {UNFILTERED_GOAL_MIN_SHARE:.0%} is "
            "repositioning; no more failures or collisions filtered than unfiltered",
            "rows_met": [r["row"] for r in rows if r["met"]],
            "rows_not_met": [r["row"] for r in rows if not r["met"]],
            "met": all(r["met"] for r in rows),
        },
        "default_person": None
        if default is None
        else {
            "ratio": default["filtered_vs_hand_filtered"],
            "target": f"<= {DEFAULT_HAND_FILTERED_LIMIT:g} (row share-25, at the sweep's size)",
            "met": bool(default["filtered_vs_hand_filtered"] <= DEFAULT_HAND_FILTERED_LIMIT),
        },
    }


def run_sweep(
    which: str,
    out_dir: Path,
    *,
    quick: bool = False,
    listeners: Listeners | None = None,
    workers: int = SWEEP_WORKERS,
    rows: tuple[str, ...] = (),
) -> SweepResult:
    """Every row of ``SWEEP_ROWS`` (or those named in ``rows``) as an experiment of its own in ``out_dir/rows/ROW`` (on
    ``workers`` processes), then sweep.md, sweep.json and sweep.png in ``out_dir``. Each row done
    is a ``row`` event."""
    from concurrent.futures import as_completed

    from scoutd.reports.sweep_plots import plot_sweep

    listeners = listeners or Listeners()
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    plans = sweep_plans(which, quick=quick, rows=rows)
    summaries: dict[str, dict] = {}

    def done(row: SweepRow, result: ExperimentResult) -> None:
        s = summaries[row.name] = sweep_row_summary(row, result)
        listeners.emit(
            "row",
            f"row {row.name}: share {s['measured_share']:.0%}, precision {s['precision']:.2f} recall "
            f"{s['recall']:.2f}, filtered/hand-filtered {s['filtered_vs_hand_filtered']:.2f}, "
            f"filtered/unfiltered {s['filtered_vs_unfiltered']:.2f} ({result.seconds:.0f} s)",
            row=row.name,
        )

    if workers <= 1:
        for row, plan in plans:
            done(row, run_experiment(plan, out_dir / "rows" / row.name, listeners=listeners))
    else:
        with sweep_pool(workers) as pool:
            futures = {pool.submit(_run_sweep_row, plan, out_dir / "rows" / row.name): row for row, plan in plans}
            for future in as_completed(futures):
                done(futures[future], future.result())
    summary_rows = [summaries[row.name] for row, _ in plans]
    result = SweepResult(
        which,
        quick,
        tuple(summary_rows),
        sweep_goals(summary_rows),
        round(time.monotonic() - started, 1),
        out_dir,
        str(plot_sweep(summary_rows, out_dir / "sweep.png", title=f"{which} demonstrator sweep")),
    )
    (out_dir / "sweep.json").write_text(json.dumps(result.to_json(), indent=2, default=float) + "\n")
    (out_dir / "sweep.md").write_text(sweep_markdown(result.to_json()))
    return result


def _share(value: float | None) -> str:
    return "—" if value is None else f"{value:.0%}"


def _counts(counts: dict) -> str:
    return "/".join(str(counts[sel]) for sel in SELECTIONS)


def _cm(metres: float) -> str:
    return f"{100 * metres:.1f}"


def _views(row: dict) -> str:
    return ", ".join(f"{view} ({'+'.join(keys)})" for view, keys in zip(row["views"], row["key_sensors"], strict=True))


def sweep_markdown(report: dict) -> str:
    """The sweep's table (a row per way of demonstrating) and its goals, as markdown."""
    sweep = report["sweep"]
    size = sweep["per_row"]
    lines = [
        f"# Demonstrator sweep: {sweep['which']} (simulation)",
        "",
        (
            f"Each row: {size['sets']} demonstration sets x 3 training sets x {size['seeds']} seeds = "
            f"{size['sets'] * 3 * size['seeds']} networks{' (--quick)' if sweep['quick'] else ''}. "
            "Share: of the recorded steps, those the person spent repositioning (ground truth). "
            "View: the view and key sensor each set's filter chose; its networks' MVD (mean vector "
            "difference: unfiltered / filtered / hand-filtered) is measured in it, so a row whose sets "
            "chose different views averages different units. Positional error (cm, the same in every "
            "view): unfiltered/filtered/hand-filtered. "
            "Failures and collisions: unfiltered/filtered/hand-filtered."
        ),
        "",
        "| row | share asked | share measured | precision | recall | view per set | MVD unf. | MVD filt. "
        "| MVD hand | filt./hand | filt./unf. | positional error (cm) | failures | collisions | goals |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        mvd = r["mvd"]
        lines.append(
            f"| {r['row']} | {_share(r['aimed_share'])} | {_share(r['measured_share'])} | {r['precision']:.2f} "
            f"| {r['recall']:.2f} | {_views(r)} | {mvd['none']:.2f} | {mvd['auto']:.2f} | {mvd['truth']:.2f} "
            f"| {r['filtered_vs_hand_filtered']:.2f} | {r['filtered_vs_unfiltered']:.2f} "
            f"| {'/'.join(_cm(r['positional_error_m'][sel]) for sel in SELECTIONS)} "
            f"| {_counts(r['failures'])} | {_counts(r['collisions'])} | {'met' if r['met'] else 'NOT met'} |"
        )
    lines += ["", "## Goals", ""]
    for r in report["rows"]:
        missed = [
            f"{name} ({_target_value(g)}, target {g['target']})"
            for name, g in r["goals"].items()
            if not g.get("met", True)
        ]
        lines.append(f"- {r['row']} ({r['varies']}): " + ("met" if not missed else "NOT met: " + "; ".join(missed)))
    goals = report["goals"]
    lines.append(f"- every row: {_verdict(goals['every_row'])}")
    d = goals["default_person"]
    if d is None:
        lines.append("- default person: row share-25 not run (--rows)")
    else:
        lines.append(f"- default person, filtered/hand-filtered {d['ratio']:.2f} (target {d['target']}): {_verdict(d)}")
    lines += ["", f"{report['seconds']:.0f} s; per-row reports under rows/."]
    return "\n".join(lines) + "\n"


def _target_value(target: dict) -> str:
    value = target.get("ratio", f"{target.get('filtered')} vs {target.get('unfiltered')}")
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def check_sweep_out(out: Path, *, force: bool, rows: tuple[str, ...] = ()) -> None:
    """Before any work: ``out`` is new, or holds an earlier sweep (replaced only with ``force``),
    as ``check_experiment_out`` says for one experiment; each row's folder to be run (those in
    ``rows``; empty: all) is checked likewise."""
    _check_report_folder(out, "sweep", "sweep", "sweep.png", "sweep", force=force)
    for row in SWEEP_ROWS:
        if not rows or row.name in rows:
            check_experiment_out(out / "rows" / row.name, force=force)
