"""Recording worker for the kill -9 test, and the realistic step the recorder tests share.

Run as a script: ``_record_worker.py PATH [STEPS_PER_EPISODE] [RATE_HZ]`` records steps at
about RATE_HZ into a new session at PATH and prints each global step index on stdout, flushed,
right after ``write_step`` returned. It never stops by itself; the test kills it.
Must never: be collected as a test, or write anywhere but PATH and stdout.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from scoutd.runtime.recorder import Recorder  # noqa: E402  (run as a script from a checkout)

SESSION_META = {
    "robot": {"model": "Nomad Super Scout", "port": "scoutsim://test"},
    "firmware": {"conf_tm_s": 1.0, "acceleration_tenth_in_s2": 300},
    "sonar": {"order": list(range(16)), "rate_hz": 25.0},
    "loop_rate_hz": 100.0,
    "software_version": "0.1.0",
    "config": {"max_wheel_speed_tenth_in_s": 393},
    "world": "corridor",
    "task": "midline traversal",
}


def realistic_step(index: int, *, with_pose: bool = True) -> dict:
    """A step the size and shape the control loop records; ``index`` is kept in the
    controller time (10 ms a step) so a test can tell steps apart."""
    phase = index * 0.05
    state = {
        "sonar_ranges_in": [int(40 + 30 * math.sin(phase + k)) % 255 for k in range(16)],
        "bumper": 0,
        "x_tenth_in": int(1000 * math.cos(phase)),
        "y_tenth_in": int(1000 * math.sin(phase)),
        "heading_tenth_deg": int(index * 3) % 3600,
        "turret_tenth_deg": 0,
        "right_wheel_speed": 120 + index % 7,
        "left_wheel_speed": 115 - index % 5,
        "turret_speed": 0,
        "compass": 0,
        "motor_status": 3,
        "controller_time_ms": 10 * index,
        "cpu_voltage_raw": 211,
        "motor_voltage_raw": 198,
    }
    return {
        "controller_time_ms": 10 * index,
        "state": state,
        "cmd": {"right": 120 + index % 11, "left": 118 - index % 13},
        "source": "human",
        "joystick": {"axes": [0.12, -0.5], "buttons": [1, 0, 0, 0], "deadman": True},
        "true_pose": [math.cos(phase), math.sin(phase), phase % (2 * math.pi)] if with_pose else None,
    }


def main(path: str, steps_per_episode: int = 50, rate_hz: float = 100.0) -> None:
    period_s = 1.0 / rate_hz
    with Recorder(path, SESSION_META) as recorder:
        index = 0
        next_tick_s = time.monotonic()
        while True:
            recorder.begin_episode(tags=("kill-test",))
            for step in range(steps_per_episode):
                recorder.write_step(realistic_step(index))
                recorder.write_label(step, repositioning=step % 10 == 0)
                sys.stdout.write(f"{index}\n")
                sys.stdout.flush()
                index += 1
                next_tick_s += period_s
                time.sleep(max(0.0, next_tick_s - time.monotonic()))
            recorder.end_episode({"loop_rate_hz": rate_hz, "late_ticks": 0})


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]), *(float(a) for a in sys.argv[3:4]))
