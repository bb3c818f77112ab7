"""Command sources for the control loop: a person with a gamepad or keyboard, or a scripted
stand-in for one.

Owns: adapting an input device (anything with ``read() -> JoystickInput``) or a scripted
demonstrator (anything with ``step(t_s, pose)`` returning sticks, buttons and a ground-truth
``repositioning`` flag) to ``SourceOutput``: the wheel command through the deadman gate, the
raw joystick for the recording, the episode-control presses, and (scripted only) the true pose
and label as annotations the runtime records but never acts on. Must never: talk to the robot,
bypass the safety layer, or let the label influence the command.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from typing import Generic, Protocol, TypeVar

from drivers.joystick import JoystickInput
from firmware_proto.state import ScoutState
from scoutd.runtime.loop import SourceOutput
from scoutd.runtime.teleop import DeadmanGate, TeleopMapping


def joystick_record(js: JoystickInput) -> dict:
    """The joystick input as stored in a recording (plain JSON types)."""
    d = asdict(js)
    d["buttons"] = sorted(js.buttons)
    return d


class TeleopSource:
    """A person driving: ``device.read()`` each tick, deadman-gated, mapped to wheel speeds."""

    def __init__(self, device, mapping: TeleopMapping | None = None) -> None:
        self.device = device
        self.gate = DeadmanGate(mapping or TeleopMapping())
        self.last_input: JoystickInput | None = None

    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        js = self.device.read()
        self.last_input = js
        command = self.gate.command(js)
        return SourceOutput(command, joystick_record(js), {}, frozenset(js.buttons))


class DemonstratorSticks(Protocol):
    """What a scripted demonstrator's ``step`` returns: sticks in [-1, 1], buttons, the label."""

    @property
    def forward(self) -> float: ...

    @property
    def turn(self) -> float: ...

    @property
    def deadman(self) -> bool: ...

    @property
    def turbo(self) -> bool: ...

    @property
    def repositioning(self) -> bool: ...


#: The true pose as the demonstrator takes it: (x m, y m, heading rad), e.g. the simulator's Pose.
PoseT = TypeVar("PoseT", bound=tuple[float, float, float])
PoseT_contra = TypeVar("PoseT_contra", bound=tuple[float, float, float], contravariant=True)


class ScriptedDemonstrator(Protocol[PoseT_contra]):
    def step(self, t_s: float, true_pose: PoseT_contra, /) -> DemonstratorSticks: ...


class ScriptedSource(Generic[PoseT]):
    """A scripted demonstrator standing in for the person (simulation only).

    ``make_demonstrator(n)`` builds the person for the n-th episode (so episodes differ);
    ``true_pose()`` is how the simulated person sees the robot. The time given to the
    demonstrator starts at 0 when each episode starts (``restart()``).
    """

    def __init__(
        self,
        make_demonstrator: Callable[[int], ScriptedDemonstrator[PoseT]],
        true_pose: Callable[[], PoseT],
        mapping: TeleopMapping | None = None,
    ) -> None:
        self._make = make_demonstrator
        self._episodes = 0
        self.demonstrator = make_demonstrator(0)
        self._true_pose = true_pose
        self._mapping = mapping or TeleopMapping()
        self.gate = DeadmanGate(self._mapping)
        self._t0: float | None = None
        self.last_input: JoystickInput | None = None

    def restart(self) -> None:
        """A new episode: a fresh demonstrator (next seed), time from zero."""
        if self._t0 is not None:
            self._episodes += 1
            self.demonstrator = self._make(self._episodes)
        self.gate = DeadmanGate(self._mapping)
        self._t0 = None

    @property
    def finished(self) -> bool:
        return bool(getattr(self.demonstrator, "finished", False))

    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        if self._t0 is None:
            self._t0 = now_s
        pose = self._true_pose()
        sticks = self.demonstrator.step(now_s - self._t0, pose)
        js = JoystickInput(
            forward=float(sticks.forward),
            turn=float(sticks.turn),
            deadman=bool(sticks.deadman),
            turbo=bool(sticks.turbo),
            buttons=frozenset(),
            connected=True,
        )
        self.last_input = js
        command = self.gate.command(js)
        annotations = {"true_pose": [float(v) for v in pose], "label": bool(sticks.repositioning)}
        return SourceOutput(command, joystick_record(js), annotations, frozenset())
