"""Shared, module-scoped artefacts for the verb tests: a recorded simulated demonstration and a
model trained on it (small, so the suite stays fast)."""

from __future__ import annotations

import pytest

from scoutd import cli


@pytest.fixture(autouse=True)
def user_data_dir(tmp_path_factory, monkeypatch):
    """Every verb's default paths point into a fresh data directory, never the user's own."""
    data_home = tmp_path_factory.mktemp("xdg-data")
    monkeypatch.setenv("XDG_DATA_HOME", str(data_home))
    monkeypatch.delenv("SUPERSCOUT_STATE_DIR", raising=False)
    return data_home / "superscout"


@pytest.fixture
def run_cli(capsys):
    """Call scoutctl in-process: ``run_cli(*argv) -> (exit code, stdout, stderr)``."""

    def run(*argv) -> tuple[int, str, str]:
        code = cli.main([str(a) for a in argv])
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run


@pytest.fixture(scope="session")
def wall_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("wall-demo")
    code = cli.main(
        [
            "demo",
            "--sim",
            "--task",
            "wall-follow-left",
            "--episodes",
            "3",
            "--episode-time",
            "45",
            "--reset-time",
            "1",
            "--seed",
            "11",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    return next(out.glob("*.mcap"))


@pytest.fixture(scope="session")
def wall_model(wall_demo, tmp_path_factory):
    model = tmp_path_factory.mktemp("wall-model") / "wall.safetensors"
    code = cli.main(["train", str(wall_demo), "--out", str(model), "--seeds", "2", "--epochs", "60", "--json"])
    assert code == 0 and model.exists()
    return model
