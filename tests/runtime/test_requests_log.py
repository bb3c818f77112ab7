"""The requests log: an append after a torn last line starts on a new line (the torn line stays
as it is, the new request is never glued onto it), and the reader counts every line it could
not read instead of skipping it unseen."""

from __future__ import annotations

import json

from scoutd.runtime.requests import RequestsLog


def _open(log: RequestsLog, kind: str = "novelty") -> str:
    return log.open_request(kind=kind, host_monotonic_s=1.0, pose=[0.0, 0.0, 0.0], sensor_history=[[1.0]], model="m")


def test_an_append_after_a_torn_last_line_starts_on_a_new_line(tmp_path):
    log = RequestsLog(tmp_path / "r.jsonl")
    first = _open(log)
    torn = log.path.read_bytes()[:40]
    with open(log.path, "ab") as stream:
        stream.write(torn)  # a crash mid-append: part of a line, no newline
    second = _open(log)
    third = _open(log)
    lines = log.path.read_bytes().split(b"\n")
    assert lines[1] == torn  # left as it was
    assert json.loads(lines[2])["id"] == second
    read = log.read()
    assert [e["id"] for e in read.entries] == [first, second, third]
    assert read.unreadable_lines == (2,)


def test_a_close_after_a_torn_last_line_still_closes_its_request(tmp_path):
    log = RequestsLog(tmp_path / "r.jsonl")
    request = _open(log)
    with open(log.path, "ab") as stream:
        stream.write(b'{"type": "req')
    log.close_request(request, recording="x.mcap", episode=3)
    assert log.open_requests() == []
    assert log.entries()[0]["closed_by"]["episode"] == 3


def test_the_reader_counts_every_line_that_is_not_a_record(tmp_path):
    log = RequestsLog(tmp_path / "r.jsonl")
    request = _open(log)
    with open(log.path, "ab") as stream:
        stream.write(b'{"type": "request", "id": 7}\n42\n\xff\xfe not text\n{"type": "other", "id": "a"}\n\n')
    read = log.read()
    assert [e["id"] for e in read.entries] == [request]
    assert read.unreadable_lines == (2, 3, 4, 5)  # the blank line is not counted
    note = read.unreadable_note(log.path)
    assert note is not None and "skipped 4 unreadable lines" in note and "2, 3, 4, 5" in note


def test_a_whole_log_has_nothing_to_report(tmp_path):
    log = RequestsLog(tmp_path / "r.jsonl")
    _open(log)
    _open(log)
    read = log.read()
    assert len(read.entries) == 2 and read.unreadable_lines == ()
    assert read.unreadable_note(log.path) is None
    assert RequestsLog(tmp_path / "none.jsonl").read().unreadable_note(tmp_path / "none.jsonl") is None
