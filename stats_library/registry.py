"""Store URIs and plugin discovery (SPEC §5, §12).

A store URI is `scheme:location` (`h5:path/lib.h5`, `dir:path/`, or a plugin's scheme); a
bare path ending in `.h5` means `h5:`. `STORE#NAME` addresses one entry.

Stores are found the way xarray finds its backends: every installed distribution may declare
`scheme = "package.module:StoreClass"` in the entry-point group `wrinkle_studio.stats_stores`.
The group is scanned once (again after `refresh_stores()`); a store class is imported only when
its scheme is first used. When two distributions declare one scheme with different targets a
warning names both and the built-in one (else the first found on `sys.path`) is used. The two
built-in stores are also known without any installed metadata (a source checkout).

A store class is called with the URI's location (the text after `scheme:`) and must offer the
`StatsStore` protocol; it raises `StoreError` subclasses with one-line messages.

`get_entry("STORE#NAME")` / `put_entry(...)` read and write one entry by URI; an entry read
this way remembers its URI (`entry_uri`), which the operators write into their recipes.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import os
import re
import threading
import warnings
from typing import Any, Protocol

from stats_library.errors import StoreError
from stats_library.statistics import WrinkleStatistics

ENTRY_POINT_GROUP = "wrinkle_studio.stats_stores"
BUILTIN_STORES = {
    "h5": "stats_library.stores.hdf5:HDF5Store",
    "dir": "stats_library.stores.directory:DirectoryStore",
}
ENTRY_URI_ATTR = "entry_uri"
"""Attribute that `get_entry` sets on the entries it returns: their own `STORE#NAME` URI, so
operators can refer to them by URI in the recipes they record."""

_SCHEME_RE = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]+")


class StatsStore(Protocol):
    """What every statistics store offers; `scheme` is its URI prefix."""

    scheme: str

    def list(self) -> list[str]: ...
    def get(self, name: str) -> WrinkleStatistics: ...
    def put(self, name: str, stats: WrinkleStatistics, overwrite: bool = False) -> None: ...
    def delete(self, name: str) -> None: ...
    def describe(self, name: str) -> dict[str, Any]: ...


@dataclasses.dataclass
class _Declared:
    """One scheme's declaration: its entry point, who declared it, the class once loaded."""

    entry_point: importlib.metadata.EntryPoint
    origin: str
    cls: type | None = None

    @property
    def target(self) -> str:
        return self.entry_point.value.strip()


_lock = threading.Lock()
_declared: dict[str, _Declared] | None = None


def refresh_stores() -> list[str]:
    """Forget what was discovered and scan the entry points again (e.g. after installing a
    plugin or changing `sys.path`); return the known schemes."""
    global _declared
    with _lock:
        _declared = None
    importlib.invalidate_caches()
    return known_schemes()


def known_schemes() -> list[str]:
    """The URI schemes that `open_store` understands, sorted."""
    return sorted(_stores())


def _stores() -> dict[str, _Declared]:
    global _declared
    with _lock:
        if _declared is None:
            _declared = _discover()
        return _declared


def _discover() -> dict[str, _Declared]:
    found: dict[str, _Declared] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        origin = f"distribution '{dist.name}'" if dist is not None else "an unnamed distribution"
        new = _Declared(ep, origin)
        old = found.get(ep.name)
        if old is None:
            found[ep.name] = new
        elif old.target != new.target:
            keep = new if new.target == BUILTIN_STORES.get(ep.name) else old
            warnings.warn(
                f"statistics store scheme '{ep.name}:' is declared twice: '{old.target}' by {old.origin} "
                f"and '{new.target}' by {new.origin}; using '{keep.target}'",
                RuntimeWarning,
                stacklevel=4,
            )
            found[ep.name] = keep
    for scheme, target in BUILTIN_STORES.items():
        if scheme not in found:
            ep = importlib.metadata.EntryPoint(name=scheme, value=target, group=ENTRY_POINT_GROUP)
            found[scheme] = _Declared(ep, "Wrinkle Studio (built in)")
    return found


def _store_class(scheme: str) -> type:
    """Import the class of `scheme` on first use and remember it."""
    declared = _stores()[scheme]
    if declared.cls is None:
        try:
            obj = declared.entry_point.load()
        except Exception as exc:  # a broken plugin must not crash the program with a traceback
            raise StoreError(
                f"statistics store scheme '{scheme}:' ('{declared.target}' from {declared.origin}) "
                f"cannot be loaded ({type(exc).__name__}: {exc})"
            ) from None
        if not isinstance(obj, type):
            raise StoreError(
                f"statistics store scheme '{scheme}:' ('{declared.target}' from {declared.origin}) "
                "does not name a class"
            )
        declared.cls = obj
    return declared.cls


def parse_store_uri(uri: str | os.PathLike) -> tuple[str, str]:
    """Split a store URI into (scheme, location); a bare path ending in `.h5` means `h5:`."""
    text = os.fspath(uri) if isinstance(uri, os.PathLike) else uri
    if not isinstance(text, str) or not text:
        raise StoreError(f"statistics store URI {uri!r} is empty or not a string")
    stores = _stores()
    scheme, sep, location = text.partition(":")
    if sep and scheme in stores:
        if not location:
            raise StoreError(f"statistics store '{text}' has no path after '{scheme}:'")
        return scheme, location
    if text.lower().endswith(".h5") and not (sep and _SCHEME_RE.fullmatch(scheme)):
        return "h5", text
    known = ", ".join(f"{s}:" for s in sorted(stores))
    what = f"unknown scheme '{scheme}:'" if sep and _SCHEME_RE.fullmatch(scheme) else "no known scheme"
    raise StoreError(
        f"statistics store '{text}' has {what}; known schemes: {known} (a bare path ending in .h5 means h5:)"
    )


def open_store(uri: str | os.PathLike) -> StatsStore:
    """The store addressed by `uri` (nothing is read until it is used)."""
    scheme, location = parse_store_uri(uri)
    return _store_class(scheme)(location)


def split_entry_uri(uri: str) -> tuple[str, str]:
    """Split `STORE#NAME` into (store URI, entry name), checking that both parts are usable."""
    if not isinstance(uri, str):
        raise StoreError(f"statistics entry {uri!r} is not a string")
    store, sep, name = uri.rpartition("#")
    if not sep:
        raise StoreError(f"'{uri}' names no entry: expected STORE#NAME, e.g. lib.h5#forehead_A")
    if not name:
        raise StoreError(f"'{uri}' has an empty entry name after '#': expected STORE#NAME")
    if not store:
        raise StoreError(f"'{uri}' has no store before '#': expected STORE#NAME")
    parse_store_uri(store)
    return store, name


def canonical_entry_uri(uri: str) -> str:
    """`uri` with its scheme spelled out (`lib.h5#A` → `h5:lib.h5#A`); paths are kept as given,
    so relative paths stay relative to the current folder."""
    store, name = split_entry_uri(uri)
    scheme, location = parse_store_uri(store)
    return f"{scheme}:{location}#{name}"


def get_entry(uri: str) -> WrinkleStatistics:
    """Read the entry `STORE#NAME`; the result remembers its URI (`entry_uri(stats)`)."""
    store, name = split_entry_uri(uri)
    stats = open_store(store).get(name)
    setattr(stats, ENTRY_URI_ATTR, canonical_entry_uri(uri))
    return stats


def put_entry(uri: str, stats: WrinkleStatistics, overwrite: bool = False) -> None:
    """Store `stats` as the entry `STORE#NAME` (all or nothing; refuses to replace unless
    `overwrite`)."""
    store, name = split_entry_uri(uri)
    open_store(store).put(name, stats, overwrite=overwrite)


def entry_uri(stats: WrinkleStatistics) -> str | None:
    """The `STORE#NAME` an entry was read from by `get_entry`, or None for in-memory entries."""
    return getattr(stats, ENTRY_URI_ATTR, None)
