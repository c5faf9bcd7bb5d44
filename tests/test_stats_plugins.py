"""Store plugins (SPEC §5, issue 3 part 1): discovery through the `wrinkle_studio.stats_stores`
entry points, lazy loading, duplicate warnings, unknown schemes, and one store contract that
the built-in `h5:` and `dir:` stores and a third store from a test distribution all meet."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from app import cli
from stats_library import operators, recipes, registry
from stats_library.errors import EntryExistsError, EntryNotFoundError, StoreError
from stats_library.stores.directory import DirectoryStore
from stats_library.stores.hdf5 import HDF5Store
from tests.test_hdf5_store import assert_identical, make_stats

PLUGIN = '''
"""A toy statistics store from a test distribution: per entry an .npz of the arrays and a
.json of the other fields (written last, so it marks a complete entry)."""

import json
import os
from pathlib import Path

import numpy as np

from stats_library.errors import EntryExistsError, EntryNotFoundError, StoreError
from stats_library.statistics import WrinkleStatistics

ARRAYS = ("theta", "lines", "extent", "sigmas_px", "noise_floor")


class MemStore:
    scheme = "mem"

    def __init__(self, location):
        self.path = Path(location)

    def list(self):
        return sorted(p.stem for p in self.path.glob("*.json")) if self.path.is_dir() else []

    def get(self, name):
        fields = self._read(name)["fields"]
        with np.load(self.path / f"{name}.npz", allow_pickle=False) as z:
            arrays = {key: z[key] for key in ARRAYS}
        return WrinkleStatistics(**arrays, **fields)

    def describe(self, name):
        return {"name": name, "store": f"mem:{self.path}", **self._read(name)["describe"]}

    def put(self, name, stats, overwrite=False):
        if "/" in name or name.startswith("."):
            raise StoreError(f"{self.path}: bad entry name {name!r}")
        if not overwrite and name in self.list():
            raise EntryExistsError(f"{self.path}: entry '{name}' exists already")
        self.path.mkdir(exist_ok=True)
        fields = {key: getattr(stats, key) for key in ("resolution", "template_id", "template_sha256",
                  "cell_regions", "params", "source", "description", "created", "provenance")}
        tmp = self.path / f".{name}.tmp.npz"
        np.savez(tmp, **{key: getattr(stats, key) for key in ARRAYS})
        os.replace(tmp, self.path / f"{name}.npz")
        text = json.dumps({"fields": fields, "describe": stats.metadata()})
        (self.path / f".{name}.tmp").write_text(text)
        os.replace(self.path / f".{name}.tmp", self.path / f"{name}.json")

    def delete(self, name):
        self._read(name)
        (self.path / f"{name}.json").unlink()
        (self.path / f"{name}.npz").unlink()

    def _read(self, name):
        try:
            return json.loads((self.path / f"{name}.json").read_text())
        except FileNotFoundError:
            raise EntryNotFoundError(f"{self.path}: no entry '{name}'") from None
'''


def distribution(site: Path, name: str, entry_points: str) -> None:
    """A minimal installed distribution: `<name>-0.1.dist-info` with METADATA and entry points."""
    info = site / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points).lstrip())


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A folder on `sys.path` for test distributions; everything is forgotten afterwards."""
    folder = tmp_path / "site"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    yield folder
    monkeypatch.undo()
    for module in ("memstore_plugin",):
        sys.modules.pop(module, None)
    registry.refresh_stores()


@pytest.fixture
def mem_plugin(site: Path) -> Path:
    (site / "memstore_plugin.py").write_text(PLUGIN)
    distribution(site, "memstore_plugin", "[wrinkle_studio.stats_stores]\nmem = memstore_plugin:MemStore\n")
    registry.refresh_stores()
    return site


def test_plugin_is_discovered_and_loaded_lazily(mem_plugin: Path, tmp_path: Path) -> None:
    assert registry.known_schemes() == ["dir", "h5", "mem"]
    assert "memstore_plugin" not in sys.modules, "a plugin is imported only when its scheme is used"
    registry.open_store(f"h5:{tmp_path / 'x.h5'}")
    assert "memstore_plugin" not in sys.modules
    store = registry.open_store(f"mem:{tmp_path / 'mem'}")
    assert type(store).__name__ == "MemStore" and "memstore_plugin" in sys.modules


def test_plugin_store_works_through_uris_operators_and_the_cli(mem_plugin: Path, tmp_path: Path, capsys) -> None:
    mem, h5 = f"mem:{tmp_path / 'mem'}", f"h5:{tmp_path / 'lib.h5'}"
    registry.put_entry(f"{mem}#A", make_stats(1))
    registry.put_entry(f"{h5}#B", make_stats(2))
    a, b = registry.get_entry(f"{mem}#A"), registry.get_entry(f"{h5}#B")
    assert_identical(a, make_stats(1))
    mixed = operators.mix({"forehead": a}, default=operators.blend([(a, 0.5), (b, 0.5)]))
    assert recipes.validate_recipe(mixed.provenance) == [f"{mem}#A", f"{h5}#B"]
    registry.put_entry(f"{mem}#M", mixed)
    again = operators.evaluate(registry.get_entry(f"{mem}#M").provenance)
    assert again.theta.tobytes() == mixed.theta.tobytes()

    assert cli.main(["stats", "blend", f"{mem}#A:0.25", f"{h5}#B:0.75", "-o", f"{mem}#C"]) == 0
    c = registry.get_entry(f"{mem}#C")
    assert c.theta.tobytes() == operators.blend([(a, 0.25), (b, 0.75)]).theta.tobytes()
    assert cli.main(["stats", "scale", f"{mem}#C", "2", "--regions", "glabella", "-o", f"{h5}#D"]) == 0
    assert cli.main(["stats", "list", mem]) == 0
    assert [line.split("\t")[0] for line in capsys.readouterr().out.splitlines()[-3:]] == ["A", "C", "M"]
    assert cli.main(["stats", "show", f"{h5}#D"]) == 0
    assert f"recipe scale(2 × {mem}#C, regions=[glabella])" in capsys.readouterr().out
    assert cli.main(["stats", "blend", f"{mem}#A:1", "-o", f"{mem}#C"]) == 2
    assert "exists already" in capsys.readouterr().err


def test_duplicate_schemes_warn_naming_both(site: Path) -> None:
    distribution(site, "memstore_plugin", "[wrinkle_studio.stats_stores]\nmem = memstore_plugin:MemStore\n")
    distribution(site, "other_store", """
        [wrinkle_studio.stats_stores]
        mem = other_store:OtherStore
        h5 = other_store:FasterHDF5
    """)
    with pytest.warns(RuntimeWarning) as caught:
        registry.refresh_stores()
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 2, messages
    h5_message, mem_message = messages
    assert "'h5:' is declared twice" in h5_message and "other_store:FasterHDF5" in h5_message
    assert "using 'stats_library.stores.hdf5:HDF5Store'" in h5_message, "the built-in store wins"
    assert "'mem:' is declared twice" in mem_message
    assert "'memstore_plugin:MemStore' by distribution 'memstore_plugin'" in mem_message
    assert "'other_store:OtherStore' by distribution 'other_store'" in mem_message
    assert isinstance(registry.open_store("h5:x.h5"), HDF5Store)


def test_unknown_scheme_names_the_installed_ones(mem_plugin: Path) -> None:
    with pytest.raises(StoreError, match=r"unknown scheme 'zip:'; known schemes: dir:, h5:, mem:"):
        registry.open_store("zip:lib.zip")
    with pytest.raises(StoreError, match="known schemes: dir:, h5:, mem:"):
        registry.get_entry("library.txt#A")


def test_broken_plugin_is_a_clear_error(site: Path) -> None:
    distribution(site, "broken_store", "[wrinkle_studio.stats_stores]\nbad = no_such_module:Store\nodd = os:sep\n")
    assert "bad" in registry.refresh_stores()
    with pytest.raises(StoreError, match=r"scheme 'bad:' \('no_such_module:Store' from distribution "
                                         r"'broken_store'\) cannot be loaded \(ModuleNotFoundError"):
        registry.open_store("bad:somewhere")
    with pytest.raises(StoreError, match=r"scheme 'odd:' \('os:sep' .*\) does not name a class"):
        registry.open_store("odd:somewhere")


def test_refresh_forgets_removed_plugins(mem_plugin: Path) -> None:
    assert "mem" in registry.known_schemes()
    sys.path.remove(str(mem_plugin))  # the fixture restores sys.path afterwards
    assert registry.refresh_stores() == ["dir", "h5"]


# ---- one contract, three stores -------------------------------------------------------------


@pytest.fixture(params=["h5", "dir", "mem"])
def any_store(request, tmp_path: Path):
    if request.param == "mem":
        request.getfixturevalue("mem_plugin")
    location = {"h5": tmp_path / "lib.h5", "dir": tmp_path / "lib", "mem": tmp_path / "mem"}[request.param]
    return registry.open_store(f"{request.param}:{location}")


def test_store_contract(any_store) -> None:
    assert any_store.list() == []
    any_store.put("b", make_stats(2))
    any_store.put("a", make_stats(1))
    assert any_store.list() == ["a", "b"]
    assert_identical(any_store.get("a"), make_stats(1))
    info = any_store.describe("b")
    assert info["name"] == "b" and info["n_scales"] == 6 and info["template_id"] == "default-v1"
    with pytest.raises(EntryExistsError):
        any_store.put("a", make_stats(3))
    any_store.put("a", make_stats(3), overwrite=True)
    assert_identical(any_store.get("a"), make_stats(3))
    any_store.delete("a")
    assert any_store.list() == ["b"]
    with pytest.raises(EntryNotFoundError, match="no entry 'a'"):
        any_store.get("a")
    with pytest.raises(KeyError):
        any_store.delete("a")


def test_directory_store_layout(tmp_path: Path) -> None:
    """Each entry is a complete one-entry `h5:` library named after the entry."""
    store = DirectoryStore(tmp_path / "lib")
    store.put("forehead_A", make_stats(1))
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == [".lock", "forehead_A.h5"]
    assert_identical(HDF5Store(tmp_path / "lib" / "forehead_A.h5").get("forehead_A"), make_stats(1))
    (tmp_path / "lib" / "forehead_A.h5").rename(tmp_path / "lib" / "copy.h5")
    assert_identical(store.get("copy"), make_stats(1))
    (tmp_path / "lib" / "junk.h5").write_text("not hdf5")
    with pytest.raises(StoreError, match=r"junk\.h5: not an HDF5 file"):
        store.get("junk")
    with pytest.raises(StoreError, match="folder .* does not exist"):
        DirectoryStore(tmp_path / "no" / "lib").put("x", make_stats(1))
    (tmp_path / "file").write_text("")
    with pytest.raises(StoreError, match="is a file, not a statistics library folder"):
        DirectoryStore(tmp_path / "file").list()
    assert np.array_equal(registry.get_entry(f"dir:{tmp_path / 'lib'}#copy").theta, make_stats(1).theta)


IMPORT_STORES = '''
import os, sys
os.environ.pop("NUMBA_CACHE_DIR", None)
sys.path.insert(0, sys.argv[1])
import stats_library.operators, stats_library.recipes, stats_library.registry
import stats_library.stores.directory, stats_library.stores.hdf5
loaded = sorted(name for name in sys.modules if name == "app" or name.startswith("app."))
print(loaded, os.environ.get("NUMBA_CACHE_DIR"))
'''


def test_the_library_and_its_stores_load_without_the_application() -> None:
    """The library sits below the application: importing it and its stores loads no `app`
    module (the engine sets NUMBA_CACHE_DIR when imported, which a library must not do)."""
    root = str(Path(__file__).resolve().parents[1])
    done = subprocess.run([sys.executable, "-c", IMPORT_STORES, root], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["[]", "None"]
