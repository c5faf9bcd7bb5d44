"""Errors raised by statistics stores; each message is one line naming the file and the problem."""

from __future__ import annotations

from stats_library.statistics import StatisticsError


class StoreError(StatisticsError):
    """A store cannot be opened, read or written (bad URI, foreign or damaged file, bad name)."""


class EntryNotFoundError(StoreError, KeyError):
    """The store holds no entry of that name (also a `KeyError`, so `except KeyError` works)."""

    def __str__(self) -> str:
        # KeyError would quote the message; keep it a plain human sentence.
        return str(self.args[0]) if self.args else ""


class EntryExistsError(StoreError):
    """`put` would replace an existing entry and `overwrite` was not given."""
