"""Units and the Scout wheel mapping (§10.2, §14)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_proto import units


def test_scout_vm_matches_the_nomadic_macro():
    assert units.scout_vm(100, 300) == (135, 65)
    assert units.scout_vm(0, -450) == (-53, 53)


def test_wheel_separation_from_rotation_constant():
    assert pytest.approx(13.59, abs=0.005) == units.WHEEL_SEPARATION_IN


@given(st.floats(-1, 1), st.floats(-3, 3))
def test_twist_round_trip(linear, angular):
    right, left = units.twist_to_wheels(linear, angular)
    back = units.wheels_to_twist(right, left)
    assert back == pytest.approx((linear, angular), abs=1e-9)


def test_pure_rotation_speeds_up_the_right_wheel_for_ccw():
    right, left = units.twist_to_wheels(0.0, 1.0)
    assert right > 0 > left and right == pytest.approx(-left)


@given(st.floats(-3000, 3000), st.floats(-3000, 3000))
def test_trans_steer_inverse(right, left):
    trans, steer = units.wheels_to_trans_steer(right, left)
    assert trans + steer * units.ROTATION_CONSTANT_IN_PER_DEG == pytest.approx(right, abs=1e-6)


def test_conversions():
    assert units.tenth_inches_to_m(10) == pytest.approx(0.0254)
    assert units.heading_to_wire(-math.pi / 2) == 2700
    assert units.heading_to_wire(2 * math.pi) == 0
    assert units.voltage_from_raw(0, units.RANGE_CPU_VOLTAGE) == pytest.approx(4.8)
    assert units.voltage_from_raw(255, units.RANGE_MOTOR_VOLTAGE) == pytest.approx(12.85)
    for raw in (0, 100, 200, 255):
        assert units.voltage_to_raw(units.voltage_from_raw(raw, 12.0), 12.0) == raw
