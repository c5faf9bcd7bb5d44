"""Built-in statistics stores (`h5:`, `dir:`) and what every file-backed store shares."""

from __future__ import annotations

import os
from pathlib import Path


class PathStore:
    """A store addressed by one filesystem path: its URI, repr and membership test."""

    scheme = ""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self.list()

    @property
    def uri(self) -> str:
        return f"{self.scheme}:{self.path}"

    def list(self) -> list[str]:
        raise NotImplementedError
