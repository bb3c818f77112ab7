"""The repository stands alone: no file in it reads or points at anything outside it.

A user who clones the project has no ``../shared`` reference folder and no ``/work`` tree, so a
test or script naming either stops collection or fails on their machine. The golden exchanges
the tests use are kept in ``tests/data`` instead (see its README).
"""

from __future__ import annotations

import re
from pathlib import Path

from support import DATA_DIR, nomadic_client_vectors

PROJECT = Path(__file__).resolve().parents[1]
# A path into the reference folder beside the repository (written out, or built from a
# "shared" path component), or any absolute /work path.
OUTSIDE_REFERENCE = re.compile(
    r"\.\./shared\b|[\"']shared[\"']|\bshared/(?:protocol|design|paper)\b|(?<![\w.~-])/work\b"
)
# Generated or installed trees that are not part of the repository.
NOT_PROJECT = {
    ".git",
    ".venv",
    "__pycache__",
    ".pytest_cache",
    ".mypy_cache",
    ".ruff_cache",
    ".hypothesis",
    "results",
    "build",
    "dist",
}


def _project_text_files() -> list[Path]:
    files = []
    for path in PROJECT.rglob("*"):
        relative = path.relative_to(PROJECT)
        if any(part in NOT_PROJECT or part.endswith(".egg-info") for part in relative.parts):
            continue
        # This file names the forbidden paths in order to test the pattern.
        if path.is_file() and path != Path(__file__).resolve() and path.stat().st_size < 2_000_000:
            files.append(path)
    return files


def _references_outside(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:  # binary data (a PNG, a recording) names no paths we care about
        return []
    return [
        f"{path.relative_to(PROJECT)}:{number}: {line.strip()}"
        for number, line in enumerate(text.splitlines(), 1)
        if OUTSIDE_REFERENCE.search(line)
    ]


def test_no_file_in_the_project_refers_outside_it():
    offenders = [hit for path in _project_text_files() for hit in _references_outside(path)]
    assert offenders == []


def test_the_pattern_catches_each_kind_of_outside_path():
    outside = [
        'Path("/work/shared/protocol/nomadic-client-vectors.json")',
        'parents[2].parent / "shared" / "protocol"',
        "see `../shared/design/architecture.md`",
        "ROOT = '/work/main'",
        "cd /work && make",
    ]
    inside = [
        "Helpers shared by test folders",
        "_shared_links = {}",
        "In shared mode the board",
        "a network/work queue",
        "~/work/notes",
    ]
    assert [line for line in outside if not OUTSIDE_REFERENCE.search(line)] == []
    assert [line for line in inside if OUTSIDE_REFERENCE.search(line)] == []


def test_golden_vectors_are_the_projects_own_copy():
    vectors = nomadic_client_vectors()
    assert DATA_DIR == PROJECT / "tests" / "data"
    assert len(vectors) == 24
    assert {"call", "request_hex", "reply_hex"} <= set(vectors[0])
