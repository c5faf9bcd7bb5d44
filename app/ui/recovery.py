"""Crash recovery: this process's recovery file, which the window autosaves the project to, and
the recovery files that sessions which did not close properly left behind.

Each process writes `recovery-PID.wrinkles` in the user data folder, guarded by a lock file
that dies with the process; a recovery file whose lock is stale belongs to a crashed session.
A handled crash file is renamed, never deleted.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from PySide6.QtCore import QLockFile
from PySide6.QtWidgets import QMessageBox, QWidget

from app.ui.loader import env_flag
from app.ui.project import PROJECT_SUFFIX, ProjectError, data_dir, read_project, save_project

AUTO_RECOVER_ENV = "WRINKLES_AUTO_RECOVER"  # tests/automation: accept the recovery offer without asking


class Recovery:
    """The recovery file of this process (`file`, None when not claimed) and those of crashed ones."""

    def __init__(self, parent: QWidget, claim: bool = True) -> None:
        self.parent = parent
        self.lock_file: QLockFile | None = None
        self.file = self._claim_recovery_file() if claim else None

    def _claim_recovery_file(self) -> Path | None:
        """This process's recovery file, guarded by a lock that dies with the process."""
        folder = data_dir()
        self.lock_file = QLockFile(str(folder / f"recovery-{os.getpid()}.lock"))
        self.lock_file.setStaleLockTime(0)
        if not self.lock_file.tryLock(0):
            return None
        return folder / f"recovery-{os.getpid()}{PROJECT_SUFFIX}"

    def crashed_sessions(self) -> list[Path]:
        """Recovery files whose process is gone (its lock is stale), newest first."""
        found = []
        for path in data_dir().glob(f"recovery-*{PROJECT_SUFFIX}"):
            if path == self.file:
                continue
            lock = QLockFile(str(path.with_suffix(".lock")))
            lock.setStaleLockTime(0)
            if lock.tryLock(0):
                lock.unlock()
                found.append(path)
        return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)

    def offer(self, path: Path) -> bool:
        """Ask whether to recover the drawing in `path` (automation: see `AUTO_RECOVER_ENV`)."""
        if env_flag(AUTO_RECOVER_ENV):
            return True
        try:
            count = len(read_project(path)[1].strokes)
        except ProjectError:
            return False
        if env_flag("WRINKLES_NO_DIALOGS"):  # automation: nobody to ask; the file is set aside, not lost
            print(f"wrinkles: a crashed session's drawing ({count} stroke(s)) was set aside beside {path.name}; "
                  f"set {AUTO_RECOVER_ENV}=1 to recover it", file=sys.stderr)
            return False
        answer = QMessageBox.question(self.parent, "Recover drawing",
                                      f"Wrinkle Studio did not close properly last time. Recover the {count} "
                                      f"stroke(s) from {path.name}?",
                                      QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
                                      QMessageBox.StandardButton.Yes)
        return answer == QMessageBox.StandardButton.Yes

    @staticmethod
    def set_aside(path: Path) -> None:
        """A handled crash file is kept (renamed), never deleted: nothing drawn is lost."""
        target = path.with_name(f"recovered-{time.strftime('%Y%m%d-%H%M%S')}-{path.name}")
        try:
            path.rename(target)
        except OSError:
            pass

    def write(self, document: dict[str, Any]) -> None:
        """Write the project `document` to the recovery file, atomically (OSError on failure)."""
        if self.file is not None:
            save_project(self.file, document)

    def discard(self) -> None:
        """On a clean exit: the recovery file goes and the lock is released."""
        if self.file is not None:
            self.file.unlink(missing_ok=True)
        if self.lock_file is not None:
            self.lock_file.unlock()
