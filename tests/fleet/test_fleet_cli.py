"""``scoutctl fleet ...`` against three robot processes, with the workstation's [fleet] file
given by --config; and ``scoutctl run --model NAME`` using a model installed in DATA/models/."""

from __future__ import annotations

import json
import shutil

import pytest

from scoutd import cli
from scoutd.fleet.transfer import sha256_file


def workstation_config(fleet, tmp_path):
    path = tmp_path / "fleet.toml"
    path.write_text(f'[fleet]\nrobot_id = "workstation"\nlisten = ["tcp/127.0.0.1:{fleet.workstation_port}"]\n')
    return path


def scoutctl(capsys, tmp_path, *argv):
    code = cli.main(["--state-dir", str(tmp_path / "workstation-data"), *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_status_requests_pull_and_push_from_the_command_line(fleet, tmp_path, artefacts, capsys):
    config = str(workstation_config(fleet, tmp_path))
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "status", "--json", "--config", config)
    rows = json.loads(out)
    assert code == 0 and [r["robot"] for r in rows] == ["scout-1", "scout-2", "scout-3"]
    assert not any(r["stale"] for r in rows)

    request_id = fleet.robots[1].ask("request")["id"]
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "requests", "--json", "--config", config)
    assert code == 0 and [(r["robot"], r["id"]) for r in json.loads(out)] == [("scout-2", request_id)]

    pulled = tmp_path / "pulled"
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "pull", str(pulled), "--config", config)
    assert code == 0 and "9 file(s) fetched" in out, out  # per robot: 2 recordings, 1 sidecar
    for robot in fleet.robots:
        for source in (robot.state_dir / "demos").iterdir():
            assert sha256_file(pulled / robot.robot / source.name) == sha256_file(source)
            assert f"{robot.robot}: fetched {pulled / robot.robot / source.name}" in out
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "pull", str(pulled), "--config", config)
    assert code == 0 and "0 file(s) fetched" in out and "9 already there" in out

    _, _, model = artefacts
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "push", str(model), "--all", "--config", config)
    assert code == 0, out
    assert [line.split(":")[:2] for line in out.splitlines()] == [
        ["scout-1", " installed"],
        ["scout-2", " installed"],
        ["scout-3", " installed"],
    ]

    # A robot that leaves stays in the table, marked with how long since it was last heard.
    fleet.robots[2].stop()
    code, out, _ = scoutctl(capsys, tmp_path, "fleet", "status", "--config", config, "--wait", "2")
    lines = dict(line.split(None, 1) for line in out.splitlines())
    assert code == 0 and set(lines) == {"scout-1", "scout-2", "scout-3"}
    assert lines["scout-3"].startswith("STALE, last heard") and lines["scout-1"].startswith("ok")


def test_push_refusals_are_reported_per_robot_and_fail_the_command(fleet, tmp_path, capsys):
    config = str(workstation_config(fleet, tmp_path))
    not_a_model = tmp_path / "broken.safetensors"
    not_a_model.write_bytes(b"not a bundle")
    code, out, _ = scoutctl(
        capsys, tmp_path, "fleet", "push", str(not_a_model), "--robot", "scout-1", "--config", config
    )
    assert code == 1 and out.startswith("scout-1: REFUSED: ") and len(out.splitlines()) == 1


@pytest.mark.parametrize(
    "text, says",
    [
        (None, "no workstation config at"),
        ("[fleet]\n", "has no listen or connect endpoints"),
        ('[fleet]\nlisten = ["7447"]\n', "fleet.listen"),
    ],
)
def test_a_workstation_config_that_cannot_be_used_is_one_line(tmp_path, capsys, text, says):
    path = tmp_path / "fleet.toml"
    if text is not None:
        path.write_text(text)
    code, out, err = scoutctl(capsys, tmp_path, "fleet", "status", "--config", str(path))
    assert code == 2 and out == "" and says in err and len(err.strip().splitlines()) == 1, err


def test_run_model_name_is_a_model_in_the_state_dirs_models(tmp_path, artefacts, capsys):
    _, _, model = artefacts
    data = tmp_path / "workstation-data"
    (data / "models").mkdir(parents=True)
    shutil.copyfile(model, data / "models" / "installed.safetensors")
    code, out, err = scoutctl(
        capsys, tmp_path, "run", "--model", "installed.safetensors", "--sim", "--duration", "2", "--json"
    )
    assert code == 0, err
    assert json.loads(out)["model"] == str(data / "models" / "installed.safetensors")
    code, _, err = scoutctl(capsys, tmp_path, "run", "--model", "missing.safetensors", "--sim", "--duration", "2")
    assert code == 2 and "no model missing.safetensors in" in err and "installed.safetensors" in err
    code, _, err = scoutctl(capsys, tmp_path, "run", "--sim", "--duration", "2")
    assert code == 2 and "or by name (--model NAME)" in err


def test_no_robot_heard_is_one_line_and_a_failure_for_status_and_requests(tmp_path, capsys):
    """Found by a user: `fleet requests` said "0 open request(s)", exit 0, with no robot reachable."""
    from fleet_support import free_port

    path = tmp_path / "fleet.toml"
    path.write_text(f'[fleet]\nrobot_id = "workstation"\nconnect = ["tcp/127.0.0.1:{free_port()}"]\n')
    for verb in ("status", "requests"):
        code, out, err = scoutctl(capsys, tmp_path, "fleet", verb, "--config", str(path), "--wait", "0.5")
        assert code == 1 and out == "", (verb, out)
        [line] = err.strip().splitlines()
        assert "no robot heard in 0.5 s" in line and "credentials" in line


def test_pull_into_a_file_is_one_line_before_anything_is_asked(tmp_path, capsys):
    from fleet_support import free_port

    path = tmp_path / "fleet.toml"
    path.write_text(f'[fleet]\nrobot_id = "workstation"\nconnect = ["tcp/127.0.0.1:{free_port()}"]\n')
    a_file = tmp_path / "pulled"
    a_file.write_text("")
    code, out, err = scoutctl(capsys, tmp_path, "fleet", "pull", str(a_file), "--config", str(path))
    assert code != 0 and out == ""
    [line] = err.strip().splitlines()
    assert f"DIR {a_file}: is a file, not a folder" in line
