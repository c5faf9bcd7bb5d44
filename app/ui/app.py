"""Starting the application (`wrinkles`, `wrinkles gui [PROJECT]`, `wrinkles gui --self-test OUT.png`)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from PySide6.QtCore import QCoreApplication, QTimer
from PySide6.QtGui import QColor, QPalette, QSurfaceFormat
from PySide6.QtWidgets import QApplication

from app import __version__


def application() -> QApplication:
    """The QApplication (created once) with the app's names, GL format and dark palette."""
    existing = QApplication.instance()
    if existing is not None:
        return existing
    from app.ui.viewport import gl_format

    QCoreApplication.setOrganizationName("Wrinkle Studio")
    QCoreApplication.setApplicationName("Wrinkle Studio")
    QCoreApplication.setApplicationVersion(__version__)
    QSurfaceFormat.setDefaultFormat(gl_format())
    qt_app = QApplication(sys.argv[:1])
    qt_app.setStyle("Fusion")
    qt_app.setPalette(dark_palette())
    return qt_app


def dark_palette() -> QPalette:
    """A dark, neutral palette: the face is the brightest thing on screen."""
    p = QPalette()
    roles = {QPalette.ColorRole.Window: (45, 46, 50), QPalette.ColorRole.WindowText: (220, 220, 222),
             QPalette.ColorRole.Base: (32, 33, 36), QPalette.ColorRole.AlternateBase: (45, 46, 50),
             QPalette.ColorRole.Text: (220, 220, 222), QPalette.ColorRole.Button: (55, 56, 61),
             QPalette.ColorRole.ButtonText: (220, 220, 222), QPalette.ColorRole.Highlight: (214, 130, 92),
             QPalette.ColorRole.HighlightedText: (20, 20, 20), QPalette.ColorRole.ToolTipBase: (55, 56, 61),
             QPalette.ColorRole.ToolTipText: (220, 220, 222)}
    for role, rgb in roles.items():
        p.setColor(role, QColor(*rgb))
    p.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.Text, QColor(120, 120, 124))
    p.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.WindowText, QColor(120, 120, 124))
    p.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.ButtonText, QColor(112, 112, 116))
    p.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.Button, QColor(45, 46, 50))
    return p


def run(project: str | None = None, self_test: str | None = None) -> int:
    """Run the application until it quits; with `self_test`, the smoke check (exit 0 = works)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        print("wrinkles: error: no display (DISPLAY is not set); run under a desktop or xvfb-run", file=sys.stderr)
        return 2
    if project is not None and not Path(project).is_file():
        print(f"wrinkles: error: {project}: no such project file", file=sys.stderr)
        return 2
    qt_app = application()
    from app.ui import selftest
    from app.ui.main_window import MainWindow

    window = MainWindow(project if self_test is None else None, recovery=self_test is None)
    window.show()
    if self_test is not None:
        return selftest.run_self_test(qt_app, window, Path(self_test))
    if selftest.automation_requested():
        window.ready.connect(lambda: QTimer.singleShot(0, lambda: selftest.automation(window)))
    return int(qt_app.exec())
