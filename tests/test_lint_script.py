"""scripts/lint.sh: runs ruff check, ruff format --check and mypy from .venv, runs every tool
even after one fails, exits non-zero on any finding and names the tools that failed. Run against
a copy of the script with stand-in tools, so nothing is installed or linted for real."""

from __future__ import annotations

import shutil
import subprocess
import textwrap
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]


def _project_copy(
    tmp_path: Path, *, bootstrap_exit: int = 0, ruff_check: int = 0, ruff_format: int = 0, mypy: int = 0
) -> Path:
    root = tmp_path / "project"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(PROJECT / "scripts" / "lint.sh", root / "scripts")
    (root / "scripts" / "bootstrap.sh").write_text(f"echo bootstrap ran >>calls.log\nexit {bootstrap_exit}\n")
    bin_dir = root / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    tools = {
        "ruff": textwrap.dedent(f"""\
            #!/usr/bin/env bash
            echo "ruff $*" >>calls.log
            if [ "$1" = check ]; then exit {ruff_check}; fi
            if [ "$1 $2" = "format --check" ]; then exit {ruff_format}; fi
            exit 9
            """),
        "mypy": f'#!/usr/bin/env bash\necho "mypy $*" >>calls.log\nexit {mypy}\n',
    }
    for name, text in tools.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    return root


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", "scripts/lint.sh"], cwd=root, capture_output=True, text=True, timeout=60)


def test_lint_parses():
    subprocess.run(["bash", "-n", str(PROJECT / "scripts" / "lint.sh")], check=True)


def test_a_clean_tree_exits_zero_after_running_every_tool(tmp_path):
    root = _project_copy(tmp_path)
    result = _lint(root)
    assert result.returncode == 0, result.stderr
    assert (root / "calls.log").read_text().splitlines() == [
        "bootstrap ran",
        "ruff check .",
        "ruff format --check .",
        "mypy ",
    ]
    assert result.stderr.strip().splitlines()[-1] == "lint: clean"


def test_every_tool_runs_and_the_failed_ones_are_named(tmp_path):
    root = _project_copy(tmp_path, ruff_format=1, mypy=1)
    result = _lint(root)
    assert result.returncode == 1
    assert len((root / "calls.log").read_text().splitlines()) == 4  # mypy ran after ruff format failed
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("lint: failed: ruff format --check, mypy")
    assert "ruff check," not in last


def test_a_failed_bootstrap_stops_before_any_tool(tmp_path):
    root = _project_copy(tmp_path, bootstrap_exit=1)
    result = _lint(root)
    assert result.returncode != 0
    assert (root / "calls.log").read_text().splitlines() == ["bootstrap ran"]
