"""The main window (SPEC §8): 3D viewport, 2D map dock, strokes dock, menus, status bar,
projects, autosave/recovery.

It appears at once on the built-in demo face; the face and default statistics load in a worker
thread behind a progress bar with a Cancel button (the current session stays meanwhile), and
drawing is enabled as soon as they are ready (`ready` signal). A face made from a photo is
approximate (SPEC §2.7): the title and a status-bar label say so.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import shiboken6
from PySide6.QtCore import QEvent, QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen
from PySide6.QtWidgets import QDockWidget, QLabel, QMainWindow, QMessageBox

from app.engine.conventions import uv_to_pixel
from app.engine.overlay import StrokeOverlay
from app.engine.strokes import StrokeSet
from app.engine.views import face_view
from app.ui.export_dialog import ExportDialog
from app.ui.extraction_panel import ExtractionPanel
from app.ui.face_loading import FaceLoading
from app.ui.help import show_help
from app.ui.library_panel import LibraryPanel
from app.ui.loader import DEMO, Assets, demo_entry_uri, env_flag
from app.ui.map_view import MapView
from app.ui.menus import build_menus
from app.ui.mixing_panel import MixingPanel
from app.ui.picking import ClickPicker
from app.ui.project_io import ProjectFiles
from app.ui.recent_files import RecentFiles
from app.ui.recovery import Recovery
from app.ui.session import Session
from app.ui.strokes_panel import StrokesPanel
from app.ui.tablet import PenInput
from app.ui.tablet_panel import TabletPanel
from app.ui.viewport import Viewport
from stats_library import registry

AUTOSAVE_MS = 30_000
OVERLAY_SIZE = 1024
MAP_DOCK_FRACTION = 0.3
MAP_ONLY_FRACTION = 0.6  # the map's share of the width when the face has no mesh to show
VIEWPORT_MIN_PX, NO_MESH_VIEWPORT_PX = 320, 140
APPROXIMATE_TEXT = "⚠ approximate face (from a photo): shapes are estimated, not measured"


class MainWindow(ProjectFiles, QMainWindow):
    """One project at a time; the session (document) is replaced when a project is opened.

    The menus are built in app/ui/menus.py, the file commands are `ProjectFiles`
    (app/ui/project_io.py); loading, recent files and crash recovery are objects the window holds."""

    ready = Signal()  # a session is loaded and drawing works
    load_failed = Signal(str)

    def __init__(self, project: str | Path | None = None, recovery: bool = True) -> None:
        super().__init__()
        self.started = time.perf_counter()
        self.ready_after: float | None = None
        self.settings = QSettings()
        self.session: Session | None = None
        self.project_path: Path | None = None
        self.recovered = False
        self.confirm_close = not env_flag("WRINKLES_NO_DIALOGS")  # off for the self-test and automation
        self.loads = FaceLoading(self)
        self.overlay: StrokeOverlay | None = None
        self.setWindowTitle("Wrinkle Studio")
        self.resize(1280, 800)

        self.viewport = Viewport(self)
        self.setCentralWidget(self.viewport)
        self.no_mesh_label = QLabel("This face has no mesh (a map or a photo): draw on it in the 2D map view (Ctrl+M).",
                                    self.viewport)
        self.no_mesh_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.no_mesh_label.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents, True)
        self.no_mesh_label.setWordWrap(True)
        self.no_mesh_label.setStyleSheet("color: #b8b8bc; font-size: 15px; background: transparent;")
        self.no_mesh_label.hide()
        self.viewport.installEventFilter(self)
        self.pen = PenInput(self.viewport, self, passthrough=lambda x, _y: self.viewport.split_hit(x))
        self.map_view = MapView()
        self.map_pen = PenInput(self.map_view.canvas, self, pick=self.map_view.pick)
        self.picker = ClickPicker(self)  # installed after the pen filters, so Qt asks it first
        self.picker.watch(self.viewport, self.viewport.pick)
        self.picker.watch(self.map_view.canvas, self.map_view.pick)
        self.panel = StrokesPanel(self.pen)
        dock = QDockWidget("Strokes", self)
        dock.setObjectName("strokes-dock")
        dock.setWidget(self.panel)
        dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable | QDockWidget.DockWidgetFeature.DockWidgetFloatable)
        self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
        self.library = LibraryPanel()
        self.library_dock = self._dock("Statistics library", "library-dock", self.library)
        self.mixing = MixingPanel(self.library)
        self.mixing_dock = self._dock("Mixing", "mixing-dock", self.mixing)
        self.extraction = ExtractionPanel(self.library)
        self.extraction_dock = self._dock("Extraction", "extraction-dock", self.extraction)
        self.tablet = TabletPanel()
        self.tablet_dock = self._dock("Tablet test", "tablet-dock", self.tablet)
        self.tabifyDockWidget(dock, self.library_dock)
        self.tabifyDockWidget(self.library_dock, self.mixing_dock)
        self.tabifyDockWidget(self.mixing_dock, self.extraction_dock)
        self.tablet_dock.hide()
        dock.raise_()
        self.export_window: ExportDialog | None = None
        self.help_window = None
        self.library.error.connect(self._error)
        self.mixing.error.connect(self._error)
        self.extraction.error.connect(self._error)
        self.extraction.open_face = self.open_face
        self.extraction.extracted.connect(lambda _stats, uri: self.statusBar().showMessage(
            f"extracted statistics entry {uri}", 6000))
        self.library.use_requested.connect(self.use_statistics)
        self.mixing.preview_requested.connect(lambda stats: self.use_statistics(stats, None))
        self.mixing.saved.connect(self._entry_saved)
        self.mixing.pick_button.toggled.connect(self.picker.set_armed)
        self.picker.armed_changed.connect(self.mixing.pick_button.setChecked)
        self.picker.picked.connect(self.mixing.pick_at)
        self.mixing.status.connect(lambda message: self.statusBar().showMessage(message, 6000))
        self.mixing.tint_changed.connect(self._show_mix_tint)
        self.mixing_dock.visibilityChanged.connect(self._mixing_shown)
        self.map_dock = QDockWidget("Map (2D)", self)
        self.map_dock.setObjectName("map-dock")
        self.map_dock.setWidget(self.map_view)
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, self.map_dock)
        self.map_dock.hide()
        self.map_dock.visibilityChanged.connect(self._map_shown)
        self._map_sized = False
        self._map_opened_for_face = False
        self.panel.apply_brush_settings({k: self.settings.value(f"brush/{k}") for k in
                                         ("mouse_pressure", "smoothing", "spacing_px", "mirror",
                                          "taper_start_px", "taper_end_px")
                                         if self.settings.value(f"brush/{k}") is not None})
        self.panel.brush_changed.connect(self._save_brush_settings)
        self.panel.brush_changed.connect(lambda: setattr(self.map_pen, "mouse_pressure", self.pen.mouse_pressure))
        self.map_pen.mouse_pressure = self.pen.mouse_pressure

        self.pressure_label = QLabel("pressure —")
        self.uv_label = QLabel("")
        self.loads.cancel_button.clicked.connect(self.cancel_loading)
        self.loads.progressed.connect(lambda message: self.statusBar().showMessage(message))
        self.loads.loaded.connect(self._on_loaded)
        self.loads.failed.connect(self._on_failed)
        self.loads.worker_finished.connect(self.library.refresh)  # the demo entry is written to its cache store
        self.approximate_label = QLabel(APPROXIMATE_TEXT)
        self.approximate_label.setStyleSheet("color: #f0b050; font-weight: bold;")
        self.approximate_label.hide()
        status = self.statusBar()
        status.addPermanentWidget(self.approximate_label)
        status.addPermanentWidget(self.uv_label)
        status.addPermanentWidget(self.pressure_label)
        status.addPermanentWidget(self.loads.progress)
        status.addPermanentWidget(self.loads.cancel_button)
        for pen in (self.pen, self.map_pen):
            pen.pressure_changed.connect(lambda p: self.pressure_label.setText(f"pressure {p:.2f}"))
            pen.hover_uv.connect(self._show_uv)
            pen.pen_sample.connect(self.tablet.show_sample)
        self.viewport.gl_failed.connect(lambda message: self._error("OpenGL", message))
        build_menus(self)
        self.recent = RecentFiles(self.settings, self.recent_menu, self._open)

        self.recovery = Recovery(self, claim=recovery)
        self.autosave_timer = QTimer(self)
        self.autosave_timer.timeout.connect(self.autosave)
        self.autosave_timer.start(AUTOSAVE_MS)

        crashed = self.recovery.crashed_sessions() if recovery else []
        if crashed and self.recovery.offer(crashed[0]):
            self._open(crashed[0], recovered=True)
        elif project is not None:
            self._open(Path(project))
        else:
            self._load(DEMO, DEMO, None)
        for path in crashed:
            self.recovery.set_aside(path)

    def eventFilter(self, watched, event) -> bool:
        if watched is self.viewport and event.type() == QEvent.Type.Resize:
            self.no_mesh_label.setGeometry(self.viewport.rect())
        return False

    def _dock(self, title: str, name: str, widget) -> QDockWidget:
        dock = QDockWidget(title, self)
        dock.setObjectName(name)
        dock.setWidget(widget)
        self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
        return dock

    def _show_controls(self) -> None:
        self.help_window = show_help(self)

    # ---- loading -------------------------------------------------------------------

    @property
    def loading(self) -> bool:
        return self.loads.busy

    def _load(self, face_ref: Any, stats_ref: str, pending: dict[str, Any] | None) -> None:
        """Load face and statistics in a worker; the current session stays usable meanwhile.

        `pending` holds what to apply once loaded: `doc`, `strokes`, `path`, `recovered`."""
        if not self.loads.start(face_ref, stats_ref, pending):
            self._error("Open", "another face is still loading; cancel it or try again when it is ready")

    def cancel_loading(self) -> None:
        """Stop the load in progress; the current session (if any) is left exactly as it was."""
        if not self.loads.cancel():
            return
        self.statusBar().showMessage("loading cancelled" + ("" if self.session else " — open a project to start"), 8000)
        if self.session is None:
            self.load_failed.emit("loading cancelled")

    def _on_failed(self, message: str) -> None:
        self.statusBar().showMessage("loading failed")
        self._error("Open", message)
        self.load_failed.emit(message)

    def _on_loaded(self, assets: Assets, pending: dict[str, Any]) -> None:
        settings = pending.get("doc", {}).get("settings", {})
        strokes = pending.get("strokes") or StrokeSet()
        if "path" in pending:
            self.project_path, self.recovered = pending["path"], pending.get("recovered", False)
        session = Session(assets, gain=settings.get("gain"), curve=self._saved_curve(settings), parent=self,
                          strokes=list(strokes.strokes))
        self._bind(session)
        self.panel.apply_brush_settings(settings)
        if self.ready_after is None:
            self.ready_after = time.perf_counter() - self.started  # start-up: window to drawable
        took = time.perf_counter() - self.loads.started
        note = assets.face.params.get("uv_orientation", {}).get("note")
        self.statusBar().showMessage(f"ready in {took:.1f} s — draw on the face with the pen "
                                     "(or the left mouse button)" + (f" · {note}" if note else ""), 8000)
        if self.recovered:
            session.undo.resetClean()
            self.autosave()
        self.ready.emit()

    def _bind(self, session: Session) -> None:
        old, self.session = self.session, session
        if old is not None:
            old.undo.blockSignals(True)  # its stack is cleared as it goes: no edits to report
            old.blockSignals(True)
            old.deleteLater()
        self.pen.session = self.map_pen.session = session
        self.uv_label.setText("")
        mesh = session.face.mesh
        self.no_mesh_label.setVisible(mesh is None)
        self.split_action.setEnabled(mesh is not None)
        if mesh is None:
            self.split_action.setChecked(False)
            self.viewport.clear_mesh()
            self.viewport.setMinimumWidth(NO_MESH_VIEWPORT_PX)
            if not self.map_dock.isVisible():
                self._map_opened_for_face = True
                self.map_dock.show()
            self.resizeDocks([self.map_dock], [int(self.width() * MAP_ONLY_FRACTION)], Qt.Orientation.Horizontal)
        else:
            self.viewport.setMinimumWidth(VIEWPORT_MIN_PX)
            if self._map_opened_for_face:  # opened for a face without a mesh, not by the user
                self.map_dock.hide()
            self._map_opened_for_face = False
            self.viewport.set_mesh(mesh.vertices, mesh.faces, mesh.uv, session.assets.normal,
                                   session.assets.tangent_u, session.assets.tangent_v, session.assets.coverage)
            self.viewport.frame_face(*face_view(session.face))
        self.viewport.set_maps(session.synth.input, session.synth.output)
        self.overlay = StrokeOverlay(session.size, session.synth.n_scales, session.placement, session.synth.curve)
        self.overlay.sync(session.strokes)
        self.viewport.set_stroke_overlay(self.overlay.image)
        self.map_view.set_map(session.synth.output)
        self.map_view.set_overlay(self.overlay.image)
        self.map_view.set_template(session.placement.vertices)
        session.normals_changed.connect(lambda box: self._normals_changed(session, box))
        session.strokes_changed.connect(self._sync_overlay)
        session.live_changed.connect(self._sync_overlay)
        session.committed.connect(self.autosave)
        session.statistics_changed.connect(self._statistics_changed)
        session.undo.cleanChanged.connect(lambda _clean: self._update_title())
        self.panel.set_session(session)
        self._show_library(session)
        if self.overlay_action.isChecked():
            self._toggle_overlay(True)
        self.mixing.set_face(session.placement, session.size)
        self._update_title()

    def _show_library(self, session: Session) -> None:
        """Open the store of the session's entry (the demo store by default) and mark the entry."""
        uri = demo_entry_uri() if session.stats_uri == DEMO else session.stats_uri
        if uri is not None:
            store = registry.split_entry_uri(uri)[0]
            if store not in self.library.stores:
                self.library.open_store(store)
            self.library.select(uri)
        self._statistics_changed()

    def _normals_changed(self, session: Session, box) -> None:
        self.viewport.update_result(session.synth.output, box)
        if self.map_dock.isVisible():
            self.map_view.update_map(box)

    def _map_shown(self, visible: bool) -> None:
        if visible and not self._map_sized:
            self._map_sized = True
            self.resizeDocks([self.map_dock], [int(self.width() * MAP_DOCK_FRACTION)], Qt.Orientation.Horizontal)
        if visible and self.session is not None:
            self.map_view.set_map(self.session.synth.output)

    def _sync_overlay(self) -> None:
        """Redraw the changed part of the stroke overlay (committed strokes and the one being drawn)."""
        session = self.session
        if session is None or self.overlay is None:
            return
        strokes = session.strokes + ([session.live] if session.live is not None else [])
        if self.overlay.curve != session.synth.curve:
            box = self.overlay.set_curve(session.synth.curve) or (0, session.size, 0, session.size)
        else:
            box = self.overlay.sync(strokes)
        if box is not None:
            self.viewport.update_stroke_overlay(self.overlay.image, box)
            self.map_view.set_overlay(self.overlay.image)

    def _mixing_shown(self, shown: bool) -> None:
        """Region picking stops when the mixing dock is hidden or tabbed away."""
        if not shown and shiboken6.isValid(self.mixing):
            self.mixing.pick_button.setChecked(False)

    def _show_strokes(self, on: bool) -> None:
        """The stroke overlay on the 3D view and the 2D map alike."""
        self.viewport.set_show_strokes(on)
        self.map_view.strokes.setVisible(on)

    def _toggle_split(self, on: bool) -> None:
        self.viewport.set_split(0.5 if on else None)

    @property
    def approximate(self) -> bool:
        """Whether the open face is approximate (made from a photo, SPEC §2.7)."""
        return self.session is not None and bool(getattr(self.session.face, "approximate", False))

    def _update_title(self) -> None:
        """Title (project name, modified mark, approximate-face note) and the approximate-face labels."""
        face = self.session.assets.face_ref if self.session is not None else DEMO
        face_name = "demo face" if face == DEMO else Path(face["path"]).name
        name = self.project_path.name if self.project_path else f"Untitled ({face_name})"
        modified = self.session is not None and not self.session.undo.isClean()
        self.setWindowTitle(f"{name}{' *' if modified or self.recovered else ''}"
                            f"{' [approximate face]' if self.approximate else ''} — Wrinkle Studio")
        self.approximate_label.setVisible(self.approximate)
        self.map_view.notice.setText("approximate face (photo)" if self.approximate else "")

    # ---- statistics ----------------------------------------------------------------

    def use_statistics(self, stats, uri: str | None) -> None:
        """Draw with `stats` (entry `uri`, or None for an unsaved mix preview): every stroke is
        re-synthesized, as one undoable edit."""
        if self.session is None:
            return
        ref = DEMO if uri == demo_entry_uri() else uri
        label = f"Use statistics {uri.rpartition('#')[2]}" if uri else "Preview mixed statistics"
        try:
            self.session.set_statistics(stats, ref, label)
        except ValueError as exc:
            self._error("Use statistics", str(exc))

    def _entry_saved(self, stats, uri: str) -> None:
        drawing = self.session.synth.stats if self.session is not None else None
        if drawing is not None and self.session.stats_uri is None and drawing.provenance == stats.provenance:
            self.session.name_statistics(uri)  # the previewed recipe: its arrays re-evaluate bit-exactly
        self.statusBar().showMessage(f"saved statistics entry {uri}", 6000)

    def _statistics_changed(self) -> None:
        uri = self.session.stats_uri
        self.library.set_active(demo_entry_uri() if uri == DEMO else uri)

    def _save_brush_settings(self) -> None:
        for key, value in self.panel.brush_settings().items():
            self.settings.setValue(f"brush/{key}", value)

    # ---- autosave and recovery -----------------------------------------------------

    def autosave(self) -> None:
        """Write the recovery file (atomically) now."""
        if self.session is None or self.recovery.file is None:
            return
        doc = self.document()
        if self.project_path is not None:
            doc["project_path"] = str(self.project_path)
        try:
            self.recovery.write(doc)
        except OSError as exc:
            self.statusBar().showMessage(f"autosave failed: {self.recovery.file}: {exc.strerror or exc}", 8000)

    # ---- overlay, status, errors ---------------------------------------------------

    def _toggle_overlay(self, on: bool) -> None:
        self.viewport.set_overlay(self._template_image() if on and self.session is not None else None)

    def _show_mix_tint(self, rgba) -> None:
        """The mixing dock's region tint (RGBA `(N, N, 4)`) on the face and the 2D map while picking;
        None gives the viewport back to the template overlay."""
        self.map_view.set_tint(rgba)
        if rgba is None:
            self._toggle_overlay(self.overlay_action.isChecked())
            return
        height, width = rgba.shape[:2]
        self.viewport.set_overlay(QImage(rgba.tobytes(), width, height, 4 * width, QImage.Format.Format_RGBA8888).copy())

    def _template_image(self) -> QImage:
        """The template grid drawn in map layout (row 0 = v 1) for the viewport overlay."""
        image = QImage(OVERLAY_SIZE, OVERLAY_SIZE, QImage.Format.Format_ARGB32)
        image.fill(Qt.GlobalColor.transparent)
        vertices = self.session.placement.vertices
        rows, cols = uv_to_pixel(vertices[..., 0], vertices[..., 1], OVERLAY_SIZE)
        painter = QPainter(image)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setPen(QPen(QColor(120, 220, 255, 200), 2.0))
        for grid_r, grid_c in ((rows, cols), (rows.T, cols.T)):
            for line_r, line_c in zip(grid_r, grid_c):
                for k in range(len(line_r) - 1):
                    painter.drawLine(int(line_c[k]), int(line_r[k]), int(line_c[k + 1]), int(line_r[k + 1]))
        painter.end()
        return image

    def _show_uv(self, uv) -> None:
        self.uv_label.setText("" if uv is None else f"u {uv[0]:.3f}  v {uv[1]:.3f}")

    def _error(self, title: str, message: str) -> None:
        self.statusBar().showMessage(message, 10000)
        if not env_flag("WRINKLES_NO_DIALOGS"):
            QMessageBox.warning(self, title, message)

    # ---- closing -------------------------------------------------------------------

    def closeEvent(self, event) -> None:
        if not self._keep_drawing("Quit"):
            event.ignore()
            return
        for loader in [self.loads.loader, *self.loads.cancelled]:
            if loader is not None:
                loader.cancel()
                loader.wait()
        self.extraction.stop()
        if self.export_window is not None:
            self.export_window.close()
        if self.session is not None:
            self.session.undo.blockSignals(True)
            self.session.blockSignals(True)
        self.viewport.release_gl()
        self.recovery.discard()
        event.accept()
