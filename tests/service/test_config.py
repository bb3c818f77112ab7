"""scoutd.toml: the example loads, every kind of mistake gives one error naming file and key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from scoutd.service import config as cfg
from scoutd.service.config import Config, ConfigError, load_config

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "systemd" / "scoutd.toml"


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "scoutd.toml"
    path.write_text(text)
    return path


def error_of(tmp_path, text: str, **kw) -> ConfigError:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path, **kw)
    assert str(path) in str(info.value)
    return info.value


def test_example_file_loads_and_equals_the_defaults():
    config = load_config(EXAMPLE)
    assert config == Config()
    assert config.source == str(EXAMPLE)


def test_example_file_mentions_every_key():
    text = EXAMPLE.read_text()
    for section, keys in cfg.schema().items():
        assert f"[{section}]" in text
        for key in keys:
            assert f"\n{key} = " in text, f"{section}.{key} is missing from {EXAMPLE}"


def test_empty_file_gives_the_defaults(tmp_path):
    config = load_config(write(tmp_path, ""))
    assert config.loop.rate_hz == 10.0
    assert config.robot.sonar_order == cfg.STANDARD_SONAR_ORDER
    assert config.socket.mode == 0o660


def test_values_are_read_and_converted(tmp_path):
    config = load_config(
        write(
            tmp_path,
            """
[robot]
url = "socket://127.0.0.1:7000"
sonar_order = [0, 8]
[loop]
rate_hz = 20
[socket]
mode = 0o600
[log]
level = "debug"
""",
        )
    )
    assert config.robot.url == "socket://127.0.0.1:7000"
    assert config.robot.sonar_order == (0, 8)
    assert config.loop.rate_hz == 20.0 and isinstance(config.loop.rate_hz, float)
    assert config.socket.mode == 0o600
    assert config.log.level == "debug"


def test_sections_are_frozen():
    config = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.loop.rate_hz = 50  # type: ignore[misc]


def test_to_dict_round_trips_through_overrides(tmp_path):
    original = load_config(write(tmp_path, "[loop]\nrate_hz = 25.0\n[robot]\nsonar_order = [3, 4, 5]\n"))
    as_dict = original.to_dict()
    assert as_dict["robot"]["sonar_order"] == [3, 4, 5]
    assert as_dict["loop"]["rate_hz"] == 25.0
    again = load_config(write(tmp_path, ""), overrides=as_dict)
    assert again == original


def test_constants_match_the_runtime():
    from firmware_proto.messages import STANDARD_SONAR_ORDER
    from scoutd.runtime.loop import WIRE_LIMIT_HZ
    from scoutd.runtime.safety import SafetyConfig

    assert cfg.STANDARD_SONAR_ORDER == STANDARD_SONAR_ORDER
    assert cfg.WIRE_LIMIT_HZ == WIRE_LIMIT_HZ
    from odrive_proto.cansimple import MAX_NODE_ID

    node_spec = cfg.schema()["drive"]["right_node_id"][0]
    assert node_spec.maximum == MAX_NODE_ID
    runtime = SafetyConfig()
    section = Config().safety
    assert (section.command_timeout_s, section.max_wheel_speed, section.max_wheel_accel) == (
        runtime.command_timeout_s,
        runtime.max_wheel_speed,
        runtime.max_wheel_accel,
    )


# -- one clear error ----------------------------------------------------------------------------
def test_out_of_range_names_key_value_and_expectation(tmp_path):
    err = error_of(tmp_path, "[loop]\nrate_hz = 100\n")
    assert err.problems == [("loop.rate_hz", "100 is wrong: expected a number above 0 and at most 64")]
    assert str(err).startswith(f"{tmp_path / 'scoutd.toml'}: loop.rate_hz: 100 is wrong")


@pytest.mark.parametrize(
    "text, key, expected",
    [
        ('[robot]\nbaud = "fast"\n', "robot.baud", "one of 4800, 9600, 19200, 38400"),
        ("[robot]\nbaud = 9601\n", "robot.baud", "one of 4800"),
        ("[robot]\nwatchdog_s = 0\n", "robot.watchdog_s", "a whole number at least 1 and at most 255"),
        ("[robot]\nwatchdog_s = 1.5\n", "robot.watchdog_s", "a whole number"),
        ("[robot]\nsonar_order = [0, 16]\n", "robot.sonar_order", "entries 0..15; 16 is not"),
        ("[robot]\nsonar_order = [1, 1]\n", "robot.sonar_order", "each sonar at most once"),
        ("[robot]\nsonar_order = []\n", "robot.sonar_order", "a list of 1..16 entries"),
        ('[robot]\nsonar_order = "all"\n', "robot.sonar_order", "a list of whole numbers"),
        ('[robot]\nurl = ""\n', "robot.url", "a non-empty string"),
        ("[loop]\nrate_hz = 0\n", "loop.rate_hz", "above 0"),
        ("[loop]\nrate_hz = nan\n", "loop.rate_hz", "a finite number"),
        ("[loop]\nrate_hz = true\n", "loop.rate_hz", "a finite number"),
        ("[safety]\nmax_wheel_speed = 40000\n", "safety.max_wheel_speed", "at most 32767"),
        ('[teleop]\ninput = "gamepd"\n', "teleop.input", 'did you mean "gamepad"?'),
        ('[teleop]\ndeadman_button = "left shoulder"\n', "teleop.deadman_button", "BTN_TL"),
        ('[teleop]\ndeadman_button = "BTN_TRIGGER_HAPPY1"\n', "teleop.deadman_button", "one of BTN_SOUTH"),
        ('[teleop]\ndeadman_button = "BTN_TR"\n', "teleop.deadman_button", "BTN_TR is turbo"),
        ('[teleop]\ninput = "keyboard"\n', "teleop.input", "no terminal for a keyboard"),
        ('[paths]\nstate_dir = "var/lib/scoutd"\n', "paths.state_dir", "an absolute path"),
        ('[socket]\npath = "@scoutd"\n', "socket.path", "abstract-namespace sockets are never used"),
        ('[socket]\npath = "/run/' + "x" * 120 + '"\n', "socket.path", "at most 107 bytes"),
        ("[socket]\nmode = 0o666\n", "socket.mode", "gives other users no access"),
        ("[socket]\nmode = 0o060\n", "socket.mode", "daemon's own user"),
        ('[monitor]\non_alert = "panic"\n', "monitor.on_alert", 'one of "stop", "slow"'),
        ('[monitor]\npage_command = "notify \'unbalanced"\n', "monitor.page_command", "splits into words"),
        ('[log]\nlevel = "verbose"\n', "log.level", 'one of "debug"'),
    ],
)
def test_wrong_values(tmp_path, text, key, expected):
    err = error_of(tmp_path, text)
    assert [k for k, _ in err.problems] == [key]
    assert expected in err.problems[0][1]


def test_mode_is_shown_in_octal(tmp_path):
    err = error_of(tmp_path, "[socket]\nmode = 0o666\n")
    assert "0o666 is wrong" in str(err)


def test_unknown_key_suggests_the_right_one(tmp_path):
    err = error_of(tmp_path, "[loop]\nrate_hzz = 20\n")
    assert err.problems[0][0] == "loop.rate_hzz"
    assert "did you mean loop.rate_hz?" in str(err)


def test_unknown_section_suggests_the_right_one(tmp_path):
    err = error_of(tmp_path, "[safty]\ncommand_timeout_s = 1\n")
    assert err.problems[0][0] == "[safty]"
    assert "did you mean [safety]?" in str(err)


def test_section_that_is_not_a_table(tmp_path):
    err = error_of(tmp_path, "loop = 3\n")
    assert err.problems == [("loop", "is 3, expected a [loop] table")]


def test_every_problem_in_one_error(tmp_path):
    err = error_of(tmp_path, "[loop]\nrate_hz = 100\n[robot]\nbaud = 1\nbogus = 2\n")
    assert sorted(k for k, _ in err.problems) == ["loop.rate_hz", "robot.baud", "robot.bogus"]
    assert "3 problems" in str(err)


def test_cross_check_loop_period_against_controller_watchdog(tmp_path):
    err = error_of(tmp_path, "[loop]\nrate_hz = 0.5\n[robot]\nwatchdog_s = 1\n")
    assert err.problems[0][0] == "loop.rate_hz"
    assert "stop the robot between ticks" in str(err)
    assert load_config(write(tmp_path, "[loop]\nrate_hz = 0.5\n[robot]\nwatchdog_s = 3\n")).loop.rate_hz == 0.5


def test_cross_check_the_link_latch_against_the_stale_threshold(tmp_path):
    err = error_of(tmp_path, "[loop]\nlink_stale_s = 0.5\nlink_latch_after_s = 0.3\n")
    assert err.problems[0][0] == "loop.link_latch_after_s"
    assert "cannot latch before it is stale" in str(err)
    config = load_config(write(tmp_path, "[loop]\nlink_stale_s = 0.5\nlink_latch_after_s = 2\n"))
    assert config.loop.link_latch_after_s == 2.0


# -- the CAN drive is checked only when chosen ---------------------------------------------------
def test_can_keys_unchecked_for_the_serial_drive(tmp_path):
    config = load_config(write(tmp_path, '[drive]\nkind = "serial"\nright_node_id = 99\n'))
    assert config.drive.kind == "serial"


def test_can_keys_checked_for_odrive(tmp_path):
    err = error_of(tmp_path, '[drive]\nkind = "odrive-can"\nright_node_id = 99\nright_direction = 0\n')
    assert sorted(k for k, _ in err.problems) == ["drive.right_direction", "drive.right_node_id"]


def test_odrive_wheels_need_distinct_node_ids(tmp_path):
    err = error_of(tmp_path, '[drive]\nkind = "odrive-can"\nright_node_id = 3\nleft_node_id = 3\n')
    assert err.problems[0][0] == "drive.left_node_id"


def test_odrive_config_loads(tmp_path):
    config = load_config(write(tmp_path, '[drive]\nkind = "odrive-can"\ncan_channel = "can1"\ngear_ratio = 9\n'))
    assert config.drive.can_channel == "can1" and config.drive.gear_ratio == 9.0


def test_unknown_key_in_drive_is_an_error_whatever_the_kind(tmp_path):
    err = error_of(tmp_path, '[drive]\ncan_chanel = "can0"\n')
    assert "did you mean drive.can_channel?" in str(err)


# -- overrides ------------------------------------------------------------------------------------
def test_overrides_apply_and_are_checked(tmp_path):
    path = write(tmp_path, "[loop]\nrate_hz = 10\n")
    assert load_config(path, overrides={"loop.rate_hz": 30}).loop.rate_hz == 30.0
    with pytest.raises(ConfigError, match="loop.rate_hz: 300 is wrong"):
        load_config(path, overrides={"loop.rate_hz": 300})
    with pytest.raises(ConfigError, match="section.key"):
        load_config(path, overrides={"rate_hz": 30})


# -- the file itself --------------------------------------------------------------------------------
def test_missing_file_names_path_and_example(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert str(path) in text and "systemd/scoutd.toml" in text and "--config" in text


def test_default_path_is_etc(monkeypatch, tmp_path):
    monkeypatch.setattr(cfg, "DEFAULT_CONFIG_PATH", tmp_path / "etc-scoutd.toml")
    with pytest.raises(ConfigError, match="etc-scoutd.toml"):
        load_config()
    assert str(Path("/etc/scoutd/scoutd.toml")) in cfg.load_config.__doc__


def test_syntax_error_names_line_and_column(tmp_path):
    err = error_of(tmp_path, "[loop]\nrate_hz = 10\nlink_stale_s = \n")
    assert "line 3, column 16" in str(err)
    assert "TOML syntax error" in str(err)


def test_not_utf8(tmp_path):
    path = tmp_path / "scoutd.toml"
    path.write_bytes(b'[log]\nlevel = "\xff"\n')
    with pytest.raises(ConfigError, match="line 2: not UTF-8"):
        load_config(path)


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_unreadable_file(tmp_path, monkeypatch):
    path = write(tmp_path, "")

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", denied)  # root reads anything, so fake the refusal
    with pytest.raises(ConfigError, match="permission denied"):
        load_config(path)


def test_check_command(capsys, tmp_path):
    assert cfg.main([str(EXAMPLE)]) == 0
    assert capsys.readouterr().out.strip().endswith(": OK")
    bad = write(tmp_path, "[loop]\nrate_hz = 100\n")
    assert cfg.main([str(bad)]) == 1
    assert "loop.rate_hz" in capsys.readouterr().err


def test_live_section_defaults_to_off_on_localhost(tmp_path):
    live = load_config(write(tmp_path, "")).live
    assert (live.enabled, live.address, live.port, live.allow_teleop) == (False, "127.0.0.1", 8765, False)


@pytest.mark.parametrize(
    "text, key, expected",
    [
        ('[live]\naddress = "localhost:8765"\n', "live.address", "an IP address"),
        ("[live]\nport = 70000\n", "live.port", "70000"),
        ('[live]\nallow_teleop = "yes"\n', "live.allow_teleop", "true or false"),
        ("[live]\nenable = true\n", "live.enable", "enabled"),
    ],
)
def test_live_section_errors_name_the_key(tmp_path, text, key, expected):
    err = error_of(tmp_path, text)
    assert key in str(err) and expected in str(err)
