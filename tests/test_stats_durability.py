"""Durability and concurrency of the statistics stores (SPEC §5, issue 3 part 4).

- Killed writers: a forked writer puts entries in a loop and reports each name on a pipe once
  its `put` has returned; it is SIGKILLed after a random delay, many times. After every kill
  the library must open, list every acknowledged entry, and hold each new entry (acknowledged
  or caught in flight) byte-identical to what was written; earlier entries are sampled each
  round and all are compared byte for byte at the end (an h5 put rewrites the whole file, so
  an entry damaged by a later put would still be damaged then).
- Two writers: two processes put 50 entries each into one library; all 100 arrive intact.
- Readers: a process reading while another writes never sees half an entry. `EntryNotFound`
  for a just-listed name could only come from a concurrent delete, which these writers never
  do, so the reader must see no error at all.

Entries are generated from their names, so any process can regenerate what was written.
Writers here fork from the test process (cheap, already imported) for the kill loop and
start fresh interpreters for the concurrency tests.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from stats_library.registry import open_store
from stats_library.statistics import WrinkleStatistics
from tests.test_hdf5_store import make_stats

ROOT = Path(__file__).resolve().parents[1]
KILLS = {"h5": 30, "dir": 20}


def entry_for(name: str) -> WrinkleStatistics:
    """The entry a writer stores under `name` (small, so the loops stay fast)."""
    return make_stats(seed=zlib.crc32(name.encode()), m=3, cells=8, radius=10)


def assert_same(found: WrinkleStatistics, expected: WrinkleStatistics, name: str) -> None:
    for field in dataclasses.fields(WrinkleStatistics):
        x, y = getattr(found, field.name), getattr(expected, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), (name, field.name)
        else:
            assert x == y, (name, field.name)


def store_uri(tmp_path: Path, scheme: str) -> str:
    return f"h5:{tmp_path / 'lib.h5'}" if scheme == "h5" else f"dir:{tmp_path / 'lib'}"


def leftovers(tmp_path: Path) -> list[str]:
    """Temp files of interrupted writes anywhere in the test folder."""
    return [p.name for p in tmp_path.rglob(".*.tmp.h5")]


def fork_writer(uri: str, prefix: str) -> tuple[int, int]:
    """Fork a child that puts `prefix_00000`, `prefix_00001`, ... forever, writing each name
    to a pipe after its put returned. Returns (pid, read end of the pipe)."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the writer; it never returns into pytest
        code = 0
        try:
            os.close(read_fd)
            store = open_store(uri)
            for i in range(100000):
                name = f"{prefix}_{i:05d}"
                store.put(name, entry_for(name))
                os.write(write_fd, (name + "\n").encode())
        except BaseException as exc:  # report, never unwind into the test runner
            os.write(write_fd, f"!{type(exc).__name__}: {exc}\n".encode())
            code = 1
        os._exit(code)
    os.close(write_fd)
    return pid, read_fd


def read_all(fd: int) -> list[str]:
    chunks = []
    while chunk := os.read(fd, 65536):
        chunks.append(chunk)
    os.close(fd)
    return b"".join(chunks).decode().split()


@pytest.mark.parametrize("scheme", sorted(KILLS))
def test_killed_writer_never_loses_or_damages_an_entry(tmp_path: Path, scheme: str) -> None:
    uri = store_uri(tmp_path, scheme)
    rng = random.Random(1234)
    acknowledged: list[str] = []
    verified: set[str] = set()
    mid_put = 0
    temps_seen: set[str] = set()
    for round_ in range(KILLS[scheme]):
        pid, fd = fork_writer(uri, f"r{round_:02d}")
        time.sleep(rng.uniform(0.002, 0.1))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        said = read_all(fd)
        assert not [s for s in said if s.startswith("!")], said
        acknowledged += said
        temps = set(leftovers(tmp_path))
        mid_put += bool(temps - temps_seen)
        temps_seen |= temps

        store = open_store(uri)
        names = store.list()
        assert set(acknowledged) <= set(names), "an acknowledged entry is missing"
        new = [n for n in names if n not in verified]
        assert set(new) - set(said) <= {n for n in new if n.startswith(f"r{round_:02d}_")}, "unexpected entries"
        older = rng.sample(sorted(verified), min(5, len(verified)))
        for name in new + older:
            assert_same(store.get(name), entry_for(name), name)
        verified.update(new)

    store = open_store(uri)
    assert store.list() == sorted(verified)
    for name in store.list():
        assert_same(store.get(name), entry_for(name), name)
    assert mid_put > 0, "no kill landed inside a put; the delays are too long"
    store.put("after", entry_for("after"))
    assert leftovers(tmp_path) == [], "the next writer cleans up after killed ones"
    print(f"\n{scheme}: {KILLS[scheme]} kills, {mid_put} mid-put, {len(acknowledged)} acknowledged entries")


WRITER = """
import sys, time
sys.path.insert(0, sys.argv[1])
from stats_library.registry import open_store
from tests.test_stats_durability import entry_for
store, tag, count, start = open_store(sys.argv[2]), sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
while time.time() < start:
    time.sleep(0.002)
for i in range(count):
    name = f"{tag}_{i:02d}"
    store.put(name, entry_for(name))
"""

READER = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from stats_library.errors import EntryNotFoundError
from stats_library.registry import open_store
from tests.test_stats_durability import entry_for, assert_same
store, until = open_store(sys.argv[2]), float(sys.argv[3])
counts = {"lists": 0, "gets": 0, "not_found": 0, "errors": []}
while time.time() < until:
    try:
        names = store.list()
    except Exception as exc:
        counts["errors"].append(f"list: {type(exc).__name__}: {exc}")
        continue
    counts["lists"] += 1
    for name in names[-3:]:
        try:
            assert_same(store.get(name), entry_for(name), name)
            counts["gets"] += 1
        except EntryNotFoundError:
            counts["not_found"] += 1
        except Exception as exc:
            counts["errors"].append(f"get {name}: {type(exc).__name__}: {exc}")
print(json.dumps(counts))
"""


def start(script: str, *args: object) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", script, str(ROOT), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    return out


@pytest.mark.parametrize("scheme", ["h5", "dir"])
def test_two_writers_at_once_lose_nothing(tmp_path: Path, scheme: str) -> None:
    uri = store_uri(tmp_path, scheme)
    go = time.time() + 1.0
    writers = [start(WRITER, uri, tag, 50, go) for tag in ("alpha", "beta")]
    t0 = time.perf_counter()
    for w in writers:
        finish(w)
    elapsed = time.perf_counter() - t0
    store = open_store(uri)
    expected = sorted(f"{tag}_{i:02d}" for tag in ("alpha", "beta") for i in range(50))
    assert store.list() == expected
    for name in expected:
        assert_same(store.get(name), entry_for(name), name)
    assert leftovers(tmp_path) == []
    print(f"\n{scheme}: 100 concurrent puts in {elapsed:.1f} s (including interpreter start)")


@pytest.mark.parametrize("scheme", ["h5", "dir"])
def test_readers_never_see_half_an_entry(tmp_path: Path, scheme: str) -> None:
    uri = store_uri(tmp_path, scheme)
    store = open_store(uri)
    store.put("seed_00", entry_for("seed_00"))
    go = time.time() + 0.8
    writer = start(WRITER, uri, "w", 30, go)
    reader = start(READER, uri, go + 1.2)
    finish(writer)
    counts = json.loads(finish(reader))
    assert counts["errors"] == [] and counts["not_found"] == 0, counts
    assert counts["gets"] > 20 and counts["lists"] > 5, counts
    assert len(store.list()) == 31
