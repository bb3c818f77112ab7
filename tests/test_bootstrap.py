"""scripts/bootstrap.sh: says what it installs and how long that takes, shows pip's progress,
keeps the whole log, and on failure repeats the log's tail; stdout stays clean. Run against a
copy of the project with a stand-in Python, so nothing is installed."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]


def _project_copy(tmp_path: Path, pip_exit: int) -> Path:
    root = tmp_path / "project"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(PROJECT / "scripts" / "bootstrap.sh", root / "scripts")
    for name in ("pyproject.toml", "constraints.txt"):
        shutil.copy(PROJECT / name, root)
    # The venv's python: runs the script bootstrap pipes in, and plays pip (writing its log).
    venv_python = textwrap.dedent(f"""\
        #!/usr/bin/env bash
        if [ "$1" = "-" ]; then exec {sys.executable} -; fi
        if [ "$1 $2 $3" = "-m pip install" ]; then
            shift 3
            while [ $# -gt 0 ]; do
                if [ "$1" = "--log" ]; then log=$2; fi
                shift
            done
            echo "Collecting torch==2.13.0"
            echo "  Downloading torch-2.13.0-cp311-none-linux_x86_64.whl (180.4 MB)"
            printf 'pip log start\\nCollecting torch==2.13.0\\n' >>"$log"
            if [ {pip_exit} -ne 0 ]; then
                echo "ERROR: No matching distribution found for torch==2.13.0"
                echo "ERROR: No matching distribution found for torch==2.13.0" >>"$log"
            fi
            exit {pip_exit}
        fi
        exit 3
        """)
    fake = tmp_path / "python3"
    fake.write_text(
        textwrap.dedent("""\
        #!/usr/bin/env bash
        if [ "$1 $2" = "-m venv" ]; then
            mkdir -p "$3/bin"
            cp "$(dirname "$0")/venv-python" "$3/bin/python"
            exit 0
        fi
        exit 3
        """)
    )
    (tmp_path / "venv-python").write_text(venv_python)
    (tmp_path / "venv-python").chmod(0o755)
    fake.chmod(0o755)
    return root


def _bootstrap(root: Path, python: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(root / "scripts" / "bootstrap.sh")],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=120,
        env=dict(os.environ, PYTHON=python),
    )


def _other_packages() -> int:
    project = tomllib.loads((PROJECT / "pyproject.toml").read_text())["project"]
    names = project["dependencies"] + project["optional-dependencies"]["dev"]
    return sum(1 for name in names if not name.startswith("torch"))


def test_bootstrap_parses():
    assert subprocess.run(["bash", "-n", str(PROJECT / "scripts" / "bootstrap.sh")]).returncode == 0


def test_a_failed_install_says_what_it_was_doing_shows_pips_progress_and_the_log_tail(tmp_path):
    root = _project_copy(tmp_path, pip_exit=1)
    result = _bootstrap(root, str(tmp_path / "python3"))
    assert result.returncode == 1
    assert result.stdout == ""  # stdout belongs to whatever runs after bootstrap
    err = result.stderr
    assert f"installing superscout with torch (CPU build) and {_other_packages()} other packages" in err
    assert "usually 1-2 minutes on a fresh machine" in err
    assert "Downloading torch-2.13.0" in err  # pip's own progress, as it happens
    tail = err.split("the last lines of its log:", 1)[1]
    assert "pip log start" in tail and "No matching distribution" in tail
    assert "the whole log is in .venv/pip.log" in err
    assert "pip log start" in (root / ".venv" / "pip.log").read_text()
    assert not (root / ".venv" / ".superscout-installed").exists()


def test_a_good_install_is_stamped_and_not_repeated(tmp_path):
    root = _project_copy(tmp_path, pip_exit=0)
    first = _bootstrap(root, str(tmp_path / "python3"))
    assert first.returncode == 0, first.stderr
    assert first.stderr.rstrip().endswith("bootstrap: done")
    assert (root / ".venv" / ".superscout-installed").exists()
    again = _bootstrap(root, str(tmp_path / "python3"))
    assert (again.returncode, again.stdout, again.stderr) == (0, "", "")


def test_a_python_without_venv_gets_one_line_saying_what_to_install(tmp_path):
    root = _project_copy(tmp_path, pip_exit=0)
    result = _bootstrap(root, "false")
    assert result.returncode == 1
    assert "'false -m venv .venv' failed" in result.stderr
    assert "python3-venv" in result.stderr and "PYTHON=" in result.stderr
