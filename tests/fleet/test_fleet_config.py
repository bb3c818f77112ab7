"""The [fleet] section: off by default (no port opened), every mistake named by its key, and
credentials files other users could read refused."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from scoutd.fleet.config import (
    FleetSettings,
    open_session,
    own_password,
    settings_from_section,
    zenoh_config,
)
from scoutd.fleet.errors import FleetConfigError, FleetError
from scoutd.fleet.keys import check_file_name, file_key, robot_of
from scoutd.service.config import ConfigError, load_config


def write(tmp_path, text: str):
    path = tmp_path / "scoutd.toml"
    path.write_text(text)
    return path


def listening_sockets_of_this_process() -> int:
    listing = subprocess.run(["ss", "-ltnupH"], capture_output=True, text=True, check=True).stdout
    return listing.count(f"pid={os.getpid()},")


def test_no_fleet_section_means_no_fleet_and_no_port(tmp_path):
    config = load_config(write(tmp_path, "[loop]\nrate_hz = 10.0\n"))
    assert not config.fleet.configured
    settings = settings_from_section(config.fleet, robot_id="scout-1")
    before = listening_sockets_of_this_process()
    session = open_session(settings)  # even a session opened from it listens nowhere
    try:
        assert listening_sockets_of_this_process() == before
    finally:
        session.close()


def test_a_fleet_section_with_endpoints_joins(tmp_path):
    config = load_config(
        write(
            tmp_path,
            '[fleet]\nrobot_id = "scout-2"\nlisten = ["tcp/0.0.0.0:7447"]\nconnect = ["tcp/192.168.1.20:7447"]\n',
        )
    )
    assert config.fleet.configured
    settings = settings_from_section(config.fleet)
    assert settings.robot_id == "scout-2"
    zenoh = zenoh_config(settings)
    assert json.loads(zenoh.get_json("connect/endpoints")) == ["tcp/192.168.1.20:7447"]
    assert json.loads(zenoh.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(zenoh.get_json("scouting/multicast/enabled")) is False


@pytest.mark.parametrize(
    "text, key, says",
    [
        ('listen = "tcp/0.0.0.0:7447"', "fleet.listen", "a list of strings"),
        ('listen = ["0.0.0.0:7447"]', "fleet.listen", "Zenoh endpoints such as"),
        ('connect = ["tcp/10.0.0.1:99999"]', "fleet.connect", "is not one"),
        ('robot_id = "scout/2"', "fleet.robot_id", "letters, digits"),
        ('user = "robot"', "fleet.password_file", "authentication needs both"),
        ('password_file = "relative/path"', "fleet.password_file", "absolute path"),
        ('tls_root_ca = "/etc/scoutd/ca.pem"', "fleet.tls_certificate", "TLS needs all of"),
        (
            'tls_root_ca = "/a"\ntls_certificate = "/b"\ntls_private_key = "/c"\nlisten = ["tcp/0.0.0.0:7447"]',
            "fleet.listen",
            "not a tls/ endpoint",
        ),
        ("endpoints = []", "fleet.endpoints", "not a known key"),
        ('operators = ["workstation"]', "fleet.operators", "without credentials no peer has a name"),
        ('user = "robot"\npassword_file = "/p"\noperators = ["work station"]', "fleet.operators", "is not one"),
        ('user = "robot"\npassword_file = "/p"\noperators = "workstation"', "fleet.operators", "a list of strings"),
    ],
)
def test_each_mistake_names_its_key(tmp_path, text, key, says):
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, f"[fleet]\n{text}\n"))
    assert key in str(info.value) and says in str(info.value)


def test_a_password_file_others_can_read_is_refused(tmp_path):
    secrets = tmp_path / "passwords"
    secrets.write_text("robot:pw\n")
    os.chmod(secrets, 0o644)
    settings = FleetSettings("scout-1", user="robot", password_file=str(secrets))
    with pytest.raises(FleetConfigError, match="chmod 600"):
        own_password(settings)
    os.chmod(secrets, 0o600)
    assert own_password(settings) == "pw"
    with pytest.raises(FleetConfigError, match="has no line nobody:PASSWORD"):
        own_password(FleetSettings("scout-1", user="nobody", password_file=str(secrets)))
    with pytest.raises(FleetConfigError, match="cannot be read"):
        own_password(FleetSettings("scout-1", user="robot", password_file=str(tmp_path / "missing")))


def test_a_host_name_that_is_no_robot_id_is_refused_naming_the_key():
    with pytest.raises(FleetConfigError, match="fleet.robot_id"):
        FleetSettings("scout 2")


@pytest.mark.parametrize("name", ["../etc/passwd", "a/b.mcap", "*.mcap", ".hidden.part", "x" * 300, ""])
def test_file_names_that_could_escape_or_match_many_are_refused(name):
    with pytest.raises(FleetError):
        check_file_name(name)


def test_keys_name_the_robot():
    key = file_key("scout-1", "demos", "wall-20260101-120000.mcap")
    assert key == "superscout/scout-1/file/demos/wall-20260101-120000.mcap"
    assert robot_of(key) == "scout-1"


def test_operators_turn_on_zenoh_access_control_on_robots_only(tmp_path):
    secrets = tmp_path / "passwords"
    secrets.write_text("robot:pw\n")
    os.chmod(secrets, 0o600)
    settings = FleetSettings("scout-1", user="robot", password_file=str(secrets), operators=("workstation",))
    acl = json.loads(zenoh_config(settings, robot=True).get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    operators = [s for s in acl["subjects"] if s.get("usernames") or s.get("cert_common_names")]
    assert {name for s in operators for name in (s.get("usernames") or []) + (s.get("cert_common_names") or [])} == {
        "workstation"
    }
    assert not json.loads(zenoh_config(settings).get_json("access_control"))["enabled"]  # the workstation's
    assert not json.loads(zenoh_config(FleetSettings("scout-1"), robot=True).get_json("access_control"))["enabled"]
    with pytest.raises(FleetConfigError, match="fleet.operators"):
        FleetSettings("scout-1", operators=("workstation",))
