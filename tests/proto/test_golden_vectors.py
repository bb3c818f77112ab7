"""Golden vectors from the unmodified Nomadic client, in both directions."""

from __future__ import annotations

import re

import pytest

from firmware_proto import messages as m
from firmware_proto import units
from firmware_proto.framing import decode_frame
from firmware_proto.messages import decode_command, decode_reply
from support import nomadic_client_vectors

VECTORS = nomadic_client_vectors()


def _args(call: str) -> list[str]:
    inside = re.match(r"\w+\((.*)\)$", call).group(1)
    return [a for a in inside.split(",") if a]


def build_call(call: str) -> m.Message:
    """The message our API builds for a Nomadic client call like ``vm(100,-50,0)``."""
    name = call.split("(")[0]
    args = _args(call)
    ints = [int(a) for a in args if re.fullmatch(r"-?\d+", a)]
    if name == "conf_sn":
        if args[1] == "standard_order":
            return m.CONF_SN(int(args[0]), m.STANDARD_SONAR_ORDER)
        return m.CONF_SN.ring_off(int(args[0]))
    if name == "ws":
        return m.WS(bool(ints[0]), bool(ints[1]), bool(ints[2]), ints[3])
    simple = {
        "gs": m.GS,
        "st": m.ST,
        "lp": m.LP,
        "zr": m.ZR,
        "get_sn": m.GET_SN,
        "get_rc": m.GET_RC,
        "get_rv": m.GET_RV,
        "get_ra": m.GET_RA,
        "get_bp": m.GET_BP,
        "conf_tm": m.CONF_TM,
        "ac": m.AC,
        "sp": m.SP,
        "vm": m.VM,
        "pr": m.PR,
        "mv": m.MV,
        "dp": m.DP,
        "da": m.DA,
        "conf_ser": m.CONF_SER,
    }
    return simple[name](*ints)


@pytest.mark.parametrize("vector", VECTORS, ids=[v["call"] for v in VECTORS])
def test_request_bytes_match_the_nomadic_client(vector):
    assert build_call(vector["call"]).to_bytes().hex(" ") == vector["request_hex"]


@pytest.mark.parametrize("vector", VECTORS, ids=[v["call"] for v in VECTORS])
def test_request_decodes_back_to_the_call(vector):
    frame = decode_frame(bytes.fromhex(vector["request_hex"]))
    assert decode_command(frame) == build_call(vector["call"])


def _expected_fields(reply: m.Message) -> dict[str, int]:
    """The client's State[] fields this reply type updates, as our reply decodes them."""
    if isinstance(reply, m.StateReply):
        s = reply.state
        out = {f"sonar_{i}": r for i, r in enumerate(s.sonar_ranges_in)}
        out.update(
            bumper=s.bumper,
            conf_x=s.x_tenth_in,
            conf_y=s.y_tenth_in,
            conf_steer=s.heading_tenth_deg,
            conf_turret=s.turret_tenth_deg,
            vel_right=s.right_wheel_speed,
            vel_left=s.left_wheel_speed,
            vel_turret=s.turret_speed,
            motor_status=s.motor_status,
            compass=s.compass,
        )
        return out
    if isinstance(reply, m.SonarReply):
        return {f"sonar_{i}": r for i, r in enumerate(reply.sonar_ranges_in)}
    if isinstance(reply, m.ConfigurationReply):
        return dict(
            conf_x=reply.x_tenth_in,
            conf_y=reply.y_tenth_in,
            conf_steer=reply.heading_tenth_deg,
            conf_turret=reply.turret_tenth_deg,
        )
    if isinstance(reply, m.VelocityReply):
        return dict(vel_right=reply.right_wheel_speed, vel_left=reply.left_wheel_speed, vel_turret=reply.unused)
    if isinstance(reply, m.BumperReply):
        return dict(bumper=reply.bumper)
    raise AssertionError(f"no expectation for {reply!r}")


@pytest.mark.parametrize("vector", VECTORS, ids=[v["call"] for v in VECTORS])
def test_reply_decodes_to_what_the_client_decoded(vector):
    raw = bytes.fromhex(vector["reply_hex"])
    reply = decode_reply(decode_frame(raw))
    assert reply.frame_type == decode_frame(bytes.fromhex(vector["request_hex"])).type
    expected = vector["client_state_after_reply"]
    got = _expected_fields(reply)
    assert got == {k: expected[k] for k in got}
    assert reply.to_bytes() == raw


def test_worked_example_c_voltages_and_time():
    raw = bytes.fromhex(
        "01 2C 00 07 0A 0B 0C 0D 0E 0F 10 11 12 13 14 15 16 17 18 19 01 02 00 D2 84 2E 16 84 03 00 00"
        " 64 00 32 80 00 00 00 00 03 40 E2 01 00 C8 D2 46 5C"
    )
    state = decode_reply(decode_frame(raw)).state
    assert state.bumper == 513
    assert state.controller_time_ms == 123456
    assert state.cpu_voltage_v == pytest.approx(10.447, abs=5e-4)
    assert state.motor_voltage_v == pytest.approx(11.489, abs=5e-4)
    assert state.heading_tenth_deg == 900 and state.left_wheel_speed == -50


def test_more_verified_frames_from_section_2_4():
    cases = {
        "01 06 00 0c d2 84 2e 16 ad 5c": m.DP(-1234, 5678),
        "01 06 00 1e 84 03 00 00 ac 5c": m.DA(900, 0),
        "01 08 00 05 87 00 41 00 00 00 d6 5c": m.VM(*units.scout_vm(100, 300), 0),
        "01 02 00 08 0b 5c": m.NAK(),
    }
    for hex_frame, message in cases.items():
        assert message.to_bytes().hex(" ") == hex_frame
    assert m.SPECIAL(bytes.fromhex("06 00 00 28 34 12")).to_bytes().hex(" ") == "01 08 00 80 06 00 00 28 34 12 fd 5c"
