"""A statistics library as a folder with one HDF5 file per entry (URI scheme `dir:`, SPEC §5).

`dir:path/` holds `path/<name>.h5` for every entry. Each file is a complete one-entry
`h5:` library (same layout and reader/writer code as `stores/hdf5.py`), so any entry can be
copied out, mailed, or opened on its own as `h5:path/<name>.h5#<name>`. The file name is the
entry name; the entry group inside it may carry another name (a renamed copy still reads).

Writes are per entry and atomic: the new file is written beside its target under a hidden
temporary name, fsynced and renamed over, while an exclusive lock on `path/.lock` makes
writers from any process take turns. Readers take no lock; thanks to the rename they see an
entry either complete or not at all. Unlike `h5:`, a put costs the same however big the
library grows.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import h5py

from stats_library.atomic import fsync_dir
from stats_library.errors import EntryExistsError, EntryNotFoundError, StoreError
from stats_library.stores import hdf5
from stats_library.stores.hdf5 import ENTRIES, check_entry_name, exclusive_lock, open_library
from stats_library.stores import PathStore
from stats_library.statistics import WrinkleStatistics

SUFFIX = ".h5"
LOCK_NAME = ".lock"


class DirectoryStore(PathStore):
    """A statistics library kept as a folder of one-entry HDF5 files; see the module docstring."""

    scheme = "dir"

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(path)
        self.lock_path = self.path / LOCK_NAME

    # ---- reading ---------------------------------------------------------------------

    def list(self) -> list[str]:
        """Entry names, sorted. A folder that does not exist yet is an empty library."""
        if not self.path.exists():
            return []
        self._check_folder()
        names = []
        for item in self.path.iterdir():
            stem = item.name[: -len(SUFFIX)]
            if item.name.endswith(SUFFIX) and not item.name.startswith(".") and _is_entry_name(stem):
                names.append(stem)
        return sorted(names)

    def get(self, name: str) -> WrinkleStatistics:
        """Read entry `name` completely, checking every dataset's presence and shape."""
        with self._entry(name) as (group, where):
            return hdf5.read_entry(group, where)

    def describe(self, name: str) -> dict[str, Any]:
        """Metadata of entry `name` without reading `theta` or `lines`."""
        with self._entry(name) as (group, where):
            return {"name": name, "store": self.uri, **hdf5.describe_entry(group, where)}

    # ---- writing ---------------------------------------------------------------------

    def put(self, name: str, stats: WrinkleStatistics, overwrite: bool = False) -> None:
        """Store `stats` as entry `name`, all or nothing; refuse to replace an entry unless
        `overwrite` is true. The folder is created if its parent exists."""
        name = self._name(name)
        target = self._file(name)
        json_attrs = hdf5.prepare_entry(stats, self._where(name))
        self._make_folder()
        with exclusive_lock(self.lock_path):
            hdf5.remove_stale_temps(target, any_name=True)
            if not overwrite and target.exists():
                raise EntryExistsError(f"{self._where(name)} exists already; pass overwrite=True to replace it")
            hdf5.write_library(
                target, None, None, lambda entries: hdf5._write_entry(entries, name, stats, json_attrs)
            )

    def delete(self, name: str) -> None:
        """Remove entry `name`; an absent entry is an error."""
        name = self._name(name)
        target = self._file(name)
        if not self.path.is_dir():
            raise EntryNotFoundError(f"{self.path}: no entry '{name}' (the library folder does not exist)")
        with exclusive_lock(self.lock_path):
            if not target.exists():
                raise EntryNotFoundError(f"{self.path}: no entry '{name}' ({hdf5._holds(self.list())})")
            try:
                target.unlink()
            except OSError as exc:
                raise StoreError(f"{self._where(name)}: could not delete ({exc.strerror or exc})") from None
            fsync_dir(self.path)

    # ---- internals -------------------------------------------------------------------

    def _name(self, name: object) -> str:
        try:
            return check_entry_name(name)
        except StoreError as exc:
            raise StoreError(f"{self.path}: {exc}") from None

    def _file(self, name: str) -> Path:
        return self.path / f"{name}{SUFFIX}"

    def _where(self, name: str) -> str:
        return f"{self.path}: entry '{name}'"

    def _check_folder(self) -> None:
        if not self.path.is_dir():
            raise StoreError(f"{self.path}: is a file, not a statistics library folder")

    def _make_folder(self) -> None:
        if self.path.exists():
            self._check_folder()
            return
        if not self.path.parent.is_dir():
            raise StoreError(f"{self.path}: folder {self.path.parent} does not exist")
        try:
            self.path.mkdir(exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot create the library folder ({exc.strerror or exc})") from None

    @contextlib.contextmanager
    def _entry(self, name: str):
        """Open the file of entry `name` and yield (its one entry group, error prefix)."""
        name = self._name(name)
        target = self._file(name)
        if not target.exists():
            if self.path.exists():
                self._check_folder()
                detail = hdf5._holds(self.list())
            else:
                detail = "the library folder does not exist"
            raise EntryNotFoundError(f"{self.path}: no entry '{name}' ({detail})")
        with open_library(target) as f:
            entries = f.get(ENTRIES)
            groups = list(entries.values()) if entries is not None else []
            if len(groups) != 1 or not isinstance(groups[0], h5py.Group):
                raise StoreError(f"{target}: holds {len(groups)} entries, expected exactly one")
            yield groups[0], f"{target}: entry '{name}'"


def _is_entry_name(text: str) -> bool:
    try:
        check_entry_name(text)
    except StoreError:
        return False
    return True
