"""Three emulated robots, each in its own process with its own Zenoh session, and a workstation
(this process) on loopback: requests, pull, push, a partition, torn transfers."""

from __future__ import annotations

import hashlib
import time

import pytest
from fleet_support import wait_for

from scoutd.fleet.transfer import PARTIAL_SUFFIX, sha256_file
from scoutd.fleet.workstation import STALE_AFTER_S
from scoutd.learning.bundle import load_bundle, write_bundle


class TransferInterruptedError(Exception):
    """Stands for Ctrl-C or a dropped link in the middle of a transfer."""


def pulled_files(directory):
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file())


def robot_files(fleet):
    return sorted(f"{r.robot}/{p.name}" for r in fleet.robots for p in (r.state_dir / "demos").iterdir())


def test_status_has_one_row_per_robot_and_a_request_on_robot_2_is_seen(fleet):
    client = fleet.workstation()
    rows = client.status()
    assert [row.robot for row in rows] == ["scout-1", "scout-2", "scout-3"]
    assert all(not row.stale and row.status["safety"] == "ok" for row in rows)
    heard = []
    client.watch(lambda robot, event: heard.append((robot, event["channel"], event.get("id"))))
    request_id = fleet.robots[1].ask("request")["id"]
    assert [(r["robot"], r["id"]) for r in client.requests()] == [("scout-2", request_id)]
    assert wait_for(lambda: ("scout-2", "request", request_id) in heard, timeout_s=5)


def test_pull_fetches_every_recording_with_matching_hashes_then_nothing(fleet, tmp_path):
    client = fleet.workstation()
    out = tmp_path / "pulled"
    report = client.pull(out)
    assert report.failed == 0
    assert pulled_files(out) == robot_files(fleet)
    for robot in fleet.robots:
        for source in (robot.state_dir / "demos").iterdir():
            assert sha256_file(out / robot.robot / source.name) == sha256_file(source)
    again = client.pull(out)
    assert again.fetched == 0 and again.bytes_fetched == 0
    assert sum(len(r.skipped) for r in again.robots.values()) == len(robot_files(fleet))
    assert robot_files(fleet) == pulled_files(out)  # nothing deleted on a robot


def test_interrupted_pull_leaves_no_file_under_its_final_name_and_resumes(fleet, tmp_path):
    client = fleet.workstation(chunk_bytes=256 * 1024)
    out = tmp_path / "pulled"
    target = fleet.recordings["scout-1"][0]

    def cut(robot, name, done, size):
        if name == target and done >= size // 2:
            raise TransferInterruptedError

    with pytest.raises(TransferInterruptedError):
        client.pull(out, robots=["scout-1"], progress=cut)
    assert not (out / "scout-1" / target).exists()
    partials = list((out / "scout-1").glob(f".{target}.*{PARTIAL_SUFFIX}"))
    assert len(partials) == 1 and partials[0].stat().st_size > 0
    report = client.pull(out)
    assert report.robots["scout-1"].resumed == [target]
    assert report.failed == 0 and pulled_files(out) == robot_files(fleet)
    assert sha256_file(out / "scout-1" / target) == sha256_file(fleet.robots[0].state_dir / "demos" / target)


def test_a_model_pushed_to_all_robots_is_used_by_their_next_run(fleet, artefacts):
    client = fleet.workstation()
    _, _, model = artefacts
    results = client.push(model)
    assert [(r.robot, r.installed) for r in results] == [("scout-1", True), ("scout-2", True), ("scout-3", True)], (
        results
    )
    for robot in fleet.robots:
        runs = robot.ask("next_run")["runs"]
        assert list(runs) == [model.name] and len(runs[model.name]) == 2
        assert sha256_file(robot.state_dir / "models" / model.name) == sha256_file(model)
    again = client.push(model, ["scout-2"])
    assert again[0].installed and "already installed" in again[0].reason


def test_a_model_with_a_wrong_hash_is_refused_with_its_reason(fleet, artefacts):
    client = fleet.workstation()
    _, _, model = artefacts
    data = model.read_bytes()
    result = client.install("scout-1", "wall.safetensors", data, hashlib.sha256(data + b"x").hexdigest())
    assert not result.installed and "sha256" in result.reason and "does not match" in result.reason
    assert fleet.robots[0].ask("state")["models"] == []  # no file, not even a partial


def test_a_model_for_another_sonar_layout_is_refused_with_its_reason(fleet, artefacts, tmp_path):
    client = fleet.workstation()
    _, _, model = artefacts
    bundle = load_bundle(model)
    bundle["sonar_order"] = "sonar 0 at the back, numbers increasing clockwise"
    other = write_bundle(tmp_path / "other-ring.safetensors", bundle)
    results = client.push(other, ["scout-3"])
    assert not results[0].installed and "sonar numbering" in results[0].reason
    assert "other-ring.safetensors" in results[0].reason and str(tmp_path) not in results[0].reason
    assert fleet.robots[2].ask("state")["models"] == []


def test_an_interrupted_push_leaves_no_model_under_its_final_name_and_resumes(fleet, artefacts):
    client = fleet.workstation(chunk_bytes=1024)
    _, _, model = artefacts
    data = model.read_bytes()
    digest = hashlib.sha256(data).hexdigest()

    def cut(robot, sent, size):
        if sent >= size // 2:
            raise TransferInterruptedError

    with pytest.raises(TransferInterruptedError):
        client.install("scout-1", model.name, data, digest, progress=cut)
    models = fleet.robots[0].ask("state")["models"]
    assert model.name not in models and len(models) == 1 and models[0].endswith(PARTIAL_SUFFIX)
    sent = []
    result = client.install("scout-1", model.name, data, digest, progress=lambda r, s, n: sent.append(s))
    assert result.installed, result
    assert sent[0] > len(data) // 2  # resumed, not started over
    assert fleet.robots[0].ask("state")["models"] == [model.name]


def test_partition_robots_keep_logging_and_everything_arrives_once_back(fleet, tmp_path, artefacts):
    demo, _, _ = artefacts
    client = fleet.workstation()
    out = tmp_path / "pulled"
    assert client.pull(out).failed == 0
    client.close()  # the workstation is gone: the robots' network is cut
    fleet.client = None
    logged = {}
    for robot in fleet.robots:
        logged[robot.robot] = [robot.ask("request")["id"] for _ in range(3)]
        robot.ask("alert")
        robot.ask("record", source=str(demo), name=f"{robot.robot}-during-cut.mcap")
        assert set(logged[robot.robot]) <= set(robot.ask("state")["requests"])
    back = time.monotonic()
    client = fleet.workstation()
    assert time.monotonic() - back < STALE_AFTER_S  # status shows every robot within 3 s
    open_ids = sorted(r["id"] for r in client.requests())
    assert open_ids == sorted(i for ids in logged.values() for i in ids)
    report = client.pull(out)
    assert report.failed == 0 and report.fetched == 3
    assert sorted(n for r in report.robots.values() for n in r.fetched) == sorted(
        f"{r.robot}-during-cut.mcap" for r in fleet.robots
    )
    assert pulled_files(out) == robot_files(fleet)  # nothing lost, nothing twice
    assert all(robot.ask("state")["error"] is None for robot in fleet.robots)
