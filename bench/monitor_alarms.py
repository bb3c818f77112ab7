"""Bench: how often the on-line monitor cries wolf, and how soon it notices a real change.

Owns: one end-to-end measurement in simulation (virtual time) of ``scoutctl run``'s monitor:
scripted left wall-following demonstrations in ``straight-wall``, a policy of the default shape
(every other sonar plus the key sensors, 6 hidden, 2 out) trained on the filtered steps with its
monitor calibrated, then

* clean runs: the policy drives along ``straight-wall`` (seeded sonar noise, slip and a small
  start offset per run) until at least ``--clean-hours`` of simulated driving have been
  watched. Driving is watched while the robot is on the stretch of wall the demonstrations
  covered; every alert there is a false alarm -> false alarms per simulated hour.
* degradation runs in worlds the policy never saw, several seeds each, on-alert continue:
  ``wall-ends`` (the wall stops at x = 5 m): the change is the robot passing the wall's end x
  (from the world file and the true pose); an alert counts as a detection from the moment the
  robot is within ``END_ZONE_M`` of the end (its 45 degree sonar sees the end from there), so a
  detection can come before the robot passes the end (negative delay); alerts earlier than
  that are false alarms of the run.
  ``hallway-narrowing``: a wall on the right and one behind are in sonar range from the first
  reading, so the change is the first tick the monitor sees.
  ``wall-weak-echoes``: as wall-ends, from the start of the first weak wall.
  Gradual worlds (``wall-bends-away``, ``hallway-widening``): the change is the first tick at
  which a key sonar's noise-free reading at the true pose differs from the training scene's by
  more than the monitor's threshold; alerts count from the first tick it differs at all.
  Every figure is given per world and per rule (trend rule ``degrading``, range guard
  ``out_of_range``): runs in which it fired, in which it fired first, delay, and within 3 s.
  Detection delay = first attributable alert minus the change; detected fraction = runs with
  such an alert before the run ends.

For every degradation run the first tick at which a noise-free reading of a key sensor's sonar
differs between the test world and the training scene (one wall 0.6 m to the left of the task
start, endless ahead) is reported too: the earliest moment the monitor's distance could have
told (the range guard sees every policy input), and whether an alert came before a collision.
Figures are printed and written to bench/results/monitor_alarms.json. Must never: assert a
figure, or tune the monitor to the result; it measures the calibration ``scoutctl train``
ships. Cost: about 3-4 CPU-seconds per simulated minute (the emulator's 200 Hz physics), so the
default hour is about 4 CPU-minutes: ~2.5 min on 2 free cores, longer when they are shared;
``--clean-hours 0.25`` gives a quick look.

    .venv/bin/python bench/monitor_alarms.py [--clean-hours 1] [--workers 2] [--seeds 6]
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

TASK = "wall-follow-left"
DEMO_WORLD = "straight-wall"
#: Worlds in which the trained wall-follower meets something it never saw, with what it is.
DEGRADATION_WORLDS = {
    "wall-ends": "the wall it follows ends at x = 5 m, open floor beyond",
    "hallway-narrowing": "a second wall on its right and one behind it from the start; the hallway narrows at x = 6 m",
    "wall-bends-away": "from x = 4 m the wall bends away, 3 deg more every 0.5 m up to 30 deg",
    "hallway-widening": "the followed wall steps back 0.6 m over x = 3..9 m (the far wall out of sonar range)",
    "wall-weak-echoes": "from x = 4 m the wall returns weaker echoes, echo probability 0.9 down to 0.3",
}
#: How each world changes: "abrupt" ones are the range guard's, "gradual" ones the trend rule's.
CHANGE_KIND = {
    "wall-ends": "abrupt",
    "hallway-narrowing": "abrupt",
    "wall-weak-echoes": "abrupt",
    "wall-bends-away": "gradual",
    "hallway-widening": "gradual",
}
RULES = ("degrading", "out_of_range")
#: As long as the demonstrations' episodes: at cruise speed (~0.15 m/s) the policy then stays
#: about on the stretch they covered; ticks beyond it are not counted.
CLEAN_RUN_S = 50.0
DEGRADATION_RUN_S = {
    "wall-ends": 45.0,
    "hallway-narrowing": 30.0,
    "wall-bends-away": 80.0,
    "hallway-widening": 80.0,
    "wall-weak-echoes": 60.0,
}
#: Each run starts a little off the task start, as a person putting the robot down would.
START_OFFSET_M = 0.05
START_TURN_RAD = math.radians(3.0)
#: The training scene seen from the task start: a wall 0.6 m to the left, beginning 0.6 m behind.
WALL_LEFT_M = 0.6
WALL_BEHIND_M = 0.6
ENDLESS_M = 100.0
#: The 45 degree sonar's beam reaches about 0.9 m ahead along a wall 0.6 m away: from this far
#: before the wall's end, an alert may already be about the end.
END_ZONE_M = 1.0
#: An alert while the robot is farther than this from the ideal path is the monitor reporting
#: the policy's own drift, which is shown apart from the alerts during good driving.
ON_PATH_M = 0.2
#: Other calibrations of the trend rule, replayed over every run's recorded sonar (the run itself
#: is driven with the shipped one): (name, window steps, threshold margin, slope k).
TREND_VARIANTS = (
    ("shipped", 20, 1.5, 4.0),
    ("window 10", 10, 1.5, 4.0),
    ("margin 1.25", 20, 1.25, 4.0),
    ("slope k 2", 20, 1.5, 2.0),
    ("window 10, margin 1.25, k 2", 10, 1.25, 2.0),
    ("window 10, margin 1.0, k 2", 10, 1.0, 2.0),
)


# -- the training pipeline, in-process --------------------------------------------------------
def train_policy(work: Path, *, episodes: int, episode_s: float, epochs: int, seeds: int) -> tuple[Path, dict]:
    """Scripted demonstrations in straight-wall -> filter -> train -> bundle with calibration."""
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

    world = World.load(DEMO_WORLD)
    start = world.task_start(TASK)
    robot = open_robot(sim_url(DEMO_WORLD, seed=100))
    try:
        source = ScriptedSource(lambda n: make_demonstrator(TASK, world, 1000 + n), lambda: Pose(*robot.true_pose()))
        demo_path = record_session(
            robot,
            source,
            DemoRequest(task=TASK, episodes=episodes, episode_time=episode_s, reset_time=1.0),
            out_dir=work,
            input_name="scripted",
            world_name=DEMO_WORLD,
            reset_hook=lambda _e: robot.sim.robot.place(start),
        ).file
    finally:
        robot.close()
    demo = load_demo_arrays([demo_path])
    selection = select(demo, SelectionParams(view="raw"))
    trained = train(demo, selection, selection="auto", seeds=list(range(seeds)), epochs=epochs, progress=False)
    calibration = calibrate_monitor(selection, trained.train_mask | trained.val_mask, demo=demo)
    bundle_path = save_bundle(work / "wall-follow.policy", trained, selection, calibration)
    summary = {
        "demo_steps": int(demo.steps),
        "episodes": episodes,
        "episode_s": episode_s,
        "epochs": epochs,
        "seeds": seeds,
        "key_sensors": list(selection.key_names),
        "kept_fraction": float(selection.kept_fraction),
        "layer_sizes": list(trained.layer_sizes),
        "demo_x_range_m": [float(demo.pose[:, 0].min()), float(demo.pose[:, 0].max())],
        "monitor": {k: calibration[k] for k in ("threshold", "clear_level", "window", "min_dwell", "slope_tol")},
        "trend_variants": {
            name: calibrate_monitor(
                selection, trained.train_mask | trained.val_mask, demo=demo, window=window, margin=margin, slope_k=k
            )
            for name, window, margin, k in TREND_VARIANTS
        },
    }
    for variant in summary["trend_variants"].values():
        variant.pop("kept_distances")
    return bundle_path, summary


# -- what the robot could see -----------------------------------------------------------------
def training_scene(world, task: str = TASK):
    """The straight-wall scene placed at ``world``'s task start: one wall on the left, endless ahead."""
    from sim_backend.world import World

    start = world.task_start(task)
    c, s = math.cos(start.heading), math.sin(start.heading)

    def placed(forward_m: float, left_m: float) -> list[float]:
        return [start.x + c * forward_m - s * left_m, start.y + s * forward_m + c * left_m]

    wall = placed(-WALL_BEHIND_M, WALL_LEFT_M) + placed(ENDLESS_M, WALL_LEFT_M)
    return World.from_dict(
        {
            "name": f"{world.name}-as-trained",
            "walls": [wall],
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


def ideal_path_change(t, truth, world, scene, sonars, beyond_in: float) -> dict | None:
    """First tick at which the *ideal path's* picture departs: the noise-free key sonars at the
    ideal-path pose nearest the robot (the test world's path, its heading) against the same
    sonars on the training path the same distance along (straight, in ``scene``)."""
    from sim_backend.sonar import SonarRing
    from sim_backend.world import PathGeometry, Pose

    ring = SonarRing()
    path = PathGeometry(np.asarray(world.task(TASK).ideal_path, dtype=float))
    start = world.task_start(TASK)
    for tick_t, pose in zip(t, truth, strict=True):
        along, _, _ = path.project(pose[0], pose[1])
        x, y = path.point_at(along)
        on_path = Pose(float(x), float(y), path.heading_at(along))
        trained = Pose(
            start.x + math.cos(start.heading) * along, start.y + math.sin(start.heading) * along, start.heading
        )
        for sonar in sonars:
            here, as_trained = ring.measure_in(sonar, on_path, world), ring.measure_in(sonar, trained, scene)
            if abs(here - as_trained) > beyond_in:
                return {
                    "t": float(tick_t),
                    "x_m": float(pose[0]),
                    "sonar": sonar,
                    "reading_in": int(here),
                    "as_trained_in": int(as_trained),
                }
    return None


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
    rng = np.random.default_rng(job["seed"])
    start = world.task_start(TASK)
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
            RunOptions(duration_s=job["duration_s"], on_alert="continue", task=TASK),
            true_pose=robot.true_pose,
        )
        trace = run.run()
    finally:
        robot.close()
    truth = np.asarray(trace.truth, dtype=float)
    t = np.asarray(trace.t, dtype=float)
    if job["world"] == DEMO_WORLD:
        change = beyond = ideal = level = None
    else:
        scene, sonars = training_scene(world), key_sonars(bundle)
        change = scene_change(t, truth, world, scene, sonars)
        # The earliest the world alone could lift the monitor's distance over its threshold.
        beyond = scene_change(t, truth, world, scene, sonars, bundle["monitor"]["threshold"])
        # Two other readings of "departure", reported beside it (never used to count a detection).
        ideal = ideal_path_change(t, truth, world, scene, sonars, bundle["monitor"]["threshold"])
        level = monitor_level_change(t, trace.sonar, bundle["monitor"])
    off_path = [world.distance_to_ideal_path(TASK, a["true_pose"][0], a["true_pose"][1]) for a in trace.alerts]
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
        "off_path_m": [world.distance_to_ideal_path(TASK, x, y) for x, y in truth[:, :2]],
        "collisions": trace.bumper_presses,
        "t_first_bump": bumps.first_t,
        "key_sonars_differ": change,
        "key_sonars_differ_beyond_threshold": beyond,
        "ideal_path_departs": ideal,
        "trend_variants": trend_variants,
        "monitor_level_departs": level,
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


def _change(world_name: str, run: dict) -> tuple[float | None, float | None]:
    """(time of the change, time from which an alert is about it); None when it never came.

    wall-ends / wall-weak-echoes: the true pose passes the x where the wall ends / turns weak
    (world file), alerts count from END_ZONE_M before it. hallway-narrowing: the first tick (its
    walls are in range from the start). Gradual worlds: the first tick at which the key sonars'
    noise-free picture at the true pose departs from the training scene by more than the
    monitor's threshold; alerts count from the first tick it departs at all.
    """
    from sim_backend.world import World

    if world_name in ("wall-ends", "wall-weak-echoes"):
        world = World.load(world_name)
        if world_name == "wall-ends":
            x = float(world.walls[:, [0, 2]].max())
        else:
            x = float(world.walls[world.echo_probability < 1.0][:, [0, 2]].min())
        return _passed_x(run, x), _passed_x(run, x - END_ZONE_M)
    if CHANGE_KIND[world_name] == "gradual":
        beyond, differ = run["key_sonars_differ_beyond_threshold"], run["key_sonars_differ"]
        return (beyond["t"] if beyond else None), (differ["t"] if differ else None)
    return run["t0"], run["t0"]


def degradation_figures(world_name: str, runs: list[dict]) -> dict:
    rows = []
    for run in runs:
        t_change, t_attributable = _change(world_name, run)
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
                "key_sonars_differ": run["key_sonars_differ"],
                "key_sonars_differ_beyond_threshold": run["key_sonars_differ_beyond_threshold"],
                "ideal_path_departs": run.get("ideal_path_departs"),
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
                "delay_s": first["t"] - t_change if first and t_change is not None else None,
                "delay_by_rule_s": {
                    rule: a["t"] - t_change if a and t_change is not None else None for rule, a in by_rule.items()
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
        per_rule[rule] = {
            "detected": sum(r["delay_by_rule_s"][rule] is not None for r in reached),
            "fired_first": sum(r["first_rule"] == rule for r in reached),
            "delay": _stats(delays),
            "within_3_s": sum(d <= 3.0 for d in delays),
        }
    return {
        "what": DEGRADATION_WORLDS[world_name],
        "change_kind": CHANGE_KIND[world_name],
        "runs": len(rows),
        "change_reached": len(reached),
        "change_passed": sum(r["t_change"] is not None for r in rows),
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
    for name, _, _, _ in TREND_VARIANTS:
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
                t_change, t_attributable = _change(world_name, run)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clean-hours", type=float, default=1.0, help="simulated hours of clean driving to watch")
    parser.add_argument("--seeds", type=int, default=6, help="degradation runs per world")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--epochs", type=int, default=100)
    args = parser.parse_args()
    began = time.monotonic()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="monitor-alarms-") as tmp:
        bundle_path, training = train_policy(Path(tmp), episodes=3, episode_s=50.0, epochs=args.epochs, seeds=2)
        trained_s = time.monotonic() - began
        print(
            f"trained {training['layer_sizes']} on {training['demo_steps']} steps, key sensors "
            f"{training['key_sensors']}, threshold {training['monitor']['threshold']:.2f} ({trained_s:.0f} s)"
        )
        degradation_jobs = [
            {
                "bundle": str(bundle_path),
                "world": w,
                "seed": 500 + k,
                "duration_s": DEGRADATION_RUN_S[w],
                "trend_variants": training["trend_variants"],
            }
            for w in DEGRADATION_WORLDS
            for k in range(args.seeds)
        ]
        target_s = args.clean_hours * 3600.0
        covered_x = training["demo_x_range_m"][1]
        clean_runs: list[dict] = []
        context = multiprocessing.get_context("spawn")  # a forked torch thread pool can hang
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=context, initializer=_worker_init) as pool:
            pending = [pool.submit(drive, job) for job in degradation_jobs]
            next_seed = 1
            while (watched := clean_figures(clean_runs, covered_x)["watched_s"]) < target_s:
                per_run = watched / len(clean_runs) if clean_runs else CLEAN_RUN_S - 5.0
                count = max(1, math.ceil((target_s - watched) / per_run))
                jobs = [
                    {
                        "bundle": str(bundle_path),
                        "world": DEMO_WORLD,
                        "seed": next_seed + k,
                        "duration_s": CLEAN_RUN_S,
                        "trend_variants": training["trend_variants"],
                    }
                    for k in range(count)
                ]
                next_seed += count
                for done, run in enumerate(pool.map(drive, jobs), 1):
                    clean_runs.append(run)
                    if done % 10 == 0 or done == count:
                        print(
                            f"  clean runs: {len(clean_runs)}, "
                            f"{clean_figures(clean_runs, covered_x)['watched_s'] / 60:.1f} simulated minutes "
                            f"watched ({time.monotonic() - began:.0f} s)",
                            flush=True,
                        )
            degradation_runs = [f.result() for f in pending]
    clean = clean_figures(clean_runs, covered_x)
    degradation = {
        w: degradation_figures(w, [r for r in degradation_runs if r["world"] == w]) for w in DEGRADATION_WORLDS
    }
    variants = variant_figures(
        clean_runs, covered_x, {w: [r for r in degradation_runs if r["world"] == w] for w in DEGRADATION_WORLDS}
    )
    elapsed = time.monotonic() - began
    cpu_s = sum(
        getattr(resource.getrusage(who), f)
        for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
        for f in ("ru_utime", "ru_stime")
    )

    print(
        f"\nclean driving in {DEMO_WORLD}: {clean['runs']} runs, {clean['watched_hours']:.2f} simulated hours "
        f"watched (x up to {covered_x:.2f} m, the stretch the demonstrations covered)"
    )
    print(
        f"  false alarms        {clean['false_alarms']:4d}  = {clean['false_alarms_per_hour']:.2f} per hour "
        f"({', '.join(f'{k} {v:.2f}/h' for k, v in clean['by_kind_per_hour'].items()) or 'none'}), "
        f"in {clean['runs_with_false_alarms']} runs"
    )
    print(
        f"  of them on the path {clean['false_alarms_on_path']:4d}  = {clean['false_alarms_on_path_per_hour']:.2f} "
        f"per hour (robot within {ON_PATH_M} m of the ideal path)"
    )
    print(
        f"  collisions          {clean['collisions']:4d};  alerts beyond the covered stretch: "
        f"{clean['alerts_beyond_covered_stretch']}"
    )
    off = clean["off_path_m"]
    print(
        f"  distance from the ideal path while watched: median {off['p50']:.2f} m, p95 {off['p95']:.2f} m, "
        f"max {off['max']:.2f} m; farther than {ON_PATH_M} m {clean['watched_off_path_fraction']:.0%} of the time"
    )
    for w, f in degradation.items():
        print(f"\n{w}: {f['what']}")
        print(
            f"  detected {f['detected']}/{f['change_reached']} runs ({f['detected_fraction']:.0%}); "
            f"false alarms before the change {f['false_alarms_before_change']}; runs with a collision "
            f"{f['runs_with_collision']}, alerted before it in {f['alerted_before_collision']}"
        )
        print(f"  delay, change -> first alert:             {_fmt(f['delay'])}")
        for rule, g in f["by_rule"].items():
            print(
                f"  rule {rule:12s}: fired in {g['detected']}/{f['change_reached']} runs, first in "
                f"{g['fired_first']}, within 3 s in {g['within_3_s']}; delay {_fmt(g['delay'])}"
            )
        print(f"  delay, key sonars differ -> first alert:  {_fmt(f['delay_from_key_sonars_differ'])}")
        for r in f["per_run"]:
            first, differ = r["first_alert"], r["key_sonars_differ"]
            change = (
                f"change t={r['t_change']:.1f} s"
                if r["t_change"] is not None
                else f"never passed (x max {r['x_max']:.2f} m)"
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
                ideal, level = r["ideal_path_departs"], r["monitor_level_departs"]
                print(
                    "      ideal path's picture departs: "
                    + (f"t={ideal['t']:.1f} s x={ideal['x_m']:.2f} m" if ideal else "never")
                    + "; monitor distance above threshold for a window: "
                    + (f"t={level['t']:.1f} s" if level and level["t"] is not None else "never")
                    + (f" (peak distance {level['peak_distance']:.1f})" if level else "")
                    + (
                        f"; trend rule {r['trend_delay_from_monitor_level_s']:+.2f} s after it"
                        if r["trend_delay_from_monitor_level_s"] is not None
                        else ""
                    )
                )
    print("\ntrend rule (degrading) only, other calibrations replayed over the same runs' sonar:")
    for name, v in variants.items():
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
    print(
        f"\n{elapsed:.0f} s real time on {args.workers} workers ({cpu_s:.0f} CPU-seconds), load average "
        f"{load_before[0]:.1f} at start"
    )
    path = write_result(
        "monitor_alarms",
        {
            "task": TASK,
            "demo_world": DEMO_WORLD,
            "training": training,
            "clean": {
                **clean,
                "run_s": CLEAN_RUN_S,
                "start_offset_m": START_OFFSET_M,
                "start_turn_deg": math.degrees(START_TURN_RAD),
                "on_path_m": ON_PATH_M,
            },
            "degradation": degradation,
            "trend_variants": variants,
            "definition": {
                "false_alarm": "any alert in a clean straight-wall run while the robot is within the stretch the "
                "demonstrations covered",
                "change": {
                    "wall-ends": "robot's true x passes the wall's end x (world file); alerts count from "
                    f"{END_ZONE_M} m before it",
                    "hallway-narrowing": "first monitored tick",
                    "wall-weak-echoes": "robot's true x passes the start of the first weak wall (world file); "
                    f"alerts count from {END_ZONE_M} m before it",
                    "gradual": "first tick at which a key sonar's noise-free reading at the true pose differs from "
                    "the training scene's by more than the monitor threshold; alerts count from the "
                    "first tick it differs at all",
                },
                "delay": "first counted alert minus the change (virtual seconds; negative = before the robot passed)",
                "key_sonars_differ": "first tick at which a noise-free reading of a key sensor's sonar at the true "
                "pose differs between the test world and the training scene (one endless wall 0.6 m left "
                "of the task start): the earliest the monitor's distance could see the change",
            },
            "real_seconds": elapsed,
            "cpu_seconds": cpu_s,
            "workers": args.workers,
            "load_average_at_start": load_before[0],
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
