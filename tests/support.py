"""Helpers shared by test folders (importable as ``support``: pytest puts tests/ on the path).

Owns: the path of the project's test data (``tests/data``) and loading the golden Nomadic
client exchanges from it, parsing a systemd unit file, and running a function in a forked child
that dropped to the unprivileged user ``nobody``. Must never: hold fixtures (those live in each
folder's conftest), anything a single folder alone uses, or read a file outside the repository.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

NOBODY = 65534
DATA_DIR = Path(__file__).resolve().parent / "data"
"""The project's own test data; ``tests/data/README.md`` says where each file comes from."""


def nomadic_client_vectors() -> list[dict]:
    """The 24 request/reply exchanges recorded from the unmodified Nomadic client library."""
    return json.loads((DATA_DIR / "nomadic-client-vectors.json").read_text())


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Section -> key -> values (a key may repeat); comments and blank lines dropped."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, _, value = line.partition("=")
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def run_as_nobody(action: Callable[[], dict]) -> dict:
    """Fork, drop to uid/gid ``NOBODY`` with no groups, run ``action()``, return its JSON-able
    result through a pipe. Needs root. The child makes only syscalls and ``os._exit``."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            os.close(read_end)
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            os.write(write_end, json.dumps(action()).encode())
            status = 0
        except BaseException as exc:  # report, never raise into the forked pytest
            os.write(write_end, json.dumps({"child_error": repr(exc)}).encode())
        finally:
            os._exit(status)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    result = json.loads(data)
    assert os.WEXITSTATUS(status) == 0, result
    return result
