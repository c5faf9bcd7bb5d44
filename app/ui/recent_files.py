"""The File menu's "Open recent" projects and the folder file dialogs start in, kept in the
app's settings (`QSettings` keys "recent" and "last_dir")."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QMenu

MAX_RECENT = 8


class RecentFiles:
    """The newest projects first (at most `MAX_RECENT`), listed in `menu`; choosing one calls `open_path`."""

    def __init__(self, settings: QSettings, menu: QMenu, open_path: Callable[[Path], None]) -> None:
        self.settings = settings
        self.menu = menu
        self.open_path = open_path
        self.refresh()

    def last_dir(self) -> Path:
        """The folder of the last project opened or saved (home at first)."""
        return Path(str(self.settings.value("last_dir", str(Path.home()))))

    def add(self, path: Path) -> None:
        recent = [str(path)] + [p for p in self.paths() if p != str(path)]
        self.settings.setValue("recent", recent[:MAX_RECENT])
        self.settings.setValue("last_dir", str(path.parent))
        self.refresh()

    def paths(self) -> list[str]:
        value = self.settings.value("recent", [])
        return [value] if isinstance(value, str) else list(value or [])

    def refresh(self) -> None:
        """Rebuild the menu from the settings."""
        self.menu.clear()
        for path in self.paths():
            action = self.menu.addAction(path)
            action.triggered.connect(lambda _checked=False, p=path: self.open_path(Path(p)))
        self.menu.setEnabled(bool(self.paths()))
