"""docs/recording.md says what a recording holds: its field tables are read here and checked
against files really written, so the docs fail this test the moment they drift."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from scoutd import cli
from scoutd.live.channels import CHANNELS as STANDARD_CHANNELS
from scoutd.runtime.recorder import CHANNEL_SCHEMAS
from scoutd.runtime.recording import REQUIRED_COLUMNS, import_csv

DOC = Path(__file__).resolve().parents[2] / "docs" / "recording.md"
ROW = re.compile(r"^\| `([\w.]+)` \| ([^|]+) \|")
TOPIC = re.compile(r"^### `(/\w+)`")


def documented_fields() -> dict[str, dict[str, str]]:
    """topic -> dotted field name -> its "written" cell, from the ``## Fields`` section."""
    section = DOC.read_text().split("\n## Fields\n", 1)[1].split("\n## ", 1)[0]
    tables: dict[str, dict[str, str]] = {}
    topic = None
    for line in section.splitlines():
        if match := TOPIC.match(line):
            topic = match.group(1)
            tables[topic] = {}
        elif topic and (match := ROW.match(line)):
            tables[topic][match.group(1)] = match.group(2).strip()
    return tables


def _flatten(value: dict, documented: set[str], prefix: str = "") -> set[str]:
    """Dotted names of ``value``'s fields, descending only where the docs list sub-fields."""
    names = set()
    for key, item in value.items():
        name = prefix + key
        if isinstance(item, dict) and any(d.startswith(name + ".") for d in documented):
            names |= _flatten(item, documented, name + ".")
            if name in documented:  # a group such as `meta.robot` needs no row of its own
                names.add(name)
        else:
            names.add(name)
    return names


def _written_fields(path: Path, documented: dict[str, dict[str, str]]) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.message_encoding != "json" or channel.topic in STANDARD_CHANNELS:
                continue  # the Foxglove channels: their schemas are Foxglove's (docs/live-view.md)
            names = _flatten(json.loads(message.data), set(documented.get(channel.topic, {})))
            found.setdefault(channel.topic, set()).update(names)
    return found


def _expected_from(writer: str, documented: dict[str, dict[str, str]]) -> dict[str, set[str]]:
    return {
        topic: {name for name, written in fields.items() if written == "always" or f"`{writer}`" in written}
        for topic, fields in documented.items()
    }


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    code = cli.main(
        [
            "demo",
            "--sim",
            "--task",
            "wall-follow-left",
            "--episodes",
            "2",
            "--episode-time",
            "2",
            "--reset-time",
            "0.5",
            "--seed",
            "3",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    (path,) = out.glob("*.mcap")
    return path


def test_the_docs_list_every_channel_and_every_top_level_field_of_its_schema():
    documented = documented_fields()
    assert set(documented) == set(CHANNEL_SCHEMAS)
    for topic, schema in CHANNEL_SCHEMAS.items():
        top_level = {name for name in documented[topic] if "." not in name}
        assert top_level == set(schema["properties"]), topic


def test_a_recorded_demo_holds_exactly_the_documented_fields(demo_file):
    documented = documented_fields()
    written = _written_fields(demo_file, documented)
    undocumented = {topic: names - set(documented[topic]) for topic, names in written.items()}
    assert {topic: names for topic, names in undocumented.items() if names} == {}
    expected = _expected_from("demo", documented)
    # /event is written only when something happens; its fields are checked against the schema.
    missing = {topic: expected[topic] - written.get(topic, set()) for topic in expected if topic != "/event"}
    assert {topic: names for topic, names in missing.items() if names} == {}


def test_a_csv_import_holds_the_documented_session_fields(tmp_path):
    documented = documented_fields()
    csv_path = tmp_path / "demo.csv"
    csv_path.write_text(",".join(REQUIRED_COLUMNS) + "\n" + ",".join(["0", "0.0"] + ["40"] * 16 + ["10", "10"]) + "\n")
    out = import_csv(csv_path, tmp_path / "demo.mcap")
    meta_fields = {name for name in _written_fields(out, documented)["/session"] if name.startswith("meta.")}
    assert meta_fields == {name for name in _expected_from("csv", documented)["/session"] if name.startswith("meta.")}


def test_the_documented_log_time_rule_holds_in_a_recorded_demo(demo_file):
    with open(demo_file, "rb") as stream:
        messages = [
            (message.log_time, json.loads(message.data))
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)
            if channel.topic not in STANDARD_CHANNELS
        ]
    session = messages[0][1]
    for log_time, value in messages:
        host_s = value.get("host_monotonic_s", session["started_host_monotonic_s"])
        expected = round((session["started_unix_s"] + host_s - session["started_host_monotonic_s"]) * 1e9)
        assert abs(log_time - expected) < 1000  # the docs' formula, within float rounding
    assert abs(messages[0][0] - time.time_ns()) < 60e9
