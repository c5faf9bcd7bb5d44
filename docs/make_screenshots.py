"""Screenshots of the application for the README (run under a display, e.g. `xvfb-run -a -s
"-screen 0 1280x800x24" python docs/make_screenshots.py [NAME ...]`): `main` the demo sketch
drawn through the session, grazing light; `split` the split A/B view beside the 2D map view;
`mixing` the Mixing dock blending two entries, previewed on the face; `inspection` the extraction
dock's Fig. 7-style view (Θ_s, center-lines red, boundaries blue) of the Lee Perry-Smith forehead;
`placement` the same dock placing the template by hand (landmarks, a dragged vertex, parameters);
`mix_picking` the Mix tab picking regions on the face, tinted by the entry each region takes;
`surface` the dock's 3D view picking landmarks on a mesh taken as a bare scan."""

from __future__ import annotations

import io
import sys
from pathlib import Path

from PIL import Image
from PySide6.QtCore import Qt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MAX_BYTES = 400_000
DOCS = Path(__file__).resolve().parent


def save_small(qimage, path: Path, max_bytes: int = MAX_BYTES) -> None:
    """Save a window grab as PNG, quantized to a palette if it would exceed `max_bytes`."""
    from PySide6.QtCore import QBuffer, QIODevice

    buffer = QBuffer()
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    qimage.save(buffer, "PNG")
    image = Image.open(io.BytesIO(bytes(buffer.data()))).convert("RGB")
    out = io.BytesIO()
    image.save(out, "PNG", optimize=True)
    if out.tell() > max_bytes:
        out = io.BytesIO()
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(out, "PNG",
                                                                                                   optimize=True)
    path.write_bytes(out.getvalue())
    print(f"{path}: {out.tell() // 1024} KB")


DATA = DOCS.parent.parent / "shared" / "data" / "leeperrysmith"
LANDMARKS = DOCS.parent / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
SMALL_BYTES = 300_000


def _grazing_view(window, distance: float, target_y: float) -> None:
    """No stroke overlay, grazing light, the camera at `distance` looking at height `target_y`."""
    window.strokes_action.setChecked(False)
    window.viewport.set_light(100.0, 68.0)
    window.viewport.camera.distance = distance
    window.viewport.camera.target.setY(target_y)
    window.viewport.update()


def main_window_shot(window) -> None:
    from app.ui.selftest import settle

    _grazing_view(window, 3.8, 0.12)
    settle(500)
    save_small(window.grab(), DOCS / "screenshot_main_window.png")


def split_shot(window) -> None:
    from app.ui.selftest import settle

    window.map_action.setChecked(True)
    window.split_action.setChecked(True)
    window.viewport.camera.distance = 3.4
    n = window.session.size
    window.map_view.box.setRange(xRange=(0.22 * n, 0.78 * n), yRange=(0.05 * n, 0.65 * n), padding=0.0)
    window.viewport.update()
    settle(800)
    save_small(window.grab(), DOCS / "screenshot_split_view.png")
    window.map_action.setChecked(False)
    window.split_action.setChecked(False)


def mixing_shot(window, folder: Path) -> None:
    """Blend of the demo entry and a variant with a fainter forehead and stronger fine scales."""
    from app.ui.selftest import settle
    from stats_library import operators, registry

    store = f"h5:{folder / 'library.h5'}"
    base = window.session.assets.stats
    registry.put_entry(f"{store}#demo_A", base, overwrite=True)
    registry.put_entry(f"{store}#fine_B", operators.scale(operators.scale(base, 0.4, regions=["forehead"]), 1.8,
                                                          scales=[2, 3, 4]), overwrite=True)
    window.library.open_store(store)
    window.mixing_dock.raise_()
    window.resizeDocks([window.mixing_dock], [460], Qt.Orientation.Horizontal)
    window.mixing.set_blend([(f"{store}#demo_A", 0.35), (f"{store}#fine_B", 0.65)])
    window.mixing.target.setText(f"{store}#blend_35_65")
    window.mixing.preview_button.click()
    _grazing_view(window, 3.6, 0.12)
    settle(800)
    save_small(window.grab(), DOCS / "screenshot_mixing.png", SMALL_BYTES)


def _floating_extraction(window, height: int):
    """The extraction dock floated over the window's corner, `height` px tall."""
    dock = window.extraction_dock
    dock.setFloating(True)
    dock.resize(760, height)
    dock.move(window.geometry().topLeft())
    dock.show()
    dock.raise_()
    return dock


def inspection_shot(window) -> None:
    """The extraction dock on the Lee Perry-Smith displacement map, scale 3, zoomed on the forehead."""
    from app.engine import conventions
    from app.ui.selftest import settle

    panel, dock = window.extraction, _floating_extraction(window, 790)
    panel.source.setText(str(DATA / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"))
    panel.kind.setCurrentIndex(1)
    panel.strength.setValue(4.0)
    panel.landmarks.setText(str(LANDMARKS))
    panel.size.setCurrentIndex(panel.size.findData(1024))
    panel.target.setText("h5:~/wrinkles.h5#leeperrysmith")
    panel.scale.setValue(3)
    for start in (panel.load, panel.inspect):
        start()
        while panel.bar.busy:
            settle(50)
    r0, c0 = conventions.uv_to_pixel(0.62, 0.86, 1024)
    r1, c1 = conventions.uv_to_pixel(0.38, 0.66, 1024)
    panel.view.box.setRange(xRange=(float(c1), float(c0)), yRange=(float(r0), float(r1)), padding=0.0)
    settle(500)
    save_small(dock.grab(), DOCS / "screenshot_inspection.png", SMALL_BYTES)
    dock.setFloating(False)


def mix_picking_shot(window, folder: Path) -> None:
    """The Mix tab in pick mode: forehead, brows and crow's feet from a variant, the chin and jaw from
    another, the rest from the demo entry; the face tinted by the entry each region takes."""
    from app.ui.selftest import settle
    from stats_library import operators, registry

    store = f"h5:{folder / 'library.h5'}"
    base = window.session.assets.stats
    registry.put_entry(f"{store}#demo_A", base, overwrite=True)
    registry.put_entry(f"{store}#fine_B", operators.scale(operators.scale(base, 0.4, regions=["forehead"]), 1.8,
                                                          scales=[2, 3, 4]), overwrite=True)
    registry.put_entry(f"{store}#deep_C", operators.scale(base, 1.6, scales=[4, 5, 6]), overwrite=True)
    window.library.open_store(store)
    window.mixing_dock.raise_()
    window.resizeDocks([window.mixing_dock], [460], Qt.Orientation.Horizontal)
    mixing = window.mixing
    mixing.tabs.setCurrentIndex(2)
    mixing.mix_default.choose(f"{store}#demo_A")
    for region in ("forehead", "glabella", "crowsfeet_L", "crowsfeet_R"):
        mixing.set_mix_region(region, f"{store}#fine_B")
    for region in ("chin", "jaw_L", "jaw_R"):
        mixing.set_mix_region(region, f"{store}#deep_C")
    mixing.mix_assign.choose(f"{store}#deep_C")
    mixing.target.setText(f"{store}#mixed")
    mixing.preview_button.click()
    mixing.pick_button.setChecked(True)
    mixing.mix_table.selectRow([mixing.mix_table.item(r, 0).text()
                                for r in range(mixing.mix_table.rowCount())].index("chin"))
    window.statusBar().showMessage("chin takes deep_C")
    _grazing_view(window, 3.6, 0.05)
    settle(800)
    save_small(window.grab(), DOCS / "screenshot_mix_picking.png", SMALL_BYTES)
    mixing.pick_button.setChecked(False)


def placement_shot(window) -> None:
    """The extraction dock placing the template on the Lee Perry-Smith normal map by hand: the
    eight landmarks, one dragged template vertex, the parameters unfolded."""
    from app.ui.selftest import settle

    panel, dock = window.extraction, _floating_extraction(window, 900)
    panel.source.setText(str(DATA / "Infinite-Level_02_Tangent_SmoothUV.jpg"))
    panel.kind.setCurrentIndex(0)
    panel.landmarks.setText(str(LANDMARKS))
    panel.size.setCurrentIndex(panel.size.findData(1024))
    panel.target.setText("h5:~/wrinkles.h5#leeperrysmith")
    panel.load()
    while panel.bar.busy:
        settle(50)
    v = panel.face.placement.vertices
    panel.editor.move_vertex(4, 3, v[4, 3] + (0.012, 0.01))
    panel.parameters_toggle.setChecked(True)
    panel.set_tool("vertices")
    panel.view.box.setRange(xRange=(180.0, 860.0), yRange=(40.0, 760.0), padding=0.0)
    settle(500)
    save_small(dock.grab(), DOCS / "screenshot_placement.png", SMALL_BYTES)
    panel.parameters_toggle.setChecked(False)
    panel.set_tool("navigate")
    dock.setFloating(False)


def surface_shot(window) -> None:
    """The extraction dock's 3D view on the Lee Perry-Smith mesh taken as a bare scan (no UVs
    used, no landmarks): five of the eight landmarks clicked on its surface, zoomed on the face."""
    import json

    import numpy as np

    from app.ui import synthetic
    from app.ui.selftest import settle

    panel, dock = window.extraction, _floating_extraction(window, 900)
    panel.source.setText(str(DATA / "LeePerrySmith.glb"))
    panel.kind.setCurrentText("Mesh")
    panel.uv_mode.setCurrentIndex(panel.uv_mode.findData("ellipsoid"))
    panel.landmarks.setText("")
    panel.size.setCurrentIndex(panel.size.findData(512))
    panel.load()
    while panel.bar.busy:
        settle(50)
    camera = panel.view3d.camera
    camera.target.setY(1.3)
    camera.distance *= 0.45
    panel.view3d._camera_moved()
    settle(300)
    marks = json.loads((DOCS.parent / "tests" / "data" / "leeperrysmith_landmarks_xyz.json").read_text())
    for name in ("eye_outer_L", "eye_inner_L", "eye_inner_R", "eye_outer_R", "nose_tip"):
        x, y = panel.view3d.project(np.array([marks[name]]))[0]
        synthetic.mouse_stroke(panel.view3d, [(x, y)])
        settle(30)
    settle(300)
    save_small(dock.grab(), DOCS / "screenshot_surface_landmarks.png", SMALL_BYTES)
    panel.set_tool("navigate")
    panel.uv_mode.setCurrentIndex(0)
    dock.setFloating(False)


def main() -> int:
    import os
    import tempfile

    os.environ.setdefault("WRINKLES_NO_DIALOGS", "1")
    from app.engine.demo import demo_stroke_set
    from app.ui.app import application
    from app.ui.main_window import MainWindow
    from app.ui.selftest import wait_ready

    names = set(sys.argv[1:]) or {"main", "split", "mixing", "inspection", "placement", "mix_picking",
                                     "surface"}
    application()
    window = MainWindow(recovery=False)
    window.show()
    if not wait_ready(window):
        print("the demo face did not load", file=sys.stderr)
        return 1
    window.session.replace_all(list(demo_stroke_set().strokes), "Demo sketch")
    with tempfile.TemporaryDirectory() as folder:
        for name, shot in (("main", main_window_shot), ("split", split_shot),
                           ("mixing", lambda w: mixing_shot(w, Path(folder))), ("inspection", inspection_shot),
                           ("placement", placement_shot), ("mix_picking", lambda w: mix_picking_shot(w, Path(folder))),
                           ("surface", surface_shot)):
            if name in names:
                shot(window)
        window.confirm_close = False
        window.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
