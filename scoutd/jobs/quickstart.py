"""The quickstart job: the whole method on the emulated robot, composed of the other jobs.

Owns: ``QuickstartRequest`` (its options and their defaults), the five stages and their order
(drive a short route, record demonstrations, filter them, train, run the network twice with
the monitor), where their files go, and ``QuickstartResult``. Must never: do a stage's work
itself (each stage is the job its own verb runs), print, or replace an earlier quickstart's
model unless asked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scoutd.jobs.common import RobotChoice, new_session_path, require_torch
from scoutd.jobs.demo import DemoRequest, DemoResult, record_demonstrations
from scoutd.jobs.drive import DriveRequest, DriveResult, run_drive
from scoutd.jobs.events import Listeners
from scoutd.jobs.learning import FilterRequest, FilterResult, TrainOutcome, TrainRequest, run_filter, run_training
from scoutd.jobs.policy_run import RunRequest, RunResult, run_policy
from scoutd.jobs.request import JobRequest, check_at_least, check_seconds
from scoutd.outputs import OutputRefusedError, check_output, check_output_folder, is_kind
from scoutd.userdata import DataLayout

STAGES = 5
TASK = "wall-follow-left"
#: The route and the demonstrations are in front of a straight wall.
DEMO_WORLD = "straight-wall"
#: The network runs along the wall it learnt, then where the wall ends (the monitor's alert).
RUN_WORLDS = ("straight-wall", "wall-ends")
RUN_TIME_S = 45.0
#: Long enough to place the emulated robot at the start again, short for a first look.
RESET_TIME_S = 1.0
RATE_HZ = 10.0


@dataclass(frozen=True)
class QuickstartRequest(JobRequest):
    """One quickstart: the sizes of its stages, and where it writes."""

    seed: int = 0
    #: None: a new folder DATA/quickstart/DATE-TIME, so running it again keeps the earlier run.
    out: str | None = None
    episodes: int = 3
    episode_time: float = 60.0
    seeds: int = 3
    epochs: int = 100
    #: Run again into a folder an earlier quickstart used, replacing its model and figures.
    force: bool = False

    def validate(self) -> None:
        check_at_least("episodes", self.episodes, 1)
        check_seconds("episode_time", self.episode_time)
        check_at_least("seeds", self.seeds, 1)
        check_at_least("epochs", self.epochs, 1)
        check_at_least("seed", self.seed, 0)


@dataclass(frozen=True)
class QuickstartRun:
    """Stage 5 in one world: the run and its figure."""

    world: str
    result: RunResult
    plot: Path

    def to_json(self) -> dict[str, Any]:
        return {"world": self.world, "plot": str(self.plot), **self.result.to_json()}


@dataclass(frozen=True)
class QuickstartResult:
    out: Path
    model: Path
    requests: Path
    drive: DriveResult
    demo: DemoResult
    filter: FilterResult
    train: TrainOutcome
    runs: tuple[QuickstartRun, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "out": str(self.out),
            "model": str(self.model),
            "requests": str(self.requests),
            "drive": self.drive.to_json(),
            "demo": self.demo.to_json(),
            "filter": self.filter.to_json(),
            "train": self.train.to_json(),
            "runs": [run.to_json() for run in self.runs],
        }


def quickstart_folder(request: QuickstartRequest, data: DataLayout) -> Path:
    return Path(request.out) if request.out else data.quickstart / time.strftime("%Y%m%d-%H%M%S")


def run_quickstart(
    request: QuickstartRequest, *, data: DataLayout, listeners: Listeners | None = None, verb: str = "quickstart"
) -> QuickstartResult:
    """The five stages in order, into the request's folder; the requests go to ``data.requests``.

    Each stage begins with a ``step`` event (``stage``, ``stages``) and ends with a ``step_done``
    event whose ``result`` is that stage's typed result (stage 5: one per world, with
    ``world``); the stages' own events reach ``listeners`` too. Everything it writes over is
    checked before the robot moves.

    Raises:
        LearningError: torch is missing (``verb`` names the job as the user started it).
        OutputRefusedError: the folder holds an earlier quickstart and ``force`` is not set,
            or a file that is not ours is in the way.
    """
    from scoutd.learning.bundle import BUNDLE_SUFFIX
    from scoutd.reports.run_plots import plot_run_result

    require_torch(verb)
    listeners = listeners or Listeners()
    out = check_output_folder(quickstart_folder(request, data), "--out")
    model = out / f"{TASK}{BUNDLE_SUFFIX}"
    if not request.force and is_kind(model, "model"):
        raise OutputRefusedError(
            f"{out} holds an earlier quickstart ({model.name}); pass --force to run it again "
            f"there (its model and figures are replaced), or --out DIR"
        )
    check_output(model, "model", force=request.force)
    check_output(data.requests, "requests", replaceable=True)
    out.mkdir(parents=True, exist_ok=True)
    sim = RobotChoice(sim=True, seed=request.seed)

    def stage(n: int, text: str) -> None:
        listeners.emit("step", text, stage=n, stages=STAGES)

    def done(n: int, text: str, result: Any, **detail: Any) -> None:
        listeners.emit("step_done", text, stage=n, stages=STAGES, result=result, **detail)

    stage(1, "driving the emulated Scout through the driver and control loop")
    drive = run_drive(DriveRequest(rate=RATE_HZ), sim.replace(world=DEMO_WORLD), listeners=listeners)
    done(1, f"{drive.ticks} ticks, {drive.late_ticks} late", drive)

    stage(2, f"recording {request.episodes} demonstrations of left wall-following (scripted demonstrator, simulation)")
    demo = record_demonstrations(
        DemoRequest(
            task=TASK,
            input="scripted",
            episodes=request.episodes,
            episode_time=request.episode_time,
            reset_time=RESET_TIME_S,
            rate=RATE_HZ,
            out=str(out / "demos"),
        ),
        sim.replace(world=DEMO_WORLD),
        data=data,
        configuration={"quickstart": request.to_json()},
        listeners=listeners,
    )
    done(2, f"recorded {demo.file}", demo)

    stage(3, "characteristic-vector filter (figures: deviation per sensor, trajectory with dropped steps)")
    (filtered,) = run_filter(FilterRequest(files=(str(demo.file),), plot=str(out / "figures")), listeners=listeners)
    done(3, f"kept {filtered.kept_fraction:.1%} of {filtered.steps} steps", filtered)

    stage(4, f"training the 9-6-2 network ({request.seeds} seeds, {request.epochs} epochs) on the filtered steps")
    trained = run_training(
        TrainRequest(
            files=(str(demo.file),), out=str(model), seeds=request.seeds, epochs=request.epochs, force=request.force
        ),
        verb=verb,
    )
    done(4, f"model: {trained.path}", trained)

    stage(5, "running the network with the on-line monitor: along the wall, then where the wall ends")
    runs = []
    for world in RUN_WORLDS:
        plot = check_output(
            new_session_path(out / "figures" / f"run-{world}", f"run-{model.stem}", suffix=".png"),
            "figure",
            inputs=[str(model)],
        )
        run = RunRequest(
            model=str(model),
            task=TASK,
            duration=RUN_TIME_S,
            rate=RATE_HZ,
            on_alert="stop",
            requests=str(data.requests),
        )
        result = run_policy(run, sim.replace(world=world), data=data, listeners=listeners)
        runs.append(QuickstartRun(world, result, plot_run_result(result, plot, RUN_TIME_S)))
        done(5, f"world {world}: {result.metrics.alerts} alerts", runs[-1], world=world)
    return QuickstartResult(out, model, data.requests, drive, demo, filtered, trained, tuple(runs))
