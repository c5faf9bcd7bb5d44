"""`wrinkles gui --self-test OUT.png` and the automation hooks used by the crash-recovery test.

Both draw through the real input path: QTabletEvents with rising pressure sent to the viewport.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QEventLoop, QTimer
from PySide6.QtWidgets import QApplication

from app.ui import synthetic
from stats_library.atomic import atomic_path

TEST_DRAW_ENV = "WRINKLES_TEST_DRAW"  # automation: draw this many strokes once ready, print "drawn N"
TEST_REPORT_ENV = "WRINKLES_TEST_REPORT"  # automation: once ready, write the strokes to this JSON file and quit
READY_TIMEOUT_MS = 120_000
SAMPLES = 80
FOREHEAD_V = 0.84  # UV v across the template's forehead band


def stroke_path(viewport, height: float | None = None, left: float = 0.38, right: float = 0.62,
                samples: int = SAMPLES, v: float = FOREHEAD_V) -> tuple[list[tuple[float, float]], list[float]]:
    """Widget points across the face with a pressure that rises from light to firm, as an artist's
    stroke often does: at `height` (fraction of the viewport from the top), or else on the row
    where the face's UV v is `v` (the forehead by default) under the middle of the view."""
    w, h = viewport.width(), viewport.height()
    if height is None:
        height = row_at_v(viewport, v)
    xs = np.linspace(left * w, right * w, samples)
    ys = height * h + 0.01 * h * np.sin(np.linspace(0.0, np.pi, samples))
    pressures = np.linspace(0.15, 0.85, samples)
    return [(float(x), float(y)) for x, y in zip(xs, ys)], [float(p) for p in pressures]


def row_at_v(viewport, v: float) -> float:
    """The fraction of the viewport's height (from the top) where the face's UV v under the middle
    column is nearest to `v` (found through the picking pass, as the pen would see it)."""
    x, h = 0.5 * viewport.width(), viewport.height()
    best = (np.inf, 0.3)
    for y in range(0, h, 2):
        uv = viewport.pick(x, float(y))
        if uv is not None and abs(uv[1] - v) < best[0]:
            best = (abs(uv[1] - v), y / h)
    return best[1]


def wait_ready(window, timeout_ms: int = READY_TIMEOUT_MS) -> bool:
    """Run the event loop until the window's session is ready (False on failure or timeout)."""
    if window.session is not None:
        return True
    loop = QEventLoop()
    window.ready.connect(loop.quit)
    window.load_failed.connect(loop.quit)
    QTimer.singleShot(timeout_ms, loop.quit)
    loop.exec()
    return window.session is not None


def settle(ms: int = 50) -> None:
    """Let queued work (preview timer, repaints) run."""
    end = time.perf_counter() + ms / 1000.0
    while time.perf_counter() < end:
        QApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 10)


def run_self_test(qt_app, window, out: Path) -> int:
    """Open the demo, draw one stroke with the pen path, screenshot the window; 0 when it all worked."""
    def fail(message: str) -> int:
        print(f"wrinkles: self-test failed: {message}", file=sys.stderr)
        window.confirm_close = False
        window.close()
        return 1

    if not wait_ready(window):
        return fail("the demo face did not load")
    settle(200)
    before = window.session.synth.output.copy()
    points, pressures = stroke_path(window.viewport)
    synthetic.pen_stroke(window.viewport, points, pressures)
    settle(300)
    session = window.session
    if len(session.strokes) != 1:
        return fail(f"expected 1 stroke after drawing, found {len(session.strokes)}")
    drawn = session.strokes[0].points[:, 2]
    if not (len(drawn) > 10 and drawn[-1] > drawn[0]):
        return fail("the stroke did not record the pen's rising pressure")
    changed = int(np.count_nonzero(np.any(session.synth.output != before, axis=-1)))
    if changed == 0:
        return fail("the stroke did not change the normal map")
    image = window.grab()
    try:
        with atomic_path(out) as tmp:
            if not image.save(str(tmp), "PNG"):
                return fail(f"{out}: cannot write the screenshot")
    except OSError as exc:
        return fail(f"{out}: cannot write the screenshot ({exc.strerror or exc})")
    window.confirm_close = False
    rate = preview_rate(session)
    print(f"self-test ok: ready in {window.ready_after:.2f} s, 1 stroke of {len(drawn)} points, "
          f"{changed} texels changed, preview {rate:.0f} updates/s, screenshot {out}")
    window.close()
    return 0


def preview_rate(session) -> float:
    """Live-preview updates per second the synthesizer sustained (median update time)."""
    times = list(session.preview_times)
    return 1.0 / max(float(np.median(times)), 1e-9) if times else 0.0


def automation_requested() -> bool:
    """Whether the environment asks for the automation hooks (`TEST_DRAW_ENV`, `TEST_REPORT_ENV`)."""
    return bool(os.environ.get(TEST_DRAW_ENV) or os.environ.get(TEST_REPORT_ENV))


def automation(window) -> None:
    """Test hooks: draw `WRINKLES_TEST_DRAW` strokes, and/or report the strokes and quit."""
    count = int(os.environ.get(TEST_DRAW_ENV) or 0)
    for i in range(count):
        points, pressures = stroke_path(window.viewport, v=FOREHEAD_V - 0.03 * i, samples=30)
        synthetic.pen_stroke(window.viewport, points, pressures)
        settle(20)
    if count:
        print(f"drawn {len(window.session.strokes)} {','.join(s.id for s in window.session.strokes)}", flush=True)
    report = os.environ.get(TEST_REPORT_ENV)
    if report:
        doc = {"recovered": window.recovered, "strokes": [s.to_dict() for s in window.session.strokes]}
        Path(report).write_text(json.dumps(doc), encoding="utf-8")
        window.confirm_close = False
        window.close()
        QApplication.quit()
