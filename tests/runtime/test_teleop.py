"""Teleop mapping and the deadman rule, alone and in front of the safety layer."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.joystick import DISCONNECTED_INPUT, JoystickInput
from firmware_proto.units import m_to_tenth_inches, wheels_to_twist
from scoutd.runtime.safety import SafetyLayer, WheelCommand
from scoutd.runtime.teleop import DeadmanGate, TeleopMapping

HELD = JoystickInput(forward=0.0, turn=0.0, deadman=True, turbo=False, buttons=frozenset(), connected=True)
RELEASED = replace(HELD, deadman=False)


@dataclass(frozen=True)
class State:
    bumper: int = 0
    emergency_stop: bool = False


def test_released_deadman_commands_nothing_whatever_the_sticks():
    mapping = TeleopMapping()
    assert mapping.wheel_speeds(replace(RELEASED, forward=1.0, turn=1.0, turbo=True)) == (0, 0)
    assert mapping.wheel_speeds(replace(DISCONNECTED_INPUT, deadman=True, forward=1.0)) == (0, 0)


def test_full_forward_is_max_linear_truncated_toward_zero():
    mapping = TeleopMapping(max_linear_m_s=0.3)
    expected = int(m_to_tenth_inches(0.3))  # 118.1 -> 118
    assert mapping.wheel_speeds(replace(HELD, forward=1.0)) == (expected, expected)
    assert mapping.wheel_speeds(replace(HELD, forward=-1.0)) == (-expected, -expected)


def test_turn_left_is_counter_clockwise_at_max_angular():
    mapping = TeleopMapping(max_angular_rad_s=0.8)
    right, left = mapping.wheel_speeds(replace(HELD, turn=1.0))
    assert right > 0 > left and right == -left
    _, angular = wheels_to_twist(right, left)
    assert angular == pytest.approx(0.8, rel=0.01)


def test_turbo_multiplies_both_limits():
    mapping = TeleopMapping(max_linear_m_s=0.2, turbo_factor=2.0)
    slow = mapping.wheel_speeds(replace(HELD, forward=0.5))
    fast = mapping.wheel_speeds(replace(HELD, forward=0.5, turbo=True))
    assert fast[0] == int(m_to_tenth_inches(0.2)) and abs(fast[0] - 2 * slow[0]) <= 1


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"max_linear_m_s": 0.0}, "max_linear_m_s"),
        ({"max_angular_rad_s": math.inf}, "max_angular_rad_s"),
        ({"turbo_factor": 0.5}, "turbo_factor"),
    ],
)
def test_bad_mapping_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TeleopMapping(**kwargs)


@settings(max_examples=200, deadline=None)
@given(st.floats(), st.floats(), st.booleans())
def test_any_stick_reading_maps_to_bounded_integers(forward, turn, turbo):
    mapping = TeleopMapping()
    right, left = mapping.wheel_speeds(replace(HELD, forward=forward, turn=turn, turbo=turbo))
    bound = math.ceil(
        m_to_tenth_inches((mapping.max_linear_m_s + mapping.max_angular_rad_s * 0.2) * mapping.turbo_factor)
    )
    assert type(right) is int and type(left) is int
    assert abs(right) <= bound and abs(left) <= bound


def test_release_sends_exactly_one_zero_then_silence():
    gate = DeadmanGate()
    assert gate.command(RELEASED) is None  # never held: silent from the start
    assert gate.command(replace(HELD, forward=1.0)).right > 0
    assert gate.command(replace(HELD, forward=1.0)).source == "human"
    assert gate.command(RELEASED) == WheelCommand(0, 0, "human")
    assert [gate.command(RELEASED) for _ in range(5)] == [None] * 5
    assert gate.command(HELD) == WheelCommand(0, 0, "human")  # held again, sticks centred


def test_unplug_counts_as_release():
    gate = DeadmanGate()
    gate.command(replace(HELD, forward=1.0))
    assert gate.command(DISCONNECTED_INPUT) == WheelCommand(0, 0, "human")
    assert gate.command(DISCONNECTED_INPUT) is None


def test_after_release_the_safety_timeout_governs():
    gate, layer = DeadmanGate(), SafetyLayer()
    tick_s = 0.05
    now_s = 0.0
    for _ in range(30):
        layer.filter(now_s, gate.command(replace(HELD, forward=1.0)), State())
        now_s += tick_s
    release = layer.filter(now_s, gate.command(RELEASED), State())
    assert (release.cmd.right, release.cmd.left) == (0, 0) and release.source == "human"
    events = []
    for _ in range(20):
        now_s += tick_s
        decision = layer.filter(now_s, gate.command(RELEASED), State())
        assert (decision.cmd.right, decision.cmd.left) == (0, 0)
        events += [event.kind for event in decision.events]
    assert events == ["command_timeout"]
