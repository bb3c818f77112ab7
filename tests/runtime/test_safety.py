"""The safety layer: timeout, non-finite guard, clamping, acceleration limit, latches."""

from __future__ import annotations

import ast
import math
import time
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto.units import S16_MAX
from scoutd.runtime import safety as safety_module
from scoutd.runtime.safety import (
    ResetRefusedError,
    SafetyConfig,
    SafetyDecision,
    SafetyLayer,
    WheelCommand,
)

TICK_S = 0.05


@dataclass(frozen=True)
class State:
    bumper: int = 0
    emergency_stop: bool = False


CLEAR = State()


def kinds(decision: SafetyDecision) -> list[str]:
    return [event.kind for event in decision.events]


def drive(
    layer: SafetyLayer, start_s: float, ticks: int, command: WheelCommand | None, state=CLEAR
) -> list[SafetyDecision]:
    return [layer.filter(start_s + i * TICK_S, command, state) for i in range(ticks)]


def at_speed(speed: int = 200) -> tuple[SafetyLayer, float]:
    """A layer already ramped up to ``speed`` on both wheels; returns it and the time."""
    layer = SafetyLayer()
    decisions = drive(layer, 0.0, 40, WheelCommand(speed, speed, "policy"))
    assert decisions[-1].cmd == WheelCommand(speed, speed, "policy")
    return layer, 39 * TICK_S


def is_motion(decision: SafetyDecision) -> bool:
    return decision.cmd.right != 0 or decision.cmd.left != 0


@pytest.mark.parametrize(
    "field, value",
    [
        ("command_timeout_s", 0.0),
        ("command_timeout_s", math.nan),
        ("max_wheel_speed", 40000),
        ("max_wheel_speed", 0),
        ("max_wheel_speed", 39.5),
        ("max_wheel_speed", True),
        ("max_wheel_accel", -1.0),
        ("max_wheel_accel", math.inf),
        ("max_accel_dt_s", 0),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"SafetyConfig.{field}"):
        SafetyConfig(**{field: value})


def test_unknown_command_source_is_refused():
    with pytest.raises(ValueError, match="source"):
        WheelCommand(1, 1, "joystick")


def test_silence_commands_zero_within_timeout_plus_one_tick():
    layer, t = at_speed(200)
    timeout = layer.config.command_timeout_s
    last_command_s = t
    first_zero_s = None
    travel_tenth_in = 0.0
    timeout_events = 0
    for i in range(1, 40):
        decision = layer.filter(t + i * TICK_S, None, CLEAR)
        timeout_events += kinds(decision).count("command_timeout")
        if decision.cmd == WheelCommand(0, 0, "safety") and first_zero_s is None:
            first_zero_s = t + i * TICK_S
        if first_zero_s is None:
            travel_tenth_in += decision.cmd.right * TICK_S
            assert decision.source == "policy"  # held, not invented
    assert first_zero_s is not None
    assert first_zero_s - last_command_s <= timeout + TICK_S
    assert first_zero_s - last_command_s > timeout
    assert travel_tenth_in <= 200 * timeout * 1.6
    assert timeout_events == 1


def test_a_fresh_command_ends_the_silence_and_a_new_one_reports_again():
    layer, t = at_speed(100)
    decisions = drive(layer, t + TICK_S, 20, None)
    assert sum(kinds(d).count("command_timeout") for d in decisions) == 1
    t = t + 21 * TICK_S
    assert layer.filter(t, WheelCommand(100, 100, "human"), CLEAR).source == "human"
    decisions = drive(layer, t + TICK_S, 20, None)
    assert sum(kinds(d).count("command_timeout") for d in decisions) == 1


def test_nonfinite_command_is_rejected_to_zero():
    layer, t = at_speed(200)
    for i, (right, left) in enumerate([(math.nan, 10), (10, math.inf), (-math.inf, 0)]):
        decision = layer.filter(t + (i + 1) * TICK_S, WheelCommand(right, left, "policy"), CLEAR)
        assert decision.cmd == WheelCommand(0, 0, "safety")
        assert kinds(decision) == ["nonfinite_command"]
        assert decision.events[0].detail["source"] == "policy"


def test_non_numbers_are_rejected_like_nonfinite_values():
    layer = SafetyLayer()
    decision = layer.filter(0.0, WheelCommand("fast", None, "policy"), CLEAR)
    assert decision.cmd == WheelCommand(0, 0, "safety")
    assert kinds(decision) == ["nonfinite_command"]


def test_out_of_range_is_clamped_and_reported():
    layer = SafetyLayer(SafetyConfig(max_wheel_accel=1e9))
    layer.filter(0.0, None, CLEAR)
    decision = layer.filter(0.1, WheelCommand(1e12, -40000, "policy"), CLEAR)
    limit = layer.config.max_wheel_speed
    assert decision.cmd == WheelCommand(limit, -limit, "policy")
    assert kinds(decision) == ["speed_clamped"]
    assert decision.events[0].detail["clamped"] == [limit, -limit]


def test_in_range_commands_are_truncated_toward_zero_without_events():
    layer = SafetyLayer(SafetyConfig(max_wheel_accel=1e9))
    layer.filter(0.0, None, CLEAR)
    decision = layer.filter(0.1, WheelCommand(100.9, -100.9, "human"), CLEAR)
    assert decision.cmd == WheelCommand(100, -100, "human") and decision.events == ()


def test_acceleration_is_limited_from_rest():
    layer = SafetyLayer()
    accel = layer.config.max_wheel_accel
    outputs = [d.cmd.right for d in drive(layer, 0.0, 60, WheelCommand(393, 393, "policy"))]
    for i, speed in enumerate(outputs):
        assert 0 <= speed <= accel * i * TICK_S
    steps = [b - a for a, b in pairwise(outputs)]
    assert max(steps) <= math.floor(accel * TICK_S) + 1
    assert outputs[-1] == 393


def test_stopping_is_never_slowed_by_the_acceleration_limit():
    layer, t = at_speed(300)
    decision = layer.filter(t + TICK_S, WheelCommand(0, 0, "human"), CLEAR)
    assert decision.cmd == WheelCommand(0, 0, "human")
    layer, t = at_speed(300)
    decision = layer.filter(t + TICK_S, WheelCommand(50, 120, "policy"), CLEAR)
    assert decision.cmd == WheelCommand(50, 120, "policy")  # slower in the same direction


def test_reversal_brakes_to_zero_then_ramps():
    layer, t = at_speed(300)
    accel = layer.config.max_wheel_accel
    decision = layer.filter(t + TICK_S, WheelCommand(-300, 300, "policy"), CLEAR)
    assert -accel * TICK_S <= decision.cmd.right <= 0
    assert decision.cmd.left == 300


def test_a_stalled_loop_cannot_release_a_speed_step():
    layer = SafetyLayer()
    layer.filter(0.0, WheelCommand(393, 393, "policy"), CLEAR)
    decision = layer.filter(30.0, WheelCommand(393, 393, "policy"), CLEAR)
    assert decision.cmd.right <= layer.config.max_wheel_accel * layer.config.max_accel_dt_s


def test_no_state_yet_allows_only_zero():
    layer = SafetyLayer()
    decisions = drive(layer, 0.0, 10, WheelCommand(100, 100, "human"), state=None)
    assert not any(is_motion(d) for d in decisions)
    assert sum(kinds(d).count("state_unknown") for d in decisions) == 1
    moving = drive(layer, 0.5, 10, WheelCommand(100, 100, "human"))
    assert is_motion(moving[-1])


def test_bumper_latches_until_reset_and_reset_waits_for_release():
    layer, t = at_speed(200)
    hit = layer.filter(t + TICK_S, WheelCommand(200, 200, "policy"), State(bumper=0b000001))
    assert hit.cmd == WheelCommand(0, 0, "safety") and hit.latched == "bumper"
    assert kinds(hit) == ["bumper_latched"] and hit.events[0].detail == {"bumper": 1}
    pressed = drive(layer, t + 2 * TICK_S, 10, WheelCommand(200, 200, "policy"), State(bumper=0b000011))
    assert not any(is_motion(d) or d.events for d in pressed)  # one event per latch
    with pytest.raises(ResetRefusedError, match="bumper still pressed"):
        layer.reset(t + 1.0)
    released = drive(layer, t + 1.0, 10, WheelCommand(200, 200, "policy"))
    assert not any(is_motion(d) for d in released)
    assert all(d.latched == "bumper" for d in released)
    event = layer.reset(t + 2.0)
    assert event.kind == "reset" and event.detail == {"cleared": ["bumper"]}
    after = layer.filter(t + 2.0, None, CLEAR)
    assert kinds(after) == ["reset"] and after.latched is None and not is_motion(after)
    resumed = drive(layer, t + 2.05, 10, WheelCommand(200, 200, "policy"))
    assert is_motion(resumed[-1])


def test_estop_latches_and_refuses_reset_while_pressed():
    layer, t = at_speed(200)
    decision = layer.filter(t + TICK_S, WheelCommand(200, 200, "human"), State(emergency_stop=True))
    assert kinds(decision) == ["estop_latched"] and not is_motion(decision)
    with pytest.raises(ResetRefusedError, match="emergency stop"):
        layer.reset(t + 0.2)
    layer.filter(t + 0.3, None, CLEAR)
    layer.reset(t + 0.4)
    assert layer.latched is None


def test_link_loss_stays_latched_after_reconnect_until_reset():
    layer, t = at_speed(200)
    event = layer.link_lost(t + 0.01)
    assert event is not None and event.kind == "link_lost"
    assert layer.link_lost(t + 0.02) is None  # already latched
    lost = layer.filter(t + TICK_S, WheelCommand(200, 200, "policy"), CLEAR)
    assert kinds(lost) == ["link_lost"] and not is_motion(lost) and lost.latched == "link_lost"
    with pytest.raises(ResetRefusedError, match="link is still down"):
        layer.reset(t + 0.5)
    layer.link_restored(t + 1.0)
    back = drive(layer, t + 1.0, 20, WheelCommand(200, 200, "policy"))
    assert kinds(back[0]) == ["link_restored"]
    assert not any(is_motion(d) for d in back)
    layer.reset(t + 2.0)
    assert is_motion(drive(layer, t + 2.0, 10, WheelCommand(200, 200, "policy"))[-1])


def test_operator_stop_latches_with_its_reason():
    layer, t = at_speed(200)
    layer.stop_request(t + 0.01, "scoutctl stop")
    decision = layer.filter(t + TICK_S, None, CLEAR)
    assert not is_motion(decision) and decision.latched == "operator_stop"
    assert decision.events[0].detail == {"reason": "scoutctl stop"}


def test_reset_requires_a_fresh_command_before_moving_again():
    layer, t = at_speed(200)
    layer.stop_request(t, "test")
    layer.filter(t + TICK_S, WheelCommand(200, 200, "policy"), CLEAR)
    layer.reset(t + 0.1)
    assert not any(is_motion(d) for d in drive(layer, t + 0.15, 5, None))


def test_time_going_backwards_is_a_clear_error():
    layer = SafetyLayer()
    layer.filter(10.0, None, CLEAR)
    with pytest.raises(ValueError, match="backwards"):
        layer.filter(9.0, None, CLEAR)
    with pytest.raises(ValueError, match="finite"):
        layer.filter(math.nan, None, CLEAR)


def test_the_module_reads_no_clock():
    tree = ast.parse(Path(safety_module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & {"time", "datetime", "calendar"}


def test_a_wall_clock_step_changes_nothing(monkeypatch):
    def scenario() -> list[SafetyDecision]:
        layer = SafetyLayer()
        out = drive(layer, 1000.0, 20, WheelCommand(150, 100, "human"))
        out += drive(layer, 1001.0, 30, None)
        return out

    reference = scenario()
    real_time = time.time
    monkeypatch.setattr(time, "time", lambda: real_time() + 3600.0)
    stepped = scenario()
    assert stepped == reference
    assert sum(len(d.events) for d in stepped) == 1  # just the one command timeout


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)
requests = st.one_of(
    st.none(),
    st.builds(WheelCommand, finite_or_not, finite_or_not, st.sampled_from(["human", "policy"])),
)
states = st.one_of(
    st.just(CLEAR),
    st.none(),
    st.builds(State, st.integers(0, 63), st.booleans()),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 2.0), requests, states), max_size=60), st.integers(1, S16_MAX))
def test_no_bad_value_ever_leaves_the_layer(steps, max_speed):
    layer = SafetyLayer(SafetyConfig(max_wheel_speed=max_speed))
    now_s = 0.0
    latched_since_reset = False
    for dt, requested, state in steps:
        now_s += dt
        decision = layer.filter(now_s, requested, state)
        for value in (decision.cmd.right, decision.cmd.left):
            assert type(value) is int
            assert -max_speed <= value <= max_speed <= S16_MAX
        latched_since_reset = latched_since_reset or decision.latched is not None
        if latched_since_reset:
            assert not is_motion(decision)  # nothing here resets, so the latch holds


def test_the_decoded_scout_state_drives_the_latches():
    from firmware_proto.state import MotorStatus, ScoutState

    layer = SafetyLayer()
    assert not layer.filter(0.0, None, ScoutState()).events
    bumped = layer.filter(0.05, None, ScoutState(bumper=0b000100))
    assert kinds(bumped) == ["bumper_latched"]
    estop = MotorStatus.build(emergency_stop=True).raw
    stopped = layer.filter(0.10, None, ScoutState(motor_status=estop))
    assert kinds(stopped) == ["estop_latched"]


def test_a_stale_link_stops_the_robot_and_intact_replies_lift_it_without_a_reset():
    layer, t = at_speed(200)
    event = layer.link_stale(t + 0.01)
    assert event is not None and event.kind == "link_stale_stop"
    held = layer.filter(t + TICK_S, WheelCommand(200, 200, "policy"), CLEAR)
    assert not is_motion(held) and held.latched == "link_lost"
    with pytest.raises(ResetRefusedError, match="link is still down"):
        layer.reset(t + 0.15)
    layer.link_restored(t + 0.3)
    back = drive(layer, t + 0.3, 20, WheelCommand(200, 200, "policy"))
    assert kinds(back[0]) == ["link_restored", "link_stale_cleared"] and back[0].latched is None
    assert is_motion(back[-1])


def test_a_stale_link_that_becomes_a_loss_stays_latched_after_the_replies_return():
    layer, t = at_speed(200)
    layer.link_stale(t + 0.01)
    event = layer.link_lost(t + 1.0)
    assert event is not None and event.kind == "link_lost"
    assert layer.link_stale(t + 1.1) is None  # a latch is never demoted to a stale stop
    layer.link_restored(t + 1.2)
    back = drive(layer, t + 1.2, 20, WheelCommand(200, 200, "policy"))
    assert "link_stale_cleared" not in [k for d in back for k in kinds(d)]
    assert all(d.latched == "link_lost" and not is_motion(d) for d in back)
    layer.reset(t + 3.0)
    assert is_motion(drive(layer, t + 3.0, 10, WheelCommand(200, 200, "policy"))[-1])
