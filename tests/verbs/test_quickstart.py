"""The README's main job, at a small size: every stage runs and leaves its files, all of them in
the user data directory, none in the folder it was started from."""

from __future__ import annotations

import json

from scoutd.runtime.requests import RequestsLog


def test_quickstart_runs_the_whole_pipeline_into_the_data_directory(run_cli, user_data_dir, tmp_path, monkeypatch):
    checkout = tmp_path / "checkout"  # stands for the repository ./scripts/run-sim.sh runs in
    checkout.mkdir()
    monkeypatch.chdir(checkout)
    code, stdout, stderr = run_cli(
        "quickstart", "--episodes", "2", "--episode-time", "40", "--seeds", "1", "--epochs", "20"
    )
    assert code == 0, stderr
    for stage in ("[1/5]", "[2/5]", "[3/5]", "[4/5]", "[5/5]"):
        assert stage in stdout
    assert list(checkout.iterdir()) == [], "quickstart left files in the current folder"
    runs = sorted((user_data_dir / "quickstart").iterdir())
    assert len(runs) == 1, "each quickstart run gets a folder of its own"
    out = runs[0]
    assert list((out / "demos").glob("*.mcap")) and list((out / "demos").glob("*.selection.json"))
    assert (out / "wall-follow-left.safetensors").exists()
    assert len(list((out / "figures").rglob("*.png"))) >= 4
    assert "mean vector difference" in stdout and "forward progress" in stdout

    # `scoutctl requests` finds what quickstart logged where the wall ends, and says where it looked
    requests_log = user_data_dir / "requests.jsonl"
    assert str(requests_log) in stdout
    code, listed, _ = run_cli("requests")
    logged = RequestsLog(requests_log).open_requests()
    assert code == 0 and f"{len(logged)} open request(s) in {requests_log}" in listed
    code, listed, _ = run_cli("requests", "--json")
    assert code == 0 and [r["id"] for r in json.loads(listed)] == [r["id"] for r in logged]
    assert list(checkout.iterdir()) == []
