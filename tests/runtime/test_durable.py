"""scoutd.durable: whole-or-nothing replacement, no temporary left behind."""

from __future__ import annotations

import os
import time

import pytest

from scoutd.durable import STALE_TEMPORARY_S, atomic_write


def test_replaces_the_file_whole(tmp_path):
    target = tmp_path / "model.pt"
    target.write_bytes(b"old")
    atomic_write(target, lambda s: s.write(b"new contents"))
    assert target.read_bytes() == b"new contents"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_a_failing_writer_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "model.pt"
    target.write_bytes(b"old")

    def broken(stream):
        stream.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_temporaries_left_by_killed_writers_are_cleaned_up(tmp_path):
    target = tmp_path / "model.pt"
    stale = tmp_path / ".model.pt.abc123.tmp"
    fresh = tmp_path / ".model.pt.def456.tmp"  # perhaps another writer, right now
    stale.write_bytes(b"x")
    fresh.write_bytes(b"y")
    old = time.time() - STALE_TEMPORARY_S - 5
    os.utime(stale, (old, old))
    atomic_write(target, lambda s: s.write(b"new"))
    assert not stale.exists() and fresh.exists()
