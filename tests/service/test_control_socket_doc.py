"""docs/control-socket.md matches the request types: every job's fields, types and defaults,
and every command the daemon answers, so a client written from the document alone works."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from scoutd.jobs.demo import DemoRequest
from scoutd.jobs.learning import TrainRequest
from scoutd.jobs.policy_run import RunRequest
from scoutd.jobs.request import _type_name
from scoutd.service.control_socket import BUILTIN_COMMANDS

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "control-socket.md"
JOBS = {"demo": DemoRequest, "run": RunRequest, "train": TrainRequest}


def _default_text(cls, name: str) -> str:
    try:
        value = cls.default(name)
    except KeyError:
        return "required"
    return "`" + json.dumps(list(value) if isinstance(value, tuple) else value) + "`"


def expected_rows(cls) -> list[tuple[str, str, str]]:
    types = cls.field_types()
    return [(f"`{name}`", _type_name(types[name]), _default_text(cls, name)) for name in cls.SOCKET_FIELDS]


def documented_rows(text: str, cmd: str) -> list[tuple[str, str, str]]:
    section = re.search(rf"^### `{cmd}`.*?(?=^##)", text, re.MULTILINE | re.DOTALL)
    assert section, f"docs/control-socket.md has no section for {cmd}"
    rows = []
    for line in section.group(0).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) >= 4:
            rows.append((cells[0], cells[1], cells[2]))
    return rows


@pytest.mark.parametrize("cmd", sorted(JOBS))
def test_each_jobs_fields_types_and_defaults_are_the_documented_ones(cmd):
    assert documented_rows(DOC.read_text(), cmd) == expected_rows(JOBS[cmd])


def test_every_command_the_daemon_answers_is_documented():
    daemon = (REPO / "scoutd" / "service" / "daemon.py").read_text()
    handled = set(re.findall(r'"(\w+)": self\._h_', daemon)) | set(BUILTIN_COMMANDS)
    assert handled >= {"stop", "demo", "run", "train"}
    text = DOC.read_text()
    missing = [cmd for cmd in sorted(handled) if f"`{cmd}`" not in text]
    assert missing == []


def test_the_checker_notices_a_drifted_default():
    drifted = DOC.read_text().replace("| `episodes` | integer | `3` |", "| `episodes` | integer | `4` |")
    assert documented_rows(drifted, "demo") != expected_rows(DemoRequest)
