"""The project is BSD-3-Clause, and says so in every place a user or a packaging tool looks."""

from __future__ import annotations

import tomllib
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]


def test_pyproject_declares_bsd_3_clause_with_the_licence_file():
    project = tomllib.loads((PROJECT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "BSD-3-Clause"
    assert project["license-files"] == ["LICENSE"]


def test_licence_file_holds_the_three_clauses_and_our_copyright():
    text = " ".join((PROJECT / "LICENSE").read_text().split())
    assert text.startswith("BSD 3-Clause License Copyright (c) 2026 The superscout authors")
    for clause in (
        "Redistributions of source code must retain the above copyright notice",
        "Redistributions in binary form must reproduce the above copyright notice",
        "Neither the name of the copyright holder nor the names of its contributors",
    ):
        assert clause in text
    assert 'PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS "AS IS"' in text


def test_readme_has_a_licence_section_naming_it():
    readme = (PROJECT / "README.md").read_text()
    section = readme.split("\n## Licence\n", 1)[1]
    assert "BSD-3-Clause" in section.split("\n## ", 1)[0]
