"""Benchmark: CAN drive command-to-state latency and bus traffic at a 10 Hz control rate.

Owns: one real-time run of ``drivers.odrive_can.OdriveCanDrive`` against the emulated
controllers (``sim_backend.can_motor``, pumped on their own thread) over python-can's in-process
``virtual`` bus, measuring (1) the time from a Set_Input_Vel leaving the drive to the first
Encoder_Estimates frame from that node whose speed has moved toward the new set-point, and (2)
frames per second on the bus, by kind, with the bus load they would be on a 500 kbit/s bus.
Must never: assert a speed; it prints figures and writes bench/results/can_latency.json.

The latency includes the emulator's encoder period (10 ms by default) and its physics step
(5 ms), so it is an upper-bound figure of this software path, not of a real ODrive. Each tick
is sent at a seeded random offset within one encoder period after its 10 Hz deadline: the host
and controller clocks of a real robot are not phase-locked, and without the offset every
command would meet the emulator's schedule at the same phase and report a single figure.

Usage: .venv/bin/python bench/can_latency.py [--seconds 5] [--rate 10] [--encoder-period 0.01]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import can  # noqa: E402  (bench scripts run from a checkout)

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from drivers.odrive_can import OdriveCanDrive  # noqa: E402  (bench scripts run from a checkout)
from odrive_proto import cansimple as cs  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.can_motor import (  # noqa: E402  (bench scripts run from a checkout)
    CanMotorBoard,
    CanMotorConfig,
    CanMotorPump,
    CanMotorThread,
    WheelMount,
)
from sim_backend.clock import MonotonicClock  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.robot import SimRobot  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.world import World  # noqa: E402  (bench scripts run from a checkout)

RIGHT, LEFT = 1, 2
RADIUS_M, GEAR = 0.08, 10.0
#: Bits of a classic standard-id data frame without stuffing: SOF..EOF plus the 3-bit gap.
FRAME_OVERHEAD_BITS = 47
BUS_BITRATE = 500_000
#: A speed change counts as seen once the estimate moved this far toward it (turns/s).
SEEN_TURNS_S = 0.5
#: The two speeds the bench alternates between each tick (0.1 in/s): 25 motor turns/s apart.
SPEEDS = (100, 150)


class Listener(threading.Thread):
    """A third node on the bus that timestamps every frame it hears."""

    def __init__(self, channel: str) -> None:
        super().__init__(daemon=True, name="can-listener")
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[float, int, bytes, bool]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            m = self.bus.recv(timeout=0.01)
            if m is not None:
                self.frames.append((time.monotonic(), m.arbitration_id, bytes(m.data), m.is_remote_frame))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="example: .venv/bin/python bench/can_latency.py --seconds 5"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="length of the driving run (default 5)")
    parser.add_argument("--rate", type=float, default=10.0, help="control rate in Hz (default 10)")
    parser.add_argument("--encoder-period", type=float, default=0.01, help="emulated estimate period, s")
    args = parser.parse_args(argv)

    channel = f"bench-{uuid.uuid4().hex}"
    clock = MonotonicClock()
    robot = SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0)
    board = CanMotorBoard(
        robot,
        clock,
        right=WheelMount(RIGHT, RADIUS_M, GEAR, +1),
        left=WheelMount(LEFT, RADIUS_M, GEAR, -1),
        config=CanMotorConfig(encoder_period_s=args.encoder_period),
    )
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    listener = Listener(channel)
    sends: list[tuple[float, int, float]] = []

    def on_frame(direction: str, frame_id: int, data: bytes, t: float) -> None:
        if direction == "tx" and frame_id & cs.MAX_COMMAND_ID == cs.SetInputVel.COMMAND_ID:
            node, message = cs.decode(frame_id, data)
            sends.append((t, node, message.vel_turns_s))

    thread = CanMotorThread(CanMotorPump(board, emulator_bus)).start()
    listener.start()
    drive = OdriveCanDrive(host_bus, RIGHT, LEFT, RADIUS_M, GEAR, clock=clock)
    try:
        drive.wait_ready(2.0)
        drive.add_tap(on_frame)
        period = 1.0 / args.rate
        start = clock.now()
        next_tick = start
        tick = 0
        phase = random.Random(0)
        cpu0 = time.process_time()
        while next_tick - start < args.seconds:
            clock.sleep(next_tick + phase.uniform(0.0, args.encoder_period) - clock.now())
            speed = SPEEDS[tick % 2]
            drive.drive_wheels(speed, speed)
            tick += 1
            next_tick += period
        elapsed = clock.now() - start
        cpu_s = time.process_time() - cpu0
        driving_sends = list(sends)
        drive.drive_wheels(0, 0)
        time.sleep(0.05)
    finally:
        drive.close()
        thread.stop()
        listener.stop.set()
        listener.join(timeout=1.0)
        for bus in (emulator_bus, host_bus, listener.bus):
            bus.shutdown()
    if thread.failure is not None:
        raise thread.failure

    frames = [f for f in listener.frames if start <= f[0] <= start + elapsed]
    latencies_ms = latencies(driving_sends[2:], listener.frames)  # the first pair starts from rest
    kinds = Counter(
        cs.MESSAGES[f[1] & cs.MAX_COMMAND_ID].__name__ if f[1] & cs.MAX_COMMAND_ID in cs.MESSAGES else "other"
        for f in frames
    )
    bits = sum(FRAME_OVERHEAD_BITS + 8 * len(f[2]) for f in frames)
    figures = {
        "control_rate_hz": args.rate,
        "encoder_period_s": args.encoder_period,
        "seconds": round(elapsed, 3),
        "commands": len(driving_sends),
        "latency_ms": summary(latencies_ms),
        "frames_per_s": round(len(frames) / elapsed, 1),
        "frames_per_s_by_kind": {k: round(v / elapsed, 1) for k, v in sorted(kinds.items())},
        "bus_load_fraction_at_500kbit": round(bits / elapsed / BUS_BITRATE, 4),
        "host_cpu_fraction": round(cpu_s / elapsed, 3),
        "note": "virtual bus in one process; latency includes the emulator's encoder period and physics step",
    }
    path = write_result("can_latency", figures)
    lat = figures["latency_ms"]
    print(
        f"command -> estimate latency over {lat['count']} commands: median {lat['median']} ms, "
        f"p95 {lat['p95']} ms, max {lat['max']} ms (encoder period {args.encoder_period * 1000:g} ms)"
    )
    print(
        f"bus: {figures['frames_per_s']} frames/s at {args.rate:g} Hz control "
        f"({', '.join(f'{k} {v}' for k, v in figures['frames_per_s_by_kind'].items())}), "
        f"{figures['bus_load_fraction_at_500kbit'] * 100:.1f}% of a 500 kbit/s bus; "
        f"process CPU {figures['host_cpu_fraction'] * 100:.0f}%"
    )
    print(f"wrote {path}")
    return 0


def latencies(sends: list[tuple[float, int, float]], frames: list[tuple[float, int, bytes, bool]]) -> list[float]:
    """For each command, the delay to the first estimate from its node that moved toward it."""
    estimates: dict[int, list[tuple[float, float]]] = {}
    for t, frame_id, data, remote in frames:
        if not remote and frame_id & cs.MAX_COMMAND_ID == cs.EncoderEstimates.COMMAND_ID:
            node, message = cs.decode(frame_id, data)
            estimates.setdefault(node, []).append((t, message.vel_turns_s))
    out = []
    for t_sent, node, target in sends:
        series = estimates.get(node, [])
        before = [v for t, v in series if t < t_sent]
        if not before:
            continue
        sign = 1.0 if target > before[-1] else -1.0
        for t, v in series:
            if t >= t_sent and (v - before[-1]) * sign >= SEEN_TURNS_S:
                out.append((t - t_sent) * 1000.0)
                break
    return out


def summary(values: list[float]) -> dict:
    if not values:
        return {"count": 0, "median": None, "p95": None, "max": None}
    ordered = sorted(values)
    return {
        "count": len(values),
        "median": round(statistics.median(ordered), 2),
        "p95": round(ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))], 2),
        "max": round(ordered[-1], 2),
    }


if __name__ == "__main__":
    sys.exit(main())
