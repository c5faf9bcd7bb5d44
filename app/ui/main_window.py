"""The main window (SPEC §8): 3D viewport, 2D map dock, strokes dock, menus, status bar,
projects, autosave/recovery.

It appears at once on the built-in demo face; the face and default statistics load in a worker
thread behind a progress bar with a Cancel button (the current session stays meanwhile), and
drawing is enabled as soon as they are ready (`ready` signal). A face made from a photo is
approximate (SPEC §2.7): the title and a status-bar label say so.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import shiboken6
from PySide6.QtCore import QEvent, QLockFile, QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QColor, QImage, QKeySequence, QPainter, QPen
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFileDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QPushButton,
)

from app.engine import conventions as cv
from app.engine import facemaps
from app.engine import strokes as st
from app.engine.overlay import StrokeOverlay
from app.engine.pipeline import retarget
from app.ui import project as pj
from app.ui.export_dialog import ExportDialog
from app.ui.extraction_panel import ExtractionPanel
from app.ui.face_form import OpenFaceDialog
from app.ui.help import show_help
from app.ui.library_panel import LibraryPanel
from app.ui.loader import DEMO, Assets, Loader, demo_entry_uri, env_flag
from app.ui.map_view import MapView
from app.ui.mixing_panel import MixingPanel
from app.ui.picking import ClickPicker
from app.ui.session import Session
from app.ui.strokes_panel import StrokesPanel
from app.ui.tablet import PenInput
from app.ui.tablet_panel import TabletPanel
from app.ui.viewport import Viewport
from stats_library import registry

AUTOSAVE_MS = 30_000
MAX_RECENT = 8
OVERLAY_SIZE = 1024
AUTO_RECOVER_ENV = "WRINKLES_AUTO_RECOVER"  # tests/automation: accept the recovery offer without asking
MAP_DOCK_FRACTION = 0.3
MAP_ONLY_FRACTION = 0.6  # the map's share of the width when the face has no mesh to show
VIEWPORT_MIN_PX, NO_MESH_VIEWPORT_PX = 320, 140
APPROXIMATE_TEXT = "⚠ approximate face (from a photo): shapes are estimated, not measured"


class MainWindow(QMainWindow):
    """One project at a time; the session (document) is replaced when a project is opened."""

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
        self._loader: Loader | None = None
        self._cancelled: list[Loader] = []  # cancelled loads still finishing their current step
        self._pending: dict[str, Any] = {}
        self._load_started = self.started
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
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setMaximumWidth(240)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop loading; the current face and drawing stay")
        self.cancel_button.clicked.connect(self.cancel_loading)
        self.cancel_button.hide()
        self.approximate_label = QLabel(APPROXIMATE_TEXT)
        self.approximate_label.setStyleSheet("color: #f0b050; font-weight: bold;")
        self.approximate_label.hide()
        status = self.statusBar()
        status.addPermanentWidget(self.approximate_label)
        status.addPermanentWidget(self.uv_label)
        status.addPermanentWidget(self.pressure_label)
        status.addPermanentWidget(self.progress)
        status.addPermanentWidget(self.cancel_button)
        for pen in (self.pen, self.map_pen):
            pen.pressure_changed.connect(lambda p: self.pressure_label.setText(f"pressure {p:.2f}"))
            pen.hover_uv.connect(self._show_uv)
            pen.pen_sample.connect(self.tablet.show_sample)
        self.viewport.gl_failed.connect(lambda message: self._error("OpenGL", message))
        self._build_menus()

        self.lock_file: QLockFile | None = None
        self.recovery_file = self._claim_recovery_file() if recovery else None
        self.autosave_timer = QTimer(self)
        self.autosave_timer.timeout.connect(self.autosave)
        self.autosave_timer.start(AUTOSAVE_MS)

        crashed = self._crashed_sessions() if recovery else []
        if crashed and self._offer_recovery(crashed[0]):
            self._open(crashed[0], recovered=True)
        elif project is not None:
            self._open(Path(project))
        else:
            self._load(DEMO, DEMO, None)
        for path in crashed:
            self._set_aside(path)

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

    # ---- menus ---------------------------------------------------------------------

    def _action(self, menu, text: str, slot, shortcut=None, checkable: bool = False, checked: bool = False) -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        if checkable:
            action.setCheckable(True)
            action.setChecked(checked)
            action.toggled.connect(slot)
        else:
            action.triggered.connect(slot)
        menu.addAction(action)
        return action

    def _build_menus(self) -> None:
        bar = self.menuBar()
        file = bar.addMenu("&File")
        self._action(file, "&Open project…", self.open_dialog, QKeySequence.StandardKey.Open)
        self._action(file, "Open &face…", self.open_face_dialog, "Ctrl+Shift+O")
        self.recent_menu = file.addMenu("Open &recent")
        self._action(file, "&Save", self.save, QKeySequence.StandardKey.Save)
        self._action(file, "Save &as…", self.save_as, QKeySequence.StandardKey.SaveAs)
        file.addSeparator()
        self._action(file, "&Import stroke set…", self.import_dialog)
        self._action(file, "&Export stroke set…", self.export_dialog)
        self._action(file, "Export &maps and mesh…", self.open_export, "Ctrl+E")
        file.addSeparator()
        self._action(file, "&Quit", self.close, QKeySequence.StandardKey.Quit)
        self._refresh_recent()

        edit = bar.addMenu("&Edit")
        self.undo_action = self._action(edit, "&Undo", self._undo, QKeySequence.StandardKey.Undo)
        self.redo_action = self._action(edit, "&Redo", self._redo, QKeySequence.StandardKey.Redo)
        edit.addSeparator()
        self._action(edit, "&Delete selected strokes", lambda: self.panel.delete_selected(), QKeySequence.StandardKey.Delete)

        view = bar.addMenu("&View")
        self.result_action = self._action(view, "Show &wrinkles (result)", self.viewport.set_show_result, "Ctrl+T",
                                          checkable=True, checked=True)
        self.split_action = self._action(view, "&Split A/B view (original | result)", self._toggle_split, "Ctrl+D",
                                         checkable=True)
        self.strokes_action = self._action(view, "&Stroke overlay (colour = thickness)", self._show_strokes,
                                           "Ctrl+K", checkable=True, checked=True)
        self.overlay_action = self._action(view, "&Template overlay", self._toggle_overlay, "Ctrl+G", checkable=True)
        self.map_action = self.map_dock.toggleViewAction()
        self.map_action.setText("2D &map view")
        self.map_action.setShortcut(QKeySequence("Ctrl+M"))
        self.map_action.toggled.connect(self.map_dock.setVisible)  # setChecked() shows it too, not only a click
        view.addAction(self.map_action)
        view.addSeparator()
        self._action(view, "&Grazing light", lambda: self.viewport.set_light(100.0, 65.0), "Ctrl+1")
        self._action(view, "&Front light", lambda: self.viewport.set_light(90.0, 20.0), "Ctrl+2")
        self._action(view, "Reset &camera", self.viewport.reset_camera, "Ctrl+0")
        self.tablet_action = self.tablet_dock.toggleViewAction()
        self.tablet_action.setText("&Tablet test panel")
        view.addAction(self.tablet_action)
        help_menu = bar.addMenu("&Help")
        self._action(help_menu, "&Controls and workflow", self._show_controls, QKeySequence.StandardKey.HelpContents)
        help_menu.addAction(self.tablet_action)

    def _show_controls(self) -> None:
        self.help_window = show_help(self)

    def _undo_stack(self):
        """The extraction dock's placement history while focus is in that dock, else the drawing's."""
        focus = QApplication.focusWidget()
        if focus is not None and self.extraction.isAncestorOf(focus):
            return self.extraction.editor.undo
        return self.session.undo if self.session is not None else None

    def _undo(self) -> None:
        stack = self._undo_stack()
        if stack is not None:
            stack.undo()

    def _redo(self) -> None:
        stack = self._undo_stack()
        if stack is not None:
            stack.redo()

    # ---- loading -------------------------------------------------------------------

    @property
    def loading(self) -> bool:
        return self._loader is not None

    def _load(self, face_ref: Any, stats_ref: str, pending: dict[str, Any] | None) -> None:
        """Load face and statistics in a worker; the current session stays usable meanwhile.

        `pending` holds what to apply once loaded: `doc`, `strokes`, `path`, `recovered`."""
        if self._loader is not None:
            self._error("Open", "another face is still loading; cancel it or try again when it is ready")
            return
        self._pending = pending or {}
        self._load_started = time.perf_counter()
        self.progress.show()
        self.cancel_button.show()
        self.progress.setValue(0)
        loader = self._loader = Loader(face_ref, stats_ref, self)
        loader.progress.connect(lambda fraction, message: loader is self._loader and self._on_progress(fraction, message))
        loader.loaded.connect(lambda assets: loader is self._loader and self._on_loaded(assets))
        loader.failed.connect(lambda message: loader is self._loader and self._on_failed(message))
        loader.finished.connect(lambda: self._forget(loader))
        loader.start()

    def cancel_loading(self) -> None:
        """Stop the load in progress; the current session (if any) is left exactly as it was."""
        loader, self._loader = self._loader, None
        if loader is None:
            return
        loader.cancel()
        if loader.isRunning():
            self._cancelled.append(loader)
        self._pending = {}
        self._loading_done()
        self.statusBar().showMessage("loading cancelled" + ("" if self.session else " — open a project to start"), 8000)
        if self.session is None:
            self.load_failed.emit("loading cancelled")

    def _forget(self, loader: Loader) -> None:
        if loader in self._cancelled:
            self._cancelled.remove(loader)
        loader.deleteLater()
        self.library.refresh()  # the demo entry is written to its cache store after loading

    def _loading_done(self) -> None:
        self.progress.hide()
        self.cancel_button.hide()

    def _on_progress(self, fraction: float, message: str) -> None:
        self.progress.setValue(int(fraction * 100))
        self.statusBar().showMessage(message)

    def _on_failed(self, message: str) -> None:
        self._loader = None
        self._loading_done()
        self.statusBar().showMessage("loading failed")
        self._error("Open", message)
        self.load_failed.emit(message)

    def _on_loaded(self, assets: Assets) -> None:
        self._loader = None
        pending, self._pending = self._pending, {}
        settings = pending.get("doc", {}).get("settings", {})
        strokes = pending.get("strokes") or st.StrokeSet()
        if "path" in pending:
            self.project_path, self.recovered = pending["path"], pending.get("recovered", False)
        session = Session(assets, gain=settings.get("gain"), curve=self._saved_curve(settings), parent=self,
                          strokes=list(strokes.strokes))
        self._bind(session)
        self.panel.apply_brush_settings(settings)
        self._loading_done()
        if self.ready_after is None:
            self.ready_after = time.perf_counter() - self.started  # start-up: window to drawable
        took = time.perf_counter() - self._load_started
        self.statusBar().showMessage(f"ready in {took:.1f} s — draw on the face with the pen "
                                     "(or the left mouse button)", 8000)
        if self.recovered:
            session.undo.resetClean()
            self.autosave()
        self.ready.emit()

    def _saved_curve(self, settings: dict[str, Any]) -> st.PressureCurve | None:
        points = settings.get("pressure_curve")
        if points is None:
            return None
        try:
            return st.PressureCurve(tuple((float(x), float(y)) for x, y in points))
        except (TypeError, ValueError) as exc:
            self._error("Open project", f"{self.project_path or 'project'}: pressure curve ignored ({exc})")
            return None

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
            self.viewport.frame_face(*facemaps.face_view(session.face))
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

    # ---- projects ------------------------------------------------------------------

    def _settings_dict(self) -> dict[str, Any]:
        curve = [[x, y] for x, y in self.session.synth.curve.points]
        return {**self.panel.brush_settings(), "pressure_curve": curve}

    def document(self) -> dict[str, Any]:
        return pj.project_dict(self.session, self._settings_dict())

    def open_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open project", str(self._last_dir()),
                                              f"Wrinkle Studio projects (*{pj.PROJECT_SUFFIX});;All files (*)")
        if path:
            self._open(Path(path))

    def open_face_dialog(self) -> None:
        """Choose a face (mesh, map, photo) to draw on: a new untitled project with the same statistics."""
        dialog = OpenFaceDialog(self)
        if dialog.exec() and dialog.ref is not None:
            self.open_face(dialog.ref)

    def open_face(self, face_ref: dict[str, Any]) -> bool:
        """Load `face_ref` (a project face reference) in a worker and draw on it from scratch, keeping
        the statistics entry; the current drawing is offered for saving first."""
        if not self._keep_drawing("Open another face"):
            return False
        stats = DEMO if self.session is None else (self.session.stats_uri or self.session.assets.stats_ref)
        self._load(face_ref, stats, {"path": None})
        return True

    def _keep_drawing(self, what: str) -> bool:
        """Before the drawing is replaced: ask to save unsaved strokes; False if the user cancels."""
        if self.session is None or (self.session.undo.isClean() and not self.recovered) or not self.confirm_close:
            return True
        answer = QMessageBox.question(self, "Unsaved drawing", f"{what}: save the project first?",
                                      QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard |
                                      QMessageBox.StandardButton.Cancel)
        if answer == QMessageBox.StandardButton.Save:
            return self.save()
        return answer == QMessageBox.StandardButton.Discard

    def _open(self, path: Path, recovered: bool = False) -> None:
        if not recovered and not self._keep_drawing(f"Open {path.name}"):
            return
        try:
            doc, strokes = pj.read_project(path)
        except pj.ProjectError as exc:
            self._error("Open project", str(exc))
            if self.session is None:
                self._load(DEMO, DEMO, None)
            return
        if not recovered:
            self._add_recent(path)
            target = path
        else:
            target = Path(doc["project_path"]) if isinstance(doc.get("project_path"), str) else self.project_path
        self._load(doc["face"], doc["statistics"],
                   {"doc": doc, "strokes": strokes, "path": target, "recovered": recovered})

    def save(self) -> bool:
        if self.project_path is None:
            return self.save_as()
        return self.save_to(self.project_path)

    def save_as(self) -> bool:
        path, _ = QFileDialog.getSaveFileName(self, "Save project", str(self._last_dir() / f"untitled{pj.PROJECT_SUFFIX}"),
                                              f"Wrinkle Studio projects (*{pj.PROJECT_SUFFIX})")
        if not path:
            return False
        path = Path(path)
        if path.suffix != pj.PROJECT_SUFFIX:
            path = path.with_name(path.name + pj.PROJECT_SUFFIX)
        return self.save_to(path)

    def save_to(self, path: Path) -> bool:
        """Save the project atomically to `path`; on failure say why and keep everything."""
        if self.session is None:
            return False
        try:
            pj.save_project(path, self.document())
        except OSError as exc:
            self._error("Save project", f"{path}: cannot save ({exc.strerror or exc})")
            return False
        self.project_path = Path(path)
        self.recovered = False
        self.session.undo.setClean()
        self._add_recent(self.project_path)
        self._update_title()
        self.statusBar().showMessage(f"saved {path}", 4000)
        return True

    def import_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Import stroke set", str(self._last_dir()),
                                              "Stroke sets (*.strokes.json *.json)")
        if path:
            self.import_strokes(Path(path))

    def import_strokes(self, path: Path) -> None:
        """Add a stroke set's strokes (moved onto this face's template placement) as one undoable edit."""
        if self.session is None:
            return
        try:
            moved, _ = retarget(st.load_stroke_set(path), self.session.placement)
        except (st.StrokeError, ValueError) as exc:
            self._error("Import stroke set", str(exc))
            return
        taken = {s.id for s in self.session.strokes}
        fresh = [s if s.id not in taken else s.copy(id=st.new_stroke_id()) for s in moved.strokes]
        self.session.replace_all(self.session.strokes + fresh, f"Import {path.name}")

    def export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export stroke set", str(self._last_dir() / "strokes.strokes.json"),
                                              "Stroke sets (*.strokes.json)")
        if path and self.session is not None:
            try:
                st.save_stroke_set(self.session.stroke_set(), path)
            except OSError as exc:
                self._error("Export stroke set", f"{path}: cannot save ({exc.strerror or exc})")

    def open_export(self) -> ExportDialog | None:
        """Show the export dialog for the current face (normal map, displacement, mesh)."""
        if self.session is None:
            return None
        if self.export_window is None or self.export_window.session is not self.session:
            if self.export_window is not None:
                self.export_window.close()
            self.export_window = ExportDialog(self.session, self._last_dir(), self)
            self.export_window.error.connect(self._error)
            self.export_window.exported.connect(lambda paths: self.statusBar().showMessage(
                f"exported {', '.join(Path(p).name for p in paths)}", 8000))
        self.export_window.show()
        self.export_window.raise_()
        return self.export_window

    def _last_dir(self) -> Path:
        return Path(str(self.settings.value("last_dir", str(Path.home()))))

    def _add_recent(self, path: Path) -> None:
        recent = [str(path)] + [p for p in self._recent() if p != str(path)]
        self.settings.setValue("recent", recent[:MAX_RECENT])
        self.settings.setValue("last_dir", str(path.parent))
        self._refresh_recent()

    def _recent(self) -> list[str]:
        value = self.settings.value("recent", [])
        return [value] if isinstance(value, str) else list(value or [])

    def _refresh_recent(self) -> None:
        self.recent_menu.clear()
        for path in self._recent():
            action = self.recent_menu.addAction(path)
            action.triggered.connect(lambda _checked=False, p=path: self._open(Path(p)))
        self.recent_menu.setEnabled(bool(self._recent()))

    def _save_brush_settings(self) -> None:
        for key, value in self.panel.brush_settings().items():
            self.settings.setValue(f"brush/{key}", value)

    # ---- autosave and recovery -----------------------------------------------------

    def _claim_recovery_file(self) -> Path | None:
        """This process's recovery file, guarded by a lock that dies with the process."""
        folder = pj.data_dir()
        self.lock_file = QLockFile(str(folder / f"recovery-{os.getpid()}.lock"))
        self.lock_file.setStaleLockTime(0)
        if not self.lock_file.tryLock(0):
            return None
        return folder / f"recovery-{os.getpid()}{pj.PROJECT_SUFFIX}"

    def _crashed_sessions(self) -> list[Path]:
        """Recovery files whose process is gone (its lock is stale), newest first."""
        found = []
        for path in pj.data_dir().glob(f"recovery-*{pj.PROJECT_SUFFIX}"):
            if path == self.recovery_file:
                continue
            lock = QLockFile(str(path.with_suffix(".lock")))
            lock.setStaleLockTime(0)
            if lock.tryLock(0):
                lock.unlock()
                found.append(path)
        return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)

    def _offer_recovery(self, path: Path) -> bool:
        if env_flag(AUTO_RECOVER_ENV):
            return True
        try:
            count = len(pj.read_project(path)[1].strokes)
        except pj.ProjectError:
            return False
        if env_flag("WRINKLES_NO_DIALOGS"):  # automation: nobody to ask; the file is set aside, not lost
            print(f"wrinkles: a crashed session's drawing ({count} stroke(s)) was set aside beside {path.name}; "
                  f"set {AUTO_RECOVER_ENV}=1 to recover it", file=sys.stderr)
            return False
        answer = QMessageBox.question(self, "Recover drawing",
                                      f"Wrinkle Studio did not close properly last time. Recover the {count} "
                                      f"stroke(s) from {path.name}?",
                                      QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
                                      QMessageBox.StandardButton.Yes)
        return answer == QMessageBox.StandardButton.Yes

    def _set_aside(self, path: Path) -> None:
        """A handled crash file is kept (renamed), never deleted: nothing drawn is lost."""
        target = path.with_name(f"recovered-{time.strftime('%Y%m%d-%H%M%S')}-{path.name}")
        try:
            path.rename(target)
        except OSError:
            pass

    def autosave(self) -> None:
        """Write the recovery file (atomically) now."""
        if self.session is None or self.recovery_file is None:
            return
        doc = self.document()
        if self.project_path is not None:
            doc["project_path"] = str(self.project_path)
        try:
            pj.save_project(self.recovery_file, doc)
        except OSError as exc:
            self.statusBar().showMessage(f"autosave failed: {self.recovery_file}: {exc.strerror or exc}", 8000)

    def _discard_recovery(self) -> None:
        if self.recovery_file is not None:
            self.recovery_file.unlink(missing_ok=True)
        if self.lock_file is not None:
            self.lock_file.unlock()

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
        rows, cols = cv.uv_to_pixel(vertices[..., 0], vertices[..., 1], OVERLAY_SIZE)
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
        for loader in [self._loader, *self._cancelled]:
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
        self._discard_recovery()
        event.accept()
