"""File helpers: atomic writes keep the target intact on failure and get ordinary modes."""

import hashlib
import os
import stat

import pytest

from stats_library import atomic


def test_new_file_follows_the_umask_and_replacing_keeps_the_mode(tmp_path):
    target = tmp_path / "out.txt"
    atomic.atomic_write_text(target, "one")
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~atomic._UMASK
    os.chmod(target, 0o640)
    atomic.atomic_write_text(target, "two")
    assert target.read_text() == "two" and stat.S_IMODE(target.stat().st_mode) == 0o640


def test_failed_write_leaves_the_target_and_no_temporary(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("original")
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk full")
    assert target.read_text() == "original"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic.atomic_write_text(tmp_path / "nope" / "x.txt", "x")


def test_read_json_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match="bad.json: not a valid JSON file"):
        atomic.read_json(bad)
    with pytest.raises(ValueError, match="missing.json: cannot read"):
        atomic.read_json(tmp_path / "missing.json")
    assert len(atomic.file_sha256(bad)) == 64


def test_file_source_names_the_file_and_its_sha256(tmp_path):
    example = tmp_path / "sub" / "face.png"
    example.parent.mkdir()
    example.write_bytes(b"\x89PNG not really")
    assert atomic.file_source(example) == {"file": "face.png",
                                           "sha256": hashlib.sha256(b"\x89PNG not really").hexdigest()}
