"""Cost of the Foxglove live view to the control loop: tick jitter and CPU per tick, view on
and off, with a client subscribed to every channel.

Owns: the figures for issue 14's goal (p99 jitter within 0.2 ms of the off case, under 5 %
more CPU per tick), measured in one run on the emulated robot in real time: jitter is how late
each tick started after its deadline, CPU is the process's CPU time (all threads: the
publisher and the SDK's count) divided by the ticks, and split by thread (the loop, the live
view's publisher, the SDK's and any other, from Linux's per-thread schedstat). The viewer runs
in a process of its own, as Foxglove would, so decoding what it receives is not counted as the
robot's CPU. The cases alternate off/on, on/off, ... (so a machine that gets busier or quieter
during the run weighs on both alike); each adjacent pair gives one on/off ratio, and the
summary is the median of those ratios with their spread. Must never: assert a speed (it
prints ratios and writes bench/results/live_cost.json).

Run: .venv/bin/python bench/live_cost.py [--seconds S] [--rate HZ] [--repeats N]
(``--viewer URL`` is the viewer process: it subscribes to everything and prints what it got.)
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from foxglove_client import FoxgloveClient  # noqa: E402  (bench scripts run from a checkout)

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.live.channels import CHANNELS, WorldScene  # noqa: E402  (bench scripts run from a checkout)
from scoutd.live.server import LiveView  # noqa: E402  (bench scripts run from a checkout)
from scoutd.robot import open_robot, sim_url  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.loop import ControlLoop, SourceOutput  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.safety import SafetyLayer, WheelCommand  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.world import World  # noqa: E402  (bench scripts run from a checkout)

WORLD = "straight-wall"


class Forward:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(30, 30, "human"))


class Lateness:
    def __init__(self) -> None:
        self.late_ms: list[float] = []

    def on_tick(self, tick) -> None:
        self.late_ms.append(1e3 * (tick.host_monotonic_s - tick.scheduled_s))


def thread_cpu_ns() -> dict[int, tuple[str, int]]:
    """CPU time of every thread of this process by thread id: (name, ns); empty off Linux."""
    threads = {}
    tasks = Path("/proc/self/task")
    for task in tasks.iterdir() if tasks.is_dir() else ():
        try:
            ns = int((task / "schedstat").read_text().split()[0])
            name = (task / "comm").read_text().strip()
        except (OSError, ValueError, IndexError):  # a thread that ended meanwhile
            continue
        threads[int(task.name)] = (name, ns)
    return threads


class CpuWindow:
    """The CPU clocks from ``start()`` until the loop's shutdown reaches this listener, which is
    added first so that it stops before the live view does (the SDK's threads still exist)."""

    def start(self) -> None:
        self.process0, self.loop0, self.threads0 = time.process_time(), time.thread_time(), thread_cpu_ns()

    def on_tick(self, tick) -> None:
        pass

    def stop(self) -> None:  # on the loop's thread
        self.process_s = time.process_time() - self.process0
        self.loop_s = time.thread_time() - self.loop0
        self.threads_s = {
            tid: (name, (ns - self.threads0.get(tid, (name, 0))[1]) / 1e9)
            for tid, (name, ns) in thread_cpu_ns().items()
        }


def measure(seconds: float, rate_hz: float, live: bool, run: int) -> dict:
    view = viewer = robot = None
    if live:
        # The viewer is up before the robot opens: the emulator runs in real time from its
        # opening, and the loop's first exchange catches up on the physics of every second
        # since, so a viewer started in between would bill its start-up to the live case.
        view = LiveView(port=0, world=WorldScene.of(World.load(WORLD)), true_pose=lambda: robot.true_pose()).start()
        viewer = subprocess.Popen(
            [sys.executable, __file__, "--viewer", view.url, "--seconds", str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert viewer.stdout.readline().strip() == "subscribed", "the viewer process did not subscribe"
    robot = open_robot(sim_url(WORLD, seed=1, virtual=False, link=f"bench-live-{run}"))
    loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=robot.clock)
    loop.set_source(Forward())
    window = CpuWindow()
    loop.add_listener(window)
    lateness = Lateness()
    loop.add_listener(lateness)
    if view is not None:
        loop.add_listener(view)
    window.start()
    stats = loop.run(duration_s=seconds)  # on this thread: thread_time is the loop thread's CPU
    robot.close()
    ticks = max(stats.ticks, 1)
    loop_tid = threading.get_native_id()
    publisher_tid = view._thread.native_id if view is not None else None
    by_thread: dict[str, float] = {}
    for tid, (name, cpu_s) in window.threads_s.items():
        kind = "loop" if tid == loop_tid else "publisher" if tid == publisher_tid else f"other:{name}"
        by_thread[kind] = by_thread.get(kind, 0.0) + 1e3 * cpu_s / ticks
    late = sorted(lateness.late_ms)
    figures = {
        "live": live,
        "ticks": stats.ticks,
        "late_ticks": stats.late_ticks,
        "p50_jitter_ms": late[len(late) // 2],
        "p99_jitter_ms": late[int(0.99 * (len(late) - 1))],
        "max_jitter_ms": late[-1],
        "cpu_ms_per_tick": 1e3 * window.process_s / ticks,
        "loop_thread_cpu_ms_per_tick": 1e3 * window.loop_s / ticks,
        "cpu_ms_per_tick_by_thread": {k: round(v, 4) for k, v in sorted(by_thread.items()) if v >= 5e-4},
    }
    if live:
        got = json.loads(viewer.communicate(timeout=seconds + 30)[0])
        figures |= {
            "dropped_ticks": view.stats.dropped_ticks,
            "messages_published": sum(view.stats.messages_published.values()),
            **got,
        }
    return figures


def view_everything(url: str, seconds: float) -> None:
    """The viewer process: subscribe to every channel, read until the run is over, say how much."""
    client = FoxgloveClient(url)
    client.wait_for_channels(CHANNELS)
    client.subscribe(*CHANNELS)
    print("subscribed", flush=True)
    from websockets.exceptions import ConnectionClosed

    received = received_bytes = 0
    try:
        for _, _, payload in client.messages(timeout_s=seconds + 3):
            received += 1
            received_bytes += len(payload)
    except ConnectionClosed:  # the run is over and its view closed
        pass
    client.close()
    print(json.dumps({"messages_received": received, "bytes_received": received_bytes}), flush=True)


def summarise(runs: list[dict]) -> dict:
    """Median and spread over the runs, and of the on/off ratios of adjacent pairs."""
    off = [r for r in runs if not r["live"]]
    on = [r for r in runs if r["live"]]
    pairs = [(a, b) if not a["live"] else (b, a) for a, b in zip(runs[::2], runs[1::2], strict=True)]

    def spread(values):
        return {"median": statistics.median(values), "min": min(values), "max": max(values)}

    summary = {
        f"{key}_{case}": spread([r[key] for r in rows])
        for key in ("p99_jitter_ms", "cpu_ms_per_tick", "loop_thread_cpu_ms_per_tick")
        for case, rows in (("off", off), ("on", on))
    }
    summary["p99_jitter_difference_ms"] = spread([b["p99_jitter_ms"] - a["p99_jitter_ms"] for a, b in pairs])
    summary["cpu_per_tick_ratio"] = spread([b["cpu_ms_per_tick"] / a["cpu_ms_per_tick"] for a, b in pairs])
    summary["loop_thread_cpu_ratio"] = spread(
        [b["loop_thread_cpu_ms_per_tick"] / a["loop_thread_cpu_ms_per_tick"] for a, b in pairs]
    )
    summary["view_threads_cpu_ms_per_tick_on"] = spread(
        [sum(v for k, v in r["cpu_ms_per_tick_by_thread"].items() if k != "loop") for r in on]
    )
    summary["goal"] = "p99 jitter difference <= 0.2 ms and cpu ratio < 1.05 (medians over the pairs)"
    summary["goal_met"] = (
        summary["p99_jitter_difference_ms"]["median"] <= 0.2 and summary["cpu_per_tick_ratio"]["median"] < 1.05
    )
    return summary


def _line(name: str, figures: dict, unit: str, fmt: str = ".3f") -> str:
    return (
        f"{name}: median {figures['median']:{fmt}}{unit} "
        f"(spread {figures['min']:{fmt}} .. {figures['max']:{fmt}}{unit})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="per case (default 20)")
    parser.add_argument("--rate", type=float, default=10.0, help="loop rate, Hz (default 10)")
    parser.add_argument("--repeats", type=int, default=3, help="off/on pairs (default 3)")
    parser.add_argument("--viewer", metavar="URL", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.viewer:
        view_everything(args.viewer, args.seconds)
        return
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    # off, on, on, off, off, on, ...: a machine busy in one stretch then hurts both cases alike
    order = [live for pair in range(args.repeats) for live in ((False, True) if pair % 2 == 0 else (True, False))]
    runs = []
    for i, live in enumerate(order):
        runs.append(measure(args.seconds, args.rate, live, i))
        print(runs[-1], flush=True)
    summary = summarise(runs)
    print(_line("p99 jitter off", summary["p99_jitter_ms_off"], " ms"))
    print(_line("p99 jitter on ", summary["p99_jitter_ms_on"], " ms"))
    print(_line("p99 jitter difference on - off, per pair", summary["p99_jitter_difference_ms"], " ms", "+.3f"))
    print(_line("CPU per tick off (every thread)", summary["cpu_ms_per_tick_off"], " ms"))
    print(_line("CPU per tick on  (every thread)", summary["cpu_ms_per_tick_on"], " ms"))
    print(_line("CPU per tick ratio on/off, per pair", summary["cpu_per_tick_ratio"], ""))
    print(_line("loop thread CPU ratio on/off, per pair", summary["loop_thread_cpu_ratio"], ""))
    print(_line("publisher + SDK threads CPU per tick, on", summary["view_threads_cpu_ms_per_tick_on"], " ms", ".4f"))
    print(f"goal ({summary['goal']}): {'met' if summary['goal_met'] else 'NOT met'}")
    path = write_result(
        "live_cost", {"seconds": args.seconds, "rate_hz": args.rate, "repeats": args.repeats, "runs": runs, **summary}
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
