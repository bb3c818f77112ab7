"""``scoutctl``: the user's front door.

Owns: argument parsing, composing the pieces for each verb (robot, loop, sources, listeners),
the live status line and the one-sentence error messages. Must never: hold logic that belongs
to a layer below (protocol, driver, safety, learning); a verb that grows past wiring gets its
own module.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import textwrap
import time
from pathlib import Path
from collections.abc import Callable

from firmware_proto.errors import LinkError, ScoutError
from firmware_proto.state import ScoutState

from scoutd.outputs import check_output, is_kind
from scoutd.robot import DEFAULT_WORLD, open_robot, sim_url
from scoutd.runtime.demo import DemoPlan, DemoSession, EpisodeReport, RecordingListener
from scoutd.runtime.loop import WIRE_LIMIT_HZ, ConnectSettings, ControlLoop, Tick
from scoutd.runtime.recorder import Recorder
from scoutd.runtime.route import Leg, RouteSource
from scoutd.runtime.safety import SafetyLayer
from scoutd.runtime.sources import ScriptedSource, TeleopSource
from scoutd.userdata import DataLayout, data_layout
from scoutd.verbs.arguments import (non_negative_int, non_negative_seconds, positive_int, positive_seconds,
                                    rate_hz)
from scoutd.verbs.helpers import ON_ALERT, lazy, new_session_path, require_torch, software_version

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


class CliError(Exception):
    """A user-facing failure: the message is one sentence saying what to do."""


def layout(args: argparse.Namespace) -> DataLayout:
    """Where this invocation's default paths are: under --state-dir, or the user data directory."""
    return data_layout(getattr(args, "state_dir", None))


class SessionInterrupted(KeyboardInterrupt):
    """Ctrl-C ended a recording session: the robot is stopped, the file closed, the cut episode
    marked "interrupted". ``path`` is the recording, ``reports`` its episodes."""

    def __init__(self, path: Path, reports: list[EpisodeReport]) -> None:
        super().__init__(str(path))
        self.path = path
        self.reports = reports


def _add_robot_options(p: argparse.ArgumentParser, *, world_from_task: bool = False) -> None:
    """The robot group; ``world_from_task``: the verb's --world defaults to its task's world."""
    g = p.add_argument_group("robot")
    g.add_argument("--robot", metavar="URL", help="serial device or pyserial URL of a real robot "
                   "(/dev/ttyS0, /dev/scout, socket://host:port, or an emulator pty such as /tmp/scout)")
    g.add_argument("--sim", action="store_true", help="use the in-process emulated robot (the default when --robot is not given)")
    world_default = (", ".join(f"{w} for {t}" for t, w in DEFAULT_WORLD_FOR_TASK.items()) if world_from_task
                     else DEFAULT_WORLD)
    g.add_argument("--world", default=None if world_from_task else DEFAULT_WORLD,
                   help=f"world of the emulated robot: a shipped name or a map file (default {world_default})")
    g.add_argument("--seed", type=int, default=0, help="seed of the simulation and of anything random (default %(default)s)")
    g.add_argument("--realtime", action="store_true", help="run the emulated robot in real time instead of virtual time")
    g.add_argument("--drive", choices=("serial", "odrive-can"), default="serial",
                   help="what drives the wheels: the Scout controller (serial, default) or ODrive CAN controllers "
                        "of a retrofitted Scout (odrive-can; with --sim the emulator gets emulated ones)")


def _robot_url(args: argparse.Namespace) -> str:
    drive = getattr(args, "drive", "serial")  # verbs composed in code (quickstart) need not say
    if args.robot and args.sim:
        raise CliError("give either --robot URL or --sim, not both")
    if args.robot:
        if drive != "serial":
            raise CliError("--drive odrive-can on a real robot needs the CAN wheel settings of scoutd.toml's [drive] "
                           "table; run scoutd with drive.kind = \"odrive-can\", or use --sim")
        return args.robot
    return sim_url(args.world, seed=args.seed, virtual=not args.realtime, drive=drive)


def heading_deg(heading_rad: float) -> float:
    """A heading as people read it next to another: degrees in -180..180, counter-clockwise positive."""
    return math.degrees(math.remainder(heading_rad, 2.0 * math.pi))


def _fmt_pose(x_m: float, y_m: float, heading_rad: float) -> str:
    return f"x={x_m:+.3f} m y={y_m:+.3f} m heading={heading_deg(heading_rad):+6.1f} deg"


def _fmt_state(state: ScoutState | None) -> str:
    if state is None:
        return "no state (link down)"
    nearest = min(state.sonar_ranges_in)
    return (f"odometry {_fmt_pose(state.x_m, state.y_m, state.heading_rad)} "
            f"wheels R={state.right_wheel_speed:+4d} L={state.left_wheel_speed:+4d} (0.1 in/s) "
            f"nearest sonar={nearest} in bumper={state.bumper:#x} battery={state.motor_voltage_v:.2f} V")


def _fmt_counters(counters) -> str:
    return ", ".join(f"{name.replace('_', ' ')} {value}" for name, value in vars(counters).items())


# -- drive ----------------------------------------------------------------------------------
DEFAULT_ROUTE = [
    Leg("forward 1 m", 5.0, 0.2, 0.0),
    Leg("turn right 90 deg", math.pi / 2 / 0.5, 0.0, -0.5),
    Leg("forward 0.5 m", 2.5, 0.2, 0.0),
    Leg("settle", 1.0, 0.0, 0.0),
]


def cmd_drive(args: argparse.Namespace) -> int:
    url = _robot_url(args)
    robot = open_robot(url)
    report = []
    try:
        route = RouteSource(DEFAULT_ROUTE)
        loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=args.rate, clock=robot.clock,
                           connect=ConnectSettings(zero_odometry=True))
        loop.set_source(route)
        last_leg = {"name": None}

        def on_tick(tick: Tick) -> None:
            leg = tick.annotations.get("leg")
            if args.verbose and not args.json:
                late = f" ({tick.skipped_before} ticks skipped before)" if tick.skipped_before else ""
                print(f"  tick {tick.index:4d} t={tick.host_monotonic_s:7.2f} s {leg or '-':<18} cmd R,L={tick.command} "
                      f"{_fmt_state(tick.state)}{late}")
            if leg != last_leg["name"]:
                if last_leg["name"] is not None:
                    entry = {"leg": last_leg["name"], "state": tick.state.to_dict() if tick.state else None,
                             "true_pose": robot.true_pose()}
                    report.append(entry)
                    if not args.json:
                        truth = ""
                        if entry["true_pose"]:
                            truth = f"\n    true pose (simulation, world frame) {_fmt_pose(*entry['true_pose'])}"
                        print(f"after {last_leg['name']:<18} {_fmt_state(tick.state)}{truth}")
                last_leg["name"] = leg

        loop.add_listener(type("Printer", (), {"on_tick": staticmethod(on_tick)})())
        if not args.json:
            print(f"driving a {route.duration_s:.1f} s route on {'the emulated robot' if robot.simulated else url}; "
                  "odometry starts at 0 where the route starts, headings in degrees, counter-clockwise positive")
        loop.run(duration_s=route.duration_s + 0.5)
        counters = robot.driver.counters
        summary = {"url": url, "simulated": robot.simulated, "legs": report, "ticks": loop.stats.ticks,
                   "late_ticks": loop.stats.late_ticks, "link": counters.__dict__}
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            print(f"{loop.stats.ticks} ticks, {loop.stats.late_ticks} late; link: {counters.frames} replies, "
                  f"{counters.bad_frames} bad frames, {counters.timeouts} timeouts")
            if args.verbose:
                print("link counters: " + _fmt_counters(counters))
    finally:
        robot.close()
    return EXIT_OK


# -- demo -----------------------------------------------------------------------------------
TASKS = ("wall-follow-left", "midline")
DEFAULT_WORLD_FOR_TASK = {"wall-follow-left": "straight-wall", "midline": "hallway"}


class StatusLine:
    """One updating line on a terminal; silent when standard error is not a terminal."""

    def __init__(self, stream=sys.stderr, enabled: bool | None = None) -> None:
        self.stream = stream
        self.enabled = stream.isatty() if enabled is None else enabled
        self._last = 0.0

    def __call__(self, text: str) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        self.stream.write("\r" + text[:160].ljust(160))
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _other_inputs(option: str, failed: str, simulated: bool) -> str:
    """The inputs that can drive this robot instead of ``failed``, as the user types them."""
    others = [name for name in ("gamepad", "keyboard") + (("scripted",) if simulated else ()) if name != failed]
    return " or ".join(f"{option} {name}" for name in others)


def _make_input_source(args: argparse.Namespace, robot, world_name: str, *, option: str = "--input"):
    """The command source for ``args.input``, and the sim reset hook (None on a real robot).

    ``option`` is how the verb spells the choice (``--input`` for demo, ``--handover`` for run),
    so every hint names an option the user can type into the same command and have accepted.
    """
    if args.input == "scripted":
        if not robot.simulated:
            raise CliError(f"{option} scripted drives the simulated robot only; use --sim instead of --robot, "
                           f"or {_other_inputs(option, 'scripted', False)}")
        from sim_backend.demonstrators import make_demonstrator
        from sim_backend.world import Pose, World

        world = World.load(world_name)
        if args.task not in world.tasks:
            raise CliError(f"world {world_name!r} has no {args.task!r} task (it has: {', '.join(sorted(world.tasks))}); "
                           f"choose another --world or --task")
        source = ScriptedSource(lambda n: make_demonstrator(args.task, world, args.seed * 1000 + n),
                                lambda: Pose(*robot.true_pose()))
    else:
        try:
            if args.input == "gamepad":
                from drivers.joystick import Gamepad

                source = TeleopSource(Gamepad(device=args.device))
            else:
                from drivers.keyboard import KEY_HELP, TerminalKeyboard

                source = TeleopSource(TerminalKeyboard())
                print(KEY_HELP, file=sys.stderr, flush=True)
        except LinkError as exc:
            raise CliError(f"{exc}; or use {_other_inputs(option, args.input, robot.simulated)}") from exc
    reset_hook = None
    if robot.simulated:
        from sim_backend.world import World

        start = World.load(world_name).task_start(args.task)

        def reset_hook(episode: int) -> None:
            robot.sim.robot.place(start)
    return source, reset_hook


def record_session(robot, source, plan: DemoPlan, *, out_dir: Path, task: str, input_name: str, rate_hz: float,
                   world_name: str | None, reset_hook=None, on_status=None, configuration: dict | None = None):
    """Record one demonstration session on ``robot``; returns (path, episode reports, session)."""
    connect = ConnectSettings(zero_odometry=True)
    loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=robot.clock, connect=connect)
    path = new_session_path(out_dir, task)
    meta = {
        "robot": {"url": robot.url, "simulated": robot.simulated, "world": world_name if robot.simulated else None},
        "firmware": {"watchdog_s": connect.watchdog_s, "baud": 38400},
        "sonar": {"order": list(connect.sonar_order), "rate_4ms": connect.sonar_rate_4ms},
        "loop_rate_hz": rate_hz, "task": task, "input": input_name,
        "software_version": software_version(),
        "configuration": configuration or {},
    }
    recorder = Recorder(path, meta, clock=robot.clock.now)
    session = DemoSession(loop, source, RecordingListener(recorder), plan, reset_hook=reset_hook, on_status=on_status)
    try:
        reports = session.run()
    except KeyboardInterrupt:
        raise SessionInterrupted(path, session.reports) from None
    return path, reports, session


def cmd_demo(args: argparse.Namespace) -> int:
    if args.task not in TASKS:
        raise CliError(f"unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    if args.input is None:
        args.input = "scripted" if not args.robot else "gamepad"
    world_name = args.world or DEFAULT_WORLD_FOR_TASK[args.task]
    args.world = world_name
    if args.input == "scripted" and not args.realtime:
        url = _robot_url(args)
    else:
        args.realtime = True if not args.robot else args.realtime
        url = _robot_url(args)
    plan = DemoPlan(episodes=args.episodes, episode_time_s=args.episode_time, reset_time_s=args.reset_time)
    out_dir = Path(args.out) if args.out else layout(args).demos
    robot = open_robot(url)
    try:
        source, reset_hook = _make_input_source(args, robot, world_name)
        status = StatusLine()
        try:
            path, reports, session = record_session(
                robot, source, plan, out_dir=out_dir, task=args.task, input_name=args.input,
                rate_hz=args.rate, world_name=world_name, reset_hook=reset_hook, on_status=status,
                configuration={k: v for k, v in vars(args).items() if k != "func"})
        finally:
            status.done()
    except SessionInterrupted as cut:
        cut_short = [r for r in cut.reports if r.status == "interrupted"]
        marked = "".join(f"; episode {r.episode} ({r.steps} steps) is marked interrupted" for r in cut_short)
        print(f"scoutctl demo: interrupted; the robot was stopped and {cut.path} closed{marked}", file=sys.stderr)
        return 130
    finally:
        robot.close()
    summary = {"file": str(path), "episodes": [r.__dict__ for r in reports], "stopped_by_user": session.stopped_by_user}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        kept = 0
        for r in reports:
            # numbered as the status line numbers them: from 1, a re-recorded attempt keeps its number
            if r.status == "discarded":
                print(f"episode {kept + 1}/{plan.episodes}: discarded (re-recorded)")
                continue
            kept += 1
            rate = r.stats.get("loop_rate_hz", 0)
            print(f"episode {kept}/{plan.episodes}: {r.status}, {r.steps} steps, {r.duration_s:.1f} s, {rate:.1f} Hz, "
                  f"{r.stats.get('late_ticks', 0)} late ticks, {r.stats.get('safety_events', 0)} safety events")
        print(f"recorded {path}")
    return EXIT_OK


# -- demos ----------------------------------------------------------------------------------
def _torn_note(s: dict) -> str:
    """How ``demos show``/``list`` say a file is torn, and where its complete copy is."""
    if not s["torn"]:
        return ""
    copy = f"; recovered copy: {s['recovered_path']}" if s["recovered_path"] else \
        f"; `scoutctl demos recover {s['path']}` writes a complete copy"
    return f" (torn at byte {s['torn_at_byte']}: a crash cut it; {s['totals']['steps']} steps readable{copy})"


def _episode_counts(s: dict) -> str:
    t = s["totals"]
    cut = [f"{t[key]} {word}" for key, word in (("interrupted_episodes", "interrupted"),
                                                 ("discarded_episodes", "discarded")) if t[key]]
    return f"{t['episodes']} episodes" + (f" ({', '.join(cut)})" if cut else "")


def cmd_demos(args: argparse.Namespace) -> int:
    from scoutd.runtime import recording

    if args.demos_verb == "list":
        directory = Path(args.dir) if args.dir else layout(args).demos
        paths = recording.list_recordings(directory)
        listed, unreadable = [], []
        for p in paths:
            try:
                listed.append(recording.summarize(p))
            except (ScoutError, OSError) as exc:
                unreadable.append({"path": str(p), "error": str(exc)})
                print(f"scoutctl demos list: skipped {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"dir": str(directory), "recordings": [
                {"path": s["path"], "episodes": s["totals"]["episodes"], "steps": s["totals"]["steps"],
                 "interrupted_episodes": s["totals"]["interrupted_episodes"],
                 "discarded_episodes": s["totals"]["discarded_episodes"], "torn": s["torn"], "live": s["live"],
                 "task": s["session"].get("task")} for s in listed], "unreadable": unreadable}, indent=2))
        else:
            for s in listed:
                print(f"{s['path']}  {_episode_counts(s)}  {s['totals']['steps']} steps"
                      f"{'  (being recorded)' if s['live'] else ''}{_torn_note(s)}")
            if not paths:
                print(f"no recordings in {directory}")
        if unreadable and args.strict:
            return EXIT_FAILURE
    elif args.demos_verb == "show":
        s = recording.summarize(args.file)
        if args.json:
            print(json.dumps(s, indent=2, default=str))
        else:
            print(f"{args.file}: {_episode_counts(s)}, {s['totals'].get('steps', 0)} steps{_torn_note(s)}")
            for e in s["episodes"]:
                print(f"  episode {e['episode']}: {e['status']}, {e['steps']} steps, "
                      f"{e.get('duration_s') or 0:.1f} s, {e.get('achieved_rate_hz') or 0:.1f} Hz achieved, "
                      f"{e.get('late_ticks') or 0} late ticks, {e.get('safety_events') or 0} safety events, "
                      f"tags {e.get('tags', [])}")
            if s["events_by_kind"]:
                print("  events: " + ", ".join(f"{k} x{n}" for k, n in sorted(s["events_by_kind"].items())))
    elif args.demos_verb == "plot":
        from scoutd.runtime.demo_plots import plot_demo

        out = check_output(args.out or Path(args.file).with_suffix(".png"), "figure", inputs=[args.file])
        plot_demo(args.file, out)
        print(f"wrote {out}")
    elif args.demos_verb == "export":
        rows = recording.export_csv(args.file, args.csv, force=args.force)
        print(f"wrote {rows} rows to {args.csv}")
    elif args.demos_verb == "import":
        out = recording.import_csv(args.csv, args.out, force=args.force)
        print(f"wrote {out}")
    elif args.demos_verb == "recover":
        rec = recording.recover_recording(args.file)
        steps = sum(len(e.steps) for e in rec.usable_episodes())
        print(f"recovered {steps} steps of {args.file} (torn at byte {rec.torn_at}) into {rec.recovered_path}; "
              f"the original is kept as it was")
    return EXIT_OK


# -- emulator -------------------------------------------------------------------------------
def cmd_emulator(args: argparse.Namespace, rest: list[str]) -> int:
    from sim_backend.pty_server import main as emulator_main

    return emulator_main(rest)


# -- quickstart -----------------------------------------------------------------------------
def cmd_quickstart(args: argparse.Namespace) -> int:
    """The whole pipeline on the emulated robot: record, filter, train, run with the monitor."""
    from scoutd.verbs import learn
    from scoutd.verbs import run as run_verbs

    from scoutd.learning.bundle import BUNDLE_SUFFIX

    require_torch("scoutctl quickstart")
    data = layout(args)
    # Each run without --out gets a folder of its own, so running the README's command again works
    # and keeps the earlier run to compare with.
    out = Path(args.out) if args.out else data.quickstart / time.strftime("%Y%m%d-%H%M%S")
    model = out / f"wall-follow-left{BUNDLE_SUFFIX}"
    # Before any work: an earlier quickstart's model is replaced only when asked.
    if not args.force and is_kind(model, "model"):
        raise CliError(f"{out} holds an earlier quickstart ({model.name}); pass --force to run it again there "
                       f"(its model and figures are replaced), or --out DIR")
    check_output(model, "model", force=args.force)
    check_output(data.requests, "requests", replaceable=True)
    out.mkdir(parents=True, exist_ok=True)
    step = lambda n, text: print(f"\n[{n}/5] {text}", flush=True)  # noqa: E731

    step(1, "driving the emulated Scout through the driver and control loop")
    drive = argparse.Namespace(robot=None, sim=True, world="straight-wall", seed=args.seed, realtime=False,
                               rate=10.0, json=False, verbose=False)
    cmd_drive(drive)

    step(2, f"recording {args.episodes} demonstrations of left wall-following (scripted demonstrator, simulation)")
    demo = argparse.Namespace(robot=None, sim=True, world=None, seed=args.seed, realtime=False, task="wall-follow-left",
                              input="scripted", device=None, episodes=args.episodes, episode_time=args.episode_time,
                              reset_time=1.0, rate=10.0, out=str(out / "demos"), json=False)
    cmd_demo(demo)
    recording = sorted((out / "demos").glob("*.mcap"))[-1]

    step(3, "characteristic-vector filter (figures: deviation per sensor, trajectory with dropped steps)")
    filt = argparse.Namespace(files=[str(recording)], view=None, key_threshold=None, key_sensors=None, smoothing=None,
                              smooth_window=None, slope_window=None, tolerance=None, json=False, plot=str(out / "figures"))
    learn.cmd_filter(filt)

    step(4, f"training the 9-6-2 network ({args.seeds} seeds, {args.epochs} epochs) on the filtered steps")
    train = argparse.Namespace(files=[str(recording)], out=str(model), selection="auto", seeds=args.seeds,
                               epochs=args.epochs, append=None, view=None, key_threshold=None, key_sensors=None,
                               smoothing=None, smooth_window=None, slope_window=None, tolerance=None, json=False,
                               force=args.force, exclude_interrupted=False)
    learn.cmd_train(train)

    step(5, "running the network with the on-line monitor: along the wall, then where the wall ends")
    for world, plot_dir in (("straight-wall", "run-straight-wall"), ("wall-ends", "run-wall-ends")):
        run = argparse.Namespace(model=str(model), robot=None, sim=True, world=world, seed=args.seed, realtime=False,
                                 task="wall-follow-left", duration=45.0, rate=10.0, on_alert="stop",
                                 requests=str(data.requests), handover="none", handover_time=20.0,
                                 record=str(out / "interventions"), device=None, page_command=None, json=False,
                                 verbose=False,
                                 plot=str(out / "figures" / plot_dir))
        print(f"\n-- world {world}")
        run_verbs.cmd_run(run)
    print(f"\neverything is in {out}/ (recordings, sidecars, model, figures); the requests are in "
          f"{data.requests} (`scoutctl requests` lists them)")
    return EXIT_OK


# -- parser ---------------------------------------------------------------------------------
def _example(text: str) -> str:
    return "example:\n" + textwrap.indent(text.strip(), "  ")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scoutctl", description="Teach a Nomad Super Scout by demonstration and run what it learnt.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_example("scoutctl quickstart\nscoutctl drive --robot /dev/ttyS0"))
    parser.add_argument("--version", action="version", version=f"%(prog)s {software_version()}",
                        help="print the software version and exit")
    _add_global_options(parser, default_verbose=False, default_socket=None)
    parser.add_argument("--state-dir", metavar="DIR", default=None,
                        help="the data directory (DATA in the verbs' help): where recordings, models, the requests "
                             "log and figures go by default: DIR/demos, "
                             "DIR/models, DIR/requests.jsonl, DIR/figures, DIR/quickstart (default $SUPERSCOUT_STATE_DIR, "
                             "else $XDG_DATA_HOME/superscout, else ~/.local/share/superscout)")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")

    p = sub.add_parser("quickstart", help="the main job on the emulated robot",
                       description="The whole method on the emulated robot, in five steps: drive a short route, "
                                   "record demonstrations of left wall-following, filter them, train the network, "
                                   "and run it with the on-line monitor (along a wall, then where the wall ends).",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl quickstart\nscoutctl quickstart --episodes 2 --epochs 40 --out /tmp/qs"))
    p.add_argument("--seed", type=int, default=0, help="seed of the simulation (default %(default)s)")
    p.add_argument("--out", default=None, help="where the recordings, model and figures go (default a new folder "
                   "DATA/quickstart/DATE-TIME; the requests go to DATA/requests.jsonl)")
    p.add_argument("--force", action="store_true", help="run again into a folder an earlier quickstart used, "
                   "replacing its model")
    p.add_argument("--episodes", type=positive_int, default=3, help="demonstration episodes (default %(default)s)")
    p.add_argument("--episode-time", type=positive_seconds, default=60.0, help="seconds per episode (default %(default)s)")
    p.add_argument("--seeds", type=positive_int, default=3, help="network seeds (default %(default)s)")
    p.add_argument("--epochs", type=positive_int, default=100, help="epochs per network (default %(default)s)")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("drive", help="drive a short scripted route and print state and odometry",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl drive --sim\nscoutctl drive --robot /dev/ttyS0 --json"))
    _add_robot_options(p)
    p.add_argument("--rate", type=rate_hz(WIRE_LIMIT_HZ), default=10.0, help="control rate in Hz (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("demo", help="record demonstrations (a person with a gamepad or keyboard, or the scripted demonstrator in simulation)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl demo --sim --task wall-follow-left --episodes 3\n"
                                       "scoutctl demo --robot /dev/scout --input gamepad --episodes 5 --out ~/demos"))
    _add_robot_options(p, world_from_task=True)
    p.add_argument("--task", default="wall-follow-left", choices=TASKS, help="what is demonstrated (default %(default)s)")
    p.add_argument("--input", choices=("gamepad", "keyboard", "scripted"), default=None,
                   help="who drives: scripted (simulation default), gamepad (robot default) or keyboard")
    p.add_argument("--device", default=None, help="gamepad device path or name (default: the first gamepad found)")
    p.add_argument("--episodes", type=positive_int, default=3, help="number of episodes (default %(default)s)")
    p.add_argument("--episode-time", type=positive_seconds, default=40.0, help="seconds per episode (default %(default)s)")
    p.add_argument("--reset-time", type=non_negative_seconds, default=3.0, help="seconds between episodes to reposition the robot (default %(default)s)")
    p.add_argument("--rate", type=rate_hz(WIRE_LIMIT_HZ), default=10.0, help="control rate in Hz (default %(default)s)")
    p.add_argument("--out", default=None, help="directory for the session file (default DATA/demos)")
    p.add_argument("--json", action="store_true", help="print the session summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("demos", help="list, show, plot, export, import and recover recorded demonstrations",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl demos list demos/\nscoutctl demos show demos/x.mcap --json\n"
                                       "scoutctl demos export demos/x.mcap --csv x.csv\nscoutctl demos import x.csv --out y.mcap\n"
                                       "scoutctl demos recover demos/x.mcap"))
    dsub = p.add_subparsers(dest="demos_verb", metavar="ACTION", required=True)
    q = dsub.add_parser("list", help="recordings in a directory",
                        description="List the recordings (.mcap) in a directory with their episodes and steps. "
                                    "A file that cannot be read is named on stderr with the reason and skipped.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos list\nscoutctl demos list ~/demos --json"))
    q.add_argument("dir", nargs="?", default=None, help="directory of recordings (default DATA/demos)")
    q.add_argument("--strict", action="store_true",
                   help="exit 1 when any file cannot be read (by default it is named on stderr and skipped)")
    q.add_argument("--json", action="store_true", help="print the listing as JSON (unreadable files included)")
    q = dsub.add_parser("show", help="episodes, steps, durations, rates and events of a recording",
                        description="Summarise one recording: every episode with its status, steps, duration, "
                                    "achieved rate, late ticks and safety events. A torn file is read up to the "
                                    "tear and nothing is written.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos show demos/x.mcap\nscoutctl demos show demos/x.mcap --json"))
    q.add_argument("file", help="recording (.mcap)")
    q.add_argument("--json", action="store_true", help="print the summary as JSON")
    q = dsub.add_parser("recover", help="write the readable part of a torn recording as a complete copy beside it",
                        description="Write every intact record of a torn recording (a crash or power loss cut it) "
                                    "to FILE.recovered.mcap, complete with its index; the original is kept.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos recover demos/x.mcap"))
    q.add_argument("file", help="a recording a crash or power loss cut (the original is kept); "
                   "the copy is FILE.recovered.mcap")
    q = dsub.add_parser("plot", help="trajectory, sonar traces and commands as a PNG",
                        description="Draw a recording: the trajectory of every episode, sonar traces and commands.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos plot demos/x.mcap --out figures/x.png"))
    q.add_argument("file", help="recording (.mcap)")
    q.add_argument("--out", metavar="PNG", default=None, help="PNG path (default: the recording's name with .png)")
    q = dsub.add_parser("export", help="write a recording as CSV (format in the README)",
                        description="Write every step of a recording as one CSV row (columns in the README).",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos export demos/x.mcap --csv x.csv"))
    q.add_argument("file", help="recording (.mcap)")
    q.add_argument("--csv", required=True, metavar="CSV", help="CSV file to write")
    q.add_argument("--force", action="store_true", help="replace an existing CSV export at --csv")
    q = dsub.add_parser("import", help="turn a CSV (format in the README) into a recording",
                        description="Turn a CSV of demonstration steps (columns in the README) into a recording "
                                    "that filter and train read like any other.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_example("scoutctl demos import x.csv --out demos/x.mcap"))
    q.add_argument("csv", help="CSV file to read")
    q.add_argument("--out", required=True, metavar="MCAP", help="recording to write")
    q.add_argument("--force", action="store_true", help="replace an existing recording at --out")
    p.set_defaults(func=cmd_demos)

    from scoutd.verbs import learn

    p = sub.add_parser("filter", help="run the characteristic-vector filter on demonstrations and write sidecars",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl filter demos/wall-follow-left-*.mcap --plot figures/\n"
                                       "scoutctl filter demos/midline.mcap --view pairs --json"))
    p.add_argument("files", nargs="+", metavar="FILE", help="recordings (.mcap) or CSV files")
    learn.add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print everything, including every episode's per-step mask")
    p.add_argument("--plot", metavar="DIR", default=None, help="write the paper's Figure 2 and Figure 3 as PNGs into DIR")
    p.set_defaults(func=lazy("scoutd.verbs.learn", "cmd_filter"))

    p = sub.add_parser("train", help="train the policy network on filtered demonstrations",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl train demos/*.mcap --out wall.pt\n"
                                       "scoutctl train demos/*.mcap --out wall-raw.pt --selection none --seeds 5 --json"))
    p.add_argument("files", nargs="*", metavar="FILE", help="recordings (.mcap) or CSV files")
    p.add_argument("--out", required=True, metavar="MODEL", help="model bundle to write (atomically)")
    p.add_argument("--selection", choices=("auto", "none", "truth"), default="auto",
                   help="training set: auto = filtered (default), none = unfiltered, truth = ground-truth filtered (simulation)")
    p.add_argument("--seeds", type=positive_int, default=5, help="number of initial weight seeds (default %(default)s)")
    p.add_argument("--epochs", type=positive_int, default=100, help="epochs per network (default %(default)s)")
    p.add_argument("--append", metavar="DIR", default=None, help="also train on every recording in DIR (e.g. interventions)")
    p.add_argument("--force", action="store_true", help="replace an existing model bundle at --out")
    p.add_argument("--exclude-interrupted", action="store_true",
                   help="leave out episodes cut short (Ctrl-C, or a crash); by default their steps are used")
    learn.add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print the training summary as JSON")
    p.set_defaults(func=lazy("scoutd.verbs.learn", "cmd_train"))


    p = sub.add_parser("run", help="let a trained model drive the robot, watched by the on-line monitor",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl run wall.pt --sim --duration 60 --plot figures/\n"
                                       "scoutctl run wall.pt --robot /dev/scout --handover gamepad"))
    p.add_argument("model", help="model bundle from scoutctl train")
    _add_robot_options(p, world_from_task=True)
    p.add_argument("--task", default="wall-follow-left", choices=TASKS,
                   help="task, for the metrics and the simulated start pose (default %(default)s)")
    p.add_argument("--duration", type=positive_seconds, default=60.0, help="seconds to run (default %(default)s)")
    p.add_argument("--rate", type=rate_hz(WIRE_LIMIT_HZ), default=10.0, help="control rate in Hz (default %(default)s)")
    p.add_argument("--on-alert", choices=ON_ALERT, default="stop",
                   help="what a monitor alert does: stop the robot (default), slow it down, or only log")
    p.add_argument("--requests", default=None, help="requests log to append to (default DATA/requests.jsonl)")
    p.add_argument("--handover", choices=("none", "gamepad", "keyboard", "scripted"), default="none",
                   help="after an alert, hand control to a person (scripted: the simulated demonstrator) and record it")
    p.add_argument("--handover-time", type=positive_seconds, default=20.0, help="seconds of each hand-over (default %(default)s)")
    p.add_argument("--record", default=None, help="directory for intervention recordings (default DATA/interventions)")
    p.add_argument("--device", default=None, help=argparse.SUPPRESS)
    p.add_argument("--page-command", default=None, help="command run on every request (env SCOUT_REQUEST_ID, SCOUT_ALERT_KIND)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", metavar="DIR", default=None, help="write the trajectory with alert markers as a PNG")
    p.set_defaults(func=lazy("scoutd.verbs.run", "cmd_run"))

    from scoutd.verbs import model as model_verbs

    model_verbs.add_parser(sub, _example)

    p = sub.add_parser("requests", help="list the requests for new demonstrations",
                       epilog="example: scoutctl requests --json")
    p.add_argument("--requests", default=None, help="requests log (default DATA/requests.jsonl)")
    p.add_argument("--all", action="store_true", help="closed requests too")
    p.add_argument("--json", action="store_true", help="print the requests as JSON (without the sensor history)")
    p.set_defaults(func=lazy("scoutd.verbs.run", "cmd_requests"))

    p = sub.add_parser("monitor", help="replay a recording through the on-line monitor and list the alerts",
                       description="Feed every episode of a recording through the on-line monitor of a trained "
                                   "model, as if the model were driving, and list where it would have alerted.",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl monitor demos/run.mcap --model wall.pt"))
    p.add_argument("file", help="recording (.mcap) to replay")
    p.add_argument("--model", required=True, metavar="MODEL", help="model bundle from scoutctl train (its monitor calibration)")
    p.add_argument("--json", action="store_true", help="print the alerts as JSON")
    p.set_defaults(func=lazy("scoutd.verbs.run", "cmd_monitor"))

    p = sub.add_parser("experiment", help="reproduce the paper's experiments in simulation (Tables 1 and 2)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl experiment wall-follow --quick\nscoutctl experiment midline --out results/midline"))
    p.add_argument("which", choices=("wall-follow", "midline"), help="which experiment: wall-follow (Table 1) or midline (Table 2)")
    p.add_argument("--quick", action="store_true", help="a smaller version for CI (2 sets, 2 seeds, shorter runs)")
    p.add_argument("--seeds", type=positive_int, default=None, help="initial weight seeds per training set (default 5)")
    p.add_argument("--sets", type=positive_int, default=None, help="demonstration sets (default 3)")
    p.add_argument("--out", default=None, help="output directory (default DATA/experiments/WHICH)")
    p.add_argument("--force", action="store_true", help="run again into a directory an earlier experiment used, "
                   "replacing its report and models")
    p.add_argument("--json", action="store_true", help="print the tables' figures as JSON")
    p.set_defaults(func=lazy("scoutd.verbs.experiment", "cmd_experiment"))

    from scoutd.verbs import service_verbs as sv

    p = sub.add_parser("status", help="what the daemon is doing", epilog="example: scoutctl status --json")
    p.add_argument("--json", action="store_true", help="print the daemon's status as JSON")
    p.set_defaults(func=sv.cmd_status)
    p = sub.add_parser("watch", help="follow the daemon's events live (alerts, safety, ticks)",
                       epilog="example: scoutctl watch")
    p.add_argument("--json", action="store_true", help="print each event as one JSON line")
    p.add_argument("--count", type=non_negative_int, default=0, help="stop after this many events (default: until Ctrl-C)")
    p.set_defaults(func=sv.cmd_watch)
    p = sub.add_parser("stop", help="stop the robot now (always allowed, always first)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl stop\nscoutctl stop --robot /dev/scout"))
    p.add_argument("--robot", default=None, metavar="URL", help="with no daemon running: stop this robot directly")
    p.set_defaults(func=sv.cmd_stop)
    p = sub.add_parser("reset", help="re-arm after a latched stop (bumper, e-stop, link loss, operator)",
                       epilog="example: scoutctl reset")
    p.set_defaults(func=sv.cmd_reset)
    p = sub.add_parser("stop-robot", help="send zero speed and ST straight to the controller (no daemon)",
                       epilog="example: scoutctl stop-robot --robot /dev/scout")
    robot = p.add_mutually_exclusive_group(required=True)
    robot.add_argument("--robot", metavar="URL", help="serial device or pyserial URL of the robot to stop")
    # this option's old name, kept so unit files and habits still work
    robot.add_argument("--device", dest="robot", help=argparse.SUPPRESS)
    p.set_defaults(func=sv.cmd_stop_robot)

    p = sub.add_parser("emulator", help="serve an emulated Scout on a pseudo-terminal", add_help=False,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl emulator --world hallway --link /tmp/scout"))
    p.set_defaults(func=cmd_emulator, passthrough=True)
    _accept_global_options_after_verbs(sub)
    return parser


def _add_global_options(p: argparse.ArgumentParser, *, default_verbose, default_socket) -> None:
    p.add_argument("-v", "--verbose", action="store_true", default=default_verbose,
                   help="more output: per-tick and per-leg details, link counters, runtime log lines on standard error")
    p.add_argument("--socket", default=default_socket, metavar="PATH",
                   help="control socket of a running scoutd (default /run/scoutd/control.sock or $SCOUTD_SOCKET); "
                        "demo, train and run go to the daemon when one answers there")


def _accept_global_options_after_verbs(sub) -> None:
    """``scoutctl run m.pt -v`` as well as ``scoutctl -v run m.pt``. Given after the verb, the
    options must not reset what was given before it, so there they have no default at all."""
    for name, verb in sub.choices.items():
        if name == "emulator":
            continue  # its arguments go to the emulator untouched
        nested = [a for a in verb._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for action in nested:
                _accept_global_options_after_verbs(action)
        else:
            _add_global_options(verb, default_verbose=argparse.SUPPRESS, default_socket=argparse.SUPPRESS)


def _through_daemon(args: argparse.Namespace) -> int | None:
    """demo, train and run go to a running daemon (which owns the robot), unless the user
    asked for a robot or the simulator explicitly."""
    from scoutd.verbs import service_verbs as sv

    if args.verb not in ("demo", "train", "run"):
        return None
    if getattr(args, "robot", None) or getattr(args, "sim", False):
        return None
    path = sv.socket_path(args)
    if not sv.daemon_available(path):
        return None
    if args.verb == "demo":
        payload = {"task": args.task, "episodes": args.episodes, "episode_time": args.episode_time,
                   "reset_time": args.reset_time}
    elif args.verb == "run":
        payload = {"model": str(Path(args.model).resolve()), "duration": args.duration, "on_alert": args.on_alert,
                   "task": args.task}
        if args.handover != "none":
            # the robot's own gamepad, or whoever holds the driver's seat
            payload.update(handover="gamepad" if args.handover == "gamepad" else "socket",
                           handover_time=args.handover_time)
    else:
        payload = {"files": [str(Path(f).resolve()) for f in args.files], "out": str(Path(args.out).resolve()),
                   "selection": args.selection, "seeds": args.seeds, "epochs": args.epochs, "view": args.view,
                   "force": args.force, "exclude_interrupted": args.exclude_interrupted}
    print(f"scoutctl: handing {args.verb} to scoutd on {path}", file=sys.stderr)
    args.forwarded = True
    if args.verb == "demo" and args.input == "keyboard":
        return sv.forward_demo_with_keyboard(payload, path)
    if args.verb == "demo" and args.input:
        payload["input"] = args.input
    return sv.forward_to_daemon(args.verb, payload, path)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "passthrough", False):
        return args.func(args, rest)
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    if args.verb is None:
        parser.print_help()
        return EXIT_USAGE
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s %(message)s")
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        forwarded = _through_daemon(args)
        if forwarded is not None:
            return forwarded
        return func(args)
    except CliError as exc:
        print(f"scoutctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ScoutError, ValueError, OSError, RuntimeError) as exc:
        print(f"scoutctl {args.verb}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"scoutctl {args.verb}: {_interrupted_message(args)}", file=sys.stderr)
        return 130


#: What Ctrl-C leaves behind, per verb: only verbs that drive a robot speak of one.
INTERRUPTED = {
    "drive": "interrupted; the robot was sent a stop",
    "demo": "interrupted; the robot was sent a stop and the recording was closed",
    "run": "interrupted; the robot was sent a stop",
    "quickstart": "interrupted; the emulated robot was stopped, the files finished so far are in {out}",
    "train": "interrupted; no model was written",
    "filter": "interrupted; each sidecar written so far is complete, the other recordings have none yet",
    "experiment": "interrupted; the emulated robots were stopped, recordings and models finished so far are kept, no report was written",
    "stop-robot": "interrupted; the stop may not have reached the robot, run scoutctl stop-robot again",
}


def _interrupted_message(args: argparse.Namespace) -> str:
    if getattr(args, "forwarded", False):
        return "interrupted; scoutctl stopped waiting for scoutd (`scoutctl status` shows the job, `scoutctl stop` stops the robot)"
    return INTERRUPTED.get(args.verb, "interrupted").format(out=getattr(args, "out", ""))


if __name__ == "__main__":
    raise SystemExit(main())
