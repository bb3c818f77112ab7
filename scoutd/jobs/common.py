"""What every job and both front ends share: the vocabularies, session file names, the torch
check, and choosing and opening a robot.

Owns: ``TASKS`` and their default worlds, ``ON_ALERT``, ``new_session_path``,
``writable_folder`` (a folder outputs will go to, made and tried before the first is written),
``require_torch``, ``RobotChoice`` (the robot options of a verb, turned into a URL) and
``make_input_source`` (who drives: a gamepad, the keyboard or the scripted demonstrator). Must
never: print, parse arguments, or decide motion.
"""

from __future__ import annotations

import importlib.util
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from scoutd.jobs.request import JobRequest, RequestError, check_at_least, check_choice
from scoutd.robot import DEFAULT_WORLD, sim_url

if TYPE_CHECKING:
    from scoutd.robot import RobotHandle
    from scoutd.runtime.loop import ControlLoop, Listener

#: What an on-line monitor alert does during a run (the daemon's [monitor] section too).
ON_ALERT = ("stop", "slow", "continue")
#: The tasks a demonstration or run can be about, and the emulated world each one defaults to.
TASKS = ("wall-follow-left", "midline")
DEFAULT_WORLD_FOR_TASK = {"wall-follow-left": "straight-wall", "midline": "hallway"}
#: Who can drive a demonstration or a hand-over from the command line.
INPUTS = ("gamepad", "keyboard", "scripted")
#: Foxglove's Teleop panel through the live view (a demonstration only: it needs the view).
BROWSER_INPUT = "foxglove"
#: What to install for the jobs that train (the robot's base install has no torch).
TRAIN_EXTRA_HINT = "pip install 'superscout[train]'"


def new_session_path(out_dir: Path, stem: str, suffix: str = ".mcap") -> Path:
    """A fresh ``<stem>-<date>-<time>[-n]<suffix>`` in ``out_dir`` (created if missing)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    base = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = out_dir / f"{base}{suffix}"
    n = 1
    while path.exists():
        n += 1
        path = out_dir / f"{base}-{n}{suffix}"
    return path


def writable_folder(folder: str | Path, what: str, *, make: bool = True) -> Path:
    """``folder``, made if missing (with ``make``) and tried by creating and removing a file in it,
    so that a job refuses before writing its first output rather than after; ``what`` names
    what goes there ("the figures (--plot)"). A folder this made is removed again on refusal.
    (``scoutd.outputs.check_output_folder`` is the check with no side effect, made earlier.)

    Raises:
        OutputRefusedError: one line naming the folder, why and what to do.
    """
    from scoutd.outputs import OutputRefusedError

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputRefusedError(f"{folder} is a file, not a folder; give a folder for {what}")
    made = [p for p in (folder, *folder.parents) if not p.exists()] if make else []
    doing = "make"
    try:
        if made:
            folder.mkdir(parents=True, exist_ok=True)
        doing = "write in"
        with tempfile.TemporaryFile(dir=folder, prefix=".scoutd-try-"):
            pass
    except OSError as exc:
        for created in made:  # deepest first
            try:
                created.rmdir()
            except OSError:
                break
        raise OutputRefusedError(
            f"{folder}: cannot {doing} this folder for {what}: {exc.strerror or exc}; nothing was "
            "written, give a folder you can write to"
        ) from None
    return folder


def require_torch(verb: str) -> None:
    """Refuse, before any work starts, a job that trains where torch is not installed.

    Raises:
        LearningError: torch is missing, with the command that adds it.
    """
    from scoutd.learning.errors import LearningError

    if importlib.util.find_spec("torch") is None:
        raise LearningError(
            f"training needs torch, which this install does not have: "
            f"{TRAIN_EXTRA_HINT} (running a model on the robot needs only the base install)"
        )
    try:
        import torch  # noqa: F401 - only whether it imports
    except Exception as exc:  # noqa: BLE001 - a broken install raises anything (OSError, ImportError, ...)
        raise LearningError(
            f"training needs torch, which is installed but does not import ({type(exc).__name__}: {exc}); "
            f"reinstall it: {TRAIN_EXTRA_HINT}"
        ) from None


@dataclass(frozen=True)
class RobotChoice(JobRequest):
    """Which robot a job opens: a real one at ``robot``, or the emulator in ``world``."""

    robot: str | None = None
    sim: bool = False
    #: None: the task's world (DEFAULT_WORLD_FOR_TASK), else DEFAULT_WORLD.
    world: str | None = None
    seed: int = 0
    realtime: bool = False
    drive: str = "serial"

    def validate(self) -> None:
        check_choice("drive", self.drive, ("serial", "odrive-can"))
        check_at_least("seed", self.seed, 0)
        if self.robot is not None and not self.robot.strip():
            raise RequestError("--robot", "is empty; give the robot's serial device or URL, or --sim")

    def world_for(self, task: str | None) -> str:
        if self.world is not None:
            return self.world
        return DEFAULT_WORLD_FOR_TASK.get(task, DEFAULT_WORLD) if task else DEFAULT_WORLD

    def url(self, task: str | None = None) -> str:
        """The URL ``open_robot`` takes. Raises RequestError for options that contradict."""
        if self.robot and self.sim:
            raise RequestError("--sim", "give either --robot URL or --sim, not both")
        if self.robot:
            if self.drive != "serial":
                raise RequestError(
                    "--drive",
                    "odrive-can on a real robot needs the CAN wheel settings of "
                    'scoutd.toml\'s [drive] table; run scoutd with drive.kind = "odrive-can", or use --sim',
                )
            for option, given in (("--world", self.world is not None), ("--realtime", self.realtime)):
                if given:
                    raise RequestError(
                        option, "applies to the emulated robot only (--sim); a real robot drives in the real world"
                    )
            return self.robot
        return sim_url(self.world_for(task), seed=self.seed, virtual=not self.realtime, drive=self.drive)


def _other_inputs(option: str, failed: str, simulated: bool) -> str:
    """The inputs that can drive this robot instead of ``failed``, as the user types them."""
    others = [name for name in ("gamepad", "keyboard") + (("scripted",) if simulated else ()) if name != failed]
    return " or ".join(f"{option} {name}" for name in others)


@dataclass(frozen=True)
class InputSource:
    """A command source for a person (or the scripted demonstrator), and what goes with it."""

    source: Any
    #: Repositions the emulated robot before each episode (None on a real robot).
    reset_hook: Any = None
    #: A line the person driving must read first (the keyboard's keys), or None.
    notice: str | None = None


def make_input_source(
    input_name: str,
    robot,
    *,
    world_name: str,
    task: str,
    seed: int = 0,
    device: str | None = None,
    option: str = "--input",
    live_view=None,
) -> InputSource:
    """The command source for ``input_name`` on ``robot``.

    ``option`` is how the verb spells the choice (``--input`` for demo, ``--handover`` for run),
    so every hint names an option the user can type into the same command and have accepted.
    ``live_view`` (a started ``LiveView``) is where ``foxglove`` input comes from.

    Raises:
        RequestError: the input cannot drive this robot (with the inputs that can).
    """
    from firmware_proto.errors import LinkError
    from scoutd.runtime.sources import ScriptedSource, TeleopSource

    check_choice(option.lstrip("-"), input_name, (*INPUTS, BROWSER_INPUT) if live_view is not None else INPUTS)
    notice = None
    if input_name == BROWSER_INPUT:
        if not live_view.allow_teleop:
            raise RequestError(
                option,
                f"{BROWSER_INPUT} needs teleop allowed on the live view "
                "([live] allow_teleop = true); or choose another input",
            )
        source = live_view.teleop
        notice = (
            f"drive from Foxglove's Teleop panel on {live_view.url} (topic /cmd_vel); the stream is the "
            "deadman: 0.5 s without a message stops the robot"
        )
    elif input_name == "scripted":
        if not robot.simulated:
            raise RequestError(
                option,
                f"scripted drives the simulated robot only; use --sim instead of --robot, "
                f"or {_other_inputs(option, 'scripted', False)}",
            )
        from sim_backend.demonstrators import make_demonstrator
        from sim_backend.world import Pose, World

        world = World.load(world_name)
        if task not in world.tasks:
            raise RequestError(
                "--world",
                f"world {world_name!r} has no {task!r} task (it has: "
                f"{', '.join(sorted(world.tasks))}); choose another --world or --task",
            )
        source = ScriptedSource(
            lambda n: make_demonstrator(task, world, seed * 1000 + n), lambda: Pose(*robot.true_pose())
        )
    else:
        try:
            if input_name == "gamepad":
                from drivers.joystick import Gamepad

                source = TeleopSource(Gamepad(device=device))
            else:
                from drivers.keyboard import KEY_HELP, TerminalKeyboard

                source = TeleopSource(TerminalKeyboard())
                notice = KEY_HELP
        except LinkError as exc:
            raise RequestError(option, f"{exc}; or use {_other_inputs(option, input_name, robot.simulated)}") from exc
    reset_hook = None
    if robot.simulated:
        from sim_backend.world import World

        start = World.load(world_name).task_start(task)

        def reset_hook(episode: int) -> None:
            robot.sim.robot.place(start)

    return InputSource(source, reset_hook, notice)


def own_loop(robot: RobotHandle, rate_hz: float, tick_listeners: Iterable[Listener] = ()) -> ControlLoop:
    """A control loop of a job's own on ``robot``: a fresh safety layer, the robot's clock, the
    odometry zeroed when it connects, and ``tick_listeners`` attached."""
    from scoutd.runtime.loop import ConnectSettings, ControlLoop
    from scoutd.runtime.safety import SafetyLayer

    loop = ControlLoop(
        robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=robot.clock, connect=ConnectSettings(zero_odometry=True)
    )
    for tick_listener in tick_listeners:
        loop.add_listener(tick_listener)
    return loop
