"""The README's main job, at a small size: every stage runs and leaves its files."""

from __future__ import annotations


def test_quickstart_runs_the_whole_pipeline(run_cli, tmp_path):
    out = tmp_path / "qs"
    code, stdout, stderr = run_cli("quickstart", "--out", out, "--episodes", "2", "--episode-time", "40",
                                   "--seeds", "1", "--epochs", "20")
    assert code == 0, stderr
    for stage in ("[1/5]", "[2/5]", "[3/5]", "[4/5]", "[5/5]"):
        assert stage in stdout
    assert list((out / "demos").glob("*.mcap")) and list((out / "demos").glob("*.selection.json"))
    assert (out / "wall-follow-left.pt").exists()
    assert len(list((out / "figures").rglob("*.png"))) >= 4
    assert "mean vector difference" in stdout and "forward progress" in stdout
