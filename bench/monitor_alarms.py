"""Bench: how often the on-line monitor cries wolf, and how soon it notices a real change.

Owns: one end-to-end measurement in simulation (virtual time) of ``scoutctl run``'s monitor, for
two tasks (``TASKS``): scripted left wall-following demonstrations in ``straight-wall`` and
scripted midline demonstrations in ``hallway-straight`` (1.6 m wide, constant), each a policy of
the default shape (every other sonar plus the key sensors, 6 hidden, 2 out) trained on the
filtered steps with its monitor calibrated as ``scoutctl train`` does, then per task

* clean runs: the policy drives its demo world (seeded sonar noise, slip and a small start offset
  per run) until at least ``--clean-hours`` of simulated driving have been watched. Driving is
  watched while the robot is on the stretch the demonstrations covered; every alert there is a
  false alarm -> false alarms per simulated hour.
* degradation runs in worlds the policy never saw (``DEGRADATION_WORLDS``), several seeds each,
  on-alert continue. Abrupt worlds (the range guard's): ``wall-ends`` (the wall stops at x = 5 m):
  the change is the robot passing the wall's end x (from the world file and the true pose); an
  alert counts as a detection from the moment the robot is within ``END_ZONE_M`` of the end (its
  45 degree sonar sees the end from there), so a detection can come before the robot passes the
  end (negative delay); alerts earlier than that are false alarms of the run.
  ``hallway-narrowing``: a wall on the right and one behind are in sonar range from the first
  reading, so the change is the first tick the monitor sees. ``wall-weak-echoes``: as wall-ends,
  from the start of the first weak wall.

**The departure of a gradual world** (the change the trend rule's delay goal counts from, issue 13
§4: "from the point where the ideal path's sensor picture departs from training"): the first tick
at which the monitor's *own* distance (its view, key sensors, characteristic vector and threshold,
from the bundle), computed on *noise-free* readings of the key sensors' sonars taken at the pose
on the world's ideal path (world file) nearest the robot's true pose, with the path's heading,
exceeds the monitor's threshold: the key picture a robot doing the task perfectly would see has
left the training envelope (``ideal_path_departs``). Counted only from the first tick at which
those readings differ at all from the training path's the same distance along (``ideal_path_changes``;
alerts count from there too), so nothing before the world changes is a departure. Reported beside
it, never instead of it: the same distance at the robot's *true* pose (``true_pose_departs``, what
this robot could have seen; counted from the first tick its key sonars read differently from the
training scene), and the first tick the monitor's noisy distance stayed above the threshold for a
whole window (``monitor_level_departs``). A gradual world whose ideal path's key picture never
departs does not test the trend rule's goal (printed as such): ``wall-bends-away`` and
``hallway-widening`` (a wall-follower 0.6 m from a wall that turns or steps away slowly reads what
it read beside the straight wall, tests/sim/test_world.py), kept for what they do test: the trend
rule on the policy's *own* drift when it falls behind (delay from ``true_pose_departs``).
``hallway-opens-out`` and ``hallway-closes-in`` (midline; both walls step back 0.5 m / close in
0.3 m over 3 m) change both side readings along the midline itself, wherever a midline follower
drives: these test the goal.

Every figure is given per world and per rule (trend rule ``degrading``, range guard
``out_of_range``, envelope rule ``envelope``): runs in which it fired, in which it fired first,
delay from the change and within 3 s, and for gradual worlds the same from the robot's own
departure. Detection delay = first attributable alert minus the change; detected fraction = runs
with such an alert before the run ends. For every degradation run the first tick at which a
noise-free reading of a key sensor's sonar at the true pose differs between the test world and the
training scene (the task's walls, endless, placed at the task start) is reported too, and whether
an alert came before a collision. Other calibrations of the trend rule (``TREND_VARIANTS``) are
replayed over the same runs' recorded sonar. Figures are printed and written to
bench/results/monitor_alarms.json. Must never: assert a figure, or tune the monitor to the result;
it measures the calibration ``scoutctl train`` ships. Cost: about 3-4 CPU-seconds per simulated
minute (the emulator's 200 Hz physics), so the default two hours are about 8 CPU-minutes plus
training; ``--clean-hours 0.25`` gives a quick look, ``--worlds`` runs only some worlds (and their
tasks).

    .venv/bin/python bench/monitor_alarms.py [--clean-hours 1] [--workers 2] [--seeds 6] [--worlds W ...]
        [--networks N] [--view raw|auto]

**The filter's view** (``--view``, default ``raw``): the single beams, so the key sensor is one
sonar (``sonar_4`` on both tasks); every figure in docs/learning.md §6 was measured so unless it
says otherwise. ``auto`` chooses the view from the recording, as ``scoutctl train`` does by default
(an arc view, ``nearest_4`` on the wall, the side difference ``nearest_4-nearest_12`` on the midline).

**Several networks** (``--networks N``, default 1): which calibration wins, and by how much, moves
with the network a task trains (its driving decides how far the clean runs wobble and whether it
partly follows a gradual change), so one trained network a task is one draw. Network ``n`` is a
whole new training: its demonstrations are recorded on emulator seed ``100 + n`` with scripted
persons ``1000 + 100 n + episode`` (network 0 is the single network of ``--networks 1``), then
filtered, trained and calibrated the same way, and driven through the same clean and degradation
runs (the same run seeds). Each network's figures are printed and written as before, and the
trend rule's, per calibration, are pooled over the networks: clean false alarms per hour over
every network's clean hours, and runs within 3 s over every network's runs.

With ``MONITOR_ALARMS_DUMP=DIR`` set, the training of each task (demonstration, selection, kept
steps: ``train-TASK.pkl``) and every run with its recorded sonar (``runs.pkl``) are pickled into
``DIR/net-N`` for network N, so that other trend-rule calibrations can be replayed offline without
driving again.
"""

from __future__ import annotations

import argparse
import logging
import math
import multiprocessing
import os
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.learning.monitor import DEGRADING, ENVELOPE, OUT_OF_RANGE  # noqa: E402

#: Each task the bench trains: the world its demonstrations are recorded in (also the world of its
#: clean runs) and the training scene as seen from the task start, endless walls parallel to the
#: start heading at these offsets to the left (m; negative = to the right), from 0.6 m behind.
#: Episodes of 50 s and training epochs: the midline needs more of both before its policy drives a
#: clean hour (with 3 x 50 s and 100 epochs it wandered 0.24 m off the path and alerted, rightly,
#: 3 times in 3 minutes; with 6 x 50 s and 300 epochs p95 0.09 m off the path).
TASKS = {
    "wall-follow-left": {
        "demo_world": "straight-wall",
        "scene_walls_left_m": (0.6,),
        "episodes": 3,
        "epochs": 100,
    },
    "midline": {
        "demo_world": "hallway-straight",
        "scene_walls_left_m": (0.8, -0.8),
        "episodes": 6,
        "epochs": 300,
    },
}
#: Worlds in which a trained policy meets something it never saw: (its task, what it is).
DEGRADATION_WORLDS = {
    "wall-ends": ("wall-follow-left", "the wall it follows ends at x = 5 m, open floor beyond"),
    "hallway-narrowing": (
        "wall-follow-left",
        "a second wall on its right and one behind it from the start; the hallway narrows at x = 6 m",
    ),
    "wall-bends-away": ("wall-follow-left", "from x = 4 m the wall bends away, 3 deg more every 0.5 m up to 30 deg"),
    "hallway-widening": (
        "wall-follow-left",
        "the followed wall steps back 0.6 m over x = 3..9 m (the far wall out of sonar range)",
    ),
    "wall-weak-echoes": (
        "wall-follow-left",
        "from x = 4 m the wall returns weaker echoes, echo probability 0.9 down to 0.3",
    ),
    "hallway-opens-out": ("midline", "both walls step back 0.5 m over x = 4..7 m (1.6 m -> 2.6 m wide)"),
    "hallway-closes-in": ("midline", "both walls close in 0.3 m over x = 4..7 m (1.6 m -> 1.0 m wide)"),
}
#: How each world changes: "abrupt" ones are the range guard's, "gradual" ones the trend rule's.
CHANGE_KIND = {
    "wall-ends": "abrupt",
    "hallway-narrowing": "abrupt",
    "wall-weak-echoes": "abrupt",
    "wall-bends-away": "gradual",
    "hallway-widening": "gradual",
    "hallway-opens-out": "gradual",
    "hallway-closes-in": "gradual",
}
#: Every rule of the monitor, each reported on its own: the trend rule, the range guard, and the
#: envelope rule (beyond the paper; docs/learning.md §6).
RULES = (DEGRADING, OUT_OF_RANGE, ENVELOPE)
#: As long as the demonstrations' episodes: at cruise speed (~0.15 m/s) the policy then stays
#: about on the stretch they covered; ticks beyond it are not counted.
CLEAN_RUN_S = 50.0
DEGRADATION_RUN_S = {
    "wall-ends": 45.0,
    "hallway-narrowing": 30.0,
    "wall-bends-away": 80.0,
    "hallway-widening": 80.0,
    "wall-weak-echoes": 60.0,
    "hallway-opens-out": 60.0,
    "hallway-closes-in": 60.0,
}
#: Each run starts a little off the task start, as a person putting the robot down would.
START_OFFSET_M = 0.05
START_TURN_RAD = math.radians(3.0)
#: The training scene's walls begin this far behind the task start.
WALL_BEHIND_M = 0.6
ENDLESS_M = 100.0
#: The 45 degree sonar's beam reaches about 0.9 m ahead along a wall 0.6 m away: from this far
#: before the wall's end, an alert may already be about the end.
END_ZONE_M = 1.0
#: An alert while the robot is farther than this from the ideal path is the monitor reporting
#: the policy's own drift, which is shown apart from the alerts during good driving.
ON_PATH_M = 0.2
#: Other calibrations of the trend rule, replayed over every run's recorded sonar (the run itself
#: is driven with the shipped one; with on-alert continue an alert never changes the driving, so a
#: replayed calibration sees exactly what it would have shipped with): name -> the settings of
#: ``calibrate_monitor`` it changes (window: level window steps; margin: threshold margin;
#: slope_k; slope_noise_quantile: the quantile of |slope| the noise sigma is read from;
#: slope_window: steps the slope is fitted over; smooth_steps: trailing mean of the
#: distance, 10 = one sonar ring; level_test: every distance of the window above, or its median).
TREND_VARIANTS = {
    "shipped": {},
    "before: noise from the 0.25 quantile": {"slope_noise_quantile": 0.25},
    "paper: slope > 0": {"slope_k": 0.0},
    "window 10": {"window": 10},
    "margin 1.25": {"margin": 1.25},
    "slope k 3": {"slope_k": 3.0},
    "slope k 2": {"slope_k": 2.0},
    "slope over 30 steps": {"slope_window": 30},
    "slope over 60 steps": {"slope_window": 60},
    "smoothed 5 steps, k 3.5": {"smooth_steps": 5, "slope_k": 3.5},
    "smoothed 10 steps": {"smooth_steps": 10},
    "smoothed 10 steps, k 3.75": {"smooth_steps": 10, "slope_k": 3.75},
    "smoothed 10 steps, k 3.5": {"smooth_steps": 10, "slope_k": 3.5},
    "smoothed 10 steps, k 3": {"smooth_steps": 10, "slope_k": 3.0},
    "smoothed 10, slope over 25, k 3.75": {"smooth_steps": 10, "slope_window": 25, "slope_k": 3.75},
    "smoothed 10, slope over 30": {"smooth_steps": 10, "slope_window": 30},
    "smoothed 20 steps, k 3.5": {"smooth_steps": 20, "slope_k": 3.5},
    "level median": {"level_test": "median"},
    "level median, k 2": {"level_test": "median", "slope_k": 2.0},
    "level median, k 1": {"level_test": "median", "slope_k": 1.0},
    "level median, slope > 0": {"level_test": "median", "slope_k": 0.0},
}


# -- the training pipeline, in-process --------------------------------------------------------
def train_policy(
    work: Path,
    task: str,
    *,
    episodes: int,
    episode_s: float,
    epochs: int,
    seeds: int,
    network: int = 0,
    view: str = "raw",
) -> tuple[Path, dict]:
    """Scripted demonstrations of ``task`` in its demo world -> filter (in ``view``) -> train ->
    bundle with calibration; ``network`` picks the recording's emulator and scripted-person seeds
    (module docstring)."""
    from scoutd.jobs.demo import DemoRequest, record_session
    from scoutd.learning.bundle import save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.selection import SelectionParams, select
    from scoutd.learning.train import train
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.recording import load_demo_arrays
    from scoutd.runtime.sources import ScriptedSource
    from sim_backend.demonstrators import make_demonstrator
    from sim_backend.world import Pose, World

    demo_world = TASKS[task]["demo_world"]
    world = World.load(demo_world)
    start = world.task_start(task)
    robot = open_robot(sim_url(demo_world, seed=100 + network))
    try:
        source = ScriptedSource(
            lambda n: make_demonstrator(task, world, 1000 + 100 * network + n), lambda: Pose(*robot.true_pose())
        )
        demo_path = record_session(
            robot,
            source,
            DemoRequest(task=task, episodes=episodes, episode_time=episode_s, reset_time=1.0),
            out_dir=work,
            input_name="scripted",
            world_name=demo_world,
            reset_hook=lambda _e: robot.sim.robot.place(start),
        ).file
    finally:
        robot.close()
    demo = load_demo_arrays([demo_path])
    selection = select(demo, SelectionParams(view=view))
    trained = train(demo, selection, selection="auto", seeds=list(range(seeds)), epochs=epochs, progress=False)
    calibration = calibrate_monitor(selection, trained.train_mask | trained.val_mask, demo=demo)
    bundle_path = save_bundle(work / f"{task}-{network}.policy", trained, selection, calibration)
    summary = {
        "task": task,
        "network": network,
        "demo_world": demo_world,
        "demo_steps": int(demo.steps),
        "episodes": episodes,
        "episode_s": episode_s,
        "epochs": epochs,
        "seeds": seeds,
        "view": selection.view,
        "key_sensors": list(selection.key_names),
        "kept_fraction": float(selection.kept_fraction),
        "layer_sizes": list(trained.layer_sizes),
        "demo_x_range_m": [float(demo.pose[:, 0].min()), float(demo.pose[:, 0].max())],
        "monitor": {
            k: calibration[k]
            for k in ("threshold", "clear_level", "window", "slope_window", "smooth_steps", "min_dwell", "slope_tol")
        },
        "trend_variants": {
            name: calibrate_monitor(selection, trained.train_mask | trained.val_mask, demo=demo, **settings)
            for name, settings in TREND_VARIANTS.items()
        },
    }
    for variant in summary["trend_variants"].values():
        variant.pop("kept_distances")
    if os.environ.get("MONITOR_ALARMS_DUMP"):
        import pickle

        with open(dump_dir(network) / f"train-{task}.pkl", "wb") as fh:
            pickle.dump({"demo": demo, "selection": selection, "keep": trained.train_mask | trained.val_mask}, fh)
    return bundle_path, summary


def dump_dir(network: int) -> Path:
    """Where ``MONITOR_ALARMS_DUMP`` keeps network ``network``'s pickles (made on first use)."""
    path = Path(os.environ["MONITOR_ALARMS_DUMP"]) / f"net-{network}"
    path.mkdir(parents=True, exist_ok=True)
    return path


# -- what the robot could see -----------------------------------------------------------------
def training_scene(world, task: str):
    """``task``'s training scene placed at ``world``'s task start: its walls (``TASKS``), endless ahead."""
    from sim_backend.world import World

    start = world.task_start(task)
    c, s = math.cos(start.heading), math.sin(start.heading)

    def placed(forward_m: float, left_m: float) -> list[float]:
        return [start.x + c * forward_m - s * left_m, start.y + s * forward_m + c * left_m]

    walls = [placed(-WALL_BEHIND_M, left) + placed(ENDLESS_M, left) for left in TASKS[task]["scene_walls_left_m"]]
    return World.from_dict(
        {
            "name": f"{world.name}-as-trained",
            "walls": walls,
            "start": {"x": start.x, "y": start.y, "heading_deg": math.degrees(start.heading)},
        }
    )


def key_sonars(bundle: dict) -> tuple[int, ...]:
    """The sonars the monitor's distance is made of (the key sensors' sources)."""
    from scoutd.learning.views import make_view

    sources = make_view(bundle["input_view"]).sources
    return tuple(sorted({i for k in bundle["key_sensor_indices"] for i in sources[k]}))


def scene_change(t, truth, world, scene, sonars, beyond_in: float = 0.0) -> dict | None:
    """First tick at which one of ``sonars`` reads more than ``beyond_in`` differently in ``world``
    than in ``scene`` (0: any difference)."""
    from sim_backend.sonar import SonarRing
    from sim_backend.world import Pose

    ring = SonarRing()  # noise-free: the difference must come from the walls, not the noise
    for tick_t, pose in zip(t, truth, strict=True):
        p = Pose(*pose)
        for sonar in sonars:
            here, trained = ring.measure_in(sonar, p, world), ring.measure_in(sonar, p, scene)
            if abs(here - trained) > beyond_in:
                return {
                    "t": float(tick_t),
                    "x_m": float(pose[0]),
                    "sonar": sonar,
                    "reading_in": int(here),
                    "as_trained_in": int(trained),
                }
    return None


def ideal_path_poses(truth, world, task: str) -> tuple[list, list]:
    """Per tick, the pose on ``world``'s ideal path of ``task`` nearest the robot (its heading the
    path's), and the pose on the training path (straight from the task start) the same distance along."""
    from sim_backend.world import PathGeometry, Pose

    path = PathGeometry(np.asarray(world.task(task).ideal_path, dtype=float))
    start = world.task_start(task)
    on_path, on_training_path = [], []
    for pose in truth:
        along, _, _ = path.project(pose[0], pose[1])
        x, y = path.point_at(along)
        on_path.append(Pose(float(x), float(y), path.heading_at(along)))
        on_training_path.append(
            Pose(start.x + math.cos(start.heading) * along, start.y + math.sin(start.heading) * along, start.heading)
        )
    return on_path, on_training_path


def ideal_path_change(t, truth, world, scene, sonars, task: str) -> dict | None:
    """First tick at which a key sonar's noise-free reading at the ideal-path pose differs at all from
    the same sonar's on the training path the same distance along (in ``scene``): the world has begun
    to change under the ideal path. Alerts of a gradual world count from here."""
    from sim_backend.sonar import SonarRing

    ring = SonarRing()
    on_path, trained = ideal_path_poses(truth, world, task)
    for tick_t, pose, here_pose, trained_pose in zip(t, truth, on_path, trained, strict=True):
        for sonar in sonars:
            here, as_trained = ring.measure_in(sonar, here_pose, world), ring.measure_in(sonar, trained_pose, scene)
            if here != as_trained:
                return {
                    "t": float(tick_t),
                    "x_m": float(pose[0]),
                    "sonar": sonar,
                    "reading_in": int(here),
                    "as_trained_in": int(as_trained),
                }
    return None


def key_picture_distance(t, poses, world, calibration: dict, sonars) -> np.ndarray:
    """The monitor's own distance (its view, key sensors and characteristic vector) on noise-free
    readings of the key sensors' sonars taken at ``poses`` in ``world``, tick by tick: the key
    picture without sensor noise or the firing schedule's hold (other sonars read 255, which no key
    sensor's value depends on)."""
    from scoutd.learning.monitor import OnlineMonitor
    from sim_backend.sonar import NO_ECHO_IN, SONAR_COUNT, SonarRing
    from sim_backend.world import Pose

    ring = SonarRing()
    monitor = OnlineMonitor.from_calibration(calibration)
    out = np.empty(len(t))
    for i, (tick_t, pose) in enumerate(zip(t, poses, strict=True)):
        p = Pose(*pose)
        row = [ring.measure_in(s, p, world) if s in sonars else NO_ECHO_IN for s in range(SONAR_COUNT)]
        monitor.update(row, float(tick_t))
        out[i] = monitor.last_distance
    return out


def picture_departs(t, truth, distance: np.ndarray, threshold: float, since: dict | None) -> dict | None:
    """First tick, at or after ``since`` (the first tick the world reads differently from training
    there; None: never), at which the noise-free key distance leaves the training envelope
    (> threshold). Before it the policy's own wobble can lift the distance, which is no departure of
    the world's picture."""
    if since is None:
        return None
    beyond = np.flatnonzero((distance > threshold) & (np.asarray(t) >= since["t"]))
    if not beyond.size:
        return None
    i = int(beyond[0])
    return {"t": float(t[i]), "x_m": float(truth[i][0]), "distance": float(distance[i]), "threshold": threshold}


def monitor_level_change(t, sonar_rows, calibration: dict) -> dict | None:
    """First tick at which the monitor's own distance has stayed above its threshold for a whole
    window: the earliest the trend rule's level condition holds on what the robot really saw."""
    from scoutd.learning.monitor import OnlineMonitor

    monitor = OnlineMonitor.from_calibration(calibration)
    above = 0
    peak = 0.0
    for tick_t, row in zip(t, sonar_rows, strict=True):
        monitor.update(row, float(tick_t))
        distance = float(monitor.last_distance)
        peak = max(peak, distance)
        above = above + 1 if distance > monitor.threshold else 0
        if above >= monitor.window:
            return {"t": float(tick_t), "distance": distance, "peak_distance": peak}
    return {"t": None, "distance": None, "peak_distance": peak}


# -- one autonomous run (in a worker process) -------------------------------------------------
def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)
    logging.getLogger("scoutd").setLevel(logging.ERROR)  # alerts are counted, not logged


class FirstBump:
    """Control-loop listener: the time of the first tick with a bumper pressed."""

    def __init__(self) -> None:
        self.first_t: float | None = None

    def on_tick(self, tick) -> None:
        if self.first_t is None and tick.state is not None and tick.state.bumper:
            self.first_t = float(tick.host_monotonic_s)


def drive(job: dict) -> dict:
    """One ``scoutctl run``-style run (on-alert continue) with the truth needed to judge alerts."""
    from scoutd.jobs.policy_run import PolicyRun, RunOptions
    from scoutd.learning.bundle import check_bundle_against_robot, load_bundle
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.loop import ConnectSettings, ControlLoop
    from scoutd.runtime.safety import SafetyLayer
    from sim_backend.world import Pose, World

    bundle = load_bundle(job["bundle"])
    check_bundle_against_robot(bundle, job["bundle"])
    world = World.load(job["world"])
    task = job["task"]
    rng = np.random.default_rng(job["seed"])
    start = world.task_start(task)
    placed = Pose(
        start.x,
        start.y + rng.uniform(-START_OFFSET_M, START_OFFSET_M),
        start.heading + rng.uniform(-START_TURN_RAD, START_TURN_RAD),
    )
    robot = open_robot(sim_url(job["world"], seed=job["seed"]))
    try:
        robot.sim.robot.place(placed)
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock, connect=ConnectSettings(zero_odometry=True))
        bumps = FirstBump()
        loop.add_listener(bumps)
        run = PolicyRun(
            loop,
            bundle,
            job["bundle"],
            RunOptions(duration_s=job["duration_s"], on_alert="continue", task=task),
            true_pose=robot.true_pose,
        )
        trace = run.run()
    finally:
        robot.close()
    truth = np.asarray(trace.truth, dtype=float)
    t = np.asarray(trace.t, dtype=float)
    departures: dict = {}
    if job["world"] == TASKS[task]["demo_world"]:
        change = None
    else:
        scene, sonars = training_scene(world, task), key_sonars(bundle)
        calibration = bundle["monitor"]
        threshold = float(calibration["threshold"])
        # The earliest tick the world differs at all under the robot's key sonars (information).
        change = scene_change(t, truth, world, scene, sonars)
        # The departure (see the module docstring): the noise-free key picture leaves the training
        # envelope, on the world's ideal path (the goal's) and at the true pose (what the robot saw).
        on_path, _ = ideal_path_poses(truth, world, task)
        ideal_distance = key_picture_distance(t, on_path, world, calibration, sonars)
        true_distance = key_picture_distance(t, truth, world, calibration, sonars)
        ideal_changes = ideal_path_change(t, truth, world, scene, sonars, task)
        departures = {
            "ideal_path_changes": ideal_changes,
            "ideal_path_departs": picture_departs(t, truth, ideal_distance, threshold, ideal_changes),
            "true_pose_departs": picture_departs(t, truth, true_distance, threshold, change),
            "ideal_path_peak_distance": float(ideal_distance.max()),
            "true_pose_peak_distance": float(true_distance.max()),
            "monitor_level_departs": monitor_level_change(t, trace.sonar, calibration),
        }
    off_path = [world.distance_to_ideal_path(task, a["true_pose"][0], a["true_pose"][1]) for a in trace.alerts]
    trend_variants = {}
    for name, calibration in job.get("trend_variants", {}).items():
        from scoutd.learning.monitor import DEGRADING, OnlineMonitor, replay

        alerts = replay(OnlineMonitor.from_calibration(calibration), np.asarray(trace.sonar, float), t)
        trend_variants[name] = {
            "threshold": calibration["threshold"],
            "alerts_t": [v.t for v in alerts if v.kind == DEGRADING],
            "alerts_x_m": [float(np.interp(v.t, t, truth[:, 0])) for v in alerts if v.kind == DEGRADING],
        }
    return {
        "world": job["world"],
        "seed": job["seed"],
        "start": list(placed),
        "t0": float(t[0]),
        "t_end": float(t[-1]),
        "x_start": float(truth[0, 0]),
        "x_end": float(truth[-1, 0]),
        "x_max": float(truth[:, 0].max()),
        "t_at_x": [t.tolist(), truth[:, 0].tolist()],
        "off_path_m": [world.distance_to_ideal_path(task, x, y) for x, y in truth[:, :2]],
        "collisions": trace.bumper_presses,
        "t_first_bump": bumps.first_t,
        "task": task,
        "key_sonars_differ": change,
        **departures,
        "trend_variants": trend_variants,
        **({"sonar": np.asarray(trace.sonar, float), "t": t} if os.environ.get("MONITOR_ALARMS_DUMP") else {}),
        "alerts": [
            {
                "t": a["t"],
                "kind": a["kind"],
                "x_m": a["true_pose"][0],
                "y_m": a["true_pose"][1],
                "off_path_m": d,
                "distance": a["distance"],
                "inputs_out": a["inputs_out"],
            }
            for a, d in zip(trace.alerts, off_path, strict=True)
        ],
    }


# -- figures ----------------------------------------------------------------------------------
def clean_figures(runs: list[dict], covered_x_m: float) -> dict:
    """Each run is watched from its first monitored tick until the robot leaves the covered stretch."""
    watched_s = 0.0
    false_alarms = []
    off_path = []
    for run in runs:
        end = _passed_x(run, covered_x_m)
        end = run["t_end"] if end is None else end
        watched_s += end - run["t0"]
        off_path += [d for d, t in zip(run["off_path_m"], run["t_at_x"][0], strict=True) if t < end]
        false_alarms += [dict(a, seed=run["seed"]) for a in run["alerts"] if a["t"] < end]
    hours = watched_s / 3600.0
    on_path = [a for a in false_alarms if a["off_path_m"] <= ON_PATH_M]
    kinds = sorted({a["kind"] for a in false_alarms})
    return {
        "runs": len(runs),
        "covered_x_m": covered_x_m,
        "watched_s": watched_s,
        "watched_hours": hours,
        "false_alarms": len(false_alarms),
        "false_alarms_per_hour": len(false_alarms) / hours if hours else math.nan,
        "false_alarms_on_path": len(on_path),
        "false_alarms_on_path_per_hour": len(on_path) / hours if hours else math.nan,
        "by_kind_per_hour": {k: sum(a["kind"] == k for a in false_alarms) / hours for k in kinds},
        "runs_with_false_alarms": len({a["seed"] for a in false_alarms}),
        # How well the policy drove while watched: no alarm means little if it drifted unseen.
        "off_path_m": {
            "p50": float(np.median(off_path)) if off_path else math.nan,
            "p95": float(np.quantile(off_path, 0.95)) if off_path else math.nan,
            "max": float(max(off_path, default=math.nan)),
        },
        "watched_off_path_fraction": float(np.mean(np.asarray(off_path) > ON_PATH_M)) if off_path else math.nan,
        "collisions": sum(r["collisions"] for r in runs),
        "alerts_beyond_covered_stretch": sum(len(r["alerts"]) for r in runs) - len(false_alarms),
        "false_alarm_list": false_alarms,
    }


def _passed_x(run: dict, x: float) -> float | None:
    t, xs = run["t_at_x"]
    beyond = np.flatnonzero(np.asarray(xs) >= x)
    return float(t[beyond[0]]) if beyond.size else None


def _stats(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    v = np.asarray(values, dtype=float)
    return {
        "n": int(v.size),
        "median_s": float(np.median(v)),
        "mean_s": float(v.mean()),
        "min_s": float(v.min()),
        "max_s": float(v.max()),
    }


def _t(event: dict | None) -> float | None:
    return event["t"] if event else None


def _change(world_name: str, run: dict) -> tuple[float | None, float | None, float | None]:
    """(time of the change, time from which an alert is about it, time the robot's own picture
    departed); None when it never came.

    wall-ends / wall-weak-echoes: the true pose passes the x where the wall ends / turns weak
    (world file), alerts count from END_ZONE_M before it. hallway-narrowing: the first tick (its
    walls are in range from the start). For these three the robot's own picture departs with the
    change. Gradual worlds: the change is the departure of the ideal path's key picture
    (``ideal_path_departs``, see the module docstring), the robot's own is ``true_pose_departs``;
    alerts count from the first tick at which the ideal path's key sonars read differently from
    the training path's at all (or, when they never do, the true pose's).
    """
    from sim_backend.world import World

    if world_name in ("wall-ends", "wall-weak-echoes"):
        world = World.load(world_name)
        if world_name == "wall-ends":
            x = float(world.walls[:, [0, 2]].max())
        else:
            x = float(world.walls[world.echo_probability < 1.0][:, [0, 2]].min())
        passed = _passed_x(run, x)
        return passed, _passed_x(run, x - END_ZONE_M), passed
    if CHANGE_KIND[world_name] == "gradual":
        attributable = _t(run["ideal_path_changes"])
        attributable = _t(run["key_sonars_differ"]) if attributable is None else attributable
        return _t(run["ideal_path_departs"]), attributable, _t(run["true_pose_departs"])
    return run["t0"], run["t0"], run["t0"]


def degradation_figures(world_name: str, runs: list[dict]) -> dict:
    rows = []
    for run in runs:
        t_change, t_attributable, t_true = _change(world_name, run)
        counted = [a for a in run["alerts"] if t_attributable is not None and a["t"] >= t_attributable]
        first = counted[0] if counted else None
        by_rule = {rule: next((a for a in counted if a["kind"] == rule), None) for rule in RULES}
        early = [a for a in run["alerts"] if t_attributable is None or a["t"] < t_attributable]
        rows.append(
            {
                "seed": run["seed"],
                "t0": run["t0"],
                "t_change": t_change,
                "t_attributable": t_attributable,
                "t_true_pose_departs": t_true,
                "key_sonars_differ": run["key_sonars_differ"],
                "ideal_path_changes": run.get("ideal_path_changes"),
                "ideal_path_departs": run.get("ideal_path_departs"),
                "true_pose_departs": run.get("true_pose_departs"),
                "ideal_path_peak_distance": run.get("ideal_path_peak_distance"),
                "true_pose_peak_distance": run.get("true_pose_peak_distance"),
                "monitor_level_departs": run.get("monitor_level_departs"),
                "trend_delay_from_monitor_level_s": by_rule["degrading"]["t"] - run["monitor_level_departs"]["t"]
                if by_rule["degrading"] and run.get("monitor_level_departs") and run["monitor_level_departs"]["t"]
                else None,
                "collisions": run["collisions"],
                "t_first_bump": run["t_first_bump"],
                "x_max": run["x_max"],
                "alert_before_bump": first is not None
                and (run["t_first_bump"] is None or first["t"] <= run["t_first_bump"]),
                "false_alarms_before": len(early),
                "detected": first is not None,
                "first_alert": first,
                "first_rule": first["kind"] if first else None,
                "by_rule": by_rule,
                "delay_s": first["t"] - t_change if first and t_change is not None else None,
                "delay_by_rule_s": {
                    rule: a["t"] - t_change if a and t_change is not None else None for rule, a in by_rule.items()
                },
                "delay_from_true_pose_by_rule_s": {
                    rule: a["t"] - t_true if a and t_true is not None else None for rule, a in by_rule.items()
                },
                "delay_from_key_sonars_differ_s": first["t"] - run["key_sonars_differ"]["t"]
                if first and run["key_sonars_differ"]
                else None,
            }
        )
    reached = [r for r in rows if r["t_attributable"] is not None]
    detected = [r for r in reached if r["detected"]]
    per_rule = {}
    for rule in RULES:
        delays = [r["delay_by_rule_s"][rule] for r in reached if r["delay_by_rule_s"][rule] is not None]
        true_delays = [
            r["delay_from_true_pose_by_rule_s"][rule]
            for r in reached
            if r["delay_from_true_pose_by_rule_s"][rule] is not None
        ]
        per_rule[rule] = {
            "fired": sum(r["by_rule"][rule] is not None for r in reached),
            "detected": len(delays),
            "fired_first": sum(r["first_rule"] == rule for r in reached),
            "delay": _stats(delays),
            "within_3_s": sum(d <= 3.0 for d in delays),
            "delay_from_true_pose": _stats(true_delays),
            "within_3_s_of_true_pose": sum(d <= 3.0 for d in true_delays),
        }
    return {
        "task": DEGRADATION_WORLDS[world_name][0],
        "what": DEGRADATION_WORLDS[world_name][1],
        "change_kind": CHANGE_KIND[world_name],
        "runs": len(rows),
        "change_reached": len(reached),
        "change_passed": sum(r["t_change"] is not None for r in rows),
        "true_pose_departed": sum(r["t_true_pose_departs"] is not None for r in rows),
        # A gradual world tests the trend rule as the goal specifies only where the ideal path's
        # key picture departs from training.
        "tests_trend_goal": CHANGE_KIND[world_name] == "gradual" and any(r["t_change"] is not None for r in rows),
        "detected": len(detected),
        "detected_fraction": len(detected) / len(reached) if reached else math.nan,
        "delay": _stats([r["delay_s"] for r in detected if r["delay_s"] is not None]),
        "by_rule": per_rule,
        "delay_from_key_sonars_differ": _stats(
            [r["delay_from_key_sonars_differ_s"] for r in detected if r["delay_from_key_sonars_differ_s"] is not None]
        ),
        "alerted_before_collision": sum(r["alert_before_bump"] for r in rows if r["collisions"]),
        "runs_with_collision": sum(bool(r["collisions"]) for r in rows),
        "false_alarms_before_change": sum(r["false_alarms_before"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "per_run": rows,
    }


def variant_figures(clean_runs: list[dict], covered_x_m: float, degradation_runs: dict[str, list[dict]]) -> dict:
    """Per trend-rule calibration: clean false alarms per hour, and per world the delay of its first
    counted alert (from the bench's change) and the runs within 3 s."""
    out = {}
    for name in TREND_VARIANTS:
        watched_s, false_alarms = 0.0, 0
        for run in clean_runs:
            end = _passed_x(run, covered_x_m)
            end = run["t_end"] if end is None else end
            watched_s += end - run["t0"]
            false_alarms += sum(a < end for a in run["trend_variants"][name]["alerts_t"])
        worlds = {}
        for world_name, runs in degradation_runs.items():
            delays, early = [], 0
            for run in runs:
                t_change, t_attributable, _ = _change(world_name, run)
                times = run["trend_variants"][name]["alerts_t"]
                early += sum(t_attributable is None or a < t_attributable for a in times)
                counted = [a for a in times if t_attributable is not None and a >= t_attributable]
                if counted and t_change is not None:
                    delays.append(counted[0] - t_change)
            worlds[world_name] = {
                "detected": len(delays),
                "runs": len(runs),
                "within_3_s": sum(d <= 3.0 for d in delays),
                "delay": _stats(delays),
                "early_alerts": early,
            }
        out[name] = {
            "threshold": clean_runs[0]["trend_variants"][name]["threshold"] if clean_runs else math.nan,
            "clean_false_alarms": false_alarms,
            "clean_false_alarms_per_hour": false_alarms / (watched_s / 3600.0) if watched_s else math.nan,
            "worlds": worlds,
        }
    return out


def _fmt(stats: dict) -> str:
    if not stats.get("n"):
        return "none"
    return (
        f"median {stats['median_s']:.2f} s, mean {stats['mean_s']:.2f} s, "
        f"range {stats['min_s']:.2f}..{stats['max_s']:.2f} s (n={stats['n']})"
    )


def measure_network(args, network: int, tasks: list[str], worlds: list[str], work: Path, began: float) -> dict:
    """Train network ``network`` of each task, drive its clean and degradation runs, and return the
    figures (and the runs, for the pooled trend-rule figures)."""
    bundles, trainings = {}, {}
    for task in tasks:
        bundles[task], trainings[task] = train_policy(
            work,
            task,
            episodes=TASKS[task]["episodes"],
            episode_s=50.0,
            epochs=args.epochs or TASKS[task]["epochs"],
            seeds=2,
            network=network,
            view=args.view,
        )
        training = trainings[task]
        print(
            f"network {network}, {task}: trained {training['layer_sizes']} on {training['demo_steps']} steps in "
            f"{training['demo_world']}, view {training['view']}, key sensors {training['key_sensors']}, threshold "
            f"{training['monitor']['threshold']:.2f}, slope tolerance {training['monitor']['slope_tol']:.2f} "
            f"({time.monotonic() - began:.0f} s)"
        )
    degradation_jobs = [
        {
            "bundle": str(bundles[task]),
            "task": task,
            "world": w,
            "seed": 500 + k,
            "duration_s": DEGRADATION_RUN_S[w],
            "trend_variants": trainings[task]["trend_variants"],
        }
        for w in worlds
        for task in [DEGRADATION_WORLDS[w][0]]
        for k in range(args.seeds)
    ]
    target_s = args.clean_hours * 3600.0
    covered = {task: trainings[task]["demo_x_range_m"][1] for task in tasks}
    clean_runs: dict[str, list[dict]] = {task: [] for task in tasks}
    context = multiprocessing.get_context("spawn")  # a forked torch thread pool can hang
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=context, initializer=_worker_init) as pool:
        pending = [pool.submit(drive, job) for job in degradation_jobs]
        for task in tasks:
            runs, next_seed = clean_runs[task], 1
            while (watched := clean_figures(runs, covered[task])["watched_s"]) < target_s:
                per_run = watched / len(runs) if runs else CLEAN_RUN_S - 5.0
                count = max(1, math.ceil((target_s - watched) / per_run))
                jobs = [
                    {
                        "bundle": str(bundles[task]),
                        "task": task,
                        "world": TASKS[task]["demo_world"],
                        "seed": next_seed + k,
                        "duration_s": CLEAN_RUN_S,
                        "trend_variants": trainings[task]["trend_variants"],
                    }
                    for k in range(count)
                ]
                next_seed += count
                for done, run in enumerate(pool.map(drive, jobs), 1):
                    runs.append(run)
                    if done % 10 == 0 or done == count:
                        print(
                            f"  network {network}, {task} clean runs: {len(runs)}, "
                            f"{clean_figures(runs, covered[task])['watched_s'] / 60:.1f} simulated minutes "
                            f"watched ({time.monotonic() - began:.0f} s)",
                            flush=True,
                        )
        degradation_runs = [f.result() for f in pending]
    if os.environ.get("MONITOR_ALARMS_DUMP"):
        import pickle

        with open(dump_dir(network) / "runs.pkl", "wb") as fh:
            pickle.dump({"clean": clean_runs, "degradation": degradation_runs, "covered": covered}, fh)
    clean = {task: clean_figures(clean_runs[task], covered[task]) for task in tasks}
    degradation = {w: degradation_figures(w, [r for r in degradation_runs if r["world"] == w]) for w in worlds}
    variants = {
        task: variant_figures(
            clean_runs[task],
            covered[task],
            {w: [r for r in degradation_runs if r["world"] == w] for w in worlds if DEGRADATION_WORLDS[w][0] == task},
        )
        for task in tasks
    }
    return {
        "network": network,
        "trainings": trainings,
        "covered": covered,
        "clean_runs": clean_runs,
        "clean": clean,
        "degradation": degradation,
        "variants": variants,
    }


def print_network(result: dict) -> None:
    """One network's figures, as the bench has always printed them."""
    network, covered = result["network"], result["covered"]
    clean, degradation, variants = result["clean"], result["degradation"], result["variants"]
    print(f"\n=== network {network} ===")
    for task, c in clean.items():
        print(
            f"\n{task}, clean driving in {TASKS[task]['demo_world']}: {c['runs']} runs, {c['watched_hours']:.2f} "
            f"simulated hours watched (x up to {covered[task]:.2f} m, the stretch the demonstrations covered)"
        )
        print(
            f"  false alarms        {c['false_alarms']:4d}  = {c['false_alarms_per_hour']:.2f} per hour "
            f"({', '.join(f'{k} {v:.2f}/h' for k, v in c['by_kind_per_hour'].items()) or 'none'}), "
            f"in {c['runs_with_false_alarms']} runs"
        )
        print(
            f"  of them on the path {c['false_alarms_on_path']:4d}  = {c['false_alarms_on_path_per_hour']:.2f} "
            f"per hour (robot within {ON_PATH_M} m of the ideal path)"
        )
        print(
            f"  collisions          {c['collisions']:4d};  alerts beyond the covered stretch: "
            f"{c['alerts_beyond_covered_stretch']}"
        )
        off = c["off_path_m"]
        print(
            f"  distance from the ideal path while watched: median {off['p50']:.2f} m, p95 {off['p95']:.2f} m, "
            f"max {off['max']:.2f} m; farther than {ON_PATH_M} m {c['watched_off_path_fraction']:.0%} of the time"
        )
    for w, f in degradation.items():
        print(f"\n{w} ({f['task']}, {f['change_kind']}): {f['what']}")
        if f["change_kind"] == "gradual":
            print(
                f"  ideal path's key picture departed in {f['change_passed']}/{f['runs']} runs, the robot's own "
                f"in {f['true_pose_departed']}/{f['runs']}: "
                + ("tests the trend rule's goal" if f["tests_trend_goal"] else "does NOT test the trend rule's goal")
            )
        print(
            f"  detected {f['detected']}/{f['change_reached']} runs ({f['detected_fraction']:.0%}); "
            f"false alarms before the change {f['false_alarms_before_change']}; runs with a collision "
            f"{f['runs_with_collision']}, alerted before it in {f['alerted_before_collision']}"
        )
        print(f"  delay, change -> first alert:             {_fmt(f['delay'])}")
        for rule, g in f["by_rule"].items():
            print(
                f"  rule {rule:12s}: fired in {g['fired']}/{f['change_reached']} runs, first in {g['fired_first']}; "
                f"from the change: within 3 s in {g['within_3_s']}/{f['change_passed']}, delay {_fmt(g['delay'])}"
            )
            if f["change_kind"] == "gradual":
                print(
                    f"  {'':17s} from the robot's own departure: within 3 s in {g['within_3_s_of_true_pose']}/"
                    f"{f['true_pose_departed']}, delay {_fmt(g['delay_from_true_pose'])}"
                )
        print(f"  delay, key sonars differ -> first alert:  {_fmt(f['delay_from_key_sonars_differ'])}")
        for r in f["per_run"]:
            first, differ = r["first_alert"], r["key_sonars_differ"]
            change = (
                f"change t={r['t_change']:.1f} s"
                if r["t_change"] is not None
                else f"no change (x max {r['x_max']:.2f} m)"
            )
            seen = (
                f"key sonars differ t={differ['t']:.1f} s x={differ['x_m']:.2f} m (sonar {differ['sonar']} "
                f"{differ['as_trained_in']}->{differ['reading_in']} in)"
                if differ
                else "key sonars never differ"
            )
            alert = (
                f"first alert {first['kind']} t={first['t']:.1f} s x={first['x_m']:.2f} m"
                + (f" ({r['delay_s']:+.2f} s)" if r["delay_s"] is not None else "")
                if first
                else "MISSED"
            )
            alert += "".join(f"; {rule} {d:+.2f} s" for rule, d in r["delay_by_rule_s"].items() if d is not None)
            bump = f"bump t={r['t_first_bump']:.1f} s" if r["t_first_bump"] is not None else "no bump"
            print(f"    seed {r['seed']}: {change}; {seen}; {alert}; {bump}")
            if f["change_kind"] == "gradual":
                ideal, true, level = r["ideal_path_departs"], r["true_pose_departs"], r["monitor_level_departs"]
                trend = r["by_rule"]["degrading"]
                print(
                    "      departs: ideal path "
                    + (f"t={ideal['t']:.1f} s x={ideal['x_m']:.2f} m" if ideal else "never")
                    + f" (peak {r['ideal_path_peak_distance']:.1f}), true pose "
                    + (f"t={true['t']:.1f} s x={true['x_m']:.2f} m" if true else "never")
                    + f" (peak {r['true_pose_peak_distance']:.1f}); monitor distance above threshold for a window: "
                    + (f"t={level['t']:.1f} s" if level and level["t"] is not None else "never")
                    + (f" (peak {level['peak_distance']:.1f})" if level else "")
                    + (f"; trend rule t={trend['t']:.1f} s" if trend else "; trend rule never")
                )
    for task, task_variants in variants.items():
        print(f"\n{task}: trend rule (degrading) only, other calibrations replayed over the same runs' sonar:")
        for name, v in task_variants.items():
            cells = "; ".join(
                f"{w} {g['detected']}/{g['runs']}, within 3 s {g['within_3_s']}, median "
                + (f"{g['delay']['median_s']:+.1f} s" if g["delay"].get("n") else "-")
                + (f", {g['early_alerts']} early" if g["early_alerts"] else "")
                for w, g in v["worlds"].items()
            )
            print(
                f"  {name:28s} threshold {v['threshold']:.2f}: clean false alarms {v['clean_false_alarms']} "
                f"({v['clean_false_alarms_per_hour']:.2f}/h); {cells}"
            )


def pooled_variants(results: list[dict]) -> dict:
    """Per task and trend-rule calibration, over every network: clean false alarms per hour (all
    their clean hours) and, per world, runs within 3 s of the change (all their runs)."""
    out: dict = {}
    for task in results[0]["variants"]:
        out[task] = {}
        for name in TREND_VARIANTS:
            per_net = [r["variants"][task][name] for r in results]
            hours = sum(r["clean"][task]["watched_hours"] for r in results)
            alarms = sum(v["clean_false_alarms"] for v in per_net)
            worlds = {
                w: {
                    "runs": sum(v["worlds"][w]["runs"] for v in per_net),
                    "detected": sum(v["worlds"][w]["detected"] for v in per_net),
                    "within_3_s": sum(v["worlds"][w]["within_3_s"] for v in per_net),
                    "within_3_s_by_network": [v["worlds"][w]["within_3_s"] for v in per_net],
                }
                for w in per_net[0]["worlds"]
            }
            out[task][name] = {
                "clean_hours": hours,
                "clean_false_alarms": alarms,
                "clean_false_alarms_per_hour": alarms / hours if hours else math.nan,
                "clean_false_alarms_by_network": [v["clean_false_alarms"] for v in per_net],
                "worlds": worlds,
            }
    return out


def print_pooled(pooled: dict, networks: int) -> None:
    for task, task_variants in pooled.items():
        print(f"\n{task}: trend rule (degrading) over {networks} networks, each calibration replayed:")
        for name, v in task_variants.items():
            cells = "; ".join(
                f"{w} within 3 s {g['within_3_s']}/{g['runs']} (by network {g['within_3_s_by_network']})"
                for w, g in v["worlds"].items()
            )
            print(
                f"  {name:34s} clean false alarms {v['clean_false_alarms']} in {v['clean_hours']:.2f} h "
                f"({v['clean_false_alarms_per_hour']:.2f}/h, by network {v['clean_false_alarms_by_network']}); {cells}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clean-hours", type=float, default=1.0, help="simulated hours of clean driving to watch")
    parser.add_argument("--seeds", type=int, default=6, help="degradation runs per world")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (default: per task, TASKS)")
    parser.add_argument(
        "--worlds",
        nargs="+",
        choices=list(DEGRADATION_WORLDS),
        default=list(DEGRADATION_WORLDS),
        help="degradation worlds to run (default all); only their tasks are trained and driven clean",
    )
    parser.add_argument(
        "--networks", type=int, default=1, help="trainings a task, each on its own demonstrations (module docstring)"
    )
    parser.add_argument(
        "--view",
        choices=["raw", "auto"],
        default="raw",
        help="the filter's view: raw (the single beams; every figure in docs/learning.md §6 unless it says"
        " otherwise) or auto (chosen from the recording, what scoutctl train does by default)",
    )
    args = parser.parse_args()
    if args.networks < 1:
        parser.error(f"--networks must be >= 1, got {args.networks}")
    worlds = list(args.worlds)
    tasks = [task for task in TASKS if any(DEGRADATION_WORLDS[w][0] == task for w in worlds)]
    began = time.monotonic()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="monitor-alarms-") as tmp:
        results = [measure_network(args, n, tasks, worlds, Path(tmp), began) for n in range(args.networks)]
    pooled = pooled_variants(results)
    elapsed = time.monotonic() - began
    cpu_s = sum(
        getattr(resource.getrusage(who), f)
        for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
        for f in ("ru_utime", "ru_stime")
    )
    for result in results:
        print_network(result)
    print_pooled(pooled, args.networks)
    print(
        f"\n{elapsed:.0f} s real time on {args.workers} workers ({cpu_s:.0f} CPU-seconds), load average "
        f"{load_before[0]:.1f} at start"
    )

    def network_figures(result: dict) -> dict:
        return {
            "tasks": {
                task: {
                    **spec,
                    "training": result["trainings"][task],
                    "clean": {
                        **result["clean"][task],
                        "run_s": CLEAN_RUN_S,
                        "start_offset_m": START_OFFSET_M,
                        "start_turn_deg": math.degrees(START_TURN_RAD),
                        "on_path_m": ON_PATH_M,
                    },
                    "trend_variants": result["variants"][task],
                }
                for task, spec in TASKS.items()
                if task in tasks
            },
            "degradation": result["degradation"],
        }

    first = network_figures(results[0])
    path = write_result(
        "monitor_alarms",
        {
            # network 0's figures at the top level, as with one network
            **first,
            "networks": [network_figures(r) for r in results] if args.networks > 1 else None,
            "trend_variants_pooled": pooled,
            "definition": {
                "false_alarm": "any alert in a clean run of a task in its demo world while the robot is within "
                "the stretch the demonstrations covered",
                "change": {
                    "wall-ends": "robot's true x passes the wall's end x (world file); alerts count from "
                    f"{END_ZONE_M} m before it",
                    "hallway-narrowing": "first monitored tick",
                    "wall-weak-echoes": "robot's true x passes the start of the first weak wall (world file); "
                    f"alerts count from {END_ZONE_M} m before it",
                    "gradual": "departure of the ideal path's key picture: the first tick at which the monitor's "
                    "own distance, computed on noise-free readings of the key sensors' sonars at the pose on the "
                    "world's ideal path nearest the robot (the path's heading), exceeds the monitor's threshold; "
                    "reported beside it, the same at the robot's true pose; alerts count from the first tick the "
                    "ideal path's key sonars read differently from the training path's at all",
                },
                "delay": "first counted alert minus the change (virtual seconds; negative = before the robot passed)",
                "key_sonars_differ": "first tick at which a noise-free reading of a key sensor's sonar at the true "
                "pose differs between the test world and the training scene (the task's walls, endless, placed at "
                "the task start): the earliest the monitor's distance could see the change",
            },
            "real_seconds": elapsed,
            "cpu_seconds": cpu_s,
            "workers": args.workers,
            "view": args.view,
            "load_average_at_start": load_before[0],
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
