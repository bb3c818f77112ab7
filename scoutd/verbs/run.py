"""``scoutctl run``: the trained network drives the robot, watched by the on-line monitor.

Owns: composing a run (bundle checked against the robot, policy source, monitor listener,
requests log, optional hand-over to a person and recording of that intervention), the
end-of-run metrics table and the trajectory plot with alert markers (the paper's Figures 4
and 6). Must never: compute the method (``scoutd.learning``) or bypass the control loop.
"""

from __future__ import annotations

import logging
import os
import shlex
import subprocess
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_proto.state import SONAR_COUNT

from scoutd.learning.bundle import SONAR_ORDER, load_bundle, policy_from_bundle
from scoutd.learning.errors import BundleError, PolicyError
from scoutd.learning.metrics import RunMetrics, run_metrics
from scoutd.learning.monitor import OnlineMonitor
from scoutd.runtime.loop import ControlLoop, IdleSource, Tick
from scoutd.runtime.policy_source import PolicySource
from scoutd.runtime.requests import RequestsLog
from scoutd.runtime.safety import ResetRefusedError, SafetyEvent
from scoutd.outputs import OutputRefusedError, check_output
from scoutd.verbs.helpers import ON_ALERT, new_session_path

log = logging.getLogger("scoutd.run")



def check_bundle_against_robot(bundle: dict, path: str) -> None:
    """Refuse a bundle trained for another sonar ring or other units (clear BundleError)."""
    if int(bundle.get("sonar_count", -1)) != SONAR_COUNT:
        raise BundleError(f"{path}: trained for {bundle.get('sonar_count')} sonars, this robot has {SONAR_COUNT}; "
                          "train a model on this robot's demonstrations")
    if bundle.get("sonar_order") != SONAR_ORDER:
        raise BundleError(f"{path}: trained with sonar numbering {bundle.get('sonar_order')!r}, this runtime uses "
                          f"{SONAR_ORDER!r}; retrain on recordings from this robot")
    if not str(bundle.get("units", {}).get("sonar", "")).startswith("inches"):
        raise BundleError(f"{path}: trained on sonar in {bundle.get('units', {}).get('sonar')!r}, the robot reports "
                          "inches; retrain")


@dataclass
class Trace:
    """What a run leaves for metrics and plots."""

    t: list[float] = field(default_factory=list)
    sonar: list[tuple[int, ...]] = field(default_factory=list)
    odometry: list[tuple[float, float, float]] = field(default_factory=list)
    truth: list[tuple[float, float, float] | None] = field(default_factory=list)
    #: Per state: True while a person drove after a hand-over (the plot draws that stretch apart).
    by_person: list[bool] = field(default_factory=list)
    bumper_presses: int = 0
    alerts: list[dict] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    policy_ticks: int = 0


class TraceListener:
    def __init__(self, trace: Trace, true_pose=None, in_handover=lambda: False) -> None:
        self.trace = trace
        self._true_pose = true_pose
        self._in_handover = in_handover
        self._bumper_was = 0

    def on_tick(self, tick: Tick) -> None:
        for event in tick.events:
            self.trace.events.append(event.kind)
        if tick.state is None:
            return
        s = tick.state
        self.trace.t.append(tick.host_monotonic_s)
        self.trace.sonar.append(s.sonar_ranges_in)
        self.trace.odometry.append((s.x_m, s.y_m, s.heading_rad))
        self.trace.truth.append(self._true_pose() if self._true_pose else None)
        self.trace.by_person.append(bool(self._in_handover()))
        if s.bumper and not self._bumper_was:
            self.trace.bumper_presses += 1
        self._bumper_was = s.bumper
        if tick.source == "policy":
            self.trace.policy_ticks += 1


class MonitorListener:
    """Feeds every state to the monitor; calls ``on_alert(tick, verdict, history)`` on alerts."""

    def __init__(self, monitor: OnlineMonitor, on_alert, history_steps: int | None = None) -> None:
        self.monitor = monitor
        self.on_alert = on_alert
        self.history: deque = deque(maxlen=history_steps or monitor.window)

    def on_tick(self, tick: Tick) -> None:
        if tick.state is None:
            return
        self.history.append(list(tick.state.sonar_ranges_in))
        verdict = self.monitor.update(tick.state.sonar_ranges_in, tick.host_monotonic_s)
        if verdict is not None and verdict.is_alert:
            self.on_alert(tick, verdict, [list(r) for r in self.history])


@dataclass
class RunOptions:
    duration_s: float = 60.0
    on_alert: str = "stop"
    slow_factor: float = 0.5
    requests_path: Path | None = None
    page_command: str | None = None
    handover: object | None = None  # a command source that takes over after an alert
    handover_time_s: float = 20.0
    recorder_listener: object | None = None  # RecordingListener for interventions
    task: str | None = None

    def __post_init__(self) -> None:
        if self.on_alert not in ON_ALERT:
            raise ValueError(f"on-alert must be one of {', '.join(ON_ALERT)}, got {self.on_alert!r}")
        if not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")


class PolicyRun:
    """One autonomous run: policy drives, monitor watches, alerts become requests."""

    def __init__(self, loop: ControlLoop, bundle: dict, model_path: str, options: RunOptions, *,
                 true_pose=None, manage_loop: bool = True) -> None:
        self.loop = loop
        self.bundle = bundle
        self.model_path = model_path
        self.options = options
        self.policy = policy_from_bundle(bundle)
        self.source = PolicySource(self.policy)
        self.trace = Trace()
        self.requests = RequestsLog(options.requests_path) if options.requests_path else None
        self.request_ids: list[str] = []
        self._handover_pending: str | None = None
        self.interventions: list[dict] = []
        self.true_pose = true_pose
        calibration = bundle.get("monitor") or {}
        self.monitor = OnlineMonitor.from_calibration(calibration) if calibration else None
        #: False when the loop belongs to someone else (the daemon): no connect, no shutdown.
        self.manage_loop = manage_loop
        self._cancel = False
        self._listeners: list = []
        #: True while a person has control after an alert (the daemon reports mode "intervention").
        self.in_handover = False

    def cancel(self) -> None:
        """End the run after the current tick (thread-safe)."""
        self._cancel = True

    def _alert(self, tick: Tick, verdict, history) -> None:
        pose = None
        if tick.state is not None:
            pose = [tick.state.x_m, tick.state.y_m, tick.state.heading_rad]
        record = {"kind": verdict.kind, "t": tick.host_monotonic_s, "distance": verdict.distance,
                  "slope": verdict.slope, "threshold": verdict.threshold, "odometry": pose,
                  "true_pose": list(self.true_pose()) if self.true_pose else None,
                  "inputs_out": list(verdict.inputs_out), "values_out": list(verdict.values_out),
                  "low_out": list(verdict.low_out), "high_out": list(verdict.high_out),
                  "description": verdict.describe()}
        self.trace.alerts.append(record)
        log.warning("event=demonstration_request kind=%s distance=%.2f slope=%.3f model=%s detail=%r",
                    verdict.kind, verdict.distance, verdict.slope, self.model_path, record["description"])
        self.loop.note_event(SafetyEvent("monitor_alert", tick.host_monotonic_s, record))
        if self.requests is not None:
            request_id = self.requests.open_request(kind=verdict.kind, host_monotonic_s=tick.host_monotonic_s,
                                                    pose=pose, sensor_history=history, model=self.model_path,
                                                    detail=record)
            self.request_ids.append(request_id)
            record["request_id"] = request_id
            if self.options.page_command:
                env = {**os.environ, "SCOUT_REQUEST_ID": request_id, "SCOUT_ALERT_KIND": verdict.kind}
                try:
                    subprocess.Popen(shlex.split(self.options.page_command), env=env,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True)
                except OSError as exc:
                    log.error("event=page_command_failed error=%r", str(exc))
        if self.options.on_alert == "stop":
            self.loop.safety.stop_request(tick.host_monotonic_s, f"on-line monitor: {verdict.kind}")
            if self.options.handover is not None:
                self._handover_pending = record.get("request_id") or "no-request"
        elif self.options.on_alert == "slow":
            self.source.speed_scale = self.options.slow_factor

    def run(self) -> Trace:
        if self.manage_loop:
            self.loop.connect()
        # Sonars keep their power-on 255 until they first fire: wait one full ring (16 firings at
        # the configured rate) so neither the policy nor the monitor sees a blind robot.
        settings = self.loop.connect_settings
        ring_s = len(tuple(settings.sonar_order)) * settings.sonar_rate_4ms * 0.004
        self.loop.set_source(IdleSource())
        self.loop.run(duration_s=ring_s + self.loop.period_s, connect=False, shutdown=False)
        self._listeners = [TraceListener(self.trace, self.true_pose, lambda: self.in_handover)]
        if self.monitor is not None:
            self._listeners.append(MonitorListener(self.monitor, self._alert))
        for listener in self._listeners:
            self.loop.add_listener(listener)
        self.loop.set_source(self.source)
        clock = self.loop.clock
        end = clock.now() + self.options.duration_s
        fault: list[str] = []

        def until(tick: Tick) -> bool:
            for event in tick.events:
                if event.kind == "source_error":
                    fault.append(str(event.detail.get("error")))
            return bool(fault) or self._handover_pending is not None or self._cancel

        try:
            while clock.now() < end - 1e-9 and not self.loop.stopping and not fault and not self._cancel:
                self.loop.run(duration_s=end - clock.now(), connect=False, shutdown=False, until=until)
                if self._handover_pending is not None and not fault:
                    self._hand_over(self._handover_pending)
                    self._handover_pending = None
        finally:
            self.loop.set_source(IdleSource())
            if self.manage_loop:
                self.loop.shutdown()
            for listener in self._listeners:
                self.loop.remove_listener(listener)
        if fault:
            raise PolicyError(f"{self.model_path}: the policy failed ({fault[0]}); the robot was stopped")
        return self.trace

    def _hand_over(self, request_id: str) -> None:
        """Control passes to the person; the stretch is recorded as an intervention episode."""
        now = self.loop.clock.now()
        try:
            self.loop.safety.reset(now)  # the operator takes over: the monitor's stop is released to them
        except ResetRefusedError as exc:
            log.warning("event=handover_refused reason=%r", str(exc))
            return
        listener = self.options.recorder_listener
        source = self.options.handover
        restart = getattr(source, "restart", None)
        if restart is not None:
            restart()
        episode = listener.begin(("intervention", f"request:{request_id}")) if listener is not None else None
        self.loop.set_source(source)
        self.in_handover = True
        try:
            self.loop.run(duration_s=self.options.handover_time_s, connect=False, shutdown=False,
                          until=lambda tick: "next" in tick.control or "stop" in tick.control or self._cancel)
        finally:
            self.in_handover = False
            self.loop.set_source(IdleSource())
        if listener is not None:
            stats = listener.end()
            self.interventions.append({"request_id": request_id, "episode": episode, "steps": stats.get("steps")})
            if self.requests is not None and request_id != "no-request":
                self.requests.close_request(request_id, recording=str(listener.recorder.path), episode=episode)
        if self.monitor is not None:
            self.monitor.reset()
        self.policy.reset()
        self.loop.set_source(self.source)

    def metrics(self, world=None) -> RunMetrics:
        b = self.bundle
        sonar = np.asarray(self.trace.sonar, dtype=np.float64).reshape(-1, SONAR_COUNT)
        t = np.asarray(self.trace.t, dtype=np.float64)
        truth = [p for p in self.trace.truth if p is not None]
        if world is not None and self.options.task and len(truth) == len(self.trace.t) and truth:
            xy = np.asarray(truth)[:, :2]
            err = np.array([world.distance_to_ideal_path(self.options.task, x, y) for x, y in xy])
            kind = "distance from the ideal path (true pose)"
            along = np.array([world.along_ideal_path(self.options.task, x, y) for x, y in xy])
        else:
            odo = np.asarray(self.trace.odometry, dtype=np.float64).reshape(-1, 3)
            err = odo[:, 1] if odo.size else np.zeros(0)
            kind = "odometry y (as in the paper)"
            along = odo[:, 0] if odo.size else np.zeros(0)
        return run_metrics(sonar, view=b["input_view"], key_indices=b["key_sensor_indices"],
                           characteristic_vector=b["characteristic_vector"], positional_error_m=err,
                           positional_error_kind=kind, along_m=along, t=t,
                           collisions=self.trace.bumper_presses, alerts=len(self.trace.alerts))


def load_checked_bundle(path: str) -> dict:
    bundle = load_bundle(path)
    check_bundle_against_robot(bundle, path)
    return bundle


# -- the verbs ------------------------------------------------------------------------------
def cmd_run(args) -> int:
    import json

    from scoutd.cli import DEFAULT_WORLD_FOR_TASK, _make_input_source, _robot_url, layout
    from scoutd.verbs.helpers import software_version
    from scoutd.robot import open_robot
    from scoutd.runtime.demo import RecordingListener
    from scoutd.runtime.loop import ConnectSettings
    from scoutd.runtime.recorder import Recorder
    from scoutd.runtime.safety import SafetyLayer

    bundle = load_checked_bundle(args.model)
    # Every output is checked before the robot moves: a run is not repeated to save its plot.
    requests_path = check_output(args.requests or layout(args).requests, "requests", inputs=[args.model],
                                 replaceable=True)
    # One file per run, never over an earlier one: runs are compared side by side.
    if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise OutputRefusedError(f"{args.plot} is a file, not a folder; give --plot a folder for the run's figure")
    plot_path = check_output(new_session_path(Path(args.plot), f"run-{Path(args.model).stem}", suffix=".png"),
                             "figure", inputs=[args.model]) if args.plot else None
    task = args.task
    if args.world is None:
        args.world = DEFAULT_WORLD_FOR_TASK[task]
    url = _robot_url(args)
    robot = open_robot(url)
    world = None
    try:
        if robot.simulated:
            from sim_backend.world import World

            world = World.load(args.world)
            if task in world.tasks:
                robot.sim.robot.place(world.task_start(task))
        loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=args.rate, clock=robot.clock,
                           connect=ConnectSettings(zero_odometry=True))
        if args.verbose and not args.json:
            loop.add_listener(TickPrinter())
        handover = None
        recorder_listener = None
        if args.handover != "none":
            args.input = args.handover
            handover, _ = _make_input_source(args, robot, args.world, option="--handover")
            out_dir = Path(args.record) if args.record else layout(args).interventions
            out_dir.mkdir(parents=True, exist_ok=True)

            path = new_session_path(out_dir, f"intervention-{task}")
            meta = {"robot": {"url": url, "simulated": robot.simulated, "world": args.world if robot.simulated else None},
                    "task": task, "input": args.handover, "model": args.model, "loop_rate_hz": args.rate,
                    "sonar": {"order": list(loop.connect_settings.sonar_order), "rate_4ms": loop.connect_settings.sonar_rate_4ms},
                    "software_version": software_version()}
            recorder_listener = RecordingListener(Recorder(path, meta, clock=robot.clock.now))
            loop.add_listener(recorder_listener)
        options = RunOptions(duration_s=args.duration, on_alert=args.on_alert, requests_path=requests_path,
                             page_command=args.page_command, handover=handover, handover_time_s=args.handover_time,
                             recorder_listener=recorder_listener, task=task)
        run = PolicyRun(loop, bundle, args.model, options, true_pose=robot.true_pose if robot.simulated else None)
        trace = run.run()
        metrics = run.metrics(world)
        counters = robot.driver.counters
    finally:
        robot.close()
    summary = {"model": args.model, "robot": url, "simulated": robot.simulated, "task": task,
               "metrics": metrics.to_dict(), "alerts": trace.alerts, "requests": run.request_ids,
               "interventions": run.interventions, "events": sorted(set(trace.events))}
    if args.plot:
        from scoutd.reports.run_plots import plot_run

        truth = [p for p in trace.truth if p is not None]
        xy = np.asarray(truth if len(truth) == len(trace.t) and truth else trace.odometry)[:, :2] if trace.t else np.zeros((0, 2))
        alerts_xy = [(a["true_pose"] or a["odometry"])[:2] for a in trace.alerts if (a["true_pose"] or a["odometry"])]
        ideal = world.task(task).ideal_path if world is not None and task in world.tasks else None
        where = f"world {args.world}" if robot.simulated else url
        pose_kind = "true pose" if len(truth) == len(trace.t) and truth else "odometry"
        summary["plot"] = str(plot_run(xy, alerts_xy, plot_path, world=world, ideal_path=ideal,
                                       handover=np.asarray(trace.by_person, dtype=bool),
                                       title=f"{Path(args.model).name} on {where}, {args.duration:g} s ({pose_kind})"))
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        m = metrics
        print(f"ran {args.model} for {args.duration:g} s on {'the emulated robot' if robot.simulated else url}")
        print(f"  mean vector difference   {m.mean_vector_difference:8.2f}")
        print(f"  key-sensor std           {m.key_sensor_std:8.2f}")
        print(f"  positional error         {m.positional_error_m:8.3f} m  ({m.positional_error_kind})")
        print(f"  forward progress         {m.progress_m:8.2f} m  {m.failure_text()}{_failure_place(trace, m)}")
        print(f"  collisions               {m.collisions:8d}")
        print(f"  alerts                   {m.alerts:8d}" + (f"  (requests logged in {requests_path})" if m.alerts else ""))
        for a in trace.alerts:
            print(f"  alert at t={a['t']:.1f} s: {a['description']}")
        if args.verbose:
            from scoutd.cli import _fmt_counters

            print(f"  loop: {loop.stats.ticks} ticks, {loop.stats.late_ticks} late, {loop.stats.link_errors} link errors, "
                  f"{loop.stats.reconnects} reconnects, {loop.stats.achieved_rate_hz():.1f} Hz achieved")
            print(f"  link counters: {_fmt_counters(counters)}")
        for i in run.interventions:
            print(f"  intervention recorded: episode {i['episode']} ({i['steps']} steps) for request {i['request_id']}")
        if "plot" in summary:
            print(f"  plot: {summary['plot']}")
    return 0


def _failure_place(trace: Trace, m: RunMetrics) -> str:
    """Where the run stopped making progress: the pose at the start of that window."""
    if m.failure_step is None or m.failure_step >= len(trace.odometry):
        return ""
    truth = trace.truth[m.failure_step]
    if truth is not None:
        return f" at x={truth[0]:+.2f} m y={truth[1]:+.2f} m (true pose, simulation)"
    x, y, _ = trace.odometry[m.failure_step]
    return f" at x={x:+.2f} m y={y:+.2f} m (odometry)"


class TickPrinter:
    """``-v``: one line per control tick (who drove, the command, odometry, nearest sonar)."""

    def on_tick(self, tick: Tick) -> None:
        from scoutd.cli import _fmt_state

        print(f"  tick {tick.index:4d} t={tick.host_monotonic_s:7.2f} s {tick.source:<8} cmd R,L={tick.command} "
              f"{_fmt_state(tick.state)}", flush=True)


def cmd_requests(args) -> int:
    import json

    from scoutd.cli import layout

    path = Path(args.requests) if args.requests else layout(args).requests
    log_ = RequestsLog(path)
    entries = log_.entries() if args.all else log_.open_requests()
    if args.json:
        print(json.dumps([{k: v for k, v in e.items() if k != "sensor_history"} | {"history_steps": len(e.get("sensor_history", []))}
                          for e in entries], indent=2, default=float))
        return 0
    print(f"{len(entries)} {'' if args.all else 'open '}request(s) in {path}"
          f"{'' if path.exists() else ' (no log there yet: nothing has been requested)'}")
    for e in entries:
        pose = e.get("pose") or [float("nan")] * 3
        print(f"{e['id']}  {e['status']:6}  {e['kind']:12}  pose x={pose[0]:+.2f} y={pose[1]:+.2f}  model={e.get('model')}")
    return 0


def cmd_monitor(args) -> int:
    import json

    from scoutd.learning.monitor import replay
    from scoutd.runtime.recording import load_demo_arrays

    bundle = load_checked_bundle(args.model)
    calibration = bundle.get("monitor") or {}
    if not calibration:
        raise BundleError(f"{args.model}: has no monitor calibration; retrain with this version")
    demo = load_demo_arrays([args.file])
    alerts = []
    for eid, part in demo.episode_slices():
        monitor = OnlineMonitor.from_calibration(calibration)
        for v in replay(monitor, demo.sonar_in[part], demo.t[part]):
            pose = demo.pose[part][v.step].tolist() if demo.pose is not None else None
            alerts.append({"episode": eid, "step": v.step, "t": v.t, "kind": v.kind, "distance": v.distance,
                           "slope": v.slope, "threshold": v.threshold, "pose": pose,
                           "inputs_out": list(v.inputs_out), "values_out": list(v.values_out),
                           "low_out": list(v.low_out), "high_out": list(v.high_out), "description": v.describe()})
    if args.json:
        print(json.dumps(alerts, indent=2, default=float))
    else:
        for a in alerts:
            print(f"episode {a['episode']} step {a['step']:5d} t={a['t']:8.2f} s  {a['description']}")
        print(f"{len(alerts)} alerts in {demo.steps} steps")
    return 0
