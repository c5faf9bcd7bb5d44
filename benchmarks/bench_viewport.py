"""The application (SPEC §9): viewport frame time, update rate while drawing, start to drawable.

Measured in child processes with a real display (this one's, else a virtual one through
`xvfb-run`; with neither, nothing is measured and the reason is printed):

- `viewport_frame_ms`: median wall time of a repaint of the 3D view through the event loop
  (paintGL, window composition, swap, glFinish) over 60 frames with the demo sketch drawn; reference: NumPy shading (`previews.shaded_view`)
  of a normal map with the viewport's pixel count.
- `viewport_draw_updates_per_s`: a synthetic tablet stroke of 200 move events, each followed by
  its live update (synthesis of the growing stroke, texture and overlay upload, repaint);
  reference: the synthesizer's own update rate in the same run (`Synthesizer.replace` only).
- `app_start_to_drawable_s`: a new process (Numba and demo caches warm) until the window can be
  drawn on; reference: a process that shows an empty PySide6 main window.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

from benchmarks.harness import Figure, wanted

START = time.perf_counter()
NAMES = ("viewport_frame_ms", "viewport_draw_updates_per_s", "app_start_to_drawable_s")
XVFB = ["xvfb-run", "-a", "-s", "-screen 0 1280x800x24"]
FRAMES = 60
MOVES = 200
CHILD_TIMEOUT_S = 300


def _child_env() -> dict[str, str]:
    """User settings and data in a scratch folder; the demo and Numba caches stay warm."""
    scratch = tempfile.mkdtemp(prefix="bench-viewport-")
    return {**os.environ, "XDG_CONFIG_HOME": os.path.join(scratch, "config"),
            "XDG_DATA_HOME": os.path.join(scratch, "data"), "WRINKLES_NO_DIALOGS": "1"}


def _launcher() -> list[str] | None:
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return []
    return XVFB if shutil.which("xvfb-run") else None


def _child(mode: str, launcher: list[str]) -> list[str]:
    run = subprocess.run([*launcher, sys.executable, "-m", "benchmarks.bench_viewport", mode], env=_child_env(),
                         capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    if run.returncode != 0:
        raise RuntimeError(f"bench_viewport {mode} failed: {run.stderr.strip().splitlines()[-1:]}")
    return [line[len("RESULT "):] for line in run.stdout.splitlines() if line.startswith("RESULT ")]


def run(select: list[str]) -> Iterator[Figure]:
    if not any(wanted(name, select) for name in NAMES):
        return
    launcher = _launcher()
    if launcher is None:
        print("bench_viewport: skipped: no display and no xvfb-run to make one", file=sys.stderr)
        return
    if wanted(NAMES[0], select) or wanted(NAMES[1], select):
        for line in _child("--views", launcher):
            figure = Figure(**json.loads(line))
            if wanted(figure.name, select):
                yield figure
    if wanted(NAMES[2], select):
        _child("--start", launcher)  # warms the demo cache if it is cold
        start = min(float(_child("--start", launcher)[0]) for _ in range(2))
        bare = min(float(_child("--bare", launcher)[0]) for _ in range(2))
        yield Figure(NAMES[2], start, "s", bare, 3.0,
                     note="new process until drawable, warm caches, best of 2; reference: empty PySide6 window")


# ---- child processes -----------------------------------------------------------------


def _report(value) -> None:
    print("RESULT " + (json.dumps(value) if not isinstance(value, float) else repr(value)), flush=True)


def _start() -> None:
    from app.ui.app import application
    from app.ui.main_window import MainWindow
    from app.ui.selftest import wait_ready

    app = application()
    window = MainWindow(recovery=False)
    window.show()
    if not wait_ready(window):
        raise SystemExit("the demo face did not load")
    app.processEvents()
    _report(time.perf_counter() - START)
    window.confirm_close = False
    window.close()


def _bare() -> None:
    from PySide6.QtWidgets import QApplication, QMainWindow

    app = QApplication(sys.argv[:1])
    window = QMainWindow()
    window.resize(1280, 800)
    window.show()
    app.processEvents()
    _report(time.perf_counter() - START)


def _views() -> None:
    import numpy as np
    from PySide6.QtCore import QEvent
    from PySide6.QtWidgets import QApplication

    from app.engine import previews
    from app.engine.demo import demo_stroke_set
    from app.ui import synthetic
    from app.ui.app import application
    from app.ui.main_window import MainWindow
    from app.ui.selftest import settle, stroke_path, wait_ready

    application()
    window = MainWindow(recovery=False)
    window.show()
    if not wait_ready(window):
        raise SystemExit("the demo face did not load")
    session, vp = window.session, window.viewport
    session.document._set_all(list(demo_stroke_set().strokes))
    settle(300)

    def frame() -> float:
        """One repaint of the window as the event loop does it (paintGL, composition, swap)."""
        count = len(vp.frame_times)
        t0 = time.perf_counter()
        vp.update()
        while len(vp.frame_times) == count:
            QApplication.processEvents()
        vp.makeCurrent()
        vp._gl.glFinish()
        vp.doneCurrent()
        return time.perf_counter() - t0

    for _ in range(5):
        frame()
    frame_s = float(np.median([frame() for _ in range(FRAMES)]))
    paint_s = float(np.median(list(vp.frame_times)[-FRAMES:]))
    w, h = vp.width(), vp.height()
    normals = np.resize(session.synth.output, (h, w, 3))
    shade_s = float(np.median([_timed(lambda: previews.shaded_view(normals)) for _ in range(10)]))
    _report(Figure(NAMES[0], frame_s * 1000, "ms", shade_s * 1000, None,
                   note=f"{w}x{h} view, demo sketch drawn, median of {FRAMES} (paintGL itself "
                        f"{paint_s * 1000:.1f} ms); reference: NumPy shading of as many normals").__dict__)

    points, pressures = stroke_path(vp, v=0.8, samples=MOVES + 1)
    session.preview_times.clear()
    t0 = time.perf_counter()
    synthetic.send_tablet(vp, QEvent.Type.TabletPress, *points[0], pressures[0])
    for (x, y), p in zip(points[1:], pressures[1:]):
        synthetic.send_tablet(vp, QEvent.Type.TabletMove, x, y, p)
        QApplication.processEvents()  # the live update and the repaint it schedules
    elapsed = time.perf_counter() - t0
    updates = len(session.preview_times)
    engine_rate = 1.0 / max(float(np.median(list(session.preview_times))), 1e-9)
    synthetic.send_tablet(vp, QEvent.Type.TabletRelease, *points[-1], 0.0)
    _report(Figure(NAMES[1], updates / elapsed, "1/s", engine_rate, 60.0, better="higher",
                   note=f"{MOVES} tablet moves, N={session.size}, {updates} updates each with upload and "
                        "repaint; reference: synthesis-only rate").__dict__)
    window.confirm_close = False
    window.close()


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    {"--start": _start, "--bare": _bare, "--views": _views}[sys.argv[1]]()
