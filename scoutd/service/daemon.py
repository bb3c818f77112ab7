"""The ``scoutd`` daemon: owns the robot link and the control loop for as long as it runs.

Owns: the daemon's life-cycle (configuration checked before the port is touched, the control
socket, waiting for the robot with back-off and saying so in STATUS, READY only after the first
valid frame, watchdog pings only while the loop ticks, SIGTERM -> zero speed, recorder flushed,
STOPPING), the mode (idle, demo, run, intervention) and its one source of motion, and the
handlers behind the control socket. Must never: speak bytes (the driver does), run a long
job on the socket's I/O thread, or let anything but the loop thread command the robot.

Jobs (a demonstration session, a policy run) run on the loop thread, one at a time; between
jobs the loop idles with zero speed. ``stop`` latches the safety stop and cancels the job at
once; ``reset`` re-arms.

With ``[live] enabled`` the Foxglove live view is served for the daemon's whole life, attached
to its control loop (a run's monitor joins it while the run lasts). Browser teleop
(``[live] allow_teleop``) shares the control socket's driver's seat: whoever holds the seat,
a socket client or a viewer, is the one person who drives.

With ``[fleet]`` endpoints the daemon joins the fleet for its whole life
(``scoutd.service.fleet_member``): status, events, requests and live state go out from the
fleet's own thread, and the fleet may only ask for a stop.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.joystick import JoystickInput
from firmware_proto.errors import PortBusyError, ScoutError
from scoutd.jobs.demo import DemoRequest
from scoutd.jobs.events import CallbackListener, JobEvent, Listeners
from scoutd.jobs.learning import TrainRequest
from scoutd.jobs.policy_run import RunRequest, installed_model
from scoutd.jobs.request import JobRequest, RequestError
from scoutd.runtime.loop import (
    ConnectSettings,
    ControlLoop,
    SourceOutput,
    SystemClock,
    Tick,
)
from scoutd.runtime.safety import ResetRefusedError, SafetyConfig, SafetyLayer
from scoutd.runtime.teleop import TeleopMapping
from scoutd.service.config import Config
from scoutd.service.control_socket import ControlServer, ControlSocketError, PeerInfo
from scoutd.service.fleet_member import FleetTickListener, join_fleet, loop_health, offer_logged_request
from scoutd.service.logfmt import kv
from scoutd.service.notify import Notifier, WatchdogPinger, healthy_while_ticking
from scoutd.userdata import DataLayout

if TYPE_CHECKING:  # imported when first used: the daemon starts before the robot answers
    from scoutd.fleet.robot import FleetNode
    from scoutd.live.server import LiveView
    from scoutd.robot import RobotHandle

log = logging.getLogger("scoutd.daemon")

MODES = ("idle", "demo", "run", "intervention")
#: How long the socket's teleop input stays valid without a fresh message.
SOCKET_TELEOP_HOLD_S = 0.3
#: Tick events to subscribers at most this often (safety and monitor events go out at once).
TICK_EVENT_PERIOD_S = 0.5


#: The episode-control presses a ``teleop`` message may carry (drivers.joystick.JoystickInput).
TELEOP_BUTTONS = ("next", "rerecord", "stop")


@dataclass(frozen=True)
class TeleopMessage(JobRequest):
    """The args of the socket's ``teleop``: sticks in -1..1, the deadman and turbo as JSON
    booleans (a string ``"false"`` is refused, never read as held), episode presses by name."""

    forward: float = 0.0
    turn: float = 0.0
    deadman: bool = False
    turbo: bool = False
    buttons: tuple[str, ...] = field(default_factory=tuple)

    def validate(self) -> None:
        for name in ("forward", "turn"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise RequestError(name, f"must be a stick position from -1 to 1, got {getattr(self, name)!r}")
        unknown = sorted(set(self.buttons) - set(TELEOP_BUTTONS))
        if unknown:
            raise RequestError("buttons", f"unknown {', '.join(unknown)}; use {', '.join(TELEOP_BUTTONS)}")

    def joystick(self) -> JoystickInput:
        return JoystickInput(self.forward, self.turn, self.deadman, self.turbo, frozenset(self.buttons), True)


class DaemonStartError(RuntimeError):
    """What keeps the daemon from starting, said in the configuration's words (exit 1)."""


class SocketTeleopSource:
    """Teleoperation from the client holding the driver's seat (``teleop`` requests)."""

    def __init__(self, mapping: TeleopMapping, clock=time.monotonic) -> None:
        from scoutd.runtime.sources import TeleopSource

        self._latest: tuple[float, JoystickInput] | None = None
        self._clock = clock
        self._lock = threading.Lock()
        self._inner = TeleopSource(self, mapping)

    def push(self, js: JoystickInput) -> None:
        with self._lock:
            self._latest = (self._clock(), js)

    def read(self) -> JoystickInput:
        with self._lock:
            latest = self._latest
        if latest is None or self._clock() - latest[0] > SOCKET_TELEOP_HOLD_S:
            return JoystickInput(0.0, 0.0, False, False, frozenset(), True)
        return latest[1]

    def poll(self, now_s: float, state) -> SourceOutput:
        return self._inner.poll(now_s, state)


class SeatedSource:
    """Who holds the driver's seat drives: a socket client (``teleop`` requests) or a viewer of
    the live view (its Teleop panel). The seat lets only one of them command at a time; both are
    polled every tick so each keeps its own deadman."""

    def __init__(self, socket_teleop: SocketTeleopSource, browser_teleop=None) -> None:
        self.socket_teleop = socket_teleop
        self.browser_teleop = browser_teleop

    def poll(self, now_s: float, state) -> SourceOutput:
        out = self.socket_teleop.poll(now_s, state)
        if self.browser_teleop is not None:
            browser = self.browser_teleop.poll(now_s, state)
            if browser.command is not None:
                return browser
        return out


class EventPublisher:
    """A loop listener that forwards events (and a tick summary now and then) to subscribers."""

    def __init__(self, server: ControlServer, daemon: Daemon) -> None:
        self.server = server
        self.daemon = daemon
        self._last_tick_event = 0.0

    def on_tick(self, tick: Tick) -> None:
        for event in tick.events:
            self.server.publish(event.kind, time_s=event.time_s, detail=dict(event.detail))
        if tick.host_monotonic_s - self._last_tick_event >= TICK_EVENT_PERIOD_S:
            self._last_tick_event = tick.host_monotonic_s
            state = tick.state
            self.server.publish(
                "tick",
                index=tick.index,
                mode=self.daemon.current_mode,
                latched=tick.latched,
                command=tick.command,
                source=tick.source,
                resends_per_min=self.daemon.loop.resends_per_min() if self.daemon.loop else None,
                nearest_sonar_in=min(state.sonar_ranges_in) if state else None,
                odometry=[state.x_m, state.y_m, state.heading_rad] if state else None,
            )


@dataclass
class Job:
    kind: str  # "demo" or "run"
    request: Any  # DemoRequest or RunRequest
    done: threading.Event
    result: dict | None = None
    error: str | None = None
    runner: Any = None


class Daemon:
    """One daemon. ``run()`` blocks until SIGTERM/SIGINT (or ``request_shutdown()``)."""

    def __init__(self, config: Config, *, notifier: Notifier | None = None, install_signals: bool = True) -> None:
        self.config = config
        self.notifier = notifier or Notifier.from_environment()
        self.install_signals = install_signals
        self.state_dir = Path(config.paths.state_dir)
        self.data = DataLayout(self.state_dir)  # the same folders scoutctl uses under --state-dir
        self.mode = "idle"
        self.robot: RobotHandle | None = None
        self.loop: ControlLoop | None = None
        self.server: ControlServer | None = None
        self.pinger: WatchdogPinger | None = None
        self._shutdown = threading.Event()
        self._jobs: queue.Queue[Job] = queue.Queue()
        self._job: Job | None = None
        self._teleop_mapping = TeleopMapping(config.teleop.max_linear_m_s, config.teleop.max_angular_rad_s)
        self._teleop = SocketTeleopSource(self._teleop_mapping)
        #: The Foxglove live view ([live] enabled), for the daemon's whole life.
        self.live: LiveView | None = None
        #: This robot in the fleet ([fleet] endpoints), or None.
        self.fleet: FleetNode | None = None
        self._seated = SeatedSource(self._teleop)
        self._status_text = "starting"
        self.ready = threading.Event()
        self.exit_code = 0
        #: Why the configured fleet could not be joined (status says so), None when it was or is off.
        self.fleet_error: str | None = None

    # -- life-cycle ---------------------------------------------------------------------------
    def request_shutdown(self, *_signal_args) -> None:
        self._shutdown.set()
        if self.loop is not None:
            self.loop.request_stop()
        job = self._job
        if job is not None and job.runner is not None:
            job.runner.cancel()

    # -- what run() opens: the socket first, then the robot and its loop --------------------------
    @property
    def _open_server(self) -> ControlServer:
        if self.server is None:
            raise RuntimeError("the control socket is not open yet")
        return self.server

    @property
    def _connected_robot(self) -> RobotHandle:
        if self.robot is None:
            raise RuntimeError("no robot connected yet")
        return self.robot

    @property
    def _connected_loop(self) -> ControlLoop:
        if self.loop is None:
            raise RuntimeError("no robot connected yet")
        return self.loop

    def _status(self, text: str) -> None:
        self._status_text = text
        self.notifier.status(text)
        log.info(kv(event="status", status=text))

    def run(self) -> int:
        if self.install_signals:
            signal.signal(signal.SIGTERM, self.request_shutdown)
            signal.signal(signal.SIGINT, self.request_shutdown)
        for folder in (self.data.demos, self.data.models, self.data.interventions):
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DaemonStartError(
                    f"[paths] state_dir = {self.config.paths.state_dir!r}: cannot make {folder} ({exc.strerror}); "
                    "set it to a folder the daemon's user may create and write (the unit's StateDirectory=)"
                ) from None
        self.server = ControlServer(
            self.config.socket.path,
            self._handlers(),
            group=self.config.socket.group,
            mode=self.config.socket.mode,
            seat_commands=("teleop",),
            on_seat_change=self._seat_changed,
        )
        self.server.start()  # a ControlSocketError is main()'s one line (it was logged twice)
        try:
            if not self._connect_robot():
                return 0  # asked to stop while waiting for the robot
            self._start_live_view()
            self._join_fleet()
            self.pinger = WatchdogPinger(
                self.notifier, healthy_while_ticking(self.loop, max(1.0, 5 * self._connected_loop.period_s))
            )
            self.pinger.start()
            self.notifier.ready(f"ready: idle, robot on {self.config.robot.url}")
            self.ready.set()
            self._status(f"ready: idle, robot on {self.config.robot.url}")
            loop_thread = threading.Thread(target=self._loop_main, name="scoutd-loop", daemon=True)
            loop_thread.start()
            while loop_thread.is_alive():
                loop_thread.join(0.2)
                if not self.server.running and not self._shutdown.is_set():
                    # Nobody could stop the robot any more: stop it, and exit for systemd to restart.
                    why = repr(self.server.failure) if self.server.failure else "it stopped serving"
                    log.error(kv(event="control_server_failed", error=why, action="robot stopped, daemon exits"))
                    self._stop("the daemon: its control socket failed")
                    self.exit_code = 1
                    self.request_shutdown()
                if self._shutdown.is_set():
                    loop_thread.join(10.0)
                    break
            failure = self._connected_loop.failure
            if failure is not None and not self._shutdown.is_set():
                log.error(kv(event="loop_failed", error=repr(failure)))
                self.exit_code = 1
        finally:
            self.notifier.stopping()
            log.info(kv(event="stopping"))
            if self.pinger is not None:
                self.pinger.stop()
            if self.loop is not None:
                self.loop.shutdown()
            if self.fleet is not None:
                self.fleet.close()
            if self.live is not None:
                self.live.stop()
            if self.robot is not None:
                self.robot.close()
            self.server.close()
        return self.exit_code

    def _connect_robot(self) -> bool:
        """Open the robot with back-off until the first valid frame. False if told to stop."""
        from scoutd.robot import CanDriveSettings, open_robot

        url = self.config.robot.url
        delay = 0.5
        while not self._shutdown.is_set():
            self._status(f"waiting for the robot on {url}")
            robot = None
            try:
                # Replies are awaited half the stale threshold: one lost reply (a command damaged
                # on the line gets none) is ridden out, two in a row mark the link stale. The
                # driver's 1 s default made every stalled tick outlast the watchdog's health
                # window, so systemd would restart a daemon only riding out a stall (row 4).
                drive = self.config.drive
                can = CanDriveSettings.from_drive_section(drive) if drive.kind == "odrive-can" else None
                robot = open_robot(
                    url,
                    watchdog_s=self.config.robot.watchdog_s,
                    reply_timeout_s=self.config.loop.link_stale_s / 2,
                    drive=drive.kind,
                    can=can,
                )
                rc = self.config.robot
                loop = ControlLoop(
                    robot.driver,
                    SafetyLayer(
                        SafetyConfig(
                            command_timeout_s=self.config.safety.command_timeout_s,
                            max_wheel_speed=self.config.safety.max_wheel_speed,
                            max_wheel_accel=self.config.safety.max_wheel_accel,
                        )
                    ),
                    rate_hz=self.config.loop.rate_hz,
                    clock=SystemClock(),
                    connect=ConnectSettings(
                        watchdog_s=rc.watchdog_s, sonar_rate_4ms=rc.sonar_rate_4ms, sonar_order=tuple(rc.sonar_order)
                    ),
                    link_stale_s=self.config.loop.link_stale_s,
                    link_latch_after_s=self.config.loop.link_latch_after_s,
                    on_error=self._listener_error,
                )
                loop.connect()  # the first valid frame: only now may READY be sent
            except PortBusyError:
                raise  # a second daemon on the same port: exit, never interleave writes
            except ScoutError as exc:
                self._status(f"waiting for the robot on {url}: {exc}")
                if robot is not None:
                    try:
                        robot.close()
                    except ScoutError:
                        pass
                self._shutdown.wait(delay)
                delay = min(delay * 2, 5.0)
                continue
            self.robot, self.loop = robot, loop
            loop.add_listener(EventPublisher(self._open_server, self))
            return True
        return False

    def _start_live_view(self) -> None:
        """Serve the live view when configured. Raises LiveViewError (the daemon exits, the
        robot never moved) when it cannot listen."""
        section = self.config.live
        if not section.enabled:
            return
        from scoutd.jobs.live import start_live_view

        live = self.live = start_live_view(
            self._connected_robot,
            section.address,
            section.port,
            allow_teleop=section.allow_teleop,
            rate_hz=section.rate_hz,
            teleop_mapping=self._teleop_mapping,
            seat_keeper=self.server,
            name="scoutd",
        )
        self._seated.browser_teleop = live.teleop
        self._connected_loop.add_listener(live)
        log.info(kv(event="live_view", url=live.url, teleop=section.allow_teleop))

    def _join_fleet(self) -> None:
        def stop() -> str:
            return f"stopped, latched: {self._stop('the fleet')['latched']}; `scoutctl reset` on the robot re-arms"

        def failed(why: str) -> None:
            self.fleet_error = why

        self.fleet = join_fleet(self.config.fleet, self.state_dir, self._fleet_status, stop, failed)
        if self.fleet is not None:
            self._connected_loop.add_listener(FleetTickListener(self.fleet))

    def _robot_id(self) -> str | None:
        """The name this robot's recordings carry: its fleet id (None: the host name)."""
        return self.fleet.robot if self.fleet is not None else self.config.fleet.robot_id or None

    def _fleet_status(self) -> dict:
        """What the fleet publishes as this robot's status (called on the fleet's thread)."""
        loop, job = self.loop, self._job
        state = loop.last_state if loop else None
        latched = loop.safety.latched if loop else None
        return {
            "mode": self.current_mode,
            "safety": f"latched: {latched}" if latched else "armed",
            "battery_v": round(state.motor_voltage_v, 2) if state else None,
            "loop": loop_health(loop),
            "model_path": job.request.model if job is not None and job.kind == "run" else None,
        }

    def _listener_error(self, listener, exc: BaseException) -> None:
        log.error(kv(event="listener_error", listener=type(listener).__name__, error=str(exc)))
        loop = self._connected_loop
        loop.remove_listener(listener)
        loop.safety.stop_request(loop.clock.now(), f"listener {type(listener).__name__} failed: {exc}")

    def _loop_main(self) -> None:
        loop = self._connected_loop
        try:
            while not self._shutdown.is_set():
                try:
                    job = self._jobs.get_nowait()
                except queue.Empty:
                    job = None
                if job is None:
                    self.mode = "idle"
                    # Idle: only the driver's seat can move the robot, and only with the deadman held.
                    loop.set_source(self._seated)
                    loop.run(connect=False, shutdown=False, until=lambda _t: not self._jobs.empty())
                    continue
                self._run_job(job)
        except BaseException as exc:  # kept for the supervisor; the robot is stopped by shutdown
            log.error(kv(event="loop_thread_failed", error=repr(exc)))
            loop.failure = loop.failure or exc
        finally:
            loop.shutdown()

    def _run_job(self, job: Job) -> None:
        self._job = job
        self.mode = job.kind
        self._status(f"{job.kind}: {job.request.to_json()}")
        self._open_server.publish("job_started", kind=job.kind, args=job.request.to_json())
        try:
            job.result = self._job_runners[job.kind](self, job)
        except Exception as exc:
            job.error = str(exc)
            log.error(kv(event="job_failed", kind=job.kind, error=str(exc)))
        finally:
            self._job = None
            self.mode = "idle"
            job.done.set()
            self._open_server.publish("job_finished", kind=job.kind, error=job.error)
            self._status(f"ready: idle, robot on {self.config.robot.url}")

    # -- jobs (on the loop thread) ---------------------------------------------------------------
    def _handover_source(self, name: str):
        """The robot's own gamepad, whoever holds the driver's seat (``socket``: a socket client
        or a viewer), or a viewer's Teleop panel (``foxglove``)."""
        if name == "gamepad":
            from drivers.joystick import BUTTON_CODES, Gamepad, GamepadConfig
            from scoutd.runtime.sources import TeleopSource

            pad = GamepadConfig(deadman_button=BUTTON_CODES[self.config.teleop.deadman_button])
            return TeleopSource(Gamepad(pad, device=self.config.teleop.device or None), self._teleop_mapping)
        self._check_input(name)  # what is left: socket, or foxglove with a live view serving
        if name == "foxglove" and self.live is not None:
            return self.live.teleop
        return self._seated

    def _demo_job(self, job: Job) -> dict:
        from scoutd.jobs.demo import DemoJob, session_meta

        request: DemoRequest = job.request
        server, loop = self._open_server, self._connected_loop
        source_name = request.input or (
            "socket" if server.seat_holder else "foxglove" if server.outside_seat_holder else self.config.teleop.input
        )
        source = self._handover_source(source_name)
        meta = session_meta(
            loop,
            robot_url=self.config.robot.url,
            simulated=self._connected_robot.simulated,
            world_name=None,
            task=request.task,
            input_name=source_name,
            configuration=self.config.to_dict(),
            robot_id=self._robot_id(),
        )
        runner = DemoJob(
            request,
            loop,
            source,
            out_dir=self.data.demos,
            meta=meta,
            manage_loop=False,
            listeners=self._job_listeners(job),
        )
        job.runner = runner
        return runner.run().to_json()

    def _run_model_job(self, job: Job) -> dict:
        from scoutd.jobs.policy_run import PolicyRunJob, load_checked_bundle

        request: RunRequest = job.request
        if request.page_command is None and self.config.monitor.page_command:
            request = request.replace(page_command=self.config.monitor.page_command)
        bundle = load_checked_bundle(request.model)
        # After an alert the driver's seat (or the robot's gamepad) takes over, and that stretch
        # is recorded as an intervention episode that closes the request.
        handover = self._handover_source(request.handover) if request.handover != "none" else None
        runner = PolicyRunJob(
            request,
            self._connected_loop,
            bundle=bundle,
            robot_url=self.config.robot.url,
            simulated=self._connected_robot.simulated,
            requests_path=self.data.requests,
            interventions_dir=self.data.interventions,
            handover_source=handover,
            robot_id=self._robot_id(),
            manage_loop=False,
            listeners=self._job_listeners(job),
        )
        job.runner = runner
        if self.live is not None:
            self.live.set_monitor(runner.monitor)
        try:
            return runner.run().to_json()
        finally:
            if self.live is not None:
                self.live.set_monitor(None)

    def _job_listeners(self, job: Job) -> Listeners:
        """A job's events go to the socket's subscribers (all but the transient progress line)."""

        def publish(event: JobEvent) -> None:
            if event.kind != "progress":
                self._open_server.publish(
                    "job_event", job=job.kind, kind=event.kind, text=event.text, **dict(event.detail)
                )

        listeners = [CallbackListener(publish)]
        fleet = self.fleet
        if fleet is not None:
            listeners.append(CallbackListener(lambda event: offer_logged_request(fleet, event)))
        return Listeners(listeners)

    _job_runners = {"demo": _demo_job, "run": _run_model_job}

    # -- control socket handlers (worker threads) ------------------------------------------------
    def _handlers(self) -> dict:
        return {
            "stop": self._h_stop,
            "reset": self._h_reset,
            "status": self._h_status,
            "demo": self._h_demo,
            "run": self._h_run,
            "train": self._h_train,
            "requests": self._h_requests,
            "teleop": self._h_teleop,
        }

    def _h_stop(self, args: dict, peer: PeerInfo) -> dict:
        return self._stop(peer.describe())

    def _stop(self, who: str) -> dict:
        """Latch the safety stop and cancel the job (the socket's ``stop``, the fleet's stop)."""
        loop = self.loop
        if loop is not None:
            loop.safety.stop_request(loop.clock.now(), f"operator stop from {who}")
        job = self._job
        if job is not None and job.runner is not None:
            job.runner.cancel()
        log.warning(kv(event="operator_stop", peer=who))
        return {"stopped": True, "latched": loop.safety.latched if loop else None}

    def _h_reset(self, args: dict, peer: PeerInfo) -> dict:
        if self.loop is None:
            raise RuntimeError("no robot connected yet")
        try:
            self.loop.safety.reset(self.loop.clock.now())
        except ResetRefusedError as exc:
            raise RuntimeError(str(exc)) from exc
        log.info(kv(event="rearmed", peer=peer.describe()))
        return {"latched": self.loop.safety.latched}

    @property
    def current_mode(self) -> str:
        """idle, demo, run, or intervention (a person has control after an alert)."""
        job = self._job
        if job is not None and getattr(job.runner, "in_handover", False):
            return "intervention"
        return self.mode

    def _h_status(self, args: dict, peer: PeerInfo) -> dict:
        loop = self.loop
        state = loop.last_state if loop else None
        return {
            "status": self._status_text,
            "mode": self.current_mode,
            "ready": self.ready.is_set(),
            "robot": self.config.robot.url,
            "latched": loop.safety.latched if loop else None,
            "loop": loop_health(loop),
            "state": state.to_dict() if state else None,
            "job": {"kind": self._job.kind, "args": self._job.request.to_json()} if self._job else None,
            "seat": self.server.seat_holder.describe()
            if self.server and self.server.seat_holder
            else (self.server.outside_seat_holder if self.server else None),
            "live": (
                {"url": self.live.url, "teleop": self.live.allow_teleop, "rate_hz": self.live.rate_hz}
                if self.live is not None
                else None
            ),
            "fleet": (
                {"robot": self.fleet.robot, **self.fleet.status()["fleet"]}
                if self.fleet is not None
                else {"error": self.fleet_error}
                if self.fleet_error
                else None
            ),
            "pid": os.getpid(),
        }

    def _submit(self, kind: str, request, wait: bool) -> dict:
        if not self.ready.is_set():
            raise RuntimeError(f"not ready: {self._status_text}")
        if self._job is not None or not self._jobs.empty():
            raise RuntimeError(f"busy with a {self._job.kind if self._job else 'queued'} job; `scoutctl stop` ends it")
        job = Job(kind, request, threading.Event())
        self._jobs.put(job)
        if not wait:
            return {"queued": kind}
        job.done.wait()
        if job.error:
            raise RuntimeError(job.error)
        return job.result or {}

    @staticmethod
    def _wait(args: dict) -> bool:
        wait = args.pop("wait", True)
        if not isinstance(wait, bool):
            raise RequestError("wait", f"must be boolean, got {wait!r}")
        return wait

    def _h_demo(self, args: dict, peer: PeerInfo) -> dict:
        args = dict(args)
        wait = self._wait(args)
        request = DemoRequest.from_json(args, only=DemoRequest.SOCKET_FIELDS)
        if request.input is not None:
            self._check_input(request.input)  # refused now, not after job_started
        return self._submit("demo", request, wait)

    def _check_input(self, name: str) -> None:
        """Refuse an input the daemon cannot drive with (``_handover_source``'s choices)."""
        if name in ("gamepad", "socket"):
            return
        if name == "foxglove":
            if self.live is None or not self.live.allow_teleop:
                raise RequestError(
                    "input",
                    "foxglove drives through the live view: set [live] enabled = true and "
                    "allow_teleop = true in scoutd.toml, or choose another input",
                )
            return
        raise RequestError(
            "input",
            f"the daemon has no terminal for {name!r} input; use a gamepad on the robot "
            "or `scoutctl demo --input keyboard`, which drives through the driver's seat",
        )

    def _h_run(self, args: dict, peer: PeerInfo) -> dict:
        args = dict(args)
        wait = self._wait(args)
        if "model" not in args:
            raise RequestError("model", "run needs a model path")
        if isinstance(args["model"], str) and "/" not in args["model"]:
            # A bare name is a model in this robot's models/ (e.g. one the fleet installed).
            args["model"] = installed_model(self.data.models, args["model"])
        args.setdefault("on_alert", self.config.monitor.on_alert)
        return self._submit("run", RunRequest.from_json(args, only=RunRequest.SOCKET_FIELDS), wait)

    def _h_train(self, args: dict, peer: PeerInfo) -> dict:
        from scoutd.jobs.learning import run_training
        from scoutd.learning.bundle import BUNDLE_SUFFIX

        args = dict(args)
        if not args.get("files"):
            args["files"] = [str(p) for p in sorted(self.data.demos.glob("*.mcap"))]
        args["out"] = str(args.get("out") or self.data.models / f"model{BUNDLE_SUFFIX}")
        request = TrainRequest.from_json(args, only=TrainRequest.SOCKET_FIELDS)
        outcome = run_training(request, progress=False)
        return outcome.to_json()

    def _h_requests(self, args: dict, peer: PeerInfo) -> list:
        from scoutd.runtime.requests import RequestsLog

        read = RequestsLog(self.data.requests).read(open_only=not args.get("all"))
        note = read.unreadable_note(self.data.requests)
        if note:
            log.warning(kv(event="requests_unreadable_lines", detail=note))
        return [{k: v for k, v in e.items() if k != "sensor_history"} for e in read.entries]

    def _h_teleop(self, args: dict, peer: PeerInfo) -> dict:
        try:
            message = TeleopMessage.from_json(args)
        except RequestError:
            # a message no stick could send: the robot stops, as if the stick were let go
            self._teleop.push(JoystickInput(0.0, 0.0, False, False, frozenset(), True))
            raise
        self._teleop.push(message.joystick())
        return {"ok": True}

    def _seat_changed(self, holder: PeerInfo | None, reason: str) -> None:
        if holder is None:
            # The driver left: whatever they were doing, the robot stops.
            self._teleop.push(JoystickInput(0.0, 0.0, False, False, frozenset(), True))
            log.info(kv(event="seat_released", reason=reason))


def main(argv: list[str] | None = None) -> int:
    import argparse

    from scoutd.service.config import DEFAULT_CONFIG_PATH, ConfigError, load_config
    from scoutd.service.logfmt import setup_logging
    from scoutd.version import software_version

    parser = argparse.ArgumentParser(
        prog="scoutd",
        description="The Super Scout runtime daemon.",
        epilog="example: scoutd --config /etc/scoutd/scoutd.toml",
    )
    parser.add_argument("--config", default=DEFAULT_CONFIG_PATH, help="configuration file (default %(default)s)")
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {software_version()}",
        help="print the software version and exit",
    )
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"scoutd: {exc}", file=__import__("sys").stderr)
        return 2
    setup_logging(config.log.level)
    try:
        return Daemon(config).run()
    except (ControlSocketError, ScoutError, OSError, DaemonStartError) as exc:
        print(f"scoutd: {exc}", file=__import__("sys").stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
