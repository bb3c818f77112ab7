"""The demonstration job: record a session of episodes of someone driving, on any loop.

Owns: ``DemoRequest`` (every option of a demonstration and its default), the one place a
session is set up (its metadata, recorder and listener, ``DemoJob``) for both ``scoutctl demo``
and the daemon, ``record_session`` (the same on a robot handle with a loop of its own), and
``DemoResult``. Must never: print, choose the robot, or decide motion (the source does).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from scoutd.jobs.common import BROWSER_INPUT, INPUTS, TASKS, new_session_path, own_loop
from scoutd.jobs.events import Listeners
from scoutd.jobs.live import DEFAULT_LIVE, check_live, live_robot_choice, open_live_view
from scoutd.jobs.request import (
    JobRequest,
    check_at_least,
    check_choice,
    check_rate,
    check_seconds,
)
from scoutd.runtime.demo import DemoPlan, DemoSession, EpisodeReport, RecordingListener
from scoutd.runtime.loop import WIRE_LIMIT_HZ, ControlLoop
from scoutd.runtime.recorder import Recorder, default_robot_id
from scoutd.version import software_version

#: ``foxglove``: the Teleop panel of a viewer of the live view; ``socket``: the client holding
#: the daemon's driver's seat drives (daemon only).
DEMO_INPUTS = (*INPUTS, BROWSER_INPUT, "socket")


@dataclass(frozen=True)
class DemoRequest(JobRequest):
    """One demonstration session."""

    task: str = "wall-follow-left"
    #: None: scripted on the emulator, the gamepad on a robot (the daemon: the driver's seat when
    #: someone holds it, else its [teleop] input).
    input: str | None = None
    device: str | None = None
    episodes: int = 3
    episode_time: float = 40.0
    reset_time: float = 3.0
    rate: float = 10.0
    #: None: DATA/demos (the daemon: its state directory's demos/).
    out: str | None = None
    #: ADDR:PORT to serve the Foxglove live view on; None: none, except that ``foxglove`` input
    #: implies DEFAULT_LIVE (the daemon serves its own view, from its [live] section).
    live: str | None = None

    SOCKET_FIELDS: ClassVar[tuple[str, ...]] = ("task", "input", "episodes", "episode_time", "reset_time")

    def validate(self) -> None:
        check_choice("task", self.task, TASKS)
        if self.input is not None:
            check_choice("input", self.input, DEMO_INPUTS)
        check_at_least("episodes", self.episodes, 1)
        check_seconds("episode_time", self.episode_time)
        check_seconds("reset_time", self.reset_time, zero_allowed=True)
        check_rate("rate", self.rate, WIRE_LIMIT_HZ)
        check_live(self.live)

    def plan(self) -> DemoPlan:
        return DemoPlan(episodes=self.episodes, episode_time_s=self.episode_time, reset_time_s=self.reset_time)


@dataclass(frozen=True)
class DemoResult:
    file: Path
    episodes: tuple[EpisodeReport, ...]
    stopped_by_user: bool

    def to_json(self) -> dict[str, Any]:
        return {
            "file": str(self.file),
            "episodes": [dict(r.__dict__) for r in self.episodes],
            "stopped_by_user": self.stopped_by_user,
        }


class SessionInterrupted(KeyboardInterrupt):
    """Ctrl-C ended a recording session: the robot is stopped, the file closed, the cut episode
    marked "interrupted". ``path`` is the recording, ``reports`` its episodes."""

    def __init__(self, path: Path, reports: list[EpisodeReport]) -> None:
        super().__init__(str(path))
        self.path = path
        self.reports = reports


def session_meta(
    loop: ControlLoop,
    *,
    robot_url: str,
    simulated: bool,
    world_name: str | None,
    task: str | None,
    input_name: str,
    configuration: dict | None = None,
    robot_id: str | None = None,
    **extra: Any,
) -> dict:
    """What a recording says about how it was made (docs/recording.md), for sessions and hand-overs.

    ``robot_id`` is the robot's name in the fleet (default: the host name), so recordings pooled
    from several robots can be told apart."""
    connect = loop.connect_settings
    return {
        "robot": {
            "id": robot_id or default_robot_id(),
            "url": robot_url,
            "simulated": simulated,
            "world": world_name if simulated else None,
        },
        "firmware": {"watchdog_s": connect.watchdog_s, "baud": 38400},
        "sonar": {"order": list(connect.sonar_order), "rate_4ms": connect.sonar_rate_4ms},
        "loop_rate_hz": loop.rate_hz,
        "task": task,
        "input": input_name,
        "software_version": software_version(),
        "configuration": configuration or {},
        **extra,
    }


class DemoJob:
    """One session on ``loop`` with ``source`` driving, recorded into a new file in ``out_dir``."""

    def __init__(
        self,
        request: DemoRequest,
        loop: ControlLoop,
        source,
        *,
        out_dir: Path,
        meta: dict,
        reset_hook=None,
        manage_loop: bool = True,
        listeners: Listeners | None = None,
    ) -> None:
        self.request = request
        self.listeners = listeners or Listeners()
        self.path = new_session_path(out_dir, request.task)
        recorder = Recorder(self.path, meta, clock=loop.clock.now)
        self.session = DemoSession(
            loop,
            source,
            RecordingListener(recorder),
            request.plan(),
            reset_hook=reset_hook,
            on_status=lambda text: self.listeners.emit("progress", text),
            manage_loop=manage_loop,
        )

    def cancel(self) -> None:
        """End the session after the current tick (thread-safe)."""
        self.session.cancel()

    def run(self) -> DemoResult:
        """Raises SessionInterrupted on Ctrl-C (the file closed, the cut episode marked)."""
        try:
            reports = self.session.run()
        except KeyboardInterrupt:
            raise SessionInterrupted(self.path, self.session.reports) from None
        kept = 0
        for r in reports:
            # numbered as the status line numbers them: from 1, a re-recorded attempt keeps its number
            if r.status == "discarded":
                self.listeners.emit(
                    "episode",
                    f"episode {kept + 1}/{self.request.episodes}: discarded (re-recorded)",
                    episode=r.episode,
                    status=r.status,
                )
                continue
            kept += 1
            self.listeners.emit(
                "episode",
                f"episode {kept}/{self.request.episodes}: {r.status}, {r.steps} steps, {r.duration_s:.1f} s, "
                f"{r.stats.get('loop_rate_hz', 0):.1f} Hz, {r.stats.get('late_ticks', 0)} late ticks, "
                f"{r.stats.get('safety_events', 0)} safety events",
                episode=r.episode,
                status=r.status,
                steps=r.steps,
            )
        return DemoResult(self.path, tuple(reports), self.session.stopped_by_user)


def record_session(
    robot,
    source,
    request: DemoRequest,
    *,
    out_dir: Path,
    input_name: str,
    world_name: str | None,
    reset_hook=None,
    configuration: dict | None = None,
    listeners: Listeners | None = None,
    tick_listeners=(),
) -> DemoResult:
    """One session on ``robot`` with a control loop of its own (odometry zeroed at the start)."""
    loop = own_loop(robot, request.rate, tick_listeners)
    meta = session_meta(
        loop,
        robot_url=robot.url,
        simulated=robot.simulated,
        world_name=world_name,
        task=request.task,
        input_name=input_name,
        configuration=configuration,
    )
    job = DemoJob(request, loop, source, out_dir=out_dir, meta=meta, reset_hook=reset_hook, listeners=listeners)
    return job.run()


def record_demonstrations(
    request: DemoRequest, choice, *, data, configuration: dict | None = None, listeners: Listeners | None = None
) -> DemoResult:
    """``scoutctl demo``: open the chosen robot, pick who drives, record one session, close.

    ``foxglove`` input serves the live view (``request.live``, else DEFAULT_LIVE) with teleop
    allowed: choosing it on the command line is the explicit allow.

    Raises:
        RequestError: the input cannot drive this robot; LiveViewError: the live view cannot
        listen (before the robot moves); SessionInterrupted on Ctrl-C.
    """
    from dataclasses import replace

    from scoutd.jobs.common import make_input_source
    from scoutd.jobs.request import RequestError
    from scoutd.outputs import check_output_folder
    from scoutd.robot import open_robot

    listeners = listeners or Listeners()
    if request.input == "socket":
        raise RequestError("--input", "socket is the daemon's driver's seat; choose gamepad, keyboard or scripted")
    if request.out:
        check_output_folder(request.out, "--out")  # before the robot moves
    input_name = request.input or ("scripted" if not choice.robot else "gamepad")
    live = request.live or (DEFAULT_LIVE if input_name == BROWSER_INPUT else None)
    world_name = choice.world_for(request.task)
    if not (input_name == "scripted" and not choice.realtime) and not choice.robot:
        choice = replace(choice, realtime=True)  # a person drives the emulator in real time
    choice = live_robot_choice(choice, live)
    robot = open_robot(choice.url(request.task))
    view = None
    try:
        if live is not None:
            view = open_live_view(
                live, robot, task=request.task, allow_teleop=input_name == BROWSER_INPUT, listeners=listeners
            )
        chosen = make_input_source(
            input_name,
            robot,
            world_name=world_name,
            task=request.task,
            seed=choice.seed,
            device=request.device,
            live_view=view,
        )
        if chosen.notice:
            listeners.emit("notice", chosen.notice)
        out_dir = Path(request.out) if request.out else data.demos
        return record_session(
            robot,
            chosen.source,
            request,
            out_dir=out_dir,
            input_name=input_name,
            world_name=world_name,
            reset_hook=chosen.reset_hook,
            configuration=configuration,
            listeners=listeners,
            tick_listeners=[view] if view is not None else [],
        )
    finally:
        if view is not None:
            view.stop()
        robot.close()
