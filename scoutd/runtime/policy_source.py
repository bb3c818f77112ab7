"""The trained network as a command source: one inference per control tick, on-board.

Owns: turning the latest state's sonar ranges into wheel commands through ``Policy.step``
(numpy from the bundle's weights; see bench/inference_latency.py for why numpy). Must never:
send anything itself or hide a bad output: a non-finite reading or command raises
``PolicyError``, which the loop turns into a latched stop with one event.
"""

from __future__ import annotations

from firmware_proto.state import ScoutState
from scoutd.learning.model import Policy
from scoutd.runtime.loop import SourceOutput
from scoutd.runtime.safety import WheelCommand


class PolicySource:
    def __init__(self, policy: Policy, *, speed_scale: float = 1.0) -> None:
        self.policy = policy
        self.speed_scale = speed_scale
        self.last_command: tuple[float, float] | None = None

    def restart(self) -> None:
        self.policy.reset()

    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        if state is None:
            return SourceOutput()
        right, left = self.policy.step(state.sonar_ranges_in, now_s)
        self.last_command = (float(right), float(left))
        return SourceOutput(WheelCommand(float(right) * self.speed_scale, float(left) * self.speed_scale, "policy"))
