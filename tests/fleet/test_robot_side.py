"""The robot side in one process: the loop's offers never wait on the network and drop the
oldest when full; a partial file never takes its final name unless whole and of the right hash."""

from __future__ import annotations

import hashlib
import os

import pytest
from fleet_support import free_port, wait_for

from scoutd.fleet.config import FleetSettings
from scoutd.fleet.errors import TransferError
from scoutd.fleet.robot import FleetNode
from scoutd.fleet.transfer import CHUNK_BYTES, HashCache, PartialFile
from scoutd.fleet.workstation import FleetClient


def idle_status() -> dict:
    return {"mode": "idle", "safety": "ok", "battery_v": 12.0, "loop": {}, "model_path": None}


def test_a_full_queue_drops_the_oldest_and_counts_it(tmp_path):
    node = FleetNode(FleetSettings("scout-1"), tmp_path, idle_status, queue_length=4)  # never started
    for n in range(10):
        node.offer_event("monitor-alert", {"n": n})
    assert node.dropped == 6
    assert [payload["detail"]["n"] for _, payload in node._queue] == [6, 7, 8, 9]


def test_with_the_network_gone_offers_return_and_the_publisher_keeps_running(tmp_path):
    nobody = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    with FleetNode(FleetSettings("scout-1", connect=(nobody,)), tmp_path, idle_status) as node:
        for n in range(1000):
            node.offer_event("monitor-alert", {"n": n})
            node.offer_live({"n": n})
        # Every offer was either published (to nobody) or dropped and counted; nothing waits.
        assert wait_for(lambda: node.published_by_leaf["event"] + node.dropped == 1000, timeout_s=20)
        assert node.published_by_leaf["live"] >= 1 and node.error is None


def test_status_carries_the_running_model_and_its_hash(tmp_path):
    model = tmp_path / "wall.safetensors"
    model.write_bytes(b"weights")
    node = FleetNode(FleetSettings("scout-1"), tmp_path, lambda: {**idle_status(), "model_path": str(model)})
    status = node.status()
    assert status["model"] == {"name": "wall.safetensors", "size": 7, "sha256": hashlib.sha256(b"weights").hexdigest()}


def test_a_partial_of_the_wrong_hash_is_removed_and_never_renamed(tmp_path):
    final = tmp_path / "x.mcap"
    partial = PartialFile(final, 5, hashlib.sha256(b"hello").hexdigest())
    partial.write(0, b"jello")
    with pytest.raises(TransferError, match="does not match"):
        partial.complete()
    assert not final.exists() and not partial.path.exists()


def test_a_partial_resumes_from_what_arrived_and_a_short_one_stays_partial(tmp_path):
    final = tmp_path / "x.mcap"
    digest = hashlib.sha256(b"hello world").hexdigest()
    first = PartialFile(final, 11, digest)
    first.write(0, b"hello")
    first.abandon()
    again = PartialFile(final, 11, digest)
    assert again.resumed_from == 5
    with pytest.raises(TransferError, match="5 of 11 bytes"):
        again.complete()
    assert not final.exists()
    last = PartialFile(final, 11, digest)
    last.write(5, b" world")
    assert last.complete() == final and final.read_bytes() == b"hello world"
    assert [p.name for p in tmp_path.iterdir()] == ["x.mcap"]


def test_hashes_are_recomputed_only_when_a_file_changes(tmp_path):
    path = tmp_path / "a"
    path.write_bytes(b"one")
    cache = HashCache()
    assert cache.sha256(path) == (3, hashlib.sha256(b"one").hexdigest())
    path.write_bytes(b"three")
    assert cache.sha256(path) == (5, hashlib.sha256(b"three").hexdigest())


def test_a_finished_recording_is_hashed_before_any_catalog_query(tmp_path):
    recording = tmp_path / "demos" / "scout-1-session.mcap"
    recording.parent.mkdir()
    recording.write_bytes(b"not read until pulled" * 1000)
    with FleetNode(FleetSettings("scout-1"), tmp_path, idle_status) as node:
        # The first pull's catalog then answers from the cache instead of reading every recording.
        assert wait_for(lambda: node.hashes.cached(recording), timeout_s=10)


def _shared_memory_mapped() -> list[str]:
    """Zenoh shared-memory segments (``/dev/shm/*.zenoh``) this process has mapped."""
    with open("/proc/self/maps") as maps:
        return sorted({line.split()[-1] for line in maps if line.rstrip().endswith(".zenoh")})


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs Linux /proc to see mappings")
def test_a_pull_goes_over_the_link_as_between_hosts_never_through_shared_memory(tmp_path):
    recording = tmp_path / "robot" / "demos" / "scout-1-session.mcap"
    recording.parent.mkdir(parents=True)
    data = os.urandom(3 * CHUNK_BYTES + 12345)  # large payloads are what Zenoh would hand over in shm
    recording.write_bytes(data)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        FleetClient(FleetSettings("workstation", listen=(endpoint,))) as client,
        FleetNode(FleetSettings("scout-1", connect=(endpoint,)), tmp_path / "robot", idle_status),
    ):
        assert wait_for(lambda: "scout-1" in client.catalogs(), timeout_s=20)
        report = client.pull(tmp_path / "pulled")
        assert report.robots["scout-1"].fetched == [recording.name]
        assert (tmp_path / "pulled" / "scout-1" / recording.name).read_bytes() == data
        assert _shared_memory_mapped() == []


def test_an_install_offer_that_no_workstation_sends_is_refused_with_what_an_offer_holds(tmp_path):
    """Found by raw queries: a list, a 1 PB size or a sha256 of slashes reached the disk code."""
    node = FleetNode(FleetSettings("scout-1"), tmp_path, idle_status)  # never started
    good = {"name": "wall.safetensors", "size": 100, "sha256": hashlib.sha256(b"x").hexdigest()}
    for offer, says in [
        (None, "a JSON object"),
        (["wall.safetensors", 100], "a JSON object"),
        ({**good, "size": 10**15}, "a model bundle is 1 byte to 64 MiB"),
        ({**good, "size": 0}, "a model bundle is 1 byte to 64 MiB"),
        ({**good, "size": True}, "size (bytes)"),
        ({**good, "sha256": "/" * 64}, "64 hex digits"),
        ({**good, "sha256": good["sha256"].upper()}, "64 hex digits"),
    ]:
        reply = node._install_begin(offer)
        assert reply["result"] == "refused" and says in reply["reason"], (offer, reply)
    assert not list(tmp_path.rglob("*.part"))  # nothing was written for any of them
    assert node._install_begin(good)["result"] == "ready"


def test_a_commit_refused_for_any_reason_leaves_no_partial_and_old_partials_are_removed(tmp_path, monkeypatch):
    from scoutd.fleet import robot

    node = FleetNode(FleetSettings("scout-1"), tmp_path, idle_status)
    models = tmp_path / "models"
    models.mkdir()
    old = models / ".gone.safetensors.0123456789abcdef.part"
    old.write_bytes(b"left by an install that never came back")
    os.utime(old, (1, 1))
    data = b"not a bundle at all"
    reply = node._install_begin(
        {"name": "odd.safetensors", "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    )
    assert not old.exists()  # more than a day old: no retry is coming for it
    node._install_chunk(reply["upload"], 0, data)

    def surprise(path):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(robot, "load_bundle", surprise)
    done = node._install_commit(reply["upload"])
    assert done["result"] == "refused" and "odd.safetensors: RecursionError" in done["reason"]
    assert list(models.iterdir()) == []
