"""Store URIs (SPEC §5, §12): `h5:path/lib.h5` or a bare `*.h5` path opens a store, and
`STORE#NAME` addresses one entry.

Minimal for now: only the built-in HDF5 store is known. Discovery of plugin stores through
the entry-point group `wrinkle_studio.stats_stores` is to be added here later.
"""

from __future__ import annotations

import os
import re
from typing import Any, Protocol

from stats_library.errors import StoreError
from stats_library.statistics import WrinkleStatistics

_SCHEME_RE = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]+")


class StatsStore(Protocol):
    """What every statistics store offers; `scheme` is its URI prefix."""

    scheme: str

    def list(self) -> list[str]: ...
    def get(self, name: str) -> WrinkleStatistics: ...
    def put(self, name: str, stats: WrinkleStatistics, overwrite: bool = False) -> None: ...
    def delete(self, name: str) -> None: ...
    def describe(self, name: str) -> dict[str, Any]: ...


def _stores() -> dict[str, type]:
    from stats_library.stores.hdf5 import HDF5Store

    return {HDF5Store.scheme: HDF5Store}


def known_schemes() -> list[str]:
    """The URI schemes that `open_store` understands."""
    return sorted(_stores())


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
    return _stores()[scheme](location)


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
