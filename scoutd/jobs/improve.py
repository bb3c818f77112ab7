"""The improve experiment (issue 13 §5, beyond the paper): close the ask-for-help loop and
measure whether it helps.

The paper proposes that the monitor's requests for new demonstrations improve the robot, but
never tests it. This job does: a network trained on the base task (left wall-following along
``straight-wall``) runs in a world that differs from training; on each alert the scripted
person takes over and demonstrates (the run's existing hand-over, recorded as intervention
episodes); the network is retrained on the base demonstrations plus every intervention so far
(``scoutctl train --append``) and runs again, for N rounds. Each round it also runs on the
training world, so forgetting would show.

Owns: ``ImprovePlan`` / ``ImproveRequest`` (every option and its default), ``ChangedRegion``
(where the test world differs from training, from the world files), ``run_improve`` and its
report (markdown, JSON, one figure per round) with the goals checked. Must never: change the
method or the person to meet a goal (it reports what it measured), print, or write into a
folder that already holds anything.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from scoutd.jobs.events import Listeners
from scoutd.jobs.learning import check_known_radius
from scoutd.jobs.request import JobRequest, RequestError, check_at_least, check_choice
from scoutd.learning.known_inputs import AT_KNOWN_INPUTS, KnownInputsRule

TASK = "wall-follow-left"
BASE_WORLD = "straight-wall"
#: The worlds the loop can be tested in: each differs from straight-wall in one situation.
IMPROVE_WORLDS: Mapping[str, str] = MappingProxyType(
    {
        "wall-end-round": "the wall ends: follow it round its free end and back along the far side",
        "room": "a corner: the wall ahead turns the followed wall through 90 degrees (four of them)",
        "hallway-narrowing": "a narrowing hallway: the left wall steps in by 0.5 m at x = 6 m",
    }
)
DEFAULT_IMPROVE_WORLD = "wall-end-round"
#: How a retraining holds out validation episodes (ImprovePlan.validation).
VALIDATIONS = ("apart", "together", "none")
#: What a retraining does with an intervention step at inputs the base demonstrations already show
#: (ImprovePlan.known_inputs): "keep" trains on it as recorded; the others as ``train``'s rule.
KNOWN_INPUTS = ("keep", *AT_KNOWN_INPUTS)

#: The changed region compares the noise-free sonar picture along each world's ideal path up to
#: this range: what a wall-follower 0.6 m from its wall acts on (its side and diagonal sonars).
#: Farther walls (a hallway's far side at 1.4 m) are not part of the situation it was taught.
PICTURE_REACH_M = 1.0
#: A sonar whose reading differs from training by more than this (about 4 in, a little over
#: the emulator's noise) marks the path point as changed.
PICTURE_TOLERANCE_M = 0.1
#: Spacing of the path points the picture is computed at.
PATH_STEP_M = 0.05


class ChangedRegion:
    """Where the test world differs from training, from the two world files.

    Along the test world's ideal path, every ``PATH_STEP_M``: the sixteen noise-free sonar
    ranges of a robot on the path facing along it, clipped at ``PICTURE_REACH_M``, against the
    same picture at the middle of the training world's path. A path point is changed when any
    sonar differs by more than ``PICTURE_TOLERANCE_M``; a position is in the changed region when
    its nearest path point is changed (so a robot that strays off the path round a wall's end
    still counts as being there).
    """

    def __init__(self, test_world, train_world, task: str = TASK) -> None:
        from sim_backend.world import PathGeometry

        self.world = test_world
        self.task = task
        self.path = PathGeometry(test_world.task(task).ideal_path)
        train_path = PathGeometry(train_world.task(task).ideal_path)
        middle = train_path.length / 2
        trained = _picture(train_world, train_path.point_at(middle), train_path.heading_at(middle))
        self.along_m = np.arange(0.0, self.path.length + 1e-9, PATH_STEP_M)
        self.changed = np.array(
            [
                np.abs(_picture(test_world, self.path.point_at(s), self.path.heading_at(s)) - trained).max()
                > PICTURE_TOLERANCE_M
                for s in self.along_m
            ]
        )

    def contains(self, x: float, y: float) -> bool:
        s = self.path.project(x, y)[0]
        return bool(self.changed[min(int(round(s / PATH_STEP_M)), len(self.changed) - 1)])

    def mask(self, xy: np.ndarray) -> np.ndarray:
        return np.array([self.contains(x, y) for x, y in np.asarray(xy).reshape(-1, 2)], dtype=bool)

    def spans(self) -> list[tuple[int, int]]:
        """The changed stretches as (first, stop) indices into ``along_m``."""
        edges = np.flatnonzero(np.diff(np.concatenate(([0], self.changed.astype(np.int8), [0]))))
        return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]

    def stretches(self) -> list[np.ndarray]:
        """The changed stretches of the ideal path, as (K, 2) point arrays (for the figure)."""
        return [np.array([self.path.point_at(s) for s in self.along_m[a:b]]) for a, b in self.spans()]

    def describe(self) -> str:
        parts = [f"{self.along_m[a]:.2f}-{self.along_m[b - 1]:.2f} m" for a, b in self.spans()]
        return (
            f"along the ideal path of {self.world.name} ({self.path.length:.2f} m): {', '.join(parts) or 'nowhere'} "
            f"(noise-free sonar picture within {PICTURE_REACH_M:g} m differs from {BASE_WORLD}'s by more than "
            f"{PICTURE_TOLERANCE_M:g} m)"
        )


def _picture(world, xy: np.ndarray, heading: float) -> np.ndarray:
    """The sixteen noise-free sonar ranges (m) of a robot at ``xy`` facing ``heading``, clipped at the reach."""
    from sim_backend.sonar import DEFAULT_HALF_ANGLE_RAD, SONAR_COUNT, transducer_pose
    from sim_backend.world import Pose

    pose = Pose(float(xy[0]), float(xy[1]), float(heading))
    ranges = []
    for sonar in range(SONAR_COUNT):
        origin = transducer_pose(pose, sonar)
        echo_m = world.nearest_echo_m(origin.x, origin.y, origin.heading, DEFAULT_HALF_ANGLE_RAD, PICTURE_REACH_M)
        ranges.append(min(echo_m, PICTURE_REACH_M))
    return np.asarray(ranges)


@dataclass(frozen=True)
class ImprovePlan:
    world: str = DEFAULT_IMPROVE_WORLD
    rounds: int = 3
    #: The base demonstrations (straight-wall), as the wall-following experiment records a set.
    episodes: int = 3
    episode_time_s: float = 60.0
    seeds: int = 5
    epochs: int = 100
    run_time_s: float = 60.0
    #: How long the person drives after each alert before handing back.
    handover_time_s: float = 15.0
    rate_hz: float = 10.0
    #: Runs in the test world per round, the emulator (and the person) seeded 7, 8, ... (the same
    #: seeds each round: only the model changes). One run is one draw of sonar noise; alerts
    #: are counted per run, as means over these. Six, not three: alerts come one or two a run,
    #: and round 1 learns only what round 0's hand-overs covered, so with three runs the
    #: halving goal turned on one run's luck (docs/learning.md §7, fourth pass: room
    #: 0.67 -> 1.67 with 3 runs, 1.00 -> 0.17 with 6).
    runs_per_round: int = 6
    first_sim_seed: int = 7
    #: Runs on the original task per round, seeded as the test runs: one 60 s run's error
    #: (about 1 cm) moves by millimetres from one noise draw to the next, so a 10 % goal is
    #: judged on the mean of several, with its spread. Twelve: with three the ratio's standard
    #: error was 0.14-0.21, with six still 0.17 on wall-end-round (one run of a retrained network
    #: at 18.6 mm, the others 8-15), wider than the 10 % goal (docs/learning.md §7, ninth pass).
    original_runs: int = 12
    #: False (default): every retraining keeps the view and the key sensors round 0 chose from
    #: the base demonstrations (``train --append``'s ``--choose-from files``), so the characteristic
    #: vector keeps describing the taught task. True: each retraining chooses both again (``--view
    #: auto``) over base plus interventions. Why the key sensors too: with the view alone kept,
    #: wall-end-round's interventions (the turn round the end, the far side) made nearest_13 the
    #: most consistent sensor of the view; the base's repositionings then looked steady, every
    #: seed drove the original task 6-11 cm off, and no later retraining was deployed
    #: (docs/learning.md §7, ninth pass).
    reselect_view: bool = False
    #: How each retraining holds out its validation episodes, which choose the seed kept:
    #: "apart" (default): the last of the base demonstrations and the oldest of the interventions,
    #: each on their own (``train`` with ``validate_apart``); "together": the last episodes of all
    #: of them, which are interventions only (docs/learning.md §7, third pass: a seed that
    #: forgets the original task can win there). Either way the interventions are appended
    #: newest first, so the hold-out never takes the last round's (fourth pass: held out, the
    #: situations the loop had just asked for help in never trained). "none": nothing held out
    #: (the seed check chooses the seed anyway); measured worse in every loop tried, 1.58 x on
    #: wall-end-round seeds 21-32 and rounds not deployed (docs/learning.md §7, ninth pass).
    validation: str = "apart"
    #: Each retraining weighs the base demonstrations at least this share of the loss against
    #: every intervention appended (``train --base-share``); None (default): by step count. Off,
    #: because it did not win: in room round 0's 4500 intervention steps outnumber the 1800 base
    #: ones 2.5 to 1, yet at 0.5 the five seeds' original-task errors spread as without it (the
    #: seed kept decides), and the loop kept a worse one (docs/learning.md §7, fifth pass).
    base_share: float | None = None
    #: After each training (round 0's too), drive every seed's network this many runs on the
    #: original task and keep the seed with the lowest mean positional error there, as an operator
    #: checks the retrained robot still does the taught task before trusting it; 0: keep the seed
    #: with the lowest validation loss (open-loop, which ranks the seeds no better than chance on
    #: the original task: docs/learning.md §7, fifth and sixth passes). These runs are seeded
    #: ``seed_check_first_sim_seed`` on (101, 102, ...), never the test runs' seeds (7-12) that
    #: the report scores, so the check does not choose on the runs it is judged by. On, because
    #: it won: the worst later round's original-task ratio 1.30 -> 1.09 (room), 1.76 -> 1.48
    #: (wall-end-round), 2.12 -> 0.94 x (hallway-narrowing), the first two goals met in all three.
    seed_check_runs: int = 3
    seed_check_first_sim_seed: int = 101
    #: After each retraining (round 1 on; round 0 knows only the base task), every seed's network
    #: also drives the test world this many runs on the check seeds (``--on-alert continue``, no
    #: hand-over) and, among the seeds the forget limit would deploy, the one that asks for help
    #: least in the changed region (alerts plus contacts there, mean per run) is kept; the
    #: original-task check error breaks ties. An operator checks a retrained robot on what it was
    #: retrained for as well as on what it already did. 0 (default): off, the original task alone
    #: chooses. Off, because it did not win: on the four loops that miss the halving it changed no
    #: goal's figure; the seeds that ask least in the region are those that forget the straight
    #: wall (docs/learning.md §7, eleventh pass).
    region_check_runs: int = 0
    #: True: every retraining's seeds start from the network the robot runs (its weights,
    #: re-expressed for the new training set's input and command scaling: ``train``'s
    #: ``start_from``) instead of afresh, so a retraining begins at a network that does the
    #: original task and the seeds differ only in the order of the batches; one the forget limit
    #: holds back is retrained afresh and judged again (warm seeds forget alike, so the seed check
    #: has nothing to choose from). False (default): afresh. Off, because it did not win
    #: (docs/learning.md §7, eleventh and twelfth passes): all three goals in 17 of 25 loops
    #: against 21 afresh. It halves the alerts in all 11 wall-end-round loops, but asks more in
    #: the room, and its retrainings touched the wall in 2 of 7 hallway-narrowing loops.
    warm_start: bool = False
    #: An intervention step trains as recorded only where it shows the robot a new situation: one
    #: whose inputs lie among the base demonstrations' usable steps (mean distance to the
    #: ``KnownInputsRule.neighbours`` nearest, in the base's standard deviations, under
    #: ``known_radius``) repeats a question the original task already answers, and the person's
    #: command there conflicts with the base's (on wall-end-round: the person following the wall
    #: back along its far side, about 1 in/s of wheel difference from the base). "base-command"
    #: (default) trains those steps with the base neighbours' mean command; "drop" leaves them
    #: out; "keep": as recorded. On, because it won: wall-end-round's original-task ratio 1.48 ->
    #: 0.98 x (radius 2; "drop" at radius 1: 1.01 x), the first two goals still met; room and
    #: hallway-narrowing unchanged to the digit (none of their intervention steps is at the
    #: base's inputs: sonar 12 echoes there, and never along the straight wall).
    #: docs/learning.md §7, seventh pass.
    known_inputs: str = "base-command"
    known_radius: float = KnownInputsRule.radius
    #: A retraining is deployed only when the seed kept drives the original task's check runs
    #: (``seed_check_runs``) within this many times round 0's error there; otherwise the round
    #: runs the model deployed before it, as an operator would not put back a robot that does
    #: its taught task worse, and the next round retrains on every intervention so far. None:
    #: always deploy (as before, and whenever the check is off). 1.10: the loop's own goal.
    #: Why: on wall-end-round one hand-over fewer in round 0 (the monitor's slope noise read at
    #: the 0.75 quantile) gave a round 2 whose every seed drove the original task 6-11 cm off
    #: (10.6 mm at round 0), deployed, 5.8 x. docs/learning.md §7, eighth pass.
    forget_limit: float | None = 1.10
    #: A round whose retraining is not deployed runs the model before it on the same seeds, so
    #: its scored runs repeat that round's to the step and their hand-overs are already in the
    #: set: they are kept apart (``repeated/round-N``), and ``runs_per_round`` more runs on new
    #: emulator seeds (this, + 100 x the round, + k) gather the hand-overs the next retraining
    #: learns from, so the loop does not stall on the same data. Never scored.
    gather_first_sim_seed: int = 1000

    QUICK: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {
            "episodes": 2,
            "episode_time_s": 40.0,
            "seeds": 1,
            "epochs": 40,
            "run_time_s": 40.0,
            "handover_time_s": 10.0,
            "runs_per_round": 1,
            "original_runs": 1,
            # one seed: nothing to choose between
            "seed_check_runs": 1,
        }
    )


@dataclass(frozen=True)
class ImproveRequest(JobRequest):
    world: str = DEFAULT_IMPROVE_WORLD
    rounds: int = 3
    quick: bool = False
    #: None: DATA/experiments/improve.
    out: str | None = None
    reselect_view: bool = False
    validation: str = "apart"
    #: Runs in the test world per round; None: the plan's (6, or 1 with ``quick``).
    runs: int | None = None
    #: Runs on the original task per round; None: the plan's (12, or 1 with ``quick``).
    original_runs: int | None = None
    #: The base demonstrations' least share of each retraining's loss; None: the plan's; 0: off
    #: (every step weighs the same).
    base_share: float | None = None
    #: Runs on the original task per seed to choose the seed kept; None: the plan's; 0: off (the
    #: lowest validation loss keeps it).
    seed_check_runs: int | None = None
    #: Runs in the test world per seed after each retraining, to keep the seed that asks for help
    #: least there; None: the plan's; 0: off.
    region_check_runs: int | None = None
    #: Each retraining starts from the network the robot runs, not afresh.
    warm_start: bool = False
    #: What becomes of intervention steps at the base's inputs; None: the plan's.
    known_inputs: str | None = None
    #: Their radius, in the base's standard deviations; None: the plan's.
    known_radius: float | None = None
    #: The original-task check error above which a retraining is not deployed, as a multiple of
    #: round 0's; None: the plan's; 0: off (every retraining deployed).
    forget_limit: float | None = None
    #: The first emulator seed of the scored runs (test world and original task); None: the
    #: plan's (7). Another value is another draw of the runs, and so of the hand-overs.
    first_sim_seed: int | None = None

    def validate(self) -> None:
        check_choice("world", self.world, tuple(IMPROVE_WORLDS))
        check_at_least("rounds", self.rounds, 1)
        check_choice("validation", self.validation, VALIDATIONS)
        if self.runs is not None:
            check_at_least("runs", self.runs, 1)
        if self.original_runs is not None:
            check_at_least("original_runs", self.original_runs, 1)
        if self.seed_check_runs is not None:
            check_at_least("seed_check_runs", self.seed_check_runs, 0)
        if self.region_check_runs is not None:
            check_at_least("region_check_runs", self.region_check_runs, 0)
            if self.region_check_runs and self.seed_check_runs == 0:
                raise RequestError(
                    "--region-check-runs",
                    "chooses among the seeds the seed check drives, and --seed-check-runs 0 turns that off: "
                    "give --seed-check-runs 1 or more, or leave --region-check-runs out",
                )
        if self.first_sim_seed is not None:
            check_at_least("first_sim_seed", self.first_sim_seed, 0)
        self._check_scored_seeds_apart()
        if self.known_inputs is not None:
            check_choice("known_inputs", self.known_inputs, KNOWN_INPUTS)
        if self.known_radius is not None:
            check_known_radius(self.known_radius)
        if self.forget_limit is not None and not (
            isinstance(self.forget_limit, int | float)
            and not isinstance(self.forget_limit, bool)
            and (self.forget_limit == 0 or 1.0 <= self.forget_limit < float("inf"))
        ):
            raise RequestError(
                "--forget-limit",
                f"must be 0 (off) or a number of at least 1 (1.1: within 10 % of round 0's original-task error), "
                f"got {self.forget_limit!r}",
            )
        if self.base_share is not None and not (
            isinstance(self.base_share, int | float) and 0.0 <= self.base_share < 1.0
        ):
            raise RequestError(
                "--base-share",
                f"must be a number from 0 (off) up to below 1 (0.5: base as much as appended), got {self.base_share!r}",
            )

    def _check_scored_seeds_apart(self) -> None:
        """The scored runs' emulator seeds never include the seed check's (it would choose on them)."""
        plan = self.plan()
        scored = range(plan.first_sim_seed, plan.first_sim_seed + max(plan.runs_per_round, plan.original_runs))
        check = range(
            plan.seed_check_first_sim_seed,
            plan.seed_check_first_sim_seed + max(plan.seed_check_runs, plan.region_check_runs),
        )
        gather = range(plan.gather_first_sim_seed, plan.gather_first_sim_seed + 100 * (plan.rounds + 1))
        if set(scored) & set(gather):
            raise RequestError(
                "--first-sim-seed",
                f"the scored runs' seeds {scored.start}-{scored.stop - 1} would include the seeds "
                f"{gather.start}-{gather.stop - 1} a round that is not deployed gathers its hand-overs on; "
                f"choose a first seed below {gather.start - len(scored) + 1}",
            )
        if set(scored) & set(check):
            option = "--first-sim-seed" if self.first_sim_seed is not None else "--original-runs"
            if self.first_sim_seed is None and (self.runs or 0) > (self.original_runs or 0):
                option = "--runs"
            checked = f"{check.start}" if len(check) == 1 else f"{check.start}-{check.stop - 1}"
            raise RequestError(
                option,
                f"the scored runs' seeds {scored.start}-{scored.stop - 1} would include the seed check's "
                f"{checked}; choose a first seed up to {max(check.start - len(scored), 0)} "
                f"or from {check.stop} on (--first-sim-seed), or fewer runs",
            )

    def plan(self) -> ImprovePlan:
        overrides: dict[str, Any] = {**(ImprovePlan.QUICK if self.quick else {})}
        if self.runs is not None:
            overrides["runs_per_round"] = self.runs
        if self.original_runs is not None:
            overrides["original_runs"] = self.original_runs
        if self.base_share is not None:
            overrides["base_share"] = self.base_share or None  # 0: off
        if self.seed_check_runs is not None:
            overrides["seed_check_runs"] = self.seed_check_runs
        if self.region_check_runs is not None:
            overrides["region_check_runs"] = self.region_check_runs
        if self.known_inputs is not None:
            overrides["known_inputs"] = self.known_inputs
        if self.known_radius is not None:
            overrides["known_radius"] = float(self.known_radius)
        if self.first_sim_seed is not None:
            overrides["first_sim_seed"] = self.first_sim_seed
        if self.forget_limit is not None:
            overrides["forget_limit"] = float(self.forget_limit) or None  # 0: off
        return ImprovePlan(
            world=self.world,
            rounds=self.rounds,
            warm_start=self.warm_start,
            reselect_view=self.reselect_view,
            validation=self.validation,
            **overrides,
        )


def check_improve_out(out: Path) -> None:
    """Before any work: ``out`` is a new or empty folder (every round's files are new, and an
    earlier loop's interventions must never be appended to this one's by accident)."""
    from scoutd.outputs import OutputRefusedError

    if out.exists() and not out.is_dir():
        raise OutputRefusedError(f"{out} is a file, not a folder; give --out a new folder for the experiment")
    if out.is_dir() and any(out.iterdir()):
        raise OutputRefusedError(
            f"{out} already holds files (an earlier run?); give --out a new or empty folder, "
            "the loop appends every recording it finds there"
        )


#: Goals of the issue, as (name, statement); the report says of each met or not met.
GOALS = (
    ("alerts_halved_after_one_round", "after one round, alerts in the changed region fall by half or more"),
    ("no_collision_after_three_rounds", "after three rounds, the changed region is driven with no collision"),
    ("original_task_error_within_10_percent", "the original task's positional error rises by no more than 10 %"),
)


def run_improve(plan: ImprovePlan, out: Path, *, listeners: Listeners | None = None) -> dict[str, Any]:
    """The loop as ``plan`` says, into ``out`` (report.md, report.json, round-N.png, the base
    demonstrations, interventions and models). A ``round`` event per round; returns the report."""
    from scoutd.jobs.common import RobotChoice, make_input_source
    from scoutd.jobs.demo import DemoRequest, record_session
    from scoutd.jobs.learning import TrainRequest, run_training
    from scoutd.jobs.policy_run import RunRequest, run_policy
    from scoutd.learning.bundle import BUNDLE_SUFFIX
    from scoutd.reports.improve_plots import plot_round
    from scoutd.robot import open_robot
    from scoutd.userdata import DataLayout
    from sim_backend.world import World

    listeners = listeners or Listeners()
    started = time.monotonic()
    test_world, base_world = World.load(plan.world), World.load(BASE_WORLD)
    region = ChangedRegion(test_world, base_world)
    data = DataLayout(out)
    for folder in ("demos", "interventions", "models"):
        (out / folder).mkdir(parents=True, exist_ok=True)

    robot = open_robot(RobotChoice(sim=True, world=BASE_WORLD, seed=1).url(TASK))
    try:
        person = make_input_source("scripted", robot, world_name=BASE_WORLD, task=TASK, seed=1)
        demo = record_session(
            robot,
            person.source,
            DemoRequest(
                task=TASK, episodes=plan.episodes, episode_time=plan.episode_time_s, reset_time=1.0, rate=plan.rate_hz
            ),
            out_dir=out / "demos",
            input_name="scripted",
            world_name=BASE_WORLD,
            reset_hook=person.reset_hook,
        ).file
    finally:
        robot.close()
    listeners.emit(
        "demos", f"base demonstrations: {demo} ({plan.episodes} x {plan.episode_time_s:g} s in {BASE_WORLD})"
    )

    def watched_runs(model: Path, world: str, sim_seeds: list[int]) -> list:
        """The model in ``world``, one run per emulator seed, alerts only logged (no hand-over,
        nothing recorded)."""
        return [
            run_policy(
                RunRequest(
                    model=str(model), task=TASK, duration=plan.run_time_s, rate=plan.rate_hz, on_alert="continue"
                ),
                RobotChoice(sim=True, world=world, seed=seed),
                data=data,
            )
            for seed in sim_seeds
        ]

    def original_task_runs(model: Path, sim_seeds: list[int]) -> list:
        """The model on the original task (straight-wall), one run per emulator seed."""
        return watched_runs(model, BASE_WORLD, sim_seeds)

    def changed_world_run(model: Path, sim_seed: int, record: Path):
        return run_policy(
            RunRequest(
                model=str(model),
                task=TASK,
                duration=plan.run_time_s,
                rate=plan.rate_hz,
                on_alert="stop",
                requests=str(data.requests),
                handover="scripted",
                handover_time=plan.handover_time_s,
                record=str(record),
                # a contact is a request for help too: the person lifts the robot clear,
                # re-arms and demonstrates from there (docs/learning.md §7, fourth pass)
                lift_clear=True,
            ),
            RobotChoice(sim=True, world=plan.world, seed=sim_seed),
            data=data,
        )

    def changed_world_check(model: Path, sim_seeds: list[int]) -> list[int]:
        """The model's requests for help in the changed region, per run in the test world."""
        return [region_asks(run, region) for run in watched_runs(model, plan.world, sim_seeds)]

    rounds = []
    base_check_error: float | None = None  # round 0's original-task check error, the forget limit's reference
    deployed = out / "models" / f"round-0{BUNDLE_SUFFIX}"  # the model the robot runs
    for n in range(plan.rounds + 1):
        model = out / "models" / f"round-{n}{BUNDLE_SUFFIX}"
        appended = [str(p) for p in sorted((out / "interventions").glob("*.mcap"))]
        warm = bool(n and plan.warm_start)
        request = TrainRequest(
            files=(str(demo),),
            out=str(model),
            seeds=plan.seeds,
            epochs=plan.epochs,
            append=str(out / "interventions") if appended else None,
            # the view and key sensors the base demonstrations choose alone, as round 0's
            # (train --append's default), unless the plan reselects over everything
            choose_from="all" if plan.reselect_view and appended else "files",
            validate_apart=bool(appended) and plan.validation == "apart",
            validation_fraction=0.0 if plan.validation == "none" else TrainRequest.validation_fraction,
            # the newest interventions train, the oldest are held out to choose the seed
            append_newest_first=bool(appended),
            base_share=plan.base_share if appended else None,
            known_inputs=plan.known_inputs if appended and plan.known_inputs != "keep" else None,
            known_radius=plan.known_radius,
            start_from=str(deployed) if warm else None,
        )
        trained = run_training(request, progress=False, verb="scoutctl experiment improve")
        region_check = changed_world_check if n and plan.region_check_runs else None
        limit_m = plan.forget_limit * base_check_error if plan.forget_limit and base_check_error else None
        seed_check = check_seeds(plan, trained, model, original_task_runs, region_check, limit_m)
        check_error = checked_error(seed_check)
        if n == 0:
            base_check_error = check_error
        deploy = deployment(plan.forget_limit, base_check_error, check_error) if n else {"deployed": True}
        warm_fallback = None
        if warm and not deploy["deployed"]:
            # the warm seeds forgot alike: retrain afresh, whose seeds differ more, and judge that
            warm_fallback = {"warm_check_error_m": check_error, "warm_why": deploy["why"]}
            trained = run_training(
                replace(request, start_from=None, force=True), progress=False, verb="scoutctl experiment improve"
            )
            seed_check = check_seeds(plan, trained, model, original_task_runs, region_check, limit_m)
            check_error = checked_error(seed_check)
            deploy = deployment(plan.forget_limit, base_check_error, check_error)
        if deploy["deployed"]:
            deployed = model
        else:
            listeners.emit("round", f"round {n}: retraining not deployed: {deploy['why']}; the round runs {deployed}")

        # a round not deployed repeats the round before it: its hand-overs are kept apart, and
        # new seeds gather the next retraining's (ImprovePlan.gather_first_sim_seed)
        scored_record = out / "interventions" if deploy["deployed"] else out / "repeated" / f"round-{n}"
        scored_record.mkdir(parents=True, exist_ok=True)
        runs = [changed_world_run(deployed, plan.first_sim_seed + k, scored_record) for k in range(plan.runs_per_round)]
        gathered = []
        gather_seeds = [plan.gather_first_sim_seed + 100 * n + k for k in range(plan.runs_per_round)]
        if not deploy["deployed"]:
            gathered = [changed_world_run(deployed, seed, out / "interventions") for seed in gather_seeds]
        original = original_task_runs(deployed, [plan.first_sim_seed + k for k in range(plan.original_runs)])
        row = round_figures(n, runs, original, region, test_world)
        row.update(
            model=str(deployed),
            trained_model=str(model),
            deployment=deploy,
            trained_on=list(trained.files),
            training_steps=int(trained.selection.keep.size),
            key_sensors=list(trained.selection.key_names),
            view=trained.selection.view,
            validation_split=trained.trained.split,
            seed_kept=seed_check["kept"],
            seed_check=seed_check,
            warm_fallback=warm_fallback,
            # whether the base demonstrations were weighted up to the plan's share of the loss
            loss_weighted=bool(trained.trained.settings.get("loss_weighted")),
            # the intervention steps at the base's inputs, and what became of them (None: not judged)
            known_inputs=trained.trained.settings.get("known_inputs"),
            # hand-overs too short to filter (a contact ended them), left out of the retraining
            skipped_short_episodes=list(trained.skipped_short_episodes),
            gathered=(
                {
                    "sim_seeds": gather_seeds,
                    "interventions": sum(len(run.interventions) for run in gathered),
                    "intervention_steps": int(sum(i["steps"] or 0 for run in gathered for i in run.interventions)),
                    "scored_runs_recorded_in": str(scored_record),
                }
                if gathered
                else None
            ),
        )
        row["figure"] = str(
            plot_round(
                [run.trace for run in runs],
                region,
                out / f"round-{n}.png",
                title=(
                    f"round {n} on {plan.world}, {len(runs)} run(s): {row['alerts']['changed_region']:.2f} alerts per "
                    f"run in the changed region, {row['collisions']['total']} collision(s), "
                    f"{row['intervention_steps']} intervention steps recorded"
                    + (
                        ""
                        if deploy["deployed"]
                        else f"\nretraining not deployed: {Path(deployed).name} ran (these runs repeat the round "
                        f"before; {row['gathered']['intervention_steps']} new steps gathered on other seeds)"
                    )
                ),
            )
        )
        rounds.append(row)
        listeners.emit("round", round_line(row), round=n, row=row)

    report = {
        "plan": asdict(plan),
        "task": TASK,
        "base_world": BASE_WORLD,
        "changed_region": region.describe(),
        "rounds": rounds,
        "goals": check_goals(rounds),
        "seconds": round(time.monotonic() - started, 1),
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (out / "report.md").write_text(markdown(report))
    return report


def checked_error(seed_check: Mapping[str, Any]) -> float | None:
    """The seed kept's mean original-task error on the check runs (None: the check was off)."""
    errors = seed_check.get("error_m")
    return None if not errors else float(errors[str(seed_check["kept"])])


def deployment(limit: float | None, base_m: float | None, error_m: float | None) -> dict[str, Any]:
    """Whether a retraining whose check error is ``error_m`` is deployed, against round 0's
    ``base_m`` and the plan's limit (``ImprovePlan.forget_limit``)."""
    if limit is None or base_m is None or error_m is None:
        return {"deployed": True, "why": "no forget limit" if limit is None else "no original-task check to judge by"}
    bound = limit * base_m
    if error_m <= bound:
        return {"deployed": True, "check_error_m": error_m, "limit_m": bound}
    return {
        "deployed": False,
        "check_error_m": error_m,
        "limit_m": bound,
        "why": f"its original-task check error {error_m * 1000:.1f} mm is above {limit:g} x round 0's "
        f"({bound * 1000:.1f} mm)",
    }


def pick_seed(
    errors_m: Mapping[int, list[float]],
    asks_by_seed: Mapping[int, list[float]] | None = None,
    limit_m: float | None = None,
) -> int:
    """The seed whose network drove the original task's check runs with the lowest mean
    positional error (the lower seed on a tie). With ``asks_by_seed`` (each seed's requests for
    help in the changed region per check run): among the seeds whose mean error is within
    ``limit_m`` (every seed when None), the one that asked least, then the lowest error; when no
    seed is within the limit, the lowest error alone (the forget limit then holds it back)."""

    def error(seed: int) -> float:
        return float(np.mean(errors_m[seed]))

    lowest_error = min(errors_m, key=lambda seed: (error(seed), seed))
    eligible = [seed for seed in errors_m if limit_m is None or error(seed) <= limit_m]
    if not asks_by_seed or not eligible:
        return lowest_error
    return min(eligible, key=lambda seed: (float(np.mean(asks_by_seed[seed])), error(seed), seed))


def region_asks(run, region: ChangedRegion) -> int:
    """One check run's requests for help in the changed region: its alerts there and its
    contacts there (a contact is a request for help in the loop)."""
    trace = run.trace
    return _alerts_in_region(trace, region) + int((trace.presses() & region.mask(_truth_xy(trace))).sum())


def _truth_xy(trace) -> np.ndarray:
    """(T, 2) true position per step, metres."""
    return np.asarray([p[:2] for p in trace.truth], dtype=float).reshape(-1, 2)


def _alerts_in_region(trace, region: ChangedRegion) -> int:
    """A run's alerts whose true pose lies in the changed region."""
    return sum(1 for a in trace.alerts if a["true_pose"] and region.contains(*a["true_pose"][:2]))


def check_seeds(
    plan: ImprovePlan,
    trained,
    model: Path,
    original_task_runs,
    region_check=None,
    limit_m: float | None = None,
) -> dict[str, Any]:
    """Choose the seed a training keeps by the original task, closed-loop (``plan.seed_check_runs``
    runs per seed on the validation emulator seeds), and rewrite ``model`` with it. Each seed's
    network is written beside it as ``<model>-seed-S`` for the runs. ``region_check(path,
    sim_seeds)``, when given, returns each seed's requests for help in the changed region per run
    (``plan.region_check_runs`` runs on the same validation seeds), and the seed that asks least
    among those within ``limit_m`` is kept (``pick_seed``). With the check off, or one seed, the
    bundle keeps the lowest validation loss's seed and this says so."""
    from scoutd.learning.bundle import BUNDLE_SUFFIX, save_bundle

    result = trained.trained
    by_loss = int(result.per_seed[result.best_index]["seed"])
    if not plan.seed_check_runs or len(result.per_seed) < 2:
        return {"kept": by_loss, "by_validation_loss": by_loss, "rule": "lowest validation loss"}
    sim_seeds = [plan.seed_check_first_sim_seed + k for k in range(plan.seed_check_runs)]
    region_seeds = [plan.seed_check_first_sim_seed + k for k in range(plan.region_check_runs)]
    errors_m: dict[int, list[float]] = {}
    asks: dict[int, list[float]] = {}
    for index, entry in enumerate(result.per_seed):
        path = model.with_name(f"{model.name.removesuffix(BUNDLE_SUFFIX)}-seed-{entry['seed']}{BUNDLE_SUFFIX}")
        save_bundle(path, result, trained.selection, trained.calibration, network_index=index)
        errors_m[int(entry["seed"])] = [run.metrics.positional_error_m for run in original_task_runs(path, sim_seeds)]
        if region_check is not None and region_seeds:
            asks[int(entry["seed"])] = [float(n) for n in region_check(path, region_seeds)]
    kept = pick_seed(errors_m, asks or None, limit_m)
    if kept != by_loss:
        index = next(i for i, e in enumerate(result.per_seed) if int(e["seed"]) == kept)
        save_bundle(model, result, trained.selection, trained.calibration, network_index=index)
    check = {
        "kept": kept,
        "by_validation_loss": by_loss,
        "rule": "lowest original-task error on the validation emulator seeds",
        "sim_seeds": sim_seeds,
        "error_m": {str(seed): float(np.mean(v)) for seed, v in errors_m.items()},
    }
    if asks:
        check.update(
            rule="fewest requests for help in the changed region on the validation emulator seeds, among the "
            "seeds within the forget limit, then the lowest original-task error",
            region_sim_seeds=region_seeds,
            region_asks={str(seed): float(np.mean(v)) for seed, v in asks.items()},
            limit_m=limit_m,
            by_original_task=pick_seed(errors_m),
        )
    return check


def _run_figures(run, region: ChangedRegion, world) -> dict[str, Any]:
    """What one run in the test world measured: per state, where the network drove."""
    trace = run.trace
    xy = _truth_xy(trace)
    by_person = np.asarray(trace.by_person, dtype=bool)
    network = ~by_person
    inside = region.mask(xy)
    press = trace.presses()
    error = np.array([world.distance_to_ideal_path(TASK, x, y) for x, y in xy])
    return {
        "alerts_changed_region": _alerts_in_region(trace, region),
        "alerts_total": len(trace.alerts),
        "alert_kinds": [a["kind"] for a in trace.alerts],
        "interventions": len(run.interventions),
        "intervention_steps": int(sum(i["steps"] or 0 for i in run.interventions)),
        "contact_interventions": sum(1 for i in run.interventions if i.get("after_contact")),
        "contact_intervention_steps": int(sum(i["steps"] or 0 for i in run.interventions if i.get("after_contact"))),
        # an alert no one took over from (the safety layer refused the hand-over's re-arm)
        "alerts_unanswered": sum(
            1 for a in trace.alerts if a.get("request_id") not in {i["request_id"] for i in run.interventions}
        ),
        "error_changed_region": error[inside & network],
        "error_network": error[network],
        "network_steps_changed_region": int((inside & network).sum()),
        "person_steps_changed_region": int((inside & by_person).sum()),
        "collisions_changed_region": int((press & inside).sum()),
        "collisions_total": int(press.sum()),
        "collisions_network": int((press & network).sum()),
    }


def _mean_or_none(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def _spread(values: list[float]) -> dict[str, Any]:
    """Mean, sample standard deviation, standard error of the mean, and the values."""
    v = np.asarray(values, dtype=float)
    std = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "std": std, "sem": std / math.sqrt(v.size), "per_run": v.tolist()}


def original_task_figures(original: list) -> dict[str, Any]:
    """The original task's runs of one round: the positional error as mean and spread over the
    runs (each run one draw of noise), alerts (every one a false alarm: this is the training
    world) and collisions summed."""
    errors = _spread([run.metrics.positional_error_m for run in original])
    return {
        "positional_error_m": errors["mean"],
        "positional_error_std_m": errors["std"],
        "positional_error_sem_m": errors["sem"],
        "positional_error_per_run_m": errors["per_run"],
        "mean_vector_difference": float(np.mean([run.metrics.mean_vector_difference for run in original])),
        "runs": len(original),
        "collisions": int(sum(run.metrics.collisions for run in original)),
        "alerts": int(sum(run.metrics.alerts for run in original)),
        "alert_kinds": sorted({a["kind"] for run in original for a in run.trace.alerts}),
        "failed": int(sum(bool(run.metrics.failed) for run in original)),
    }


def round_figures(n: int, runs: list, original: list, region: ChangedRegion, world) -> dict[str, Any]:
    """One round's measurements from its runs in the test world and its runs on the original
    task. Alerts are per run (mean over the runs, each run's count kept); errors are over every
    state the network drove; collisions and steps are summed over the runs."""
    each = [_run_figures(run, region, world) for run in runs]

    def total(key: str) -> int:
        return int(sum(r[key] for r in each))

    return {
        "round": n,
        "runs": len(each),
        "alerts": {
            "changed_region": total("alerts_changed_region") / len(each),
            "total": total("alerts_total") / len(each),
            "changed_region_per_run": [r["alerts_changed_region"] for r in each],
            # one or two alerts a run: the spread over the runs says how far the mean can be read
            "changed_region_std": _spread([r["alerts_changed_region"] for r in each])["std"],
            "total_per_run": [r["alerts_total"] for r in each],
        },
        "alert_kinds": sorted({kind for r in each for kind in r["alert_kinds"]}),
        "interventions": total("interventions"),
        "intervention_steps": total("intervention_steps"),
        "contact_interventions": total("contact_interventions"),
        "contact_intervention_steps": total("contact_intervention_steps"),
        "alerts_unanswered": total("alerts_unanswered"),
        "changed_region": {
            "network_steps": total("network_steps_changed_region"),
            "person_steps": total("person_steps_changed_region"),
            "positional_error_m": _mean_or_none(np.concatenate([r["error_changed_region"] for r in each])),
            "collisions": total("collisions_changed_region"),
        },
        "collisions": {"total": total("collisions_total"), "network": total("collisions_network")},
        "positional_error_m": _mean_or_none(np.concatenate([r["error_network"] for r in each])),
        "original_task": original_task_figures(original),
    }


def check_goals(rounds: list[dict]) -> dict[str, dict[str, Any]]:
    """Each goal with what was measured; ``met`` is None when the loop ran too few rounds to say."""
    base = rounds[0]
    goals: dict[str, dict[str, Any]] = {}
    before = base["alerts"]["changed_region"]
    if len(rounds) > 1:
        after = rounds[1]["alerts"]["changed_region"]
        met = after <= before / 2 if before else None
        goals["alerts_halved_after_one_round"] = {"before": before, "after": after, "met": met}
    else:
        goals["alerts_halved_after_one_round"] = {"before": before, "after": None, "met": None}
    if len(rounds) > 3:
        third = rounds[3]["changed_region"]
        goals["no_collision_after_three_rounds"] = {
            "collisions": third["collisions"],
            "network_steps": third["network_steps"],
            "met": third["collisions"] == 0 and third["network_steps"] > 0,
        }
    else:
        goals["no_collision_after_three_rounds"] = {"collisions": None, "network_steps": None, "met": None}
    goals["original_task_error_within_10_percent"] = original_task_goal(rounds)
    for name, statement in GOALS:
        goals[name]["goal"] = statement
    return goals


def original_task_goal(rounds: list[dict]) -> dict[str, Any]:
    """The worst later round's mean error on the original task over round 0's, with the ratio's
    spread: each mean's standard error carried into the ratio (first order). The goal is judged
    as stated, on the ratio of the means; ``within_noise`` says whether that ratio lies within
    two of its standard errors of 1.10, i.e. whether more runs could turn the verdict."""
    tasks = [r["original_task"] for r in rounds]
    base = tasks[0]
    later = tasks[1:]
    if not later or not base["positional_error_m"]:
        return {"round_0_m": base["positional_error_m"], "worst_later_m": None, "ratio": None, "met": None}
    worst_round = max(range(len(later)), key=lambda i: later[i]["positional_error_m"]) + 1
    worst = tasks[worst_round]
    ratio = worst["positional_error_m"] / base["positional_error_m"]
    relative = math.hypot(
        worst["positional_error_sem_m"] / worst["positional_error_m"] if worst["positional_error_m"] else 0.0,
        base["positional_error_sem_m"] / base["positional_error_m"],
    )
    ratio_sem = ratio * relative
    return {
        "round_0_m": base["positional_error_m"],
        "round_0_std_m": base["positional_error_std_m"],
        "worst_round": worst_round,
        "worst_later_m": worst["positional_error_m"],
        "worst_later_std_m": worst["positional_error_std_m"],
        "runs_per_round": base["runs"],
        "ratio": ratio,
        "ratio_sem": ratio_sem,
        "within_noise": bool(abs(ratio - 1.10) <= 2 * ratio_sem) if base["runs"] > 1 else None,
        "met": bool(ratio <= 1.10),
    }


def _m(value) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.3f}"


def round_line(row: dict) -> str:
    """One round in a line (the verb's progress)."""
    region, original = row["changed_region"], row["original_task"]
    return (
        f"round {row['round']}: alerts per run {row['alerts']['changed_region']:.2f} in the changed region / "
        f"{row['alerts']['total']:.2f} total, error there {_m(region['positional_error_m'])} m, "
        f"collisions there {region['collisions']}, original task error {_m(original['positional_error_m'])} "
        f"+- {_m(original['positional_error_std_m'])} m, "
        f"{row['intervention_steps']} intervention steps ({row['contact_interventions']} hand-overs after a contact)"
        + (
            f"; trained without {len(row['skipped_short_episodes'])} hand-over(s) too short to filter"
            if row.get("skipped_short_episodes")
            else ""
        )
        + ("" if row["deployment"]["deployed"] else f"; not deployed: {row['deployment']['why']}")
        + (
            f"; {row['gathered']['interventions']} new hand-over(s), {row['gathered']['intervention_steps']} steps, "
            f"gathered on emulator seeds {row['gathered']['sim_seeds'][0]}-{row['gathered']['sim_seeds'][-1]}"
            if row.get("gathered")
            else ""
        )
    )


TABLE_HEADER = (
    "| round | trained on (files) | alerts per run in changed region (mean +- std, each run) | alerts per run "
    "| network steps in changed region | error in changed region (m) | collisions in changed region | collisions total "
    "| original task error (m, mean +- std over runs) | original task alerts | intervention steps (alerts no one "
    "took over from) | of them after a contact (hand-overs) |"
)


def table(report: dict) -> list[str]:
    lines = [TABLE_HEADER, "|" + "---|" * 12]
    for r in report["rounds"]:
        region, original, alerts = r["changed_region"], r["original_task"], r["alerts"]
        lines.append(
            f"| {r['round']} | {len(r['trained_on'])} | {alerts['changed_region']:.2f} +- "
            f"{alerts['changed_region_std']:.2f} ({'+'.join(map(str, alerts['changed_region_per_run']))}) "
            f"| {alerts['total']:.2f} "
            f"| {region['network_steps']} | {_m(region['positional_error_m'])} | {region['collisions']} "
            f"| {r['collisions']['total']} | {_m(original['positional_error_m'])} +- "
            f"{_m(original['positional_error_std_m'])} | {original['alerts']} | {r['intervention_steps']} "
            f"({r['alerts_unanswered']}) | {r['contact_intervention_steps']} ({r['contact_interventions']}) |"
        )
    return lines


def seed_lines(report: dict) -> list[str]:
    """Per round: which of the training's seeds was kept and why."""
    lines = []
    for r in report["rounds"]:
        check = r["seed_check"]
        line = f"- round {r['round']}: seed {check['kept']}, by the {check['rule']}"
        if "error_m" in check:
            errors = ", ".join(f"{seed}: {_m(e)}" for seed, e in check["error_m"].items())
            line += (
                f" (emulator seeds {check['sim_seeds'][0]}-{check['sim_seeds'][-1]}, mean error m per seed {errors}; "
                f"the lowest validation loss: seed {check['by_validation_loss']})"
            )
        if "region_asks" in check:
            asks = ", ".join(f"{seed}: {a:.2f}" for seed, a in check["region_asks"].items())
            limit = "no limit" if check["limit_m"] is None else f"limit {_m(check['limit_m'])}"
            line += (
                f"; requests for help in the changed region per run, emulator seeds {check['region_sim_seeds'][0]}-"
                f"{check['region_sim_seeds'][-1]}: {asks} ({limit}; the original task alone: seed "
                f"{check['by_original_task']})"
            )
        lines.append(line)
    return lines


def known_inputs_clause(plan: Mapping[str, Any]) -> str:
    """The plan's known-inputs rule, as a clause of the report's first paragraph."""
    what = {"drop": "dropped", "base-command": "given the base neighbours' mean command"}.get(plan["known_inputs"])
    if what is None:
        return ", every intervention step as recorded"
    return (
        f", an intervention step at inputs the base already shows (mean distance to the "
        f"{KnownInputsRule.neighbours} nearest usable base steps under {plan['known_radius']:g} of the base's "
        f"standard deviations) {what}"
    )


def known_input_lines(report: dict) -> list[str]:
    """Per round: how many of the usable intervention steps lay at the base's inputs, and what became of them."""
    lines = []
    for r in report["rounds"]:
        known = r.get("known_inputs")
        if known is None:
            reason = "no intervention yet" if len(r["trained_on"]) < 2 else "not judged (--known-inputs keep)"
            lines.append(f"- round {r['round']}: {reason}")
            continue
        what = "dropped" if known["at_known"] == "drop" else "trained with the base neighbours' mean command"
        lines.append(
            f"- round {r['round']}: {known['known_steps']} of {known['appended_steps']} usable intervention steps "
            f"at the base's inputs (radius {known['radius']:g}, {known['neighbours']} neighbours), {what}"
        )
    return lines


def deployment_lines(report: dict) -> list[str]:
    """Per round after the first: whether its retraining was deployed, and against what."""
    limit = report["plan"].get("forget_limit")
    lines = []
    for r in report["rounds"][1:]:
        deploy = r["deployment"]
        if not deploy["deployed"]:
            gathered = r.get("gathered") or {}
            lines.append(
                f"- round {r['round']}: not deployed, {deploy['why']}; it ran {Path(r['model']).name}, its scored runs "
                "repeat the round before it (their hand-overs kept apart in "
                f"repeated/{Path(gathered.get('scored_runs_recorded_in', '')).name}), and "
                f"{gathered.get('interventions', 0)} new hand-over(s) ({gathered.get('intervention_steps', 0)} steps) "
                f"were gathered on emulator seeds {', '.join(map(str, gathered.get('sim_seeds', [])))}"
            )
        elif "limit_m" in deploy:
            lines.append(
                f"- round {r['round']}: deployed (original-task check error {deploy['check_error_m'] * 1000:.1f} mm, "
                f"limit {deploy['limit_m'] * 1000:.1f} mm)"
            )
        else:
            lines.append(f"- round {r['round']}: deployed ({deploy.get('why', 'no limit')})")
        if r.get("warm_fallback"):
            why = r["warm_fallback"]["warm_why"]
            lines[-1] += f"; retrained afresh, since the warm-started retraining was held back ({why})"
    rule = (
        f"A retraining runs only when its kept seed drives the original task's check runs within {limit:g} x "
        "round 0's error there (`--forget-limit`); otherwise the round runs the model deployed before it."
        if limit
        else "Every retraining is deployed (`--forget-limit 0`)."
    )
    return [rule, "", *lines] if lines else [rule]


def markdown(report: dict) -> str:
    plan = report["plan"]
    lines = [
        f"# Improve: the ask-for-help loop on {plan['world']} (simulation)",
        "",
        (
            f"Base: {plan['episodes']} x {plan['episode_time_s']:g} s of {report['task']} demonstrations in "
            f"{report['base_world']}; each round trains ({plan['seeds']} seeds, {plan['epochs']} epochs) on them plus "
            f"every intervention so far (`--append`"
            + (f", the base weighing at least {plan['base_share']:g} of the loss" if plan.get("base_share") else "")
            + known_inputs_clause(plan)
            + f"), runs {plan['runs_per_round']} x {plan['run_time_s']:g} s in "
            f"{plan['world']} (emulator seeds {plan['first_sim_seed']} on) with the "
            f"scripted person taking over for {plan['handover_time_s']:g} s on each alert, and "
            f"{plan['original_runs']} x {plan['run_time_s']:g} s on {report['base_world']} (the original task, "
            "same seeds; every alert there is a false alarm). Round 0 is the base network."
        ),
        "",
        f"Changed region: {report['changed_region']}.",
        "",
        *table(report),
        "",
        "Alerts are means over the runs (each run's count in brackets). The error in the changed region "
        "is over the states the network drove there: a network that asks for help early drives less of the "
        "region (the network steps column), so its error there covers only the approach. A contact (the "
        "bumper latched) is a request for help too: the person lifts the robot back onto the ideal path "
        "before it, re-arms and demonstrates from there; those hand-overs are counted in the last column.",
        "",
        "## Seed kept",
        "",
        *seed_lines(report),
        "",
        "## Intervention steps at the base's inputs",
        "",
        *known_input_lines(report),
        "",
        "## Deployed",
        "",
        *deployment_lines(report),
        "",
        "## Goals",
        "",
    ]
    for goal in report["goals"].values():
        verdict = {True: "met", False: "NOT met", None: "not measured (too few rounds)"}[goal["met"]]
        shown = ", ".join(
            f"{k} {_m(v) if isinstance(v, float) else v}" for k, v in goal.items() if k not in ("met", "goal")
        )
        lines.append(f"- {goal['goal']}: {shown} — {verdict}")
    lines += ["", "## Figures", ""] + [f"- round {r['round']}: {Path(r['figure']).name}" for r in report["rounds"]]
    lines += ["", f"{report['seconds']:.0f} s in all."]
    return "\n".join(lines) + "\n"
