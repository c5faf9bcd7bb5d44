"""Extraction dock (progress, cancel, event loop, inspection), export dialog, stroke sets across
faces and the tablet test panel."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPointF, Qt, QTimer
from PySide6.QtGui import (
    QInputDevice,
    QPointingDevice,
    QPointingDeviceUniqueId,
    QTabletEvent,
)
from PySide6.QtWidgets import QApplication

from app.engine import demo, export, imagefiles
from app.engine import strokes as st
from app.engine.cells import uv_to_cell_coords
from app.engine.placement import identity_placement
from app.ui.loader import DEMO
from app.ui.selftest import settle, wait_ready
from stats_library import registry

pytestmark = pytest.mark.timeout(60)

SIZE = 512


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """A normal-map example face (the demo's) and its UV landmarks, in a folder of its own."""
    folder = tmp_path_factory.mktemp("example")
    normals, mask = demo.demo_normals(SIZE)
    path = export.write_normal_map(folder / "example_normal.png", normals, mask)
    marks = folder / "landmarks.json"
    marks.write_text(json.dumps({k: [0.92 * float(v[0]) + 0.05, 0.95 * float(v[1]) + 0.02]
                                 for k, v in demo.demo_face(256).landmarks_uv.items()}))
    return path, marks


@pytest.fixture
def extraction(window, example):
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    panel.source.setText(str(example[0]))
    panel.landmarks.setText(str(example[1]))
    panel.kind.setCurrentIndex(0)
    panel.size.setCurrentIndex(panel.size.findData(SIZE))
    settle(20)
    return panel


def _run(qtbot, panel, start) -> bool:
    with qtbot.waitSignal(panel.bar.finished, timeout=50_000) as blocker:
        assert start()
    return blocker.args[0]


def _loaded(qtbot, panel):
    if panel.face is None or panel.face.size != SIZE:
        assert _run(qtbot, panel, panel.load)
    return panel.face


def test_loading_a_source_shows_the_template_placed_by_its_landmarks(qtbot, extraction):
    face = _loaded(qtbot, extraction)
    assert face.size == SIZE
    assert not np.allclose(face.placement.vertices, identity_placement(face.placement.template).vertices)
    assert extraction.view.size == SIZE and not extraction.view.grid.path().isEmpty()
    assert extraction.extract_button.isEnabled() and extraction.inspect_button.isEnabled()


def test_extraction_completes_with_progress_writes_an_entry_and_the_loop_keeps_turning(qtbot, extraction,
                                                                                        tmp_path, window):
    _loaded(qtbot, extraction)
    store = f"h5:{tmp_path / 'extracted.h5'}"
    extraction.target.setText(f"{store}#example")
    ticks = []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
    timer.start(10)
    start = time.perf_counter()
    try:
        assert _run(qtbot, extraction, extraction.extract)
    finally:
        timer.stop()
    end = time.perf_counter()
    elapsed = end - start
    assert extraction.bar.updates >= 10, "one report per step and scale"
    # The worker never holds the event loop: no gap between timer ticks anywhere near the length of
    # the extraction (a worker holding the GIL throughout would leave one gap of all of it). Judged
    # by the longest gap, not a tick rate, so a loaded machine does not fail it.
    longest = float(np.diff([start, *ticks, end]).max())
    assert len(ticks) >= 3 and longest < max(0.5, 0.25 * elapsed), \
        f"{len(ticks)} timer ticks in {elapsed:.2f} s, longest gap {longest:.2f} s"
    stats = registry.get_entry(f"{store}#example")
    assert stats.resolution == SIZE and stats.template_id == extraction.face.placement.template.id
    assert int(stats.lines.sum()) > 0 and stats.source["file"] == "example_normal.png"
    assert f"{store}#example" in window.library.entry_uris()
    assert window.library.selected_uri() == f"{store}#example"
    assert not extraction.extract(), "an existing entry is never replaced"
    assert "exists" in window.statusBar().currentMessage()


def test_cancelling_extraction_leaves_no_entry_and_no_temp_files(qtbot, extraction, tmp_path):
    _loaded(qtbot, extraction)
    store = f"h5:{tmp_path / 'cancelled.h5'}"
    extraction.target.setText(f"{store}#never")

    def hook(job):
        job.progress.connect(lambda fraction, _m: fraction > 0.1 and job.cancel(), Qt.ConnectionType.DirectConnection)

    extraction.bar.job_started.connect(hook)
    try:
        assert not _run(qtbot, extraction, extraction.extract)
    finally:
        extraction.bar.job_started.disconnect(hook)
    assert "cancelled" in extraction.bar.message.text()
    assert list(tmp_path.iterdir()) == []
    assert extraction.extract_button.isEnabled()


def test_the_cancel_button_stops_extraction(qtbot, extraction, tmp_path):
    _loaded(qtbot, extraction)
    extraction.target.setText(f"h5:{tmp_path / 'lib.h5'}#clicked")
    with qtbot.waitSignal(extraction.bar.finished, timeout=50_000) as blocker:
        extraction.extract()
        extraction.bar.cancel_button.click()
    assert blocker.args == [False] and list(tmp_path.iterdir()) == []


def test_inspection_shows_theta_with_red_centerlines_and_blue_boundaries(qtbot, extraction):
    _loaded(qtbot, extraction)
    extraction.scale.setValue(3)
    assert _run(qtbot, extraction, extraction.inspect)
    rgb = extraction.view._rgb
    assert rgb.shape == (SIZE, SIZE, 3)
    assert ((rgb == (255, 40, 40)).all(axis=-1)).sum() > 50
    assert ((rgb == (40, 90, 255)).all(axis=-1)).sum() > 50


def test_export_dialog_writes_files_that_read_back(qtbot, window, tmp_path):
    import trimesh

    window.session.replace_all(list(demo.demo_stroke_set().strokes), "demo strokes")
    dialog = window.open_export()
    dialog.folder.setText(str(tmp_path))
    cases = [("png", "opengl", "delta", "lsq", "exr", "obj", "texel"),
             ("exr", "directx", "full", "dm11", "png", "glb", "none")]
    try:
        for normal_fmt, convention, kind, method, height_fmt, mesh_fmt, subdivide in cases:
            dialog.subdivide.setCurrentText(subdivide)
            dialog.base.setText(f"out_{method}")
            dialog.normal_format.setCurrentText(normal_fmt)
            dialog.convention.setCurrentText(convention)
            dialog.height_kind.setCurrentText(kind)
            dialog.method.setCurrentText(method)
            dialog.height_format.setCurrentText(height_fmt)
            dialog.mesh_format.setCurrentText(mesh_fmt)
            with qtbot.waitSignal(dialog.exported, timeout=50_000) as blocker:
                dialog.export_button.click()
            assert dialog.bar.updates >= 3
            names = {p.name for p in blocker.args[0]}
            assert {f"out_{method}_normal.{normal_fmt}", f"out_{method}_height_{kind}.{height_fmt}",
                    f"out_{method}_displaced.{mesh_fmt}"} <= names
            normal = imagefiles.read_image(tmp_path / f"out_{method}_normal.{normal_fmt}")
            assert normal.shape[:2] == (window.session.size, window.session.size)
            heights, _info = export.read_height(tmp_path / f"out_{method}_height_{kind}.{height_fmt}")
            assert heights.shape == (window.session.size, window.session.size) and np.ptp(heights) > 0
            mesh = trimesh.load(tmp_path / f"out_{method}_displaced.{mesh_fmt}", force="mesh")
            source = len(window.session.face.mesh.vertices)
            assert len(mesh.vertices) > source if subdivide == "texel" else len(mesh.vertices) == source
        assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    finally:
        dialog.close()
        window.session.undo.setIndex(0)


def test_a_stroke_set_exported_here_lands_in_the_same_cells_on_a_face_placed_differently(window, tmp_path, example):
    from app.ui.main_window import MainWindow
    from app.ui.project import PROJECT_FORMAT, save_project

    session = window.session
    session.replace_all(list(demo.demo_stroke_set().strokes), "demo strokes")
    exported = tmp_path / "sketch.strokes.json"
    st.save_stroke_set(session.stroke_set(), exported)
    session.undo.setIndex(0)
    source = session.placement
    project = tmp_path / "other.wrinkles"
    face = {"path": str(example[0]), "landmarks": str(example[1]), "size": 256}
    save_project(project, {"format": PROJECT_FORMAT, "version": 1, "face": face, "statistics": DEMO,
                              "strokes": {"format": "wrinkle-strokes", "version": 1, "strokes": []}})
    other = MainWindow(project, recovery=False)
    other.show()
    try:
        assert wait_ready(other, 50_000), "the second face did not load"
        target = other.session.placement
        assert not np.allclose(target.vertices, source.vertices, atol=1e-3)
        other.import_strokes(exported)
        settle(20)
        drawn = st.load_stroke_set(exported).strokes
        assert [s.id for s in other.session.strokes] == [s.id for s in drawn]
        for before, after in zip(drawn, other.session.strokes):
            cell_a, a_a, b_a = uv_to_cell_coords(source, before.points[:, :2])
            cell_b, a_b, b_b = uv_to_cell_coords(target, after.points[:, :2])
            inside = (a_a > 0.01) & (a_a < 0.99) & (b_a > 0.01) & (b_a < 0.99)
            assert inside.mean() > 0.8
            assert np.array_equal(cell_a[inside], cell_b[inside])
            assert np.allclose(a_a[inside], a_b[inside], atol=1e-6) and np.allclose(b_a[inside], b_b[inside], atol=1e-6)
            assert not np.allclose(before.points[:, :2], after.points[:, :2], atol=1e-3)
        other.session.undo.undo()
        assert other.session.strokes == []
    finally:
        other.confirm_close = False
        other.close()


def test_the_tablet_panel_shows_live_pressure_and_tilt(window):
    window.tablet_action.setChecked(True)
    settle(20)
    dev = QPointingDevice("test-stylus", 1234, QInputDevice.DeviceType.Stylus, QPointingDevice.PointerType.Pen,
                          QInputDevice.Capability.Position | QInputDevice.Capability.Pressure |
                          QInputDevice.Capability.XTilt | QInputDevice.Capability.YTilt,
                          1, 3, "", QPointingDeviceUniqueId.fromNumericId(42))
    point = QPointF(5.0, 5.0)
    ev = QTabletEvent(QEvent.Type.TabletMove, dev, point, window.viewport.mapToGlobal(point), 0.63, 12, -7, 0.0,
                      0.0, 0.0, Qt.KeyboardModifier.NoModifier, Qt.MouseButton.NoButton, Qt.MouseButton.NoButton)
    before = window.tablet.samples
    QApplication.sendEvent(window.viewport, ev)
    assert window.tablet.samples == before + 1
    assert window.tablet.pressure.value() == 630
    assert window.tablet.tilt.text() == "+12° / -7°" and window.tablet.pointer.text() == "Pen"
    window.tablet_action.setChecked(False)


def test_help_page_opens_and_covers_the_workflows(window):
    from PySide6.QtWidgets import QTextBrowser

    window._show_controls()
    settle(20)
    text = window.help_window.findChild(QTextBrowser).toPlainText()
    assert window.help_window.isVisible()
    for topic in ("eraser", "Tablet test", "Extraction dock", "Export maps and mesh…", "Import stroke set",
                  "Open face…", "Pick regions on face", "Pick landmarks"):
        assert topic in text
    window.help_window.close()
