"""Cost of the Foxglove live view to the control loop: tick jitter and CPU per tick, view on
and off, with a client subscribed to every channel.

Owns: the figures for issue 14's goal (p99 jitter within 0.2 ms of the off case, under 5 %
more CPU per tick), measured in one run on the emulated robot in real time: jitter is how late
each tick started after its deadline, CPU is the process's CPU time (all threads: the
publisher and the SDK's count) divided by the ticks. The viewer runs in a process of its own,
as Foxglove would, so decoding what it receives is not counted as the robot's CPU. Must never:
assert a speed (it prints ratios and writes bench/results/live_cost.json).

Run: .venv/bin/python bench/live_cost.py [--seconds S] [--rate HZ]
(``--viewer URL`` is the viewer process: it subscribes to everything and prints what it got.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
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


class Forward:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(30, 30, "human"))


class Lateness:
    def __init__(self) -> None:
        self.late_ms: list[float] = []

    def on_tick(self, tick) -> None:
        self.late_ms.append(1e3 * (tick.host_monotonic_s - tick.scheduled_s))


def measure(seconds: float, rate_hz: float, live: bool, run: int) -> dict:
    robot = open_robot(sim_url("straight-wall", seed=1, virtual=False, link=f"bench-live-{run}"))
    loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=robot.clock)
    loop.set_source(Forward())
    lateness = Lateness()
    loop.add_listener(lateness)
    view = viewer = None
    if live:
        view = LiveView(port=0, world=WorldScene.of(robot.sim.robot.world), true_pose=robot.true_pose).start()
        loop.add_listener(view)
        viewer = subprocess.Popen(
            [sys.executable, __file__, "--viewer", view.url, "--seconds", str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert viewer.stdout.readline().strip() == "subscribed", "the viewer process did not subscribe"
    cpu0, loop_cpu0 = time.process_time(), time.thread_time()
    stats = loop.run(duration_s=seconds)  # on this thread: thread_time is the loop thread's CPU
    cpu_s, loop_cpu_s = time.process_time() - cpu0, time.thread_time() - loop_cpu0
    robot.close()
    late = sorted(lateness.late_ms)
    figures = {
        "live": live,
        "ticks": stats.ticks,
        "late_ticks": stats.late_ticks,
        "p50_jitter_ms": late[len(late) // 2],
        "p99_jitter_ms": late[int(0.99 * (len(late) - 1))],
        "max_jitter_ms": late[-1],
        "cpu_ms_per_tick": 1e3 * cpu_s / max(stats.ticks, 1),
        "loop_thread_cpu_ms_per_tick": 1e3 * loop_cpu_s / max(stats.ticks, 1),
    }
    if live:
        got = json.loads(viewer.communicate(timeout=seconds + 30)[0])
        figures |= {"dropped_ticks": view.stats.dropped_ticks, **got}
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="per case (default 20)")
    parser.add_argument("--rate", type=float, default=10.0, help="loop rate, Hz (default 10)")
    parser.add_argument("--viewer", metavar="URL", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.viewer:
        view_everything(args.viewer, args.seconds)
        return
    # off, on, off, on: a machine busy in one stretch then hurts both cases alike
    runs = [measure(args.seconds, args.rate, live, i) for i, live in enumerate((False, True, False, True))]
    off = [r for r in runs if not r["live"]]
    on = [r for r in runs if r["live"]]

    def mean(rows, key):
        return sum(r[key] for r in rows) / len(rows)

    summary = {
        "p99_jitter_off_ms": mean(off, "p99_jitter_ms"),
        "p99_jitter_on_ms": mean(on, "p99_jitter_ms"),
        "cpu_ms_per_tick_off": mean(off, "cpu_ms_per_tick"),
        "cpu_ms_per_tick_on": mean(on, "cpu_ms_per_tick"),
    }
    summary["loop_thread_cpu_ms_per_tick_off"] = mean(off, "loop_thread_cpu_ms_per_tick")
    summary["loop_thread_cpu_ms_per_tick_on"] = mean(on, "loop_thread_cpu_ms_per_tick")
    summary["loop_thread_cpu_ratio"] = (
        summary["loop_thread_cpu_ms_per_tick_on"] / summary["loop_thread_cpu_ms_per_tick_off"]
    )
    summary["p99_jitter_difference_ms"] = summary["p99_jitter_on_ms"] - summary["p99_jitter_off_ms"]
    summary["cpu_per_tick_ratio"] = summary["cpu_ms_per_tick_on"] / summary["cpu_ms_per_tick_off"]
    summary["goal"] = "p99 jitter difference <= 0.2 ms and cpu ratio < 1.05"
    for row in runs:
        print(row)
    print(
        f"p99 jitter off {summary['p99_jitter_off_ms']:.3f} ms, on {summary['p99_jitter_on_ms']:.3f} ms "
        f"(difference {summary['p99_jitter_difference_ms']:+.3f} ms)"
    )
    print(
        f"CPU per tick off {summary['cpu_ms_per_tick_off']:.3f} ms, on {summary['cpu_ms_per_tick_on']:.3f} ms "
        f"(ratio {summary['cpu_per_tick_ratio']:.3f}; every thread of the process)"
    )
    print(
        f"loop thread CPU per tick off {summary['loop_thread_cpu_ms_per_tick_off']:.3f} ms, "
        f"on {summary['loop_thread_cpu_ms_per_tick_on']:.3f} ms (ratio {summary['loop_thread_cpu_ratio']:.3f})"
    )
    path = write_result("live_cost", {"seconds": args.seconds, "rate_hz": args.rate, "runs": runs, **summary})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
