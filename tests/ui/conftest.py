"""GUI tests: a real X display (xvfb-run) and an OpenGL 3.3 core context, or they skip.

Run them as `xvfb-run -a -s "-screen 0 1280x800x24" pytest tests/ui`. User data and settings
go to a temporary folder; the demo cache (user cache folder) is shared to keep start-up fast.
"""

from __future__ import annotations

import os
import tempfile

import pytest

_HOME = tempfile.mkdtemp(prefix="wrinkles-ui-tests-")
os.environ["XDG_DATA_HOME"] = os.path.join(_HOME, "data")
os.environ["XDG_CONFIG_HOME"] = os.path.join(_HOME, "config")
os.environ["WRINKLES_NO_DIALOGS"] = "1"


def _gl_problem() -> str | None:
    """Why GUI tests cannot run here, or None."""
    if os.environ.get("QT_QPA_PLATFORM", "") in {"offscreen", "minimal"}:
        return f"QT_QPA_PLATFORM={os.environ['QT_QPA_PLATFORM']} cannot host a QOpenGLWidget; use xvfb-run"
    if not os.environ.get("DISPLAY"):
        return "no X display (run the GUI tests under xvfb-run -a -s \"-screen 0 1280x800x24\")"
    from PySide6.QtGui import QOffscreenSurface, QOpenGLContext

    from app.ui.app import application

    application()
    context = QOpenGLContext()
    context.setFormat(_format())
    if not context.create():
        return "cannot create an OpenGL context on this display"
    fmt = context.format()
    if (fmt.majorVersion(), fmt.minorVersion()) < (3, 3):
        return f"OpenGL {fmt.majorVersion()}.{fmt.minorVersion()} < 3.3 core"
    surface = QOffscreenSurface()
    surface.create()
    if not context.makeCurrent(surface):
        return "the OpenGL context cannot be made current"
    context.doneCurrent()
    return None


def _format():
    from app.ui.viewport import gl_format

    return gl_format()


_PROBLEM: list[str | None] = []


def gui_problem() -> str | None:
    if not _PROBLEM:
        _PROBLEM.append(_gl_problem())
    return _PROBLEM[0]


@pytest.fixture(scope="session")
def qapp():
    """The app's QApplication (its names, GL format and palette), replacing pytest-qt's default."""
    problem = gui_problem()
    if problem:
        pytest.skip(problem)
    from app.ui.app import application

    return application()


@pytest.fixture(scope="session")
def main_window(qapp):
    """One main window on the demo face for the module's tests (loading costs ~1.5 s)."""
    from app.ui.main_window import MainWindow
    from app.ui.selftest import settle, wait_ready

    window = MainWindow(recovery=False)
    window.show()
    assert wait_ready(window, 90_000), "the demo face did not load"
    settle(200)
    yield window
    window.confirm_close = False
    window.close()


@pytest.fixture
def window(main_window):
    """The shared window with no strokes and an empty undo history."""
    from app.engine.strokes import IDENTITY_CURVE

    session = main_window.session
    session.document._set_all([])
    session.document._set_curve(IDENTITY_CURVE)
    session.undo.clear()
    main_window.viewport.reset_camera()
    main_window.split_action.setChecked(False)
    main_window.strokes_action.setChecked(True)
    main_window.result_action.setChecked(True)
    main_window.panel.smoothing.setValue(50)
    main_window.panel.spacing.setValue(1.0)
    main_window.panel.mirror.setChecked(False)
    from app.ui.selftest import settle

    settle(50)
    return main_window


@pytest.fixture(scope="module")
def store(main_window, tmp_path_factory):
    """A store (one per test module) with entry A (the demo statistics) and B (A with a fainter
    forehead and stronger fine scales), opened in the library dock."""
    from stats_library import operators, registry

    uri = f"h5:{tmp_path_factory.mktemp('library') / 'lib.h5'}"
    a = main_window.session.assets.stats
    b = operators.scale(operators.scale(a, 0.4, regions=["forehead"]), 1.8, scales=[2, 3, 4])
    registry.put_entry(f"{uri}#A", a)
    registry.put_entry(f"{uri}#B", b)
    assert main_window.library.open_store(uri)
    return uri
