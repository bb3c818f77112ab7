"""The policy-run job: the trained network drives, the on-line monitor watches, an alert
becomes a request for a demonstration and, if asked, a hand-over to a person that is recorded.
With ``lift_clear`` (the improve experiment's scripted operator, never ``scoutctl run``), a
contact is such a request too: the operator lifts the robot clear, re-arms and takes over.

Owns: ``RunRequest`` (every option of a run and its default), checking a bundle against the
robot, ``PolicyRun`` (policy source, monitor listener, requests log, hand-over and the
intervention recording), ``PolicyRunJob`` (the one place a run with hand-over is set up, for
``scoutctl run`` and the daemon alike) and ``RunResult``. Must never: print, compute the method
(``scoutd.learning``) or bypass the control loop.
"""

from __future__ import annotations

import logging
import os
import shlex
import subprocess
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from firmware_proto.state import SONAR_COUNT
from scoutd.jobs.common import ON_ALERT, TASKS, RobotChoice, new_session_path, own_loop
from scoutd.jobs.demo import session_meta
from scoutd.jobs.events import Listeners
from scoutd.jobs.live import check_live, live_robot_choice, open_live_view
from scoutd.jobs.request import (
    JobRequest,
    RequestError,
    check_choice,
    check_rate,
    check_seconds,
)
from scoutd.learning.bundle import (
    BUNDLE_SUFFIX,
    TORCH_LEGACY,
    check_bundle_against_robot,
    load_bundle,
    policy_from_bundle,
)
from scoutd.learning.errors import PolicyError
from scoutd.learning.metrics import RunMetrics, run_metrics
from scoutd.learning.monitor import OnlineMonitor
from scoutd.runtime.demo import RecordingListener
from scoutd.runtime.loop import WIRE_LIMIT_HZ, CommandSource, ControlLoop, IdleSource, Tick
from scoutd.runtime.policy_source import PolicySource
from scoutd.runtime.recorder import Recorder
from scoutd.runtime.requests import RequestsLog
from scoutd.runtime.safety import ResetRefusedError, SafetyEvent
from scoutd.userdata import DataLayout

log = logging.getLogger("scoutd.run")


@dataclass
class Trace:
    """What a run leaves for metrics and plots."""

    t: list[float] = field(default_factory=list)
    sonar: list[tuple[int, ...]] = field(default_factory=list)
    odometry: list[tuple[float, float, float]] = field(default_factory=list)
    truth: list[tuple[float, float, float] | None] = field(default_factory=list)
    #: Per state: True while a person drove after a hand-over (the plot draws that stretch apart).
    by_person: list[bool] = field(default_factory=list)
    #: Per state: the bumper as read (a press is a False -> True edge).
    bumper: list[bool] = field(default_factory=list)
    alerts: list[dict] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    policy_ticks: int = 0

    def presses(self) -> np.ndarray:
        """Per state: True where the bumper went from free to pressed (a collision)."""
        bumper = np.asarray(self.bumper, dtype=bool)
        return bumper & ~np.concatenate(([False], bumper[:-1]))

    @property
    def bumper_presses(self) -> int:
        return int(self.presses().sum())


class TraceListener:
    def __init__(self, trace: Trace, true_pose=None, in_handover=lambda: False) -> None:
        self.trace = trace
        self._true_pose = true_pose
        self._in_handover = in_handover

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
        self.trace.bumper.append(bool(s.bumper))
        if tick.source == "policy":
            self.trace.policy_ticks += 1


class MonitorListener:
    """Feeds every state to the monitor; calls ``on_alert(tick, verdict, history)`` on alerts.

    ``paused()`` True: a person is driving after a hand-over. The monitor watches the network,
    not the person: an alert then would stop the very demonstration it asked for.
    """

    def __init__(
        self, monitor: OnlineMonitor, on_alert, history_steps: int | None = None, paused=lambda: False
    ) -> None:
        self.monitor = monitor
        self.on_alert = on_alert
        self.history: deque = deque(maxlen=history_steps or monitor.window)
        self._paused = paused

    def on_tick(self, tick: Tick) -> None:
        if tick.state is None or self._paused():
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
    handover: CommandSource | None = None  # takes over after an alert
    handover_time_s: float = 20.0
    recorder_listener: RecordingListener | None = None  # records the interventions
    task: str | None = None
    #: After a contact, the operator lifts the robot clear of the wall: called with the true pose
    #: at the contact (None off the simulator), it sets the robot down elsewhere. With a
    #: ``handover``, the operator then re-arms (their explicit reset) and takes over, recorded as
    #: an intervention for a "contact" request: a collision is a request for help. None (every
    #: ``scoutctl run``): a contact latches the robot stopped until the run ends.
    lift_clear: Callable[[tuple[float, float, float] | None], Any] | None = None

    def __post_init__(self) -> None:
        check_choice("on_alert", self.on_alert, ON_ALERT)
        check_seconds("duration", self.duration_s)


class PolicyRun:
    """One autonomous run: policy drives, monitor watches, alerts become requests."""

    def __init__(
        self,
        loop: ControlLoop,
        bundle: dict,
        model_path: str,
        options: RunOptions,
        *,
        true_pose=None,
        manage_loop: bool = True,
        listeners: Listeners | None = None,
    ) -> None:
        self.loop = loop
        self.listeners = listeners or Listeners()
        self.bundle = bundle
        self.model_path = model_path
        self.options = options
        self.policy = policy_from_bundle(bundle)
        self.source = PolicySource(self.policy)
        self.trace = Trace()
        self.requests = RequestsLog(options.requests_path) if options.requests_path else None
        self.request_ids: list[str] = []
        #: Steps recorded when a monitor alert stopped the robot (the metrics end there), or None.
        self._stopped_at_step: int | None = None
        self._handover_pending: str | None = None
        #: A contact (the bumper latched) that the operator is to answer (``options.lift_clear``).
        self._contact_pending = False
        self._lift_clear = options.lift_clear if options.handover is not None else None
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
        record = {
            "kind": verdict.kind,
            "t": tick.host_monotonic_s,
            "distance": verdict.distance,
            "slope": verdict.slope,
            "threshold": verdict.threshold,
            "odometry": pose,
            "true_pose": list(self.true_pose()) if self.true_pose else None,
            "inputs_out": list(verdict.inputs_out),
            "values_out": list(verdict.values_out),
            "low_out": list(verdict.low_out),
            "high_out": list(verdict.high_out),
            "description": verdict.describe(),
        }
        self.trace.alerts.append(record)
        self.listeners.emit(
            "alert",
            f"alert at t={record['t']:.1f} s: {record['description']}",
            alert_kind=verdict.kind,
            t=record["t"],
            odometry=pose,
        )
        # info, not a warning: every front end says the alert itself (the run's "alert at t=..."
        # line, the daemon's event), so this is the log's copy (the journal's, or -v's)
        log.info(
            "event=demonstration_request kind=%s distance=%.2f slope=%.3f model=%s detail=%r",
            verdict.kind,
            verdict.distance,
            verdict.slope,
            self.model_path,
            record["description"],
        )
        self.loop.note_event(SafetyEvent("monitor_alert", tick.host_monotonic_s, record))
        if self.requests is not None:
            request_id = self.requests.open_request(
                kind=verdict.kind,
                host_monotonic_s=tick.host_monotonic_s,
                pose=pose,
                sensor_history=history,
                model=self.model_path,
                detail=record,
            )
            self.request_ids.append(request_id)
            record["request_id"] = request_id
            # For whoever passes requests on as they are logged (the daemon's fleet member).
            self.listeners.emit(
                "request",
                f"request {request_id} logged ({verdict.kind})",
                record={
                    "id": request_id,
                    "kind": verdict.kind,
                    "unix_s": time.time(),
                    "pose": pose,
                    "model": self.model_path,
                    "detail": {"description": record["description"], "t": record["t"]},
                },
            )
            if self.options.page_command:
                env = {**os.environ, "SCOUT_REQUEST_ID": request_id, "SCOUT_ALERT_KIND": verdict.kind}
                try:
                    subprocess.Popen(
                        shlex.split(self.options.page_command),
                        env=env,
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        start_new_session=True,
                    )
                except OSError as exc:
                    log.error("event=page_command_failed error=%r", str(exc))
        if self.options.on_alert == "stop":
            if self._stopped_at_step is None and self.options.handover is None:
                # The network drove until here; the run's metrics end here too (a robot held
                # still by its monitor has not "failed to make progress").
                self._stopped_at_step = len(self.trace.t)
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
            self._listeners.append(MonitorListener(self.monitor, self._alert, paused=lambda: self.in_handover))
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
            self._note_contact(tick)
            return bool(fault) or self._handover_pending is not None or self._contact_pending or self._cancel

        try:
            while clock.now() < end - 1e-9 and not self.loop.stopping and not fault and not self._cancel:
                self.loop.run(duration_s=end - clock.now(), connect=False, shutdown=False, until=until)
                if fault:
                    break
                if self._contact_pending:
                    self._answer_contact()
                elif self._handover_pending is not None:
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

    def _note_contact(self, tick: Tick) -> None:
        """A contact the operator answers (``options.lift_clear``) is noted for the run to act on."""
        if self._lift_clear is not None and any(event.kind == "bumper_latched" for event in tick.events):
            self._contact_pending = True

    def _answer_contact(self) -> None:
        """The bumper latched: the operator lifts the robot clear, re-arms and demonstrates from
        there (the hand-over of the alert raised with the contact, or of a "contact" request)."""
        self._contact_pending = False
        request_id, self._handover_pending = self._handover_pending, None
        contact = tuple(self.true_pose()) if self.true_pose else None
        bumper = self.loop.last_state.bumper if self.loop.last_state is not None else None
        self.listeners.emit("contact", f"contact at t={self.loop.clock.now():.1f} s (bumper {bumper}): lifted clear")
        log.warning("event=contact_lifted_clear bumper=%s true_pose=%s", bumper, contact)
        lift = self._lift_clear
        if lift is None:
            return
        try:
            lift(contact)
        except ValueError as exc:
            log.error("event=lift_clear_failed error=%r", str(exc))
            self._lift_clear = None  # the contact stays latched, as in any run
            return
        # One state after the lift, so the safety layer has seen the bumper free before the re-arm.
        self.loop.set_source(IdleSource())
        self.loop.run(duration_s=2 * self.loop.period_s, connect=False, shutdown=False)
        if request_id is None:
            request_id = self._open_contact_request(contact, bumper)
        if not self._hand_over(request_id, after_contact=True):
            self._lift_clear = None  # still pressed after the lift: leave it latched, as in any run

    def _open_contact_request(self, contact, bumper) -> str:
        """A contact is a request for help, logged as an alert's is (its id, or "no-request")."""
        if self.requests is None:
            return "no-request"
        history: deque = next(
            (listener.history for listener in self._listeners if isinstance(listener, MonitorListener)), deque()
        )
        request_id = self.requests.open_request(
            kind="contact",
            host_monotonic_s=self.loop.clock.now(),
            pose=list(self.trace.odometry[-1]) if self.trace.odometry else None,
            sensor_history=[list(r) for r in history],
            model=self.model_path,
            detail={"description": f"contact: the bumper latched (zones {bumper})", "true_pose": contact},
        )
        self.request_ids.append(request_id)
        return request_id

    def _hand_over(self, request_id: str, *, after_contact: bool = False) -> bool:
        """Control passes to the person; the stretch is recorded as an intervention episode.
        False when the safety layer refused the re-arm (the robot stays stopped)."""
        now = self.loop.clock.now()
        try:
            self.loop.safety.reset(now)  # the operator takes over: the monitor's stop is released to them
        except ResetRefusedError as exc:
            log.warning("event=handover_refused reason=%r", str(exc))
            return False
        listener = self.options.recorder_listener
        source = self.options.handover
        restart = getattr(source, "restart", None)
        if restart is not None:
            restart()
        # the recording and its open episode, when interventions are recorded
        tags = ("intervention", f"request:{request_id}") + (("after:contact",) if after_contact else ())
        recording = None if listener is None else (listener, listener.begin(tags))
        self.loop.set_source(source)
        self.in_handover = True

        def done(tick: Tick) -> bool:
            self._note_contact(tick)  # the person drove into a wall: they lift it clear in turn
            return "next" in tick.control or "stop" in tick.control or self._contact_pending or self._cancel

        try:
            self.loop.run(duration_s=self.options.handover_time_s, connect=False, shutdown=False, until=done)
        finally:
            self.in_handover = False
            self.loop.set_source(IdleSource())
        if recording is not None:
            listener, episode = recording
            stats = listener.end()
            self.interventions.append(
                {
                    "request_id": request_id,
                    "episode": episode,
                    "steps": stats.get("steps"),
                    "after_contact": after_contact,
                }
            )
            self.listeners.emit(
                "intervention",
                f"intervention recorded: episode {episode} ({stats.get('steps')} steps) for request {request_id}",
                **self.interventions[-1],
            )
            if self.requests is not None and request_id != "no-request":
                self.requests.close_request(request_id, recording=str(listener.recorder.path), episode=episode)
        if self.monitor is not None:
            self.monitor.reset()
        self.policy.reset()
        self.loop.set_source(self.source)
        return True

    def metrics(self, world=None) -> RunMetrics:
        """The paper's metrics over the stretch the network drove: the whole run, or up to the
        alert that stopped the robot (``on_alert="stop"`` without a hand-over)."""
        b = self.bundle
        end = len(self.trace.t) if self._stopped_at_step is None else self._stopped_at_step
        sonar = np.asarray(self.trace.sonar[:end], dtype=np.float64).reshape(-1, SONAR_COUNT)
        t = np.asarray(self.trace.t[:end], dtype=np.float64)
        truth = [p for p in self.trace.truth[:end] if p is not None]
        odometry = self.trace.odometry[:end]
        if world is not None and self.options.task and len(truth) == end and truth:
            xy = np.asarray(truth)[:, :2]
            err = np.array([world.distance_to_ideal_path(self.options.task, x, y) for x, y in xy])
            kind = "distance from the ideal path (true pose)"
            along = np.array([world.along_ideal_path(self.options.task, x, y) for x, y in xy])
        else:
            odo = np.asarray(odometry, dtype=np.float64).reshape(-1, 3)
            err = odo[:, 1] if odo.size else np.zeros(0)
            kind = "odometry y (as in the paper)"
            along = odo[:, 0] if odo.size else np.zeros(0)
        return run_metrics(
            sonar,
            view=b["input_view"],
            key_indices=b["key_sensor_indices"],
            characteristic_vector=b["characteristic_vector"],
            positional_error_m=err,
            positional_error_kind=kind,
            along_m=along,
            t=t,
            collisions=self.trace.bumper_presses,
            alerts=len(self.trace.alerts),
        )


#: What a run or a replay says of a bundle written by superscout 0.1 (a torch file).
LEGACY_BUNDLE_HINT = (
    "{path}: an old torch-format bundle (it needs torch to load); "
    "`scoutctl model convert {path}` writes it as safetensors"
)


def load_checked_bundle(path: str, listeners: Listeners | None = None) -> dict:
    """The bundle at ``path``, checked against this robot; a "notice" event to ``listeners``
    when it is an old torch-format bundle."""
    bundle = load_bundle(path)
    check_bundle_against_robot(bundle, path)
    if bundle.get("file_format") == TORCH_LEGACY and listeners is not None:
        listeners.emit("notice", LEGACY_BUNDLE_HINT.format(path=path))
    return bundle


def installed_model(models: Path, name: str) -> str:
    """The path of the model ``name`` in the ``models`` folder (where ``scoutctl train`` writes by
    default and where the fleet installs pushed models).

    Raises:
        RequestError: ``name`` is a path, or no such model is there (the message lists those that are).
    """
    if not name or "/" in name or name.startswith("."):
        raise RequestError("--model", f"{name!r} is not a model name; give a file name in {models}, or a path as MODEL")
    path = Path(models) / name
    if not path.is_file():
        there = sorted(p.name for p in Path(models).glob(f"*{BUNDLE_SUFFIX}")) if Path(models).is_dir() else []
        raise RequestError(
            "--model", f"no model {name} in {models} (installed: {', '.join(there) or 'none'}); check the name"
        )
    return str(path)


#: ``socket``: the client holding the daemon's driver's seat takes over (daemon only).
HANDOVER_INPUTS = ("none", "gamepad", "keyboard", "scripted", "socket")


@dataclass(frozen=True)
class RunRequest(JobRequest):
    """One autonomous run of a trained model."""

    model: str
    task: str = "wall-follow-left"
    duration: float = 60.0
    rate: float = 10.0
    #: The daemon's default is its [monitor] on_alert.
    on_alert: str = "stop"
    #: None: DATA/requests.jsonl (the daemon: its state directory's).
    requests: str | None = None
    handover: str = "none"
    handover_time: float = 20.0
    #: The gamepad of ``handover="gamepad"`` (None: the first one found).
    device: str | None = None
    #: Folder for intervention recordings; None: DATA/interventions.
    record: str | None = None
    #: The daemon's is its [monitor] page_command.
    page_command: str | None = None
    #: ADDR:PORT to serve the Foxglove live view on, the monitor's plots included (None: none;
    #: the daemon serves its own view, from its [live] section).
    live: str | None = None
    #: The improve experiment's operator (simulation, ``handover="scripted"`` only): after a
    #: contact the scripted person lifts the robot back onto the ideal path before it
    #: (``sim_backend.demonstrators.lift_clear``), re-arms and demonstrates from there. False
    #: (``scoutctl run``, the daemon): a contact stops the robot and latches, as always.
    lift_clear: bool = False

    SOCKET_FIELDS: ClassVar[tuple[str, ...]] = ("model", "task", "duration", "on_alert", "handover", "handover_time")

    def validate(self) -> None:
        if not self.model:
            raise RequestError("model", "give the model bundle to run (from scoutctl train)")
        check_choice("task", self.task, TASKS)
        check_seconds("duration", self.duration)
        check_rate("rate", self.rate, WIRE_LIMIT_HZ)
        check_choice("on_alert", self.on_alert, ON_ALERT)
        check_choice("handover", self.handover, HANDOVER_INPUTS)
        check_seconds("handover_time", self.handover_time)
        if self.device is not None and self.handover != "gamepad":
            raise RequestError("--device", "names the gamepad of --handover gamepad; give that too, or drop --device")
        if self.handover == "none":
            for option, given in (
                ("--record", self.record is not None),
                ("--handover-time", self.handover_time != type(self).default("handover_time")),
            ):
                if given:
                    raise RequestError(option, "applies to a hand-over; give --handover too, or drop it")
        if self.page_command:
            check_page_command(self.page_command)
        check_live(self.live)
        if self.lift_clear and self.handover != "scripted":
            raise RequestError(
                "lift_clear",
                f"only the scripted person lifts a simulated robot clear of a wall; it needs handover scripted, "
                f"not {self.handover}",
            )


def check_page_command(command: str) -> None:
    """The command run on every request must split into words and name a program that exists,
    checked before the robot moves (at the first alert would be too late to say)."""
    import shutil

    try:
        words = shlex.split(command)
    except ValueError as exc:
        raise RequestError("--page-command", f"does not split into words ({exc}); quote it as a shell would") from None
    if not words:
        raise RequestError("--page-command", "is empty; give a command, or drop the option")
    if shutil.which(words[0]) is None:
        raise RequestError("--page-command", f"{words[0]}: no such program; give one on PATH or its full path")


@dataclass(frozen=True)
class RunResult:
    model: str
    robot: str
    simulated: bool
    task: str
    metrics: RunMetrics
    alerts: tuple[dict, ...]
    requests: tuple[str, ...]
    interventions: tuple[dict, ...]
    events: tuple[str, ...]
    requests_path: Path | None
    #: What the run leaves for plots (not part of the JSON form).
    trace: Trace = field(repr=False, compare=False)
    #: The emulated world it ran in (None on a real robot).
    world_name: str | None = None
    #: The loop's statistics and the link's counters at the end (for ``-v``).
    loop_stats: Any = field(default=None, repr=False, compare=False)
    link_counters: Any = field(default=None, repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "robot": self.robot,
            "simulated": self.simulated,
            "task": self.task,
            "metrics": self.metrics.to_dict(),
            "alerts": list(self.alerts),
            "requests": list(self.requests),
            "interventions": list(self.interventions),
            "events": list(self.events),
        }


class PolicyRunJob:
    """A run as a request asks for it, on ``loop``: the one place a run with hand-over is set up.

    ``handover_source`` drives after an alert when ``request.handover`` is not "none"; that
    stretch is recorded in a new file in ``interventions_dir``.
    """

    @property
    def monitor(self) -> OnlineMonitor | None:
        """The run's on-line monitor (None: the bundle has no calibration), for the live view."""
        return self.run_.monitor

    def __init__(
        self,
        request: RunRequest,
        loop: ControlLoop,
        *,
        bundle: dict,
        robot_url: str,
        simulated: bool,
        requests_path: Path | None,
        interventions_dir: Path,
        handover_source=None,
        world_name: str | None = None,
        true_pose=None,
        robot_id: str | None = None,
        manage_loop: bool = True,
        listeners: Listeners | None = None,
        lift_clear=None,
    ) -> None:
        self.request = request
        self.loop = loop
        self.robot_url = robot_url
        self.simulated = simulated
        self.requests_path = requests_path
        self.manage_loop = manage_loop
        self.recorder_listener: RecordingListener | None = None
        if request.handover != "none":
            if handover_source is None:
                raise RequestError("--handover", f"{request.handover} has nothing to hand over to here")
            path = new_session_path(interventions_dir, f"intervention-{request.task}")
            meta = session_meta(
                loop,
                robot_url=robot_url,
                simulated=simulated,
                world_name=world_name,
                task=request.task,
                input_name=request.handover,
                robot_id=robot_id,
                model=request.model,
            )
            self.recorder_listener = RecordingListener(Recorder(path, meta, clock=loop.clock.now))
        options = RunOptions(
            duration_s=request.duration,
            on_alert=request.on_alert,
            requests_path=requests_path,
            page_command=request.page_command,
            handover=handover_source if request.handover != "none" else None,
            handover_time_s=request.handover_time,
            recorder_listener=self.recorder_listener,
            task=request.task,
            lift_clear=lift_clear,
        )
        self.run_ = PolicyRun(
            loop, bundle, request.model, options, true_pose=true_pose, manage_loop=manage_loop, listeners=listeners
        )

    @property
    def in_handover(self) -> bool:
        """True while a person has control after an alert (the daemon reports mode "intervention")."""
        return self.run_.in_handover

    def cancel(self) -> None:
        self.run_.cancel()

    def run(self, world=None) -> RunResult:
        """``world``: the emulated world, for the distance from the task's ideal path."""
        listener = self.recorder_listener
        if listener is not None:
            self.loop.add_listener(listener)
        try:
            trace = self.run_.run()
        finally:
            if listener is not None and not self.manage_loop:
                self.loop.remove_listener(listener)
                listener.stop()
        return RunResult(
            self.request.model,
            self.robot_url,
            self.simulated,
            self.request.task,
            self.run_.metrics(world),
            tuple(trace.alerts),
            tuple(self.run_.request_ids),
            tuple(self.run_.interventions),
            tuple(sorted(set(trace.events))),
            self.requests_path,
            trace,
        )


def run_policy(
    request: RunRequest, choice: RobotChoice, *, data: DataLayout, tick_listeners=(), listeners: Listeners | None = None
) -> RunResult:
    """A run on a robot this job opens (and closes): ``scoutctl run``.

    Everything the run writes is checked before the robot moves: the bundle against this robot,
    the requests log, the folder for interventions.

    Raises:
        BundleError, RequestError, OutputRefusedError, ScoutError: with the file or option named
        (LiveViewError when ``request.live`` cannot be served, before the robot moves).
    """
    from dataclasses import replace

    from scoutd.jobs.common import make_input_source
    from scoutd.outputs import check_output, check_output_folder
    from scoutd.robot import open_robot

    listeners = listeners or Listeners()
    if request.record and request.handover != "none":
        check_output_folder(request.record, "--record")  # before the robot moves
    if request.handover == "socket":
        raise RequestError("--handover", "socket is the daemon's driver's seat; choose gamepad, keyboard or scripted")
    if request.lift_clear and not choice.sim:
        raise RequestError("lift_clear", "only a simulated robot can be lifted clear by the scripted person; use --sim")
    bundle = load_checked_bundle(request.model, listeners)
    requests_path = check_output(
        request.requests or data.requests, "requests", inputs=[request.model], replaceable=True
    )
    world_name = choice.world_for(request.task)
    choice = live_robot_choice(choice, request.live)
    url = choice.url(request.task)
    robot = open_robot(url)
    world = None
    view = None
    try:
        if request.live is not None:
            view = open_live_view(request.live, robot, task=request.task, listeners=listeners)
        if robot.sim is not None:
            from sim_backend.world import World

            world = World.load(world_name)
            if request.task in world.tasks:
                robot.sim.robot.place(world.task_start(request.task))
        loop = own_loop(robot, request.rate, tick_listeners)
        handover = None
        out_dir = Path(request.record) if request.record else data.interventions
        if request.handover != "none":
            chosen = make_input_source(
                request.handover,
                robot,
                world_name=world_name,
                task=request.task,
                seed=choice.seed,
                device=request.device,
                option="--handover",
            )
            if chosen.notice:
                listeners.emit("notice", chosen.notice)
            handover = chosen.source
            out_dir.mkdir(parents=True, exist_ok=True)
        lift = None
        if request.lift_clear and robot.sim is not None and world is not None:  # a --sim run (checked above)
            from sim_backend.demonstrators import lift_clear
            from sim_backend.world import Pose

            sim, lift_world = robot.sim, world

            def lift(contact) -> None:
                sim.robot.place(lift_clear(lift_world, request.task, Pose(*contact)))

        job = PolicyRunJob(
            request,
            loop,
            bundle=bundle,
            robot_url=url,
            simulated=robot.simulated,
            requests_path=requests_path,
            interventions_dir=out_dir,
            handover_source=handover,
            world_name=world_name,
            true_pose=robot.true_pose if robot.simulated else None,
            listeners=listeners,
            lift_clear=lift,
        )
        if view is not None:
            view.set_monitor(job.monitor)
            loop.add_listener(view)
        result = job.run(world)
        counters = robot.driver.counters
    finally:
        if view is not None:
            view.stop()
        robot.close()
    return replace(
        result, world_name=world_name if robot.simulated else None, loop_stats=loop.stats, link_counters=counters
    )
