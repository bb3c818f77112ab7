"""The emulated controller firmware against the wire protocol (§2, §5, §6, §7.3, §13.2, §14).

Every test runs on a VirtualClock, so time moves only when the test moves it: the assertions
are about behaviour at a simulated instant, never about how long anything took.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto import units
from firmware_proto.framing import FrameFinder, encode_frame
from firmware_proto.messages import (
    AC,
    CONF_SN,
    CONF_TM,
    DA,
    DP,
    GET_BP,
    GET_RA,
    GET_RC,
    GET_RV,
    GET_SN,
    GS,
    LP,
    MV,
    PR,
    SP,
    SPECIAL,
    ST,
    VM,
    WS,
    ZR,
    AccelerationReply,
    BumperReply,
    ConfigurationReply,
    MessageType,
    MVMode,
    SonarReply,
    SpecialReply,
    StateReply,
    VelocityReply,
    decode_reply,
)
from firmware_proto.state import BatteryLevel
from sim_backend.clock import VirtualClock
from sim_backend.controller import NAK_FRAME, ControllerConfig, ScoutController, build_controller
from sim_backend.robot import SimRobot
from sim_backend.world import Pose, World
from support import nomadic_client_vectors

VECTORS = nomadic_client_vectors()
OPEN = World("open", np.zeros((0, 4)), Pose(0.0, 0.0, 0.0))


def box(half_m: float = 1.5) -> World:
    h = half_m
    walls = [[-h, -h, h, -h], [h, -h, h, h], [h, h, -h, h], [-h, h, -h, -h]]
    return World("box", np.array(walls, dtype=float), Pose(0.0, 0.0, 0.0))


class Bench:
    """A controller on a virtual clock, with helpers that speak frames."""

    def __init__(self, world: World = OPEN, config: ControllerConfig | None = None, seed: int = 1) -> None:
        self.clock = VirtualClock()
        self.robot = SimRobot(world, seed=seed, sonar_noise_in=0.0)
        self.ctl = ScoutController(self.robot, self.clock, config=config)

    def frames(self, data: bytes):
        found = FrameFinder().feed(data)
        assert all(not isinstance(f, Exception) for f in found), found
        return found

    def send(self, message) -> list:
        """Send one command; return the decoded replies that came back at once."""
        return [decode_reply(f) for f in self.frames(self.ctl.receive(message.to_bytes()))]

    def ask(self, message):
        replies = self.send(message)
        assert len(replies) == 1, replies
        return replies[0]

    def state(self):
        return self.ask(GS()).state

    def wait(self, seconds: float) -> list:
        """Let time pass in 5 ms steps; return the delayed replies that came due."""
        out = []
        for _ in range(round(seconds / 0.005)):
            self.clock.advance(0.005)
            out += [decode_reply(f) for f in self.frames(self.ctl.poll())]
        return out


# ------------------------------------------------------------------ golden vectors (§13.2)


def test_every_golden_request_gets_one_reply_of_the_golden_shape():
    bench = Bench(box())
    for vector in VECTORS:
        request = bytes.fromhex(vector["request_hex"])
        golden = bytes.fromhex(vector["reply_hex"])
        out = bench.ctl.receive(request)
        for _ in range(400):  # WS may answer later; give it up to 2 s of simulated time
            if out:
                break
            bench.clock.advance(0.005)
            out = bench.ctl.poll()
        frames = bench.frames(out)
        assert len(frames) == 1, vector["call"]
        assert frames[0].type == golden[3], vector["call"]
        assert len(frames[0].raw) == len(golden), vector["call"]
        decoded = decode_reply(frames[0])
        assert type(decoded) is type(decode_reply(bench.frames(golden)[0])), vector["call"]
    assert bench.ctl.counters.frames == len(VECTORS)
    assert bench.ctl.counters.naks == 0


def test_state_reply_echoes_type_and_is_48_bytes():
    bench = Bench()
    for message in (GS(), ST(), LP(), VM(0, 0), AC(300, 300), SP(200, 200), CONF_TM(0), ZR(), DP(0, 0), DA(0)):
        raw = bench.ctl.receive(message.to_bytes())
        assert len(raw) == 48 and raw[3] == message.TYPE
        assert isinstance(decode_reply(bench.frames(raw)[0]), StateReply)


# ------------------------------------------------------------------ framing, NAKs, chunking


def test_garbage_and_broken_frames_get_no_reply_and_are_counted():
    bench = Bench()
    gs = GS().to_bytes()
    broken_checksum = bytearray(VM(10, 10).to_bytes())
    broken_checksum[-2] ^= 0xFF
    broken_end = bytearray(ST().to_bytes())
    broken_end[-1] = 0x00
    stream = b"\x00\xffjunk" + gs + bytes(broken_checksum) + bytes(broken_end) + b"\x01\xff\xff" + gs + b"\x5c\x5c"
    out = bench.ctl.receive(stream)
    frames = bench.frames(out)
    assert [f.type for f in frames] == [MessageType.GS, MessageType.GS]
    assert len(out) == 96  # two state replies, nothing else
    assert bench.ctl.counters.frames == 2
    assert bench.ctl.counters.bad_frames == 3
    bench.wait(1.0)
    assert bench.ctl.poll() == b""


def test_a_false_header_holds_frames_back_only_until_the_frame_gap():
    bench = Bench()
    out = bench.ctl.receive(b"\x01\x01\x01" + GS().to_bytes())  # claims LENGTH 257
    assert out == b""
    assert bench.ctl.awaiting_reply
    late = bench.wait(ControllerConfig().frame_gap_timeout_s + 0.005)
    assert [r.reply_type for r in late] == [MessageType.GS]
    assert bench.ctl.counters.abandoned_partials == 1
    assert not bench.ctl.awaiting_reply


def test_a_frame_split_across_chunks_is_answered_once_complete():
    bench = Bench()
    frame = VM(100, -50).to_bytes()
    assert bench.ctl.receive(frame[:5]) == b""
    bench.clock.advance(0.01)
    out = bench.ctl.receive(frame[5:])
    assert [f.type for f in bench.frames(out)] == [MessageType.VM]


@pytest.mark.parametrize(
    "frame_type",
    [
        MessageType.CT,
        MessageType.PA,
        MessageType.TK,
        MessageType.GET_IR,
        MessageType.CONF_LS,
        MessageType.SETUP_LS,
        99,
        200,
        0,
    ],
)
def test_unsupported_and_unknown_types_get_the_bare_nak(frame_type):
    bench = Bench()
    out = bench.ctl.receive(encode_frame(frame_type, b"\x00" * 7))
    assert out == bytes.fromhex("01 02 00 08 0B 5C") == NAK_FRAME
    assert bench.ctl.counters.naks == 1


def test_the_n200_connect_ct_frame_is_naked():
    assert Bench().ctl.receive(bytes.fromhex("01 09 00 06 FF FF FF FF FF 01 01 0D 5C")) == NAK_FRAME


@pytest.mark.parametrize(
    "frame",
    [
        encode_frame(MessageType.VM, b"\x64\x00\x32\x80"),  # VM payload short by one axis
        encode_frame(MessageType.GS, b"\x00"),  # GS carries no payload
        encode_frame(MessageType.CONF_SN, bytes([15, 0, 2, 20] + [255] * 13)),  # sonar 20 does not exist
        encode_frame(MessageType.CONF_TM, b""),
    ],
)
def test_payload_that_does_not_decode_gets_a_nak(frame):
    bench = Bench()
    assert bench.ctl.receive(frame) == NAK_FRAME
    assert bench.ctl.counters.decode_errors == 1


def _mixed_stream() -> bytes:
    parts = [
        GS().to_bytes(),
        b"\x01\x02garbage",
        VM(100, -50).to_bytes(),
        encode_frame(MessageType.CT, bytes(7)),
        b"\x5c\x01\xff\xff",
        GET_SN().to_bytes(),
        CONF_SN(15).to_bytes(),
        GET_BP().to_bytes(),
        ST().to_bytes(),
    ]
    return b"".join(parts)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=len(_mixed_stream()) - 1), max_size=30))
def test_receive_is_independent_of_chunking(cuts):
    stream = _mixed_stream()
    whole = Bench(seed=3).ctl.receive(stream)
    bench = Bench(seed=3)
    bounds = [0, *sorted(set(cuts)), len(stream)]
    chunked = b"".join(bench.ctl.receive(stream[a:b]) for a, b in pairwise(bounds))
    assert chunked == whole
    assert [f.type for f in bench.frames(chunked)] == [7, 5, 8, 20, 15, 27, 9]


# ------------------------------------------------------------------ motion


def test_vm_ramps_at_the_ac_acceleration_and_holds_the_target():
    bench = Bench()
    bench.ask(AC(100, 100))
    bench.ask(VM(200, 200))
    bench.wait(1.0)
    s = bench.state()
    assert abs(s.right_wheel_speed - 100) <= 1 and abs(s.left_wheel_speed - 100) <= 1
    bench.wait(1.5)
    s = bench.state()
    assert s.right_wheel_speed == 200 and s.left_wheel_speed == 200
    assert s.status.right_wheel_moving and s.status.left_wheel_moving


def test_default_acceleration_is_300_until_ac_sets_another():
    bench = Bench()
    bench.ask(VM(300, -300))
    bench.wait(0.5)
    s = bench.state()
    assert abs(s.right_wheel_speed - 150) <= 1 and abs(s.left_wheel_speed + 150) <= 1


def test_vm_is_clamped_to_the_maximum_wheel_speed():
    bench = Bench(config=ControllerConfig(max_wheel_speed=250))
    bench.ask(VM(32767, -32767))
    bench.wait(2.0)
    s = bench.state()
    assert (s.right_wheel_speed, s.left_wheel_speed) == (250, -250)


def test_st_decelerates_to_zero_and_holds():
    bench = Bench()
    bench.ask(VM(300, 300))
    bench.wait(1.5)
    bench.ask(ST())
    bench.wait(0.5)
    assert 0 < bench.state().right_wheel_speed < 300  # still braking at 300 0.1 in/s^2
    bench.wait(1.0)
    s = bench.state()
    assert (s.right_wheel_speed, s.left_wheel_speed) == (0, 0) and not s.status.wheels_moving


def test_lp_removes_the_drive_and_clears_the_moving_bits():
    bench = Bench()
    bench.ask(VM(200, 200))
    bench.wait(1.0)
    s = bench.ask(LP()).state
    assert not s.status.wheels_moving
    bench.wait(1.5)
    assert bench.state().right_wheel_speed == 0


def test_straight_drive_odometry_matches_the_true_pose():
    bench = Bench()
    bench.ask(VM(200, 200))
    bench.wait(2.0)
    s = bench.state()
    assert s.x_m == pytest.approx(bench.ctl.true_pose.x, abs=0.003)
    assert s.y_tenth_in == 0 and s.heading_tenth_deg == 0


def test_pr_moves_each_wheel_by_its_distance_and_stops():
    bench = Bench()
    bench.ask(SP(200, 200))
    bench.ask(PR(120, 120))
    bench.wait(3.0)
    s = bench.state()
    assert abs(s.x_tenth_in - 120) <= 1
    assert not s.status.wheels_moving and s.right_wheel_speed == 0


def test_pr_in_place_turns_by_the_rotation_constant():
    bench = Bench()
    bench.ask(PR(120, -120))
    bench.wait(3.0)
    s = bench.state()
    expected = round(12.0 / units.ROTATION_CONSTANT_IN_PER_DEG * 10)  # 12 in of wheel travel
    assert abs(s.heading_tenth_deg - expected) <= 2
    assert abs(s.x_tenth_in) <= 1 and abs(s.y_tenth_in) <= 1


def test_pr_blocked_by_a_wall_does_not_finish():
    bench = Bench(box(0.5))  # body radius 0.2 m: 0.3 m of room ahead
    bench.ask(PR(2000, 2000))  # 5 m
    bench.wait(6.0)
    s = bench.state()
    assert s.bumper & 1  # front zone pressed
    assert s.status.wheels_moving  # still trying to finish the move
    assert bench.ctl.true_pose.x == pytest.approx(0.3, abs=0.01)


def test_mv_sets_per_wheel_modes():
    bench = Bench()
    bench.ask(MV(MVMode.AC, 100, MVMode.AC, 200))
    accel = bench.ask(GET_RA())
    assert isinstance(accel, AccelerationReply)
    assert (accel.right_wheel_accel, accel.left_wheel_accel) == (100, 200)
    bench.ask(MV(MVMode.VM, 150, MVMode.VM, -150))
    bench.wait(2.0)
    s = bench.state()
    assert (s.right_wheel_speed, s.left_wheel_speed) == (150, -150)
    bench.ask(MV(MVMode.IGNORE, 0, MVMode.VM, 150))
    bench.wait(2.0)
    s = bench.state()
    assert (s.right_wheel_speed, s.left_wheel_speed) == (150, 150)


@pytest.mark.parametrize("mode", [MVMode.PA, MVMode.TQ, MVMode.MT, 9, 300])
def test_mv_with_an_unsupported_mode_is_naked_and_changes_nothing(mode):
    bench = Bench()
    out = bench.ctl.receive(MV(MVMode.VM, 200, mode, 100).to_bytes())
    assert out == NAK_FRAME
    bench.wait(1.0)
    assert bench.state().right_wheel_speed == 0


# ------------------------------------------------------------------ watchdog (CONF_TM)


def test_watchdog_stops_the_wheels_after_the_timeout_without_frames():
    bench = Bench()
    bench.ask(CONF_TM(1))
    bench.ask(VM(200, 200))
    bench.wait(3.0)  # 1 s to expiry, 0.67 s to brake from 200 at 300
    assert bench.ctl.counters.watchdog_expiries == 1
    s = bench.state()
    assert (s.right_wheel_speed, s.left_wheel_speed) == (0, 0)


def test_any_valid_frame_rearms_the_watchdog():
    bench = Bench()
    bench.ask(CONF_TM(1))
    bench.ask(VM(200, 200))
    for _ in range(8):
        bench.wait(0.5)
        bench.ask(GET_BP())
    assert bench.ctl.counters.watchdog_expiries == 0
    assert bench.state().right_wheel_speed == 200


def test_watchdog_is_off_at_power_on_and_conf_tm_zero_disables_it():
    bench = Bench()
    bench.ask(VM(200, 200))
    bench.wait(3.0)
    assert bench.state().right_wheel_speed == 200
    bench.ask(CONF_TM(1))
    bench.ask(CONF_TM(0))
    bench.wait(3.0)
    assert bench.state().right_wheel_speed == 200
    assert bench.ctl.counters.watchdog_expiries == 0


def test_power_on_watchdog_is_a_setting():
    bench = Bench(config=ControllerConfig(power_on_watchdog_s=1))
    bench.ask(VM(200, 200))
    bench.wait(3.0)
    assert bench.state().right_wheel_speed == 0


# ------------------------------------------------------------------ odometry overwrites


def test_dp_da_zr_overwrite_the_odometry():
    bench = Bench()
    s = bench.ask(DP(-1234, 5678)).state
    assert (s.x_tenth_in, s.y_tenth_in) == (-1234, 5678)
    s = bench.ask(DA(900, 0)).state
    assert s.heading_tenth_deg == 900
    rc = bench.ask(GET_RC())
    assert isinstance(rc, ConfigurationReply)
    assert (rc.x_tenth_in, rc.y_tenth_in, rc.heading_tenth_deg) == (-1234, 5678, 900)
    assert bench.ask(DA(-900, 0)).state.heading_tenth_deg == 2700  # reported within 0..3599
    reply = bench.ask(ZR())
    assert reply.reply_type == MessageType.ZR
    assert (reply.state.x_tenth_in, reply.state.y_tenth_in, reply.state.heading_tenth_deg) == (0, 0, 0)
    assert bench.ctl.true_pose == Pose(0.0, 0.0, 0.0)  # odometry only; the body did not move


def test_slow_zeroing_replies_once_when_done_within_a_second():
    bench = Bench(config=ControllerConfig(zeroing_time_s=0.5))
    bench.ask(DP(100, 100))
    assert bench.send(ZR()) == []
    late = bench.wait(0.6)
    assert len(late) == 1 and late[0].reply_type == MessageType.ZR
    assert late[0].state.x_tenth_in == 0


def test_odometry_beyond_the_s16_range_saturates():
    bench = Bench()
    bench.ask(DP(32760, -32760))
    bench.ask(VM(300, 300))
    bench.wait(2.0)
    s = bench.state()
    assert s.x_tenth_in == 32767 and s.y_tenth_in == -32760
    assert bench.ctl.counters.odometry_saturations >= 1


# ------------------------------------------------------------------ sonar ring (CONF_SN)


def test_conf_sn_fires_one_transducer_per_period_in_order():
    bench = Bench(box())
    assert bench.state().sonar_ranges_in == (255,) * 16  # power-on: ring off
    bench.ask(CONF_SN(15))
    bench.wait(0.055)
    assert bench.state().sonar_ranges_in == (255,) * 16
    bench.wait(0.005)  # 60 ms after CONF_SN: the first in the order fired
    ranges = bench.state().sonar_ranges_in
    assert [i for i, r in enumerate(ranges) if r != 255] == [0]
    assert ranges[0] == round((1.5 - 7.5 * 0.0254) / 0.0254)  # wall 1.5 m ahead, ring 7.5 in out
    bench.wait(0.060)
    assert [i for i, r in enumerate(bench.state().sonar_ranges_in) if r != 255] == [0, 2]
    bench.wait(0.96)
    assert all(r != 255 for r in bench.state().sonar_ranges_in)


def test_get_sn_reports_the_ring_and_time():
    bench = Bench(box())
    bench.ask(CONF_SN(15))
    bench.wait(1.0)
    reply = bench.ask(GET_SN())
    assert isinstance(reply, SonarReply)
    assert reply.sonar_ranges_in == bench.state().sonar_ranges_in
    assert reply.controller_time_ms == 1000


@pytest.mark.parametrize("off", [CONF_SN.ring_off(), CONF_SN(0)])
def test_ring_off_reads_255(off):
    bench = Bench(box())
    bench.ask(CONF_SN(15))
    bench.wait(1.0)
    bench.ask(off)
    bench.wait(1.0)
    assert bench.state().sonar_ranges_in == (255,) * 16


# ------------------------------------------------------------------ e-stop, WS, misc replies


def test_estop_stops_the_wheels_and_keeps_them_stopped_while_pressed():
    bench = Bench()
    bench.ask(VM(200, 200))
    bench.wait(1.0)
    bench.robot.press_estop()
    bench.wait(0.01)
    s = bench.state()
    assert s.emergency_stop and (s.right_wheel_speed, s.left_wheel_speed) == (0, 0)
    x_pressed = bench.ctl.true_pose.x
    bench.ask(VM(200, 200))
    bench.wait(1.0)
    assert bench.ctl.true_pose.x == x_pressed
    assert bench.ctl.counters.estop_refusals == 1
    bench.robot.release_estop()
    bench.wait(1.0)
    s = bench.state()
    assert not s.emergency_stop and s.right_wheel_speed == 0  # stays stopped until told again
    bench.ask(VM(200, 200))
    bench.wait(1.0)
    assert bench.state().right_wheel_speed > 0


def test_ws_replies_when_the_wheels_have_stopped():
    bench = Bench()
    bench.ask(PR(200, 200))
    assert bench.send(WS(True, True, False, 10)) == []
    assert bench.ctl.awaiting_reply
    late = bench.wait(5.0)
    assert len(late) == 1 and late[0].reply_type == MessageType.WS
    assert not late[0].state.status.wheels_moving
    assert abs(late[0].state.x_tenth_in - 200) <= 1
    assert late[0].state.controller_time_ms < 4000  # well before its 10 s timeout


def test_ws_replies_at_its_timeout_without_stopping_the_robot():
    bench = Bench()
    bench.ask(VM(100, 100))
    assert bench.send(WS(True, True, False, 2)) == []
    assert bench.wait(1.99) == []
    late = bench.wait(0.02)
    assert len(late) == 1 and late[0].state.controller_time_ms == 2000
    assert late[0].state.right_wheel_speed == 100


def test_ws_on_stopped_wheels_or_with_timeout_zero_replies_at_once():
    bench = Bench()
    assert len(bench.send(WS(True, True, False, 5))) == 1
    bench.ask(VM(100, 100))
    assert len(bench.send(WS(True, True, False, 0))) == 1


def test_a_frame_during_ws_ends_the_wait_and_both_replies_come_in_order():
    bench = Bench()
    bench.ask(VM(100, 100))
    assert bench.send(WS(True, True, False, 10)) == []
    replies = bench.send(GS())
    assert [r.reply_type for r in replies] == [MessageType.WS, MessageType.GS]
    assert bench.ctl.counters.ws_interrupted == 1


def test_get_rv_and_get_bp_report_wheels_and_bumpers():
    bench = Bench(box(0.5))
    bench.ask(VM(200, 200))
    bench.wait(2.0)  # drives into the wall 0.3 m ahead
    velocity = bench.ask(GET_RV())
    assert isinstance(velocity, VelocityReply) and (velocity.right_wheel_speed, velocity.left_wheel_speed) == (0, 0)
    bumpers = bench.ask(GET_BP())
    assert isinstance(bumpers, BumperReply) and bumpers.bumper & 1 and bumpers.controller_time_ms == 2000
    assert bench.state().bumper_zones[0] == 0


def test_special_gets_an_empty_user_reply_or_a_nak():
    bench = Bench()
    reply = bench.ask(SPECIAL(bytes.fromhex("06 00 00 28 34 12")))
    assert isinstance(reply, SpecialReply) and reply.user_packet == bytes.fromhex("04 00 00 28")
    assert bench.ctl.receive(SPECIAL(b"\x09\x00\x00").to_bytes()) == NAK_FRAME  # header lies about length
    nak_bench = Bench(config=ControllerConfig(special_reply="nak"))
    assert nak_bench.ctl.receive(SPECIAL(bytes.fromhex("06 00 00 28 34 12")).to_bytes()) == NAK_FRAME


def test_state_trailer_time_battery_and_voltages():
    bench = Bench()
    bench.clock.advance(1.2345)
    s = bench.state()
    assert s.controller_time_ms == 1234  # whole milliseconds since power-on
    assert s.status.battery_level is BatteryLevel.HIGH
    assert s.motor_voltage_v == pytest.approx(bench.robot.motor_voltage_v, abs=0.03)
    assert s.cpu_voltage_v == pytest.approx(bench.robot.cpu_voltage_v, abs=0.03)
    assert s.compass == 0 and s.turret_tenth_deg == 0


def test_battery_level_follows_the_configured_thresholds():
    bench = Bench(config=ControllerConfig(battery_high_v=13.0, battery_medium_v=12.0))
    assert bench.state().status.battery_level is BatteryLevel.MEDIUM


def test_build_controller_starts_at_the_world_start_pose():
    ctl = build_controller("straight-wall", clock=VirtualClock(), seed=1)
    assert ctl.true_pose == World.load("straight-wall").start


@pytest.mark.parametrize(
    "setting, value",
    [
        ("max_wheel_speed", 0),
        ("physics_step_s", 0.05),
        ("zeroing_time_s", 1.0),
        ("special_reply", "maybe"),
        ("power_on_watchdog_s", 256),
    ],
)
def test_bad_settings_are_refused_by_name(setting, value):
    with pytest.raises(ValueError, match=setting):
        ControllerConfig(**{setting: value})


def test_unknown_setting_is_refused_by_name():
    with pytest.raises(ValueError, match="wheel_sped"):
        ControllerConfig.from_dict({"wheel_sped": 100})


def test_physics_runs_at_the_fixed_step_up_to_the_clock():
    bench = Bench()
    bench.clock.advance(1.0)
    bench.ctl.advance_to(bench.clock.now())
    assert bench.ctl.counters.physics_steps == 200
    bench.ctl.advance_to(0.5)  # the past: nothing to do
    assert bench.ctl.counters.physics_steps == 200
    assert math.isclose(bench.ctl.controller_time_ms, 1000)
