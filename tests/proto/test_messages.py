"""Every message round-trips through bytes; bad payloads and values raise typed errors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_proto import messages as m
from firmware_proto.errors import DecodeError, EncodeError
from firmware_proto.framing import decode_frame
from firmware_proto.state import MotorStatus, ScoutState

s16 = st.integers(-32767, 32767)
u16 = st.integers(0, 65535)
byte = st.integers(0, 255)

states = st.builds(
    ScoutState,
    sonar_ranges_in=st.tuples(*[byte] * 16),
    bumper=st.integers(0, 2**24 - 1),
    x_tenth_in=s16,
    y_tenth_in=s16,
    heading_tenth_deg=s16,
    turret_tenth_deg=s16,
    right_wheel_speed=s16,
    left_wheel_speed=s16,
    turret_speed=s16,
    compass=s16,
    motor_status=byte,
    controller_time_ms=st.integers(0, 2**32 - 1),
    cpu_voltage_raw=byte,
    motor_voltage_raw=byte,
)
sonar_order = st.lists(st.one_of(st.integers(0, 15), st.just(255)), max_size=16).map(tuple)

COMMAND_STRATEGIES = {
    m.AC: st.builds(m.AC, u16, u16, u16),
    m.SP: st.builds(m.SP, u16, u16, u16),
    m.PR: st.builds(m.PR, s16, s16, s16),
    m.VM: st.builds(m.VM, s16, s16, s16),
    m.MV: st.builds(m.MV, u16, s16, u16, s16, u16, s16),
    m.GS: st.just(m.GS()),
    m.ST: st.just(m.ST()),
    m.LP: st.just(m.LP()),
    m.ZR: st.just(m.ZR()),
    m.GET_SN: st.just(m.GET_SN()),
    m.GET_RC: st.just(m.GET_RC()),
    m.GET_RV: st.just(m.GET_RV()),
    m.GET_RA: st.just(m.GET_RA()),
    m.GET_BP: st.just(m.GET_BP()),
    m.DP: st.builds(m.DP, s16, s16),
    m.DA: st.builds(m.DA, s16, s16),
    m.WS: st.builds(m.WS, st.booleans(), st.booleans(), st.booleans(), byte),
    m.CONF_SN: st.builds(m.CONF_SN, byte, sonar_order),
    m.CONF_TM: st.builds(m.CONF_TM, byte),
    m.CONF_SER: st.builds(m.CONF_SER, byte, u16),
    m.SPECIAL: st.builds(m.SPECIAL, st.binary(max_size=300)),
}

REPLY_STRATEGIES = {
    "state": st.builds(m.StateReply, st.sampled_from(sorted(m.STATE_REPLY_TYPES)), states),
    "nak": st.just(m.NAK()),
    "sonar": st.builds(m.SonarReply, st.tuples(*[byte] * 16), st.integers(0, 2**32 - 1)),
    "configuration": st.builds(m.ConfigurationReply, s16, s16, s16, s16),
    "velocity": st.builds(m.VelocityReply, s16, s16, s16),
    "acceleration": st.builds(m.AccelerationReply, s16, s16, s16),
    "bumper": st.builds(m.BumperReply, st.integers(0, 2**24 - 1), st.integers(0, 2**32 - 1)),
    "special": st.builds(m.SpecialReply, st.binary(max_size=300)),
}


def test_every_scout_command_has_a_strategy_and_a_table_entry():
    assert set(COMMAND_STRATEGIES) == set(m.COMMANDS.values())


@pytest.mark.parametrize("cls", list(COMMAND_STRATEGIES), ids=lambda c: c.__name__)
@given(data=st.data())
def test_command_round_trip(cls, data):
    message = data.draw(COMMAND_STRATEGIES[cls])
    assert m.decode_command(decode_frame(message.to_bytes())) == message


@pytest.mark.parametrize("kind", list(REPLY_STRATEGIES))
@given(data=st.data())
def test_reply_round_trip(kind, data):
    message = data.draw(REPLY_STRATEGIES[kind])
    assert m.decode_reply(decode_frame(message.to_bytes())) == message


@pytest.mark.parametrize("cls", [m.VM, m.PR, m.DP])
def test_unencodable_command_raises_before_building(cls):
    args = [40000] + [0] * (2 if cls is not m.DP else 1)
    with pytest.raises(EncodeError, match="40000"):
        cls(*args).to_bytes()


def test_negative_acceleration_is_refused_not_sent_as_magnitude():
    with pytest.raises(EncodeError):
        m.AC(-300, 300).to_bytes()


@pytest.mark.parametrize("cls", [c for c in m.COMMANDS.values() if c is not m.SPECIAL], ids=lambda c: c.__name__)
@given(data=st.data())
def test_wrong_payload_length_is_a_decode_error(cls, data):
    good = len(data.draw(COMMAND_STRATEGIES[cls]).payload())
    wrong = data.draw(st.integers(0, 40).filter(lambda n: n != good))
    with pytest.raises(DecodeError):
        cls.decode_payload(bytes(wrong))


def test_unknown_types_are_decode_errors():
    from firmware_proto.framing import Frame

    with pytest.raises(DecodeError, match="unknown command type 99"):
        m.decode_command(Frame(99, b""))
    with pytest.raises(DecodeError, match="unknown reply type 99"):
        m.decode_reply(Frame(99, b""))


def test_short_state_package_is_refused():
    # The C client would decode a short package from stale buffer bytes; we refuse it.
    with pytest.raises(DecodeError, match="42"):
        ScoutState.decode(bytes(41))


def test_conf_sn_orders():
    assert m.CONF_SN(15, (0, 1, 15)).firing_order == (0, 1, 15)
    assert m.CONF_SN(15, (0, 1, 15)).order[:4] == (0, 1, 15, 255)
    assert m.CONF_SN.ring_off().firing_order == ()
    with pytest.raises(EncodeError):
        m.CONF_SN(15, (16,))


def test_motor_status_flags():
    status = MotorStatus.build(left_moving=True, battery=2, plugged_in=True, emergency_stop=True)
    assert status.left_wheel_moving and not status.right_wheel_moving and status.wheels_moving
    assert status.battery_level == 2 and status.plugged_in and not status.charging
    assert status.emergency_stop
    state = ScoutState(motor_status=status.raw, bumper=0b100001)
    assert state.emergency_stop and state.bumper_zones == (0, 5)


@given(states)
def test_state_dict_round_trip(state):
    assert ScoutState.from_dict(state.to_dict()) == state
