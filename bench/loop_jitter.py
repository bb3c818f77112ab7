"""How punctually the control loop starts its ticks against the emulator over a real pty.

The emulator runs in its own process (so it does not compete with the loop for the GIL) on a
pty, pacing its replies at the baud rate as a serial line would. The loop drives the robot
in a slow turn on the spot (it never reaches a wall) at ``--rate`` Hz for ``--seconds``, one VM
and one full state reply per tick, exactly as in service.

Figures (printed and written to bench/results/loop_jitter.json):

* tick start jitter, actual start minus scheduled deadline: p50 / p99 / max in ms, and p99 as
  a fraction of the tick period;
* the tick's own work (start to the listeners, i.e. one VM exchange and the safety layer):
  p50 / p99 in ms, against the tick period;
* achieved rate against the configured rate, late (skipped) ticks, reply timeouts.

Usage: .venv/bin/python bench/loop_jitter.py [--seconds 30] [--rate 10] [--baud 38400]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import RESULTS_DIR, write_result  # noqa: E402  (bench scripts run from a checkout)
from bench.link_rate import start_emulator  # noqa: E402  (bench scripts run from a checkout)
from scoutd.robot import open_robot  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.loop import ControlLoop, SourceOutput, SystemClock  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.safety import SafetyLayer, WheelCommand  # noqa: E402  (bench scripts run from a checkout)

#: Wheel speeds of the turn on the spot (0.1 in/s): slow enough to stay clear of every wall.
TURN_SPEED = 60
#: Ticks left out of the figures: the first ones pay for imports and the emulator warming up.
WARM_UP_TICKS = 10


class TurnOnTheSpot:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(TURN_SPEED, -TURN_SPEED, "human"))


class TickTimes:
    """Listener: when each tick was due, when it started, and when its work reached us."""

    def __init__(self) -> None:
        self.scheduled_s: list[float] = []
        self.started_s: list[float] = []
        self.handed_out_s: list[float] = []
        self.unanswered = 0

    def on_tick(self, tick) -> None:
        self.handed_out_s.append(time.monotonic())
        self.scheduled_s.append(tick.scheduled_s)
        self.started_s.append(tick.host_monotonic_s)
        if tick.state is None:
            self.unanswered += 1


def _ms(values: np.ndarray, q: float) -> float:
    return round(float(np.percentile(values, q)) * 1000.0, 3)


def measure(link: str, seconds: float, rate_hz: float) -> dict:
    period_s = 1.0 / rate_hz
    # A reply deadline of one tick: a lost reply costs that tick, never the schedule.
    robot = open_robot(link, reply_timeout_s=period_s)
    loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=rate_hz, clock=SystemClock())
    loop.set_source(TurnOnTheSpot())
    times = TickTimes()
    loop.add_listener(times)
    load_before = os.getloadavg()[0]
    try:
        stats = loop.run(duration_s=seconds)
    finally:
        robot.close()
    load_after = os.getloadavg()[0]
    scheduled = np.array(times.scheduled_s[WARM_UP_TICKS:])
    started = np.array(times.started_s[WARM_UP_TICKS:])
    handed = np.array(times.handed_out_s[WARM_UP_TICKS:])
    jitter = started - scheduled
    work = handed - started
    span = started[-1] - started[0]
    achieved = (len(started) - 1) / span if span > 0 else 0.0
    return {
        "rate_hz": rate_hz,
        "period_ms": round(period_s * 1000.0, 3),
        "seconds": seconds,
        "ticks": stats.ticks,
        "ticks_measured": int(len(started)),
        "jitter_ms_p50": _ms(jitter, 50),
        "jitter_ms_p99": _ms(jitter, 99),
        "jitter_ms_max": round(float(jitter.max()) * 1000.0, 3),
        "jitter_p99_fraction_of_period": round(float(np.percentile(jitter, 99)) / period_s, 5),
        "tick_work_ms_p50": _ms(work, 50),
        "tick_work_ms_p99": _ms(work, 99),
        "tick_work_p99_fraction_of_period": round(float(np.percentile(work, 99)) / period_s, 4),
        "achieved_rate_hz": round(achieved, 4),
        "achieved_fraction_of_rate": round(achieved / rate_hz, 5),
        "late_ticks": stats.late_ticks,
        "reply_timeouts": stats.reply_timeouts,
        "unanswered_ticks": times.unanswered,
        # Other work on the machine shows up in the tail; the load says how busy it was.
        "load_average_1min": [round(load_before, 2), round(load_after, 2)],
        "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="example: .venv/bin/python bench/loop_jitter.py --seconds 30"
    )
    parser.add_argument("--seconds", type=float, default=30.0, help="measuring time (default %(default)s)")
    parser.add_argument("--rate", type=float, default=10.0, help="control rate in Hz (default %(default)s)")
    parser.add_argument(
        "--baud", type=int, default=38400, help="line speed the emulator paces at (default %(default)s)"
    )
    args = parser.parse_args(argv)
    if not args.seconds * args.rate > 2 * WARM_UP_TICKS:
        parser.error(f"--seconds x --rate must give more than {2 * WARM_UP_TICKS} ticks")

    with tempfile.TemporaryDirectory(prefix="loop-jitter-") as tmp:
        link_path = Path(tmp) / "scout"
        emulator = start_emulator(link_path, args.baud)
        try:
            result = measure(str(link_path), args.seconds, args.rate)
        finally:
            emulator.terminate()
            emulator.wait(timeout=10)
    result["baud"] = args.baud
    path = write_result("loop_jitter", result)

    print(
        f"control loop at {args.rate:g} Hz for {args.seconds:g} s against the pty emulator "
        f"(own process, {args.baud} baud): {result['ticks']} ticks"
    )
    print(
        f"tick start jitter: p50 {result['jitter_ms_p50']:.3f} ms, p99 {result['jitter_ms_p99']:.3f} ms, "
        f"max {result['jitter_ms_max']:.3f} ms; p99 / period = {result['jitter_p99_fraction_of_period']:.4f}"
    )
    print(
        f"tick work (VM exchange + safety): p50 {result['tick_work_ms_p50']:.2f} ms, "
        f"p99 {result['tick_work_ms_p99']:.2f} ms = {result['tick_work_p99_fraction_of_period']:.3f} of the period"
    )
    print(
        f"achieved {result['achieved_rate_hz']:.3f} Hz ({result['achieved_fraction_of_rate']:.4f} of the "
        f"configured rate); late ticks {result['late_ticks']}, reply timeouts {result['reply_timeouts']}; "
        f"load average {result['load_average_1min'][0]} -> {result['load_average_1min'][1]} on "
        f"{result['cpus']} CPUs"
    )
    print(f"wrote {path.relative_to(RESULTS_DIR.parent.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
