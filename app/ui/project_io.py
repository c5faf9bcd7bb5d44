"""The main window's file commands: open and save projects, open a face, import and export stroke
sets, the export dialog, and asking to save a drawing before it is replaced.

`ProjectFiles` is a part of `MainWindow` (mixed into it): its state is the window's (the
attributes annotated on the class), and it uses the window's `_load` to load a face, `_error` to
report a problem and `_update_title` after a save.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6.QtWidgets import QFileDialog, QMessageBox

from app.engine.pipeline import retarget
from app.engine.strokes import PressureCurve, StrokeError, load_stroke_set, new_stroke_id, save_stroke_set
from app.ui.export_dialog import ExportDialog
from app.ui.face_form import OpenFaceDialog
from app.ui.loader import DEMO
from app.ui.project import PROJECT_SUFFIX, ProjectError, project_dict, read_project, save_project

if TYPE_CHECKING:
    from app.ui.recent_files import RecentFiles
    from app.ui.session import Session
    from app.ui.strokes_panel import StrokesPanel


class ProjectFiles:
    """Project and stroke-set files of the window (see the module docstring)."""

    session: Session | None
    project_path: Path | None
    recovered: bool
    confirm_close: bool
    recent: RecentFiles
    panel: StrokesPanel
    export_window: ExportDialog | None

    def _settings_dict(self) -> dict[str, Any]:
        curve = [[x, y] for x, y in self.session.synth.curve.points]
        return {**self.panel.brush_settings(), "pressure_curve": curve}

    def document(self) -> dict[str, Any]:
        return project_dict(self.session, self._settings_dict())

    def open_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open project", str(self.recent.last_dir()),
                                              f"Wrinkle Studio projects (*{PROJECT_SUFFIX});;All files (*)")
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
            doc, strokes = read_project(path)
        except ProjectError as exc:
            self._error("Open project", str(exc))
            if self.session is None:
                self._load(DEMO, DEMO, None)
            return
        if not recovered:
            self.recent.add(path)
            target = path
        else:
            target = Path(doc["project_path"]) if isinstance(doc.get("project_path"), str) else self.project_path
        self._load(doc["face"], doc["statistics"],
                   {"doc": doc, "strokes": strokes, "path": target, "recovered": recovered})

    def _saved_curve(self, settings: dict[str, Any]) -> PressureCurve | None:
        points = settings.get("pressure_curve")
        if points is None:
            return None
        try:
            return PressureCurve(tuple((float(x), float(y)) for x, y in points))
        except (TypeError, ValueError) as exc:
            self._error("Open project", f"{self.project_path or 'project'}: pressure curve ignored ({exc})")
            return None

    def save(self) -> bool:
        if self.project_path is None:
            return self.save_as()
        return self.save_to(self.project_path)

    def save_as(self) -> bool:
        path, _ = QFileDialog.getSaveFileName(self, "Save project",
                                              str(self.recent.last_dir() / f"untitled{PROJECT_SUFFIX}"),
                                              f"Wrinkle Studio projects (*{PROJECT_SUFFIX})")
        if not path:
            return False
        path = Path(path)
        if path.suffix != PROJECT_SUFFIX:
            path = path.with_name(path.name + PROJECT_SUFFIX)
        return self.save_to(path)

    def save_to(self, path: Path) -> bool:
        """Save the project atomically to `path`; on failure say why and keep everything."""
        if self.session is None:
            return False
        try:
            save_project(path, self.document())
        except OSError as exc:
            self._error("Save project", f"{path}: cannot save ({exc.strerror or exc})")
            return False
        self.project_path = Path(path)
        self.recovered = False
        self.session.undo.setClean()
        self.recent.add(self.project_path)
        self._update_title()
        self.statusBar().showMessage(f"saved {path}", 4000)
        return True

    def import_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Import stroke set", str(self.recent.last_dir()),
                                              "Stroke sets (*.strokes.json *.json)")
        if path:
            self.import_strokes(Path(path))

    def import_strokes(self, path: Path) -> None:
        """Add a stroke set's strokes (moved onto this face's template placement) as one undoable edit."""
        if self.session is None:
            return
        try:
            moved, _ = retarget(load_stroke_set(path), self.session.placement)
        except (StrokeError, ValueError) as exc:
            self._error("Import stroke set", str(exc))
            return
        taken = {s.id for s in self.session.strokes}
        fresh = [s if s.id not in taken else s.copy(id=new_stroke_id()) for s in moved.strokes]
        self.session.replace_all(self.session.strokes + fresh, f"Import {path.name}")

    def export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export stroke set",
                                              str(self.recent.last_dir() / "strokes.strokes.json"),
                                              "Stroke sets (*.strokes.json)")
        if path and self.session is not None:
            try:
                save_stroke_set(self.session.stroke_set(), path)
            except OSError as exc:
                self._error("Export stroke set", f"{path}: cannot save ({exc.strerror or exc})")

    def open_export(self) -> ExportDialog | None:
        """Show the export dialog for the current face (normal map, displacement, mesh)."""
        if self.session is None:
            return None
        if self.export_window is None or self.export_window.session is not self.session:
            if self.export_window is not None:
                self.export_window.close()
            self.export_window = ExportDialog(self.session, self.recent.last_dir(), self)
            self.export_window.error.connect(self._error)
            self.export_window.exported.connect(lambda paths: self.statusBar().showMessage(
                f"exported {', '.join(Path(p).name for p in paths)}", 8000))
        self.export_window.show()
        self.export_window.raise_()
        return self.export_window
