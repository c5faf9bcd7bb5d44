"""The default statistics store: one embedded HDF5 file that holds many entries (SPEC §5).

Layout: root attributes `format="wrinkle-stats"`, `version=2`; one group per entry,
`/entries/<name>/`, with the datasets `theta`, `lines`, `extent`, `sigmas_px`, `noise_floor`
and `cell_regions` (variable-length UTF-8 strings), chunked and gzip-compressed, and the
metadata as attributes (dict fields as JSON strings), so an entry describes itself without
the template file. No pickle.

Version 1 entries (written before profiles were made robust to skin texture) have no
`noise_floor`; their profiles are the plain mean of every traced line, diluted by pores and
noise, so they are refused with a message that says how to extract them again.

HDF5 is not crash-safe when changed in place, so every write is copy-on-write: under an
exclusive lock on the sibling file `<path>.lock`, the library is copied into a new file
beside it (raw chunk copies), the change is applied, the new file is fsynced and renamed
over the old one. Readers open the file read-only and need no lock: thanks to the rename
they always see one complete version.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
from pathlib import Path
from typing import Any, Callable, Iterator

import h5py
import numpy as np

from stats_library.atomic import atomic_path
from stats_library.errors import EntryExistsError, EntryNotFoundError, StoreError
from stats_library.stores import PathStore
from stats_library.statistics import MASKED_REGION, StatisticsError, WrinkleStatistics

FORMAT = "wrinkle-stats"
VERSION = 2
ENTRIES = "entries"

_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]{0,127}")
_JSON_ATTRS = ("params", "source", "provenance")


def check_entry_name(name: object) -> str:
    """Return `name` if it can name an entry (and sit in a `STORE#NAME` URI), else raise."""
    if not isinstance(name, str) or not name:
        raise StoreError(f"entry name {name!r} is empty or not a string")
    if "/" in name or "#" in name:
        raise StoreError(f"entry name {name!r} must not contain '/' or '#'")
    if not _NAME_RE.fullmatch(name):
        raise StoreError(
            f"entry name {name!r} is not allowed: use up to 128 letters, digits, '_', '-', '.' "
            "or '+', starting with a letter, digit or '_'"
        )
    return name


class HDF5Store(PathStore):
    """A statistics library in one HDF5 file; see the module docstring for layout and safety."""

    scheme = "h5"

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(path)
        self.lock_path = self.path.with_name(self.path.name + ".lock")

    # ---- reading ---------------------------------------------------------------------

    def list(self) -> list[str]:
        """Entry names, sorted. A library file that does not exist yet is an empty library."""
        if not self.path.exists():
            return []
        with self._open() as f:
            entries = f.get(ENTRIES)
            return sorted(entries.keys()) if entries is not None else []

    def get(self, name: str) -> WrinkleStatistics:
        """Read entry `name` completely, checking every dataset's presence and shape."""
        name = self._name(name)
        with self._open() as f:
            return read_entry(self._entry(f, name), self._where(name))

    def describe(self, name: str) -> dict[str, Any]:
        """Metadata of entry `name` (as `WrinkleStatistics.metadata()`, plus `name`, `store` and
        the region labels) without reading `theta` or `lines`."""
        name = self._name(name)
        with self._open() as f:
            return {"name": name, "store": self.uri, **describe_entry(self._entry(f, name), self._where(name))}

    # ---- writing ---------------------------------------------------------------------

    def put(self, name: str, stats: WrinkleStatistics, overwrite: bool = False) -> None:
        """Store `stats` as entry `name`, all or nothing; refuse to replace an entry unless
        `overwrite` is true."""
        name = self._name(name)
        where = self._where(name)
        json_attrs = prepare_entry(stats, where)

        def check(src: h5py.File | None) -> None:
            if not overwrite and src is not None and name in src.get(ENTRIES, {}):
                raise EntryExistsError(f"{where} exists already; pass overwrite=True to replace it")

        self._rewrite(check, skip=name, add=lambda entries: _write_entry(entries, name, stats, json_attrs))

    def delete(self, name: str) -> None:
        """Remove entry `name`, all or nothing; an absent entry is an error."""
        name = self._name(name)

        def check(src: h5py.File | None) -> None:
            if src is None:
                raise EntryNotFoundError(f"{self.path}: no entry '{name}' (the library file does not exist)")
            self._entry(src, name)

        self._rewrite(check, skip=name, add=None)

    # ---- internals -------------------------------------------------------------------

    def _name(self, name: object) -> str:
        try:
            return check_entry_name(name)
        except StoreError as exc:
            raise StoreError(f"{self.path}: {exc}") from None

    def _where(self, name: str) -> str:
        return f"{self.path}: entry '{name}'"

    def _open(self) -> contextlib.AbstractContextManager[h5py.File]:
        return open_library(self.path)

    def _entry(self, f: h5py.File, name: str) -> h5py.Group:
        entries = f.get(ENTRIES)
        names = sorted(entries.keys()) if entries is not None else []
        if name not in names:
            raise EntryNotFoundError(f"{self.path}: no entry '{name}' ({_holds(names)})")
        group = entries.get(name)
        if not isinstance(group, h5py.Group):
            raise StoreError(f"{self._where(name)} is not an HDF5 group")
        return group

    def _rewrite(
        self,
        check: Callable[[h5py.File | None], None],
        skip: str,
        add: Callable[[h5py.Group], None] | None,
    ) -> None:
        """Copy the library minus entry `skip` into a new file, call `add`, rename it over."""
        folder = self.path.parent
        if not folder.is_dir():
            raise StoreError(f"{self.path}: folder {folder} does not exist")
        with exclusive_lock(self.lock_path):
            remove_stale_temps(self.path)
            existed = self.path.exists()
            with contextlib.ExitStack() as stack:
                src = stack.enter_context(self._open()) if existed else None
                check(src)
                write_library(self.path, src, skip, add)


# ---- shared by every store that keeps entries in HDF5 files (this one, `dir:`) -------------


@contextlib.contextmanager
def open_library(path: Path) -> Iterator[h5py.File]:
    """Open a library file read-only and check its root; every failure names the file."""
    if not path.exists():
        raise StoreError(f"{path}: no such statistics library")
    if path.is_dir():
        raise StoreError(f"{path}: is a folder, not an HDF5 statistics library")
    if not os.access(path, os.R_OK):
        raise StoreError(f"{path}: cannot read the statistics library (permission denied)")
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as exc:
        reason = _reason(exc)
        if "signature" in reason:
            what = "not an HDF5 file"
        elif "truncated" in reason:
            what = "truncated HDF5 file (an interrupted copy?)"
        else:
            what = "unreadable HDF5 file"
        raise StoreError(f"{path}: {what} ({reason})") from None
    try:
        _check_root(f, str(path))
        yield f
    finally:
        f.close()


def read_entry(group: h5py.Group, where: str) -> WrinkleStatistics:
    """The entry stored in `group`, completely read and checked; errors start with `where`."""
    datasets = _checked_datasets(group, where)
    meta = _read_metadata(group, where)
    arrays = {key: _read(ds, key, where) for key, ds in datasets.items()}
    regions = [str(r) for r in _read(datasets["cell_regions"].asstr(), "cell_regions", where)]
    try:
        return WrinkleStatistics(
            theta=arrays["theta"],
            lines=arrays["lines"],
            extent=arrays["extent"],
            sigmas_px=arrays["sigmas_px"],
            noise_floor=arrays["noise_floor"],
            cell_regions=regions,
            **meta,
        )
    except StatisticsError as exc:
        raise StoreError(f"{where}: {exc}") from None


def describe_entry(group: h5py.Group, where: str) -> dict[str, Any]:
    """Metadata of the entry in `group` (as `WrinkleStatistics.metadata()` plus the region
    labels) without reading `theta` or `lines`."""
    datasets = _checked_datasets(group, where, for_use=False)
    meta = _read_metadata(group, where)
    theta_shape = datasets["theta"].shape
    old = outdated(group, where)
    extent = _read(datasets["extent"], "extent", where)
    sigmas = _read(datasets["sigmas_px"], "sigmas_px", where)
    regions = _read(datasets["cell_regions"].asstr(), "cell_regions", where)
    return {
        **meta,
        "sigmas_px": [float(s) for s in np.ravel(sigmas)],
        "extent": [float(e) for e in np.ravel(extent)],
        "n_scales": int(theta_shape[0]),
        "n_cells": int(theta_shape[1]),
        "max_radius": int(theta_shape[3] - 1),
        "regions": sorted({str(r) for r in regions} - {MASKED_REGION}),
        "outdated": old,
    }


def prepare_entry(stats: WrinkleStatistics, where: str) -> dict[str, str]:
    """Check `stats` before any file is touched; return its dict fields as JSON attributes."""
    if not isinstance(stats, WrinkleStatistics):
        raise TypeError(f"{where}: can only store WrinkleStatistics, not {type(stats).__name__}")
    try:
        stats.validate()
    except StatisticsError as exc:
        raise StoreError(f"{where}: refusing to store an invalid entry: {exc}") from None
    return {key: _to_json(getattr(stats, key), key, where) for key in _JSON_ATTRS}


def write_library(
    path: Path, src: h5py.File | None, skip: str | None, add: Callable[[h5py.Group], None] | None
) -> None:
    """Atomically replace `path` by a copy of `src` (or an empty library) minus entry `skip`,
    with `add` called on the new `/entries` group; on failure `path` is left as it was."""
    try:
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w", locking=False) as out:
                _copy_library(src, out, skip)
                if add is not None:
                    add(out[ENTRIES])
                out.flush()
    except OSError as exc:
        raise StoreError(f"{path}: could not write the library, left unchanged ({_reason(exc)})") from exc


@contextlib.contextmanager
def exclusive_lock(lock_path: Path) -> Iterator[None]:
    """Hold an exclusive `flock` on `lock_path` so writers from any process take turns; the
    kernel drops it when the holder dies, so a killed writer never blocks the next."""
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise StoreError(f"{lock_path}: cannot open the lock file ({_reason(exc)})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def remove_stale_temps(target: Path, any_name: bool = False) -> None:
    """Delete temp files of `target` (with `any_name`, of every file in its folder with its
    extension) left by writers killed mid-write. Call with the lock held that covers them, so
    no live writer owns one. Names follow `atomic_path`: `.<name>.XXXX.tmp<ext>`."""
    prefix = "." if any_name else f".{target.name}."
    suffix = ".tmp" + "".join(target.suffixes[-1:])
    folder = target.parent if str(target.parent) else Path(".")
    for candidate in folder.iterdir():
        if candidate.name.startswith(prefix) and candidate.name.endswith(suffix):
            with contextlib.suppress(OSError):
                candidate.unlink()


# ---- file format helpers ------------------------------------------------------------------


def _check_root(f: h5py.File, label: str) -> None:
    fmt = f.attrs.get("format")
    if fmt is None:
        raise StoreError(f"{label}: not a wrinkle-statistics library (HDF5 file without a 'format' attribute)")
    fmt = _as_str(fmt)
    if fmt != FORMAT:
        raise StoreError(f"{label}: not a wrinkle-statistics library (format {fmt!r}, expected {FORMAT!r})")
    version = _as_int(f.attrs.get("version"))
    if version is None:
        raise StoreError(f"{label}: library has no integer 'version' attribute")
    if version > VERSION:
        raise StoreError(
            f"{label}: library version {version} is newer than this program reads ({VERSION}); "
            "update Wrinkle Studio"
        )
    if version < 1:
        raise StoreError(f"{label}: unknown library version {version}")
    entries = f.get(ENTRIES)
    if entries is not None and not isinstance(entries, h5py.Group):
        raise StoreError(f"{label}: '/{ENTRIES}' is not an HDF5 group")


def outdated(group: h5py.Group, where: str) -> str | None:
    """Why an entry cannot be used any more (written by library version 1), or None. A newer
    file's entry without a noise floor is damaged, not outdated (`_checked_datasets` says so)."""
    if _as_int(group.file.attrs.get("version")) == 1 and group.get("noise_floor") is None and group.get("theta") is not None:
        return (f"{where} was extracted by an older Wrinkle Studio (library version 1: plain-mean profiles diluted "
                f"by skin texture, no 'noise_floor'); extract it again from its example{_source_hint(group)} with "
                "`wrinkles extract`, or delete it")
    return None


def _checked_datasets(group: h5py.Group, where: str, for_use: bool = True) -> dict[str, Any]:
    """The entry's datasets after checking presence, kind and shape (nothing read yet); an
    outdated entry is refused for use but may be described."""
    found: dict[str, Any] = {}
    old = outdated(group, where)
    if old is not None and for_use:
        raise StoreError(old)
    keys = ("theta", "lines", "extent", "cell_regions", "sigmas_px") + (() if old else ("noise_floor",))
    for key in keys:
        obj = group.get(key)
        if obj is None and key == "sigmas_px" and key in group.attrs:
            obj = np.asarray(group.attrs[key])
        if obj is None:
            raise StoreError(f"{where} has no dataset '{key}'")
        if isinstance(obj, h5py.Group):
            raise StoreError(f"{where}: '{key}' is a group, expected a dataset")
        found[key] = obj

    theta = found["theta"]
    if theta.ndim != 4 or theta.shape[2] != 8 or theta.shape[3] < 2:
        raise StoreError(f"{where}: dataset 'theta' has shape {theta.shape}, expected (scales, cells, 8, R+1)")
    m, cells = theta.shape[:2]
    expected = {"lines": (m, cells, 8), "extent": (m,), "sigmas_px": (m,), "cell_regions": (cells,),
                "noise_floor": (m, cells)}
    for key, shape in expected.items():
        if key not in found:
            continue
        if tuple(found[key].shape) != shape:
            raise StoreError(f"{where}: dataset '{key}' has shape {tuple(found[key].shape)}, expected {shape}")
    kinds = {"theta": "f", "lines": "iu", "extent": "f", "sigmas_px": "fiu", "noise_floor": "f"}
    for key, allowed in kinds.items():
        if key not in found:
            continue
        if found[key].dtype.kind not in allowed:
            raise StoreError(f"{where}: dataset '{key}' has type {found[key].dtype}, expected numbers")
    if h5py.check_string_dtype(found["cell_regions"].dtype) is None:
        raise StoreError(f"{where}: dataset 'cell_regions' has type {found['cell_regions'].dtype}, expected strings")
    return found


def _source_hint(group: h5py.Group) -> str:
    """` (FILE)` when the entry's attributes name its example file."""
    try:
        name = json.loads(_as_str(group.attrs.get("source", "{}"))).get("file", "")
    except (json.JSONDecodeError, AttributeError):
        return ""
    return f" ({name})" if isinstance(name, str) and name else ""


def _read(source: Any, key: str, where: str) -> np.ndarray:
    try:
        return np.asarray(source[()])
    except (OSError, ValueError) as exc:
        raise StoreError(f"{where}: dataset '{key}' cannot be read ({_reason(exc)})") from None


def _read_metadata(group: h5py.Group, where: str) -> dict[str, Any]:
    attrs = group.attrs
    resolution = _as_int(attrs.get("resolution"))
    if resolution is None:
        raise StoreError(f"{where} has no integer attribute 'resolution'")
    meta: dict[str, Any] = {"resolution": resolution}
    for key, required in (("template_id", True), ("template_sha256", True), ("description", False), ("created", False)):
        if key not in attrs:
            if required:
                raise StoreError(f"{where} has no attribute '{key}'")
            meta[key] = ""
            continue
        meta[key] = _as_str(attrs[key])
    for key in _JSON_ATTRS:
        text = _as_str(attrs[key]) if key in attrs else "{}"
        try:
            value = json.loads(text)
        except json.JSONDecodeError as exc:
            raise StoreError(f"{where}: attribute '{key}' is not valid JSON ({exc})") from None
        if not isinstance(value, dict):
            raise StoreError(f"{where}: attribute '{key}' is not a JSON object")
        meta[key] = value
    return meta


def _copy_library(src: h5py.File | None, out: h5py.File, skip: str | None) -> None:
    """Copy root attributes, other top-level objects and every entry but `skip` (raw chunks)."""
    if src is not None:
        for key, value in src.attrs.items():
            out.attrs[key] = value
        for key in src:
            if key != ENTRIES:
                src.copy(src[key], out, name=key)
    out.attrs["format"] = FORMAT
    out.attrs["version"] = np.int64(VERSION)
    entries = out.create_group(ENTRIES)
    if src is not None and ENTRIES in src:
        for key in src[ENTRIES]:
            if key != skip:
                src.copy(src[ENTRIES][key], entries, name=key)


def _write_entry(entries: h5py.Group, name: str, stats: WrinkleStatistics, json_attrs: dict[str, str]) -> None:
    group = entries.create_group(name)
    m, cells, _, r1 = stats.theta.shape
    _compressed(group, "theta", stats.theta, (1, cells, 8, r1))
    _compressed(group, "lines", stats.lines, (1, cells, 8))
    _compressed(group, "extent", stats.extent, (m,))
    _compressed(group, "sigmas_px", stats.sigmas_px, (m,))
    _compressed(group, "noise_floor", stats.noise_floor, (m, cells))
    regions = np.array(stats.cell_regions, dtype=object).reshape(cells)
    _compressed(group, "cell_regions", regions, (cells,), dtype=h5py.string_dtype("utf-8"))
    group.attrs["resolution"] = np.int64(stats.resolution)
    group.attrs["template_id"] = str(stats.template_id)
    group.attrs["template_sha256"] = str(stats.template_sha256)
    group.attrs["description"] = str(stats.description)
    group.attrs["created"] = str(stats.created)
    for key, text in json_attrs.items():
        group.attrs[key] = text


def _compressed(group: h5py.Group, key: str, data: np.ndarray, chunks: tuple[int, ...], dtype: Any = None) -> None:
    if data.size == 0:
        group.create_dataset(key, data=data, dtype=dtype)
        return
    group.create_dataset(key, data=data, dtype=dtype, chunks=chunks, compression="gzip", compression_opts=4, shuffle=dtype is None)


def _to_json(value: Any, key: str, where: str) -> str:
    if not isinstance(value, dict):
        raise StoreError(f"{where}: field '{key}' must be a dict, not {type(value).__name__}")
    try:
        return json.dumps(value, ensure_ascii=False, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"{where}: field '{key}' cannot be stored as JSON ({exc})") from None


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _as_str(value: Any) -> str:
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    return str(value)


def _as_int(value: Any) -> int | None:
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        return None
    return int(value)


def _reason(exc: BaseException) -> str:
    """The useful part of an h5py/OS error: the last parenthesised HDF5 detail or strerror."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc)
    details = re.findall(r"\(([^()]*)\)", text)
    return details[-1] if details else text


def _holds(names: list[str]) -> str:
    if not names:
        return "the library is empty"
    shown = ", ".join(names[:10]) + (", …" if len(names) > 10 else "")
    return f"it holds {len(names)}: {shown}"
