"""HDF5 statistics store (SPEC §5, §10): layout, round trip, bad files, durability, locking."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from stats_library.errors import EntryExistsError, EntryNotFoundError, StoreError
from stats_library.registry import open_store, split_entry_uri
from stats_library.statistics import StatisticsError, WrinkleStatistics
from stats_library.stores import hdf5
from stats_library.stores.hdf5 import HDF5Store

ROOT = Path(__file__).resolve().parents[1]


def make_stats(seed: int = 0, m: int = 6, cells: int = 12, radius: int = 20) -> WrinkleStatistics:
    """A small synthetic entry with every field set to something non-default."""
    rng = np.random.default_rng(seed)
    regions = ["forehead", "glabella", "cheek_L", "cheek_R"] * (cells // 4) + ["masked"] * (cells % 4)
    regions[-1] = "masked"
    return WrinkleStatistics(
        theta=rng.random((m, cells, 8, radius + 1), dtype=np.float32) * 0.01,
        lines=rng.integers(0, 500, (m, cells, 8), dtype=np.int32),
        extent=rng.random(m, dtype=np.float32) * radius,
        sigmas_px=np.array([2, 4, 6, 10, 18, 32][:m], dtype=np.float32),
        resolution=1024,
        template_id="default-v1",
        template_sha256=hashlib.sha256(b"template").hexdigest(),
        cell_regions=regions,
        params={"eps": 1e-6, "sigmas": [2, 4, 6, 10, 18, 32], "seed": seed},
        source={"file": "visage_é.exr", "sha256": hashlib.sha256(str(seed).encode()).hexdigest()},
        description=f"synthetic face {seed} — ünïcode",
        created="2025-01-02T03:04:05+00:00",
        provenance={"op": "extract", "args": {"size": 1024}},
        noise_floor=rng.random((m, cells), dtype=np.float32) * 0.001,
    )


def assert_identical(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    for field in dataclasses.fields(WrinkleStatistics):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, field.name
            assert x.tobytes() == y.tobytes(), field.name
        else:
            assert type(x) is type(y) and x == y, field.name


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def lib(tmp_path: Path) -> HDF5Store:
    store = HDF5Store(tmp_path / "lib.h5")
    store.put("forehead_A", make_stats(1))
    store.put("forehead_B", make_stats(2))
    return store


# ---- round trip and basic operations ----------------------------------------------------


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    store = HDF5Store(tmp_path / "lib.h5")
    original = make_stats(7)
    store.put("face_7", original)
    assert_identical(store.get("face_7"), original)
    assert_identical(HDF5Store(str(tmp_path / "lib.h5")).get("face_7"), original)


def test_file_layout_matches_spec(lib: HDF5Store) -> None:
    with h5py.File(lib.path, "r") as f:
        assert f.attrs["format"] == "wrinkle-stats"
        assert int(f.attrs["version"]) == 2
        entry = f["entries/forehead_A"]
        for key in ("theta", "lines", "extent", "cell_regions", "noise_floor"):
            assert entry[key].chunks is not None, key
            assert entry[key].compression == "gzip", key
        assert entry["theta"].dtype == np.float32 and entry["lines"].dtype == np.int32
        assert h5py.check_string_dtype(entry["cell_regions"].dtype).encoding == "utf-8"
        assert entry.attrs["template_id"] == "default-v1"
        assert '"op": "extract"' in entry.attrs["provenance"]


def test_list_describe_delete(lib: HDF5Store) -> None:
    assert lib.list() == ["forehead_A", "forehead_B"]
    assert "forehead_A" in lib and "nope" not in lib
    info = lib.describe("forehead_B")
    stats = make_stats(2)
    assert info["name"] == "forehead_B"
    assert info["n_scales"] == 6 and info["n_cells"] == 12 and info["max_radius"] == 20
    assert info["source"] == stats.source and info["provenance"] == stats.provenance
    assert info["sigmas_px"] == [2.0, 4.0, 6.0, 10.0, 18.0, 32.0]
    assert info["regions"] == ["cheek_L", "cheek_R", "forehead", "glabella"]
    lib.delete("forehead_A")
    assert lib.list() == ["forehead_B"]
    assert_identical(lib.get("forehead_B"), stats)
    with pytest.raises(EntryNotFoundError, match="no entry 'forehead_A'"):
        lib.delete("forehead_A")


def test_unknown_entry_lists_what_is_there(lib: HDF5Store) -> None:
    with pytest.raises(KeyError) as info:
        lib.get("cheeks")
    message = str(info.value)
    assert "lib.h5" in message and "no entry 'cheeks'" in message and "forehead_A" in message


def test_missing_file(tmp_path: Path) -> None:
    store = HDF5Store(tmp_path / "absent.h5")
    assert store.list() == []
    with pytest.raises(StoreError, match=r"absent\.h5: no such statistics library"):
        store.get("x")
    with pytest.raises(EntryNotFoundError, match="absent.h5"):
        store.delete("x")
    assert not (tmp_path / "absent.h5").exists()


def test_overwrite_is_refused_unless_asked(lib: HDF5Store) -> None:
    before = sha256(lib.path)
    with pytest.raises(EntryExistsError, match="entry 'forehead_A' exists already"):
        lib.put("forehead_A", make_stats(9))
    assert sha256(lib.path) == before
    lib.put("forehead_A", make_stats(9), overwrite=True)
    assert_identical(lib.get("forehead_A"), make_stats(9))
    assert_identical(lib.get("forehead_B"), make_stats(2))


@pytest.mark.parametrize("name", ["", "a/b", "a#b", ".hidden", "-x", "with space", "x" * 200, None])
def test_bad_entry_names_are_refused(tmp_path: Path, name: object) -> None:
    store = HDF5Store(tmp_path / "lib.h5")
    with pytest.raises(StoreError, match="lib.h5: entry name"):
        store.put(name, make_stats())  # type: ignore[arg-type]
    assert not store.path.exists()


def test_invalid_stats_are_refused(tmp_path: Path) -> None:
    stats = make_stats()
    stats.theta[0, 0, 0, 0] = np.nan
    store = HDF5Store(tmp_path / "lib.h5")
    with pytest.raises(StatisticsError, match="lib.h5: entry 'bad'.*NaN"):
        store.put("bad", stats)
    assert not store.path.exists()


# ---- bad files: one clear error naming file, entry and problem; nothing changes -----------


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _foreign(path: Path) -> None:
    path.unlink()
    with h5py.File(path, "w") as f:
        f.create_dataset("data", data=np.arange(10))


def _newer(path: Path) -> None:
    with h5py.File(path, "a") as f:
        f.attrs["version"] = 3


def _text(path: Path) -> None:
    path.write_text("theta,lines\n1,2\n")


def _no_lines(path: Path) -> None:
    with h5py.File(path, "a") as f:
        del f["entries/forehead_A/lines"]


def _ill_shaped(path: Path) -> None:
    with h5py.File(path, "a") as f:
        del f["entries/forehead_A/lines"]
        f["entries/forehead_A"].create_dataset("lines", data=np.zeros((6, 12, 7), np.int32))


FILE_PROBLEMS = [
    (_truncate, "truncated"),
    (_text, "not an HDF5 file"),
    (_foreign, "not a wrinkle-statistics library"),
    (_newer, "library version 3 is newer"),
]
ENTRY_PROBLEMS = [
    (_no_lines, "lib.h5: entry 'forehead_A' has no dataset 'lines'"),
    (_ill_shaped, "lib.h5: entry 'forehead_A': dataset 'lines' has shape (6, 12, 7), expected (6, 12, 8)"),
]


@pytest.mark.parametrize("spoil, problem", FILE_PROBLEMS, ids=lambda p: getattr(p, "__name__", ""))
def test_bad_library_file_is_refused_and_untouched(lib: HDF5Store, spoil, problem: str) -> None:
    spoil(lib.path)
    before = sha256(lib.path)
    calls = [
        lambda: lib.list(),
        lambda: lib.get("forehead_A"),
        lambda: lib.describe("forehead_A"),
        lambda: lib.put("new", make_stats(3)),
        lambda: lib.delete("forehead_B"),
    ]
    for call in calls:
        with pytest.raises(StatisticsError) as info:
            call()
        message = str(info.value)
        assert "\n" not in message
        assert message.startswith(str(lib.path)) and problem in message, message
    assert sha256(lib.path) == before
    assert sorted(p.name for p in lib.path.parent.iterdir()) == ["lib.h5", "lib.h5.lock"]


@pytest.mark.parametrize("spoil, problem", ENTRY_PROBLEMS, ids=lambda p: getattr(p, "__name__", ""))
def test_bad_entry_is_refused_and_untouched(lib: HDF5Store, spoil, problem: str) -> None:
    spoil(lib.path)
    before = sha256(lib.path)
    for call in (lib.get, lib.describe):
        with pytest.raises(StatisticsError) as info:
            call("forehead_A")
        assert problem in str(info.value)
    assert_identical(lib.get("forehead_B"), make_stats(2))
    assert sha256(lib.path) == before


def test_entries_of_library_version_1_are_refused_with_a_way_out(lib: HDF5Store) -> None:
    """Version-1 entries hold plain-mean profiles (no noise floor): listed and described, marked
    outdated, refused for use with one line saying how to make them again; others stay usable."""
    with h5py.File(lib.path, "a") as f:
        f.attrs["version"] = 1
        del f["entries/forehead_A/noise_floor"]
    before = sha256(lib.path)
    assert lib.list() == ["forehead_A", "forehead_B"]
    info = lib.describe("forehead_A")
    assert "older Wrinkle Studio" in info["outdated"] and lib.describe("forehead_B")["outdated"] is None
    with pytest.raises(StoreError) as caught:
        lib.get("forehead_A")
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{lib.path}: entry 'forehead_A'")
    assert "visage_é.exr" in message and "wrinkles extract" in message
    assert_identical(lib.get("forehead_B"), make_stats(2))
    assert sha256(lib.path) == before
    lib.put("forehead_C", make_stats(3))
    with h5py.File(lib.path, "r") as f:
        assert int(f.attrs["version"]) == 2
    assert_identical(lib.get("forehead_C"), make_stats(3))


# ---- durability ---------------------------------------------------------------------------


def test_put_failing_midway_leaves_library_unchanged(lib: HDF5Store, monkeypatch: pytest.MonkeyPatch) -> None:
    before = sha256(lib.path)
    real_write = hdf5._write_entry

    def write_then_fail(*args, **kwargs):
        real_write(*args, **kwargs)
        raise RuntimeError("simulated crash after the data was written")

    monkeypatch.setattr(hdf5, "_write_entry", write_then_fail)
    with pytest.raises(RuntimeError, match="simulated crash"):
        lib.put("new", make_stats(3))

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(hdf5, "_write_entry", disk_full)
    with pytest.raises(StoreError, match="lib.h5: could not write the library, left unchanged"):
        lib.put("forehead_A", make_stats(3), overwrite=True)

    assert sha256(lib.path) == before
    assert sorted(p.name for p in lib.path.parent.iterdir()) == ["lib.h5", "lib.h5.lock"]
    monkeypatch.undo()
    assert lib.list() == ["forehead_A", "forehead_B"]
    assert_identical(lib.get("forehead_A"), make_stats(1))


KILLED_WRITER = """
import os, sys
sys.path.insert(0, sys.argv[1])
from stats_library.stores import hdf5
from tests.test_hdf5_store import make_stats
real = hdf5._write_entry
def write_then_die(*args, **kwargs):
    real(*args, **kwargs)
    os._exit(9)
hdf5._write_entry = write_then_die
hdf5.HDF5Store(sys.argv[2]).put("doomed", make_stats(5))
"""


def test_writer_killed_midway_loses_nothing(lib: HDF5Store) -> None:
    before = sha256(lib.path)
    done = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(ROOT), str(lib.path)], timeout=60)
    assert done.returncode == 9
    assert sha256(lib.path) == before
    assert lib.list() == ["forehead_A", "forehead_B"]
    leftovers = [p for p in lib.path.parent.iterdir() if p.name.startswith(".lib.h5.")]
    assert leftovers, "the killed writer should have left its temp file"
    lib.put("next", make_stats(6))
    assert sorted(p.name for p in lib.path.parent.iterdir()) == ["lib.h5", "lib.h5.lock"]
    assert lib.list() == ["forehead_A", "forehead_B", "next"]


CONCURRENT_WRITER = """
import sys, time
sys.path.insert(0, sys.argv[1])
from stats_library.stores.hdf5 import HDF5Store
from tests.test_hdf5_store import make_stats
store, tag, start = HDF5Store(sys.argv[2]), sys.argv[3], float(sys.argv[4])
while time.time() < start:
    time.sleep(0.002)
for i in range(10):
    store.put(f"{tag}_{i}", make_stats(seed=i, m=3, cells=8, radius=10))
"""


def test_two_processes_writing_at_once_lose_nothing(tmp_path: Path) -> None:
    path = tmp_path / "lib.h5"
    start = time.time() + 1.5
    writers = [
        subprocess.Popen([sys.executable, "-c", CONCURRENT_WRITER, str(ROOT), str(path), tag, str(start)])
        for tag in ("alpha", "beta")
    ]
    assert [w.wait(timeout=60) for w in writers] == [0, 0]
    store = HDF5Store(path)
    expected = sorted(f"{tag}_{i}" for tag in ("alpha", "beta") for i in range(10))
    assert store.list() == expected
    for name in expected:
        stats = store.get(name)
        assert stats.theta.shape == (3, 8, 8, 11)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.h5", "lib.h5.lock"]


# ---- URIs ---------------------------------------------------------------------------------


def test_store_and_entry_uris(tmp_path: Path) -> None:
    path = tmp_path / "lib.h5"
    assert isinstance(open_store(f"h5:{path}"), HDF5Store)
    assert open_store(str(path)).path == path
    assert split_entry_uri(f"h5:{path}#forehead_A") == (f"h5:{path}", "forehead_A")
    with pytest.raises(StoreError, match="names no entry: expected STORE#NAME"):
        split_entry_uri(str(path))
    with pytest.raises(StoreError, match="empty entry name"):
        split_entry_uri(f"{path}#")
    with pytest.raises(StoreError, match=r"unknown scheme 'zip:'; known schemes: dir:, h5:"):
        open_store("zip:folder/")
    with pytest.raises(StoreError, match="known schemes: dir:, h5:"):
        split_entry_uri("library.txt#x")
