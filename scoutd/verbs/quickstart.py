"""``scoutctl quickstart``: the whole method on the emulated robot, composed of the other verbs.

Owns: the quickstart's parser, its five steps and their order, and where its files go. Must
never: do a step's work itself; each step is the job its own verb runs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from scoutd.jobs.common import require_torch
from scoutd.outputs import check_output, is_kind
from scoutd.verbs.arguments import positive_int, positive_seconds
from scoutd.verbs.helpers import CliError, example, layout


def add_parser(sub) -> None:
    p = sub.add_parser("quickstart", help="the main job on the emulated robot",
                       description="The whole method on the emulated robot, in five steps: drive a short route, "
                                   "record demonstrations of left wall-following, filter them, train the network, "
                                   "and run it with the on-line monitor (along a wall, then where the wall ends).",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=example("scoutctl quickstart\nscoutctl quickstart --episodes 2 --epochs 40 --out /tmp/qs"))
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




def cmd_quickstart(args: argparse.Namespace) -> int:
    """The whole pipeline on the emulated robot: record, filter, train, run with the monitor."""
    from scoutd.learning.bundle import BUNDLE_SUFFIX
    from scoutd.verbs import learn
    from scoutd.verbs import run as run_verbs
    from scoutd.verbs.demo import cmd_demo
    from scoutd.verbs.drive import cmd_drive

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
    step = lambda n, text: print(f"\n[{n}/5] {text}", flush=True)

    step(1, "driving the emulated Scout through the driver and control loop")
    drive = argparse.Namespace(robot=None, sim=True, world="straight-wall", seed=args.seed, realtime=False,
                               rate=10.0, json=False, verbose=False)
    cmd_drive(drive)

    step(2, f"recording {args.episodes} demonstrations of left wall-following (scripted demonstrator, simulation)")
    demo = argparse.Namespace(robot=None, sim=True, world=None, seed=args.seed, realtime=False, task="wall-follow-left",
                              input="scripted", device=None, episodes=args.episodes, episode_time=args.episode_time,
                              reset_time=1.0, rate=10.0, out=str(out / "demos"), json=False)
    cmd_demo(demo)
    recording = max((out / "demos").glob("*.mcap"))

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
    return 0


