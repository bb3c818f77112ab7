"""``scoutctl``: the user's front door.

Owns: assembling the verbs' sub-parsers (each verb module declares its own beside its
printing), the global options, handing demo/train/run to a running daemon through the control
socket's messages, main() and the one-sentence error messages. Must never: hold a job (that is
``scoutd.jobs``) or a verb's options; nothing imports this module.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_proto.errors import ScoutError
from scoutd.jobs.request import RequestError
from scoutd.verbs.helpers import CliError, example
from scoutd.version import software_version

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


# -- emulator -------------------------------------------------------------------------------
def cmd_emulator(args: argparse.Namespace, rest: list[str]) -> int:
    from sim_backend.pty_server import main as emulator_main

    return emulator_main(rest)


# -- parser ---------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from scoutd.verbs import (
        demo,
        drive,
        experiment,
        fleet,
        learn,
        model,
        quickstart,
        run,
        service_verbs,
    )

    parser = argparse.ArgumentParser(
        prog="scoutctl",
        description="Teach a Nomad Super Scout by demonstration and run what it learnt.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl quickstart\nscoutctl drive --robot /dev/ttyS0"),
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {software_version()}",
        help="print the software version and exit",
    )
    _add_global_options(parser, default_verbose=False, default_socket=None)
    parser.add_argument(
        "--state-dir",
        metavar="DIR",
        default=None,
        help="the data directory (DATA in the verbs' help): where recordings, models, the requests "
        "log and figures go by default: DIR/demos, "
        "DIR/models, DIR/requests.jsonl, DIR/figures, DIR/quickstart (default $SUPERSCOUT_STATE_DIR, "
        "else $XDG_DATA_HOME/superscout, else ~/.local/share/superscout)",
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    quickstart.add_parser(sub)
    drive.add_parser(sub)
    demo.add_parser(sub)
    learn.add_parser(sub)
    run.add_parser(sub)
    model.add_parser(sub, example)
    experiment.add_parser(sub)
    service_verbs.add_parser(sub)
    fleet.add_parser(sub)
    p = sub.add_parser(
        "emulator",
        help="serve an emulated Scout on a pseudo-terminal",
        add_help=False,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl emulator --world hallway --link /tmp/scout"),
    )
    p.set_defaults(func=cmd_emulator, passthrough=True)
    _accept_global_options_after_verbs(sub)
    return parser


def _add_global_options(p: argparse.ArgumentParser, *, default_verbose, default_socket) -> None:
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        default=default_verbose,
        help="more output: per-tick and per-leg details, link counters, runtime log lines on standard error",
    )
    p.add_argument(
        "--socket",
        default=default_socket,
        metavar="PATH",
        help="control socket of a running scoutd (default /run/scoutd/control.sock or $SCOUTD_SOCKET); "
        "demo, train and run go to the daemon when one answers there",
    )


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
        if getattr(args, "socket", None) or os.environ.get("SCOUTD_SOCKET"):
            print(
                f"scoutctl: no scoutd answers on {path}; running {args.verb} here instead "
                "(on the emulated robot unless --robot is given)",
                file=sys.stderr,
            )
        return None
    payload = _socket_message(args)
    print(f"scoutctl: handing {args.verb} to scoutd on {path}", file=sys.stderr)
    unsent = _options_not_sent(args, payload)
    if unsent:
        print(
            f"scoutctl: scoutd runs the job with its own settings for {', '.join(unsent)} (not sent to it); "
            "give --sim or --robot URL to run it here with them",
            file=sys.stderr,
        )
    if getattr(args, "live", None):
        print(
            "scoutctl: --live is not served for a job scoutd runs; scoutd serves its own live view when "
            "[live] enabled = true (`scoutctl status` shows its address)",
            file=sys.stderr,
        )
    args.forwarded = True
    if args.verb == "demo" and args.input == "keyboard":
        return sv.forward_demo_with_keyboard(payload, path)
    return sv.forward_to_daemon(args.verb, payload, path)


def _options_not_sent(args: argparse.Namespace, payload: dict) -> list[str]:
    """The options the user gave that the socket's message cannot carry (docs/control-socket.md):
    each as typed, with its value (``--rate 5.0``), so that none is dropped unseen."""
    from scoutd.jobs.demo import DemoRequest
    from scoutd.jobs.learning import TrainRequest
    from scoutd.jobs.policy_run import RunRequest
    from scoutd.jobs.request import JobRequest, option_name

    classes: dict[str, type[JobRequest]] = {"demo": DemoRequest, "run": RunRequest, "train": TrainRequest}
    cls = classes[args.verb]

    def plain(value):
        return tuple(value) if isinstance(value, list) else value

    unsent = []
    for name in cls.field_types():
        if name in payload or name == "live" or not hasattr(args, name):
            continue  # --live has a notice of its own
        value = getattr(args, name)
        try:
            default = cls.default(name)
        except KeyError:
            default = None
        if value is not None and plain(value) != plain(default):
            unsent.append(option_name(name) + ("" if isinstance(value, bool) else f" {value}"))
    if args.verb == "run" and args.handover not in ("none", "gamepad"):
        unsent.append(f"--handover {args.handover} (whoever holds the driver's seat takes over)")
    if getattr(args, "plot", None):
        unsent.append(f"--plot {args.plot}")
    return unsent


def _socket_message(args: argparse.Namespace) -> dict:
    """The control socket's message for a demo, run or train (docs/control-socket.md): the
    verb's request in its JSON form, limited to the fields the daemon takes."""
    from scoutd.jobs.demo import DemoRequest
    from scoutd.jobs.learning import TrainRequest
    from scoutd.jobs.policy_run import RunRequest
    from scoutd.jobs.request import JobRequest
    from scoutd.verbs import run as run_verb
    from scoutd.verbs.helpers import request_from_args

    request: JobRequest
    if args.verb == "demo":
        demo = request_from_args(DemoRequest, args)
        fields = [f for f in DemoRequest.SOCKET_FIELDS if f != "input" or demo.input]
        request = demo
    elif args.verb == "run":
        # the robot's own gamepad, or whoever holds the driver's seat
        handover = args.handover if args.handover in ("none", "gamepad") else "socket"
        model = run_verb.model_argument(args, forwarded=True)
        request = request_from_args(RunRequest, args, model=model, handover=handover)
        fields = [f for f in RunRequest.SOCKET_FIELDS if f not in ("handover", "handover_time") or handover != "none"]
    else:
        request = request_from_args(
            TrainRequest,
            args,
            files=tuple(str(Path(f).resolve()) for f in args.files),
            out=str(Path(args.out).resolve()),
            key_sensor_names=tuple(args.key_sensor),
            append=str(Path(args.append).resolve()) if args.append else None,
        )
        fields = list(TrainRequest.SOCKET_FIELDS)
    return request.to_json(only=fields)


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
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
    )
    func: Callable[[argparse.Namespace], int] = args.func
    terminated, restore = _end_on_sigterm_as_on_ctrl_c()
    try:
        forwarded = _through_daemon(args)
        if forwarded is not None:
            return forwarded
        code = func(args)
        # a verb that ends its own Ctrl-C (demo) says 130; a SIGTERM says 143, as a shell would
        return 143 if code == 130 and terminated.is_set() else code
    except (CliError, RequestError) as exc:
        print(f"scoutctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader went away (`scoutctl status | head -2`): not this command's failure to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (ScoutError, ValueError, OSError, RuntimeError) as exc:
        print(f"scoutctl {args.verb}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"scoutctl {args.verb}: {_interrupted_message(args)}", file=sys.stderr)
        return 143 if terminated.is_set() else 130
    finally:
        restore()


def _end_on_sigterm_as_on_ctrl_c() -> tuple[Any, Callable[[], None]]:
    """SIGTERM (``kill``, ``timeout``, a closing session manager) ends a verb as Ctrl-C does:
    the robot stopped, the recording closed with its cut episode marked interrupted, no torn
    file (it used to kill the process mid-write). Returns the event set when it came, and what
    puts the previous handler back (scoutctl is called in-process by tests and front ends)."""
    import signal
    import threading

    came = threading.Event()

    def handler(signum, frame):
        came.set()
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        return came, lambda: None
    previous = signal.signal(signal.SIGTERM, handler)

    def restore() -> None:
        signal.signal(signal.SIGTERM, previous)

    return came, restore


#: What Ctrl-C leaves behind, per verb: only verbs that drive a robot speak of one.
INTERRUPTED = {
    "drive": "interrupted; the robot was sent a stop",
    "demo": "interrupted; the robot was sent a stop and the recording was closed",
    "run": "interrupted; the robot was sent a stop",
    "quickstart": "interrupted; the emulated robot was stopped, the files finished so far are in {out}",
    "train": "interrupted; no model was written",
    "filter": "interrupted; each sidecar written so far is complete, the other recordings have none yet",
    "experiment": "interrupted; the emulated robots were stopped, recordings and models finished so far are kept, "
    "no report was written",
    "stop-robot": "interrupted; the stop may not have reached the robot, run scoutctl stop-robot again",
    "fleet": "interrupted; no partial file has its final name, on either side: pull or push again to resume",
}


def _interrupted_message(args: argparse.Namespace) -> str:
    if getattr(args, "forwarded", False):
        return (
            "interrupted; scoutctl stopped waiting for scoutd "
            "(`scoutctl status` shows the job, `scoutctl stop` stops the robot)"
        )
    return INTERRUPTED.get(args.verb, "interrupted").format(out=getattr(args, "out", ""))


if __name__ == "__main__":
    raise SystemExit(main())
