"""Screenshots of the application for the README (run under a display, e.g. `xvfb-run -a -s
"-screen 0 1280x800x24" python docs/make_screenshots.py`): the demo sketch drawn through the
session, grazing light; then the split A/B view beside the 2D map view."""

from __future__ import annotations

import io
import sys
from pathlib import Path

from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MAX_BYTES = 400_000
DOCS = Path(__file__).resolve().parent


def save_small(qimage, path: Path) -> None:
    """Save a window grab as PNG, quantized to a palette if it would exceed `MAX_BYTES`."""
    from PySide6.QtCore import QBuffer, QIODevice

    buffer = QBuffer()
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    qimage.save(buffer, "PNG")
    image = Image.open(io.BytesIO(bytes(buffer.data()))).convert("RGB")
    out = io.BytesIO()
    image.save(out, "PNG", optimize=True)
    if out.tell() > MAX_BYTES:
        out = io.BytesIO()
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(out, "PNG",
                                                                                                   optimize=True)
    path.write_bytes(out.getvalue())
    print(f"{path}: {out.tell() // 1024} KB")


def main() -> int:
    import os

    os.environ.setdefault("WRINKLES_NO_DIALOGS", "1")
    from app.engine.demo import demo_stroke_set
    from app.ui.app import application
    from app.ui.main_window import MainWindow
    from app.ui.selftest import settle, wait_ready

    application()
    window = MainWindow(recovery=False)
    window.show()
    if not wait_ready(window):
        print("the demo face did not load", file=sys.stderr)
        return 1
    window.session.replace_all(list(demo_stroke_set().strokes), "Demo sketch")
    window.strokes_action.setChecked(False)
    window.viewport.set_light(100.0, 68.0)
    window.viewport.camera.distance = 3.8
    window.viewport.camera.target.setY(0.12)
    window.viewport.update()
    settle(500)
    save_small(window.grab(), DOCS / "screenshot_main_window.png")

    window.map_action.setChecked(True)
    window.split_action.setChecked(True)
    window.viewport.camera.distance = 3.4
    n = window.session.size
    window.map_view.box.setRange(xRange=(0.22 * n, 0.78 * n), yRange=(0.05 * n, 0.65 * n), padding=0.0)
    window.viewport.update()
    settle(800)
    save_small(window.grab(), DOCS / "screenshot_split_view.png")
    window.confirm_close = False
    window.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
