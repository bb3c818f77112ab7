"""The robot's install: the package without its ``train`` extra, so without torch, runs a model
trained elsewhere, replays a recording through the monitor, and says how to add training.

This builds a real virtual environment from the working tree (pip, from the package registry or
pip's cache), so it takes a minute; it is the only test that proves the base install is enough.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def base_venv(tmp_path_factory) -> Path:
    where = tmp_path_factory.mktemp("base-venv") / "venv"
    venv.EnvBuilder(with_pip=True).create(where)
    python = where / "bin" / "python"
    # A copy of the tree, so the build leaves nothing (build/, *.egg-info) in the repository.
    source = tmp_path_factory.mktemp("base-src")
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).write_bytes((ROOT / name).read_bytes())
    done = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"), str(source)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return where


def _scoutctl(venv_dir: Path, *argv, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(
        [str(venv_dir / "bin" / "scoutctl"), *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
        env=env,
    )


def test_the_base_install_has_no_torch_and_runs_a_model_with_the_monitor(base_venv, wall_model, wall_demo, tmp_path):
    probe = subprocess.run([str(base_venv / "bin" / "python"), "-c", "import torch"], capture_output=True, cwd=tmp_path)
    assert probe.returncode != 0  # torch really is absent
    assert sys.executable != str(base_venv / "bin" / "python")
    run = _scoutctl(base_venv, "run", wall_model, "--sim", "--duration", "20", "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["metrics"]["collisions"] == 0 and summary["metrics"]["progress_m"] > 1.0
    replay = _scoutctl(base_venv, "monitor", wall_demo, "--model", wall_model, "--json", cwd=tmp_path)
    assert replay.returncode == 0, replay.stderr
    assert isinstance(json.loads(replay.stdout), list)
    shown = _scoutctl(base_venv, "model", "show", wall_model, "--json", cwd=tmp_path)
    assert shown.returncode == 0 and json.loads(shown.stdout)["file_format"] == "safetensors"


def test_training_without_torch_says_how_to_add_it(base_venv, wall_demo, tmp_path):
    for argv in (("train", wall_demo, "--out", tmp_path / "m.safetensors"), ("experiment", "wall-follow", "--quick")):
        done = _scoutctl(base_venv, *argv, cwd=tmp_path)
        assert done.returncode != 0
        assert "pip install 'superscout[train]'" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "m.safetensors").exists()
