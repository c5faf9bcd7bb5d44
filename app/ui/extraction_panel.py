"""The extraction dock (paper §4, Fig. 5/7; SPEC §8): load an example face (normal map,
displacement image with a strength, mesh with its options or photo; `face_form`) with or without
a landmarks file, pick or move
its landmarks and drag template vertices on the map (`placement_editor`), set the extraction
parameters, extract its statistics in a worker into a store entry `STORE#NAME`, and inspect one
scale as Θ_s with center-lines (red) and boundaries (blue).

A cancelled extraction writes nothing: the entry is stored (atomically) only after the last
progress report.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shiboken6
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QButtonGroup,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMenu,
    QMessageBox,
    QPushButton,
    QSpinBox,
    QStackedWidget,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from app.engine import conventions, facemaps, previews, profiles
from app.engine.faces import is_grey_image, load_face, source_landmarks
from app.engine.landmarks import LANDMARK_NAMES, write_landmarks
from app.engine.meshes import load_mesh, mesh_uv
from app.engine.placement import load_placement, placement_to_dict, save_placement
from app.engine.views import face_view, surface_frames, surface_mesh, surface_view, vertex_coverage, vertex_frames
from app.ui.face_form import MESH, FaceSourceForm
from app.ui.job_bar import JobBar
from app.ui.loader import env_flag, face_load_options
from app.ui.map_view import MapView
from app.ui.picking import ClickPicker
from app.ui.placement_editor import TOOLS, PlacementEditor, SurfaceMarkers, SurfacePicker
from app.ui.viewport import Viewport
from stats_library import registry
from stats_library.errors import StoreError

TOOL_LABELS = {"navigate": "Navigate", "landmarks": "Pick landmarks", "vertices": "Drag vertices"}
CHECKED_TOOL_STYLE = "QToolButton:checked { background: #c8703f; color: white; }"
TOOL_TIPS = {"navigate": "Left-drag pans, wheel zooms",
             "landmarks": "Click to set the selected landmark (the next unset one follows); drag one to move it",
             "vertices": "Drag a template grid corner; folded cells turn red"}
SAVE_AT = 0.97
FLAT_MAP = np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32), (4, 4, 1))  # a bare mesh shades by its normals

Say = Callable[[float, str], None]


class ExtractionPanel(QWidget):
    """Source, landmarks, placement tools, parameters and target entry; Load, Extract and
    Inspect share one `JobBar`; placement edits are undone on the panel's own stack."""

    extracted = Signal(object, str)  # the stored statistics and its URI
    error = Signal(str, str)

    def __init__(self, library, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.library = library
        self.open_face: Callable[[dict], bool] | None = None  # the window's: draw on a face reference
        self.face_form = FaceSourceForm(size=conventions.DEFAULT_SIZE)
        f = self.face_form
        f.problem.connect(lambda message: self.error.emit("Extraction", message))
        self.source, self.kind, self.strength, self.size = f.source, f.kind, f.strength, f.size
        self.landmarks, self.texture, self.uv_mode, self.flip_v, self.mesh_row = (
            f.landmarks, f.texture, f.uv_mode, f.flip_v, f.mesh_row)
        self.landmarks.setPlaceholderText("landmarks JSON (optional: pick them on the map)")
        self.target = QLineEdit()
        self.target.setPlaceholderText("STORE#NAME, e.g. h5:~/wrinkles.h5#my_face")
        form = QFormLayout()
        form.addRow(f)
        form.addRow("Save as", self.target)
        self.load_button = QPushButton("Load && place template")
        self.load_button.clicked.connect(self.load)
        self.extract_button = QPushButton("Extract")
        self.extract_button.setToolTip("Extract the statistics and store them as the entry 'Save as'")
        self.extract_button.clicked.connect(self.extract)
        buttons = QHBoxLayout()
        self.draw_button = QPushButton("Draw on this face")
        self.draw_button.setToolTip("Open this face for drawing, with the landmarks and placement set here")
        self.draw_button.clicked.connect(self.draw_here)
        buttons.addWidget(self.load_button)
        buttons.addWidget(self.extract_button)
        buttons.addWidget(self.draw_button)
        self.scale = QSpinBox()
        self.scale.setRange(1, len(conventions.SIGMAS_AT_1024))
        self.scale.setPrefix("scale ")
        self.inspect_button = QPushButton("Inspect Θ, center-lines, boundaries")
        self.inspect_button.setToolTip("Fig. 7: Θ_s of the chosen scale, center-lines red, boundaries blue")
        self.inspect_button.clicked.connect(self.inspect)
        inspect = QHBoxLayout()
        inspect.addWidget(self.scale)
        inspect.addWidget(self.inspect_button, 1)
        self.bar = JobBar("Extraction")
        self.bar.error.connect(self.error)
        self.bar.finished.connect(lambda _ok: self._enable())
        self.info = QLabel("no face loaded")
        self.info.setWordWrap(True)
        self.view = MapView()
        self.view.setMinimumHeight(260)
        self.view3d = Viewport()
        self.view3d.setMinimumSize(200, 260)
        self.views = QStackedWidget()
        self.views.addWidget(self.view)
        self.views.addWidget(self.view3d)
        self.editor = PlacementEditor(self.view, self)
        self.editor.changed.connect(self._face_changed)
        self.editor.message.connect(self._say)
        self.editor.reparametrize.connect(self._reparametrize)
        self.editor.selected_changed.connect(lambda _name: self._update_marks())
        self.surface_picker = SurfacePicker(self.view3d, self.editor)
        self.clicks3d = ClickPicker(self, escape=False)  # armed while the landmarks tool is chosen
        self.clicks3d.watch(self.view3d, lambda x, y: (x, y))
        self.clicks3d.picked.connect(lambda at: self.surface_picker.click(*at))
        self.markers = SurfaceMarkers(self.view3d, self.editor)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(self._parameters())
        layout.addLayout(buttons)
        layout.addLayout(inspect)
        layout.addWidget(self.bar)
        layout.addWidget(self.info)
        layout.addLayout(self._placement_tools())
        layout.addWidget(self.views, 1)
        self.editor.undo.indexChanged.connect(self._history_changed)
        self._shown: Any = None  # the face whose maps the views show
        self._enable()

    @property
    def face(self) -> Any:
        """The loaded example face as edited (landmarks, placement), or None."""
        return self.editor.face

    # ---- widgets -------------------------------------------------------------------

    def _parameters(self) -> QWidget:
        """The §4 parameters (lengths at N = 1024 px, scaled to the face's size), folded away by default."""
        box = QWidget()
        outer = QVBoxLayout(box)
        outer.setContentsMargins(0, 0, 0, 0)
        toggle = QToolButton()
        toggle.setText("Extraction parameters")
        toggle.setCheckable(True)
        toggle.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        toggle.setArrowType(Qt.ArrowType.RightArrow)
        inner = QWidget()
        form = QFormLayout(inner)
        defaults = profiles.ExtractionParams()
        self.sigmas = QLineEdit(", ".join(f"{s:g}" for s in defaults.sigmas_at_1024))
        self.sigmas.setToolTip("Gaussian σ of each scale s, in pixels at N = 1024 (paper §6.1), increasing")
        self.epsilon = QLineEdit(f"{defaults.epsilon:g}")
        self.epsilon.setToolTip("ε: a center-line needs Θ_s above this (radians)")
        self.max_length = QSpinBox()
        self.max_length.setRange(4, 1000)
        self.max_length.setValue(int(defaults.max_length_at_1024))
        self.max_length.setSuffix(" px @1024")
        self.max_length.setToolTip("Longest profile walk from a center-line (pixels at N = 1024)")
        form.addRow("Scales σ", self.sigmas)
        form.addRow("ε", self.epsilon)
        form.addRow("Max length", self.max_length)
        inner.hide()
        toggle.toggled.connect(inner.setVisible)
        toggle.toggled.connect(lambda on: toggle.setArrowType(Qt.ArrowType.DownArrow if on else Qt.ArrowType.RightArrow))
        self.sigmas.editingFinished.connect(self._sigmas_edited)
        outer.addWidget(toggle)
        outer.addWidget(inner)
        self.parameters_toggle = toggle
        return box

    def _placement_tools(self) -> QVBoxLayout:
        """Two rows: the three tools with undo and redo; the landmark the next click sets and the placement menu."""
        self.tools = QButtonGroup(self)
        self.tools.setExclusive(True)
        row = QHBoxLayout()
        for i, tool in enumerate(TOOLS):
            button = QToolButton()
            button.setText(TOOL_LABELS[tool])
            button.setToolTip(TOOL_TIPS[tool])
            button.setCheckable(True)
            button.setChecked(tool == self.editor.tool)
            button.setStyleSheet(CHECKED_TOOL_STYLE)
            self.tools.addButton(button, i)
            row.addWidget(button)
        self.tools.idToggled.connect(lambda i, on: on and self.set_tool(TOOLS[i]))
        self.mark_choice = QComboBox()
        self.mark_choice.setToolTip("The landmark the next click sets (Pick landmarks tool)")
        self.mark_choice.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.mark_choice.setMinimumContentsLength(12)
        for name in LANDMARK_NAMES:
            self.mark_choice.addItem(name, name)
        self.mark_choice.currentIndexChanged.connect(self._mark_chosen)
        second = QHBoxLayout()
        self.view_buttons = QButtonGroup(self)
        for i, label in enumerate(("2D map", "3D")):
            button = QToolButton()
            button.setText(label)
            button.setCheckable(True)
            button.setChecked(i == 0)
            button.setStyleSheet(CHECKED_TOOL_STYLE)
            button.setToolTip("The map: landmarks, template vertices" if i == 0 else
                              "The mesh: click landmarks on its surface (right-drag orbits, wheel zooms)")
            self.view_buttons.addButton(button, i)
            second.addWidget(button)
        self.view_buttons.idToggled.connect(lambda i, on: on and self.show_view("3d" if i else "2d"))
        second.addWidget(QLabel("Next landmark"))
        second.addWidget(self.mark_choice, 1)
        menu = QMenu(self)
        self.replace_action = menu.addAction("Re-place on landmarks", self.editor.replace_from_landmarks)
        self.replace_action.setToolTip("Place the template afresh on the landmarks (drops dragged vertices)")
        self.clear_action = menu.addAction("Clear landmarks", self.editor.clear_landmarks)
        menu.addSeparator()
        self.save_marks_action = menu.addAction("Save landmarks…", lambda: self._save_dialog(
            "Save landmarks", "Landmarks (*.json)", self.save_landmarks))
        self.save_placement_action = menu.addAction("Save placement…", lambda: self._save_dialog(
            "Save placement", "Placement (*.json)", self.save_placement))
        self.load_placement_action = menu.addAction("Load placement…", self._load_placement_dialog)
        placement = QToolButton()
        placement.setText("Placement")
        placement.setMenu(menu)
        placement.setPopupMode(QToolButton.ToolButtonPopupMode.InstantPopup)
        second.addWidget(placement)
        row.addStretch(1)
        self.undo_button = QToolButton()
        self.undo_button.setText("Undo")
        self.undo_button.clicked.connect(self.editor.undo.undo)
        self.redo_button = QToolButton()
        self.redo_button.setText("Redo")
        self.redo_button.clicked.connect(self.editor.undo.redo)
        self.editor.undo.undoTextChanged.connect(lambda t: self.undo_button.setToolTip(f"Undo {t}" if t else ""))
        self.editor.undo.redoTextChanged.connect(lambda t: self.redo_button.setToolTip(f"Redo {t}" if t else ""))
        row.addWidget(self.undo_button)
        row.addWidget(self.redo_button)
        rows = QVBoxLayout()
        rows.addLayout(row)
        rows.addLayout(second)
        return rows

    # ---- actions -------------------------------------------------------------------

    def load(self, landmarks: dict | None = None) -> bool:
        """Load the source face in a worker and show it with the template placed on it
        (`landmarks` {name: point} instead of the landmarks file: an ellipsoid re-parametrization)."""
        try:
            ref = self.face_form.face_ref()
        except ValueError as exc:
            self.error.emit("Extraction", str(exc))
            return False
        path = ref["path"]
        marks = landmarks if landmarks else ref.get("landmarks")
        options = face_load_options(ref, Path(path).name)
        strength = float(self.strength.value())

        bare_ok = marks is None and self.kind.currentText() == MESH and options.get("uv") != "own"

        def work(say: Say):
            say(0.1, f"loading {Path(path).name}")
            if bare_ok:  # a mesh without UVs (or to go over the ellipsoid) and no landmarks yet
                mesh = load_mesh(path)
                if options.get("uv") == "ellipsoid" or mesh_uv(mesh) is None:
                    return surface_mesh(mesh)
            if options.get("texture") and is_grey_image(options["texture"]):
                options["displacement"] = strength  # a grey texture is a displacement map
            return load_face(path, marks, **options)

        editing = self.face is not None or self.editor.surface is not None
        done = self.editor.reparametrized if landmarks and editing else self._loaded
        return self._run(work, done, f"{'re-parametrize' if landmarks else 'load'} {Path(path).name}")

    def params(self) -> profiles.ExtractionParams:
        """The parameters as set in the panel (raises ValueError with a one-line reason)."""
        try:
            sigmas = tuple(float(x) for x in self.sigmas.text().replace(";", ",").split(",") if x.strip())
        except ValueError:
            raise ValueError(f"scales σ must be numbers separated by commas, not '{self.sigmas.text()}'") from None
        if not sigmas or any(not s > 0 for s in sigmas) or any(b <= a for a, b in zip(sigmas, sigmas[1:])):
            raise ValueError(f"scales σ must be positive and increasing, not '{self.sigmas.text()}'")
        try:
            epsilon = float(self.epsilon.text())
        except ValueError:
            raise ValueError(f"ε must be a number, not '{self.epsilon.text()}'") from None
        if not epsilon >= 0:
            raise ValueError(f"ε must be ≥ 0, not {epsilon:g}")
        return profiles.ExtractionParams(sigmas, epsilon, float(self.max_length.value()))

    def extract(self) -> bool:
        """Extract the loaded face's statistics in a worker and store them as the target entry."""
        uri = self.target.text().strip()
        face = self.face
        if face is None:
            self.error.emit("Extraction", "load a source face first")
            return False
        missing = self.editor.missing
        if self.editor.marks and missing:
            self.error.emit("Extraction", f"{8 - len(missing)} of 8 landmarks are set (missing: {', '.join(missing)});"
                            " set the rest to place the template, or Clear landmarks")
            return False
        if not self.editor.marks and face.placement.fit_info.get("method") == "identity" and \
                not self._confirm_canonical():
            return False
        folded = face.placement.non_convex_cells()
        if folded.size:
            self.error.emit("Extraction", f"{folded.size} template cell(s) are folded or not convex (red on the map);"
                            " drag their vertices back or undo")
            return False
        try:
            params = self.params()
            store, name = registry.split_entry_uri(uri)
            if name in registry.open_store(store).list():
                raise StoreError(f"{uri} exists already; choose another name")
        except (StoreError, OSError, ValueError) as exc:
            self.error.emit("Extraction", str(exc))
            return False
        source = dict(getattr(face, "source", {}) or {})
        marks = {n: [float(x) for x in p] for n, p in (face.landmarks_uv or {}).items()}
        extra = {**face.params, **({"landmarks_uv": marks} if marks else {})}
        if face.placement.fit_info.get("edited"):
            extra["placement_edited"] = True

        def work(say: Say):
            stats = profiles.extract_statistics(face.normals, face.mask, face.placement, params,
                                                progress=lambda f, m: say(SAVE_AT * f, m), source=source,
                                                description=f"extracted from {source.get('file', 'a face')}",
                                                extra_params=extra)
            say(SAVE_AT, f"saving {uri}")
            registry.put_entry(uri, stats)
            return stats

        return self._run(work, lambda stats: self._extracted(stats, uri), f"extract {name}")

    def inspect(self) -> bool:
        """Compute the Fig. 7 view of the chosen scale in a worker and show it."""
        face = self.face
        if face is None:
            self.error.emit("Extraction", "load a source face first")
            return False
        try:
            params = self.params()
        except ValueError as exc:
            self.error.emit("Extraction", str(exc))
            return False
        scale = min(self.scale.value(), len(params.sigmas_at_1024)) - 1
        sigmas, max_len = params.sigmas_px(face.size), params.max_length_px(face.size)

        def work(say: Say):
            say(0.1, f"scale {scale + 1}: detail maps, center-lines and boundaries")
            return previews.scale_inspection(face.normals, face.mask, sigmas, max_len, scale)

        return self._run(work, self._inspected, f"inspect scale {scale + 1}")

    def set_tool(self, tool: str) -> None:
        """Navigate, pick landmarks or drag template vertices on the map."""
        self.editor.set_tool(tool)
        self.clicks3d.set_armed(tool == "landmarks")
        button = self.tools.button(TOOLS.index(tool))
        if not button.isChecked():
            button.setChecked(True)
        if tool == "landmarks" and self.editor.missing:
            self.editor.select(self.editor.missing[0])
        self._update_marks()

    def save_landmarks(self, path: str | Path) -> bool:
        """Write the landmarks as a SPEC §12 JSON file (atomically) in the source's coordinates
        (photo [u, v], 3D points over the ellipsoid); it becomes the panel's landmarks file."""
        if self.face is None:
            self.error.emit("Save landmarks", "load a source face first")
            return False
        try:
            write_landmarks(path, source_landmarks(self.face, self.editor.marks))
        except (ValueError, OSError) as exc:
            self.error.emit("Save landmarks", f"{Path(path).name}: {exc}")
            return False
        self.landmarks.setText(str(path))
        self._say(f"landmarks saved to {Path(path).name}")
        return True

    def save_placement(self, path: str | Path) -> bool:
        """Write the template placement (with dragged vertices) as a JSON file, atomically."""
        if self.face is None:
            self.error.emit("Save placement", "load a source face first")
            return False
        try:
            save_placement(self.face.placement, path)
        except (ValueError, OSError) as exc:
            self.error.emit("Save placement", f"{Path(path).name}: {exc}")
            return False
        self._say(f"placement saved to {Path(path).name}")
        return True

    def load_placement(self, path: str | Path) -> bool:
        """Use a placement JSON file for the loaded face (one undo step)."""
        if self.face is None:
            self.error.emit("Load placement", "load a source face first")
            return False
        try:
            placement = load_placement(path, self.face.placement.template)
        except (ValueError, OSError) as exc:
            self.error.emit("Load placement", str(exc) if Path(path).name in str(exc) else f"{Path(path).name}: {exc}")
            return False
        self.editor.set_placement(placement, f"Load placement {Path(path).name}")
        return True

    def _confirm_canonical(self) -> bool:
        """Without landmarks the template sits in its canonical frame: right only for a map already
        in that frame, so the user confirms (automation proceeds with a note)."""
        if env_flag("WRINKLES_NO_DIALOGS"):
            self._say("no landmarks: extracting with the template in its canonical frame")
            return True
        answer = QMessageBox.question(self, "Extract without landmarks?",
                                      "No landmarks are set, so the template sits in its canonical frame; the "
                                      "regions are right only if the face already lies in that frame.\n\n"
                                      "Extract anyway? (Pick landmarks places the template on the face.)")
        return answer == QMessageBox.StandardButton.Yes

    def face_ref(self) -> dict[str, Any]:
        """The project face reference of the loaded face as placed here: the source and its options,
        the landmarks inline (in the source's coordinates) and a hand-edited placement."""
        face = self.face
        if face is None:
            raise ValueError("load a source face first")
        ref = self.face_form.face_ref()
        strength = self.face_form.texture_strength()
        if strength is not None:
            ref["displacement"] = strength
        ref["size"] = face.size
        if "uv_orientation" in face.params:  # as found on loading: the project re-opens the same way
            ref["flip_v"] = bool(face.params["flip_v"])
            if face.params.get("flip_u"):
                ref["flip_u"] = True
        if not self.editor.missing:
            ref["landmarks"] = {n: [float(x) for x in p]
                                for n, p in source_landmarks(face, self.editor.marks).items()}
        if face.placement.fit_info.get("edited") or face.placement.fit_info.get("method") == "loaded":
            ref["placement"] = placement_to_dict(face.placement)
        return ref

    def draw_here(self) -> bool:
        """Open the loaded face for drawing through the window's `open_face` (False if it did not:
        no face, or the user kept the current drawing)."""
        try:
            ref = self.face_ref()
        except (ValueError, OSError) as exc:
            self.error.emit("Draw on this face", str(exc))
            return False
        return self.open_face is not None and self.open_face(ref)

    def stop(self) -> None:
        """Cancel and wait for the running job and free the 3D view's GL resources (closing the window)."""
        self.bar.stop()
        self.view3d.release_gl()

    # ---- results -------------------------------------------------------------------

    def _run(self, work, on_done, what: str) -> bool:
        started = self.bar.run(work, on_done, what)
        self._enable()
        return started

    def _loaded(self, face) -> None:
        if isinstance(face, facemaps.MeshData):
            self._surface_loaded(face)
            return
        self._show_maps(face, frame=True)
        if face.mesh is None:
            self.show_view("2d")
        self.editor.set_face(face)
        if not face.landmarks_uv:
            self._say("no landmarks: the template sits in its canonical frame — pick the eight landmarks "
                      "(Pick landmarks) to place it")
        elif face.params.get("uv_orientation", {}).get("note"):
            self._say(f"{Path(self.face_form.source.text().strip()).name}: {face.params['uv_orientation']['note']}")

    def _show_maps(self, face, frame: bool = False) -> None:
        """Show `face`'s maps in the 2D view and its mesh in 3D (None: the bare mesh being picked on);
        `frame` points the 3D camera at the face (a new source, not an edit)."""
        self._shown = face
        if face is None:
            mesh = self.editor.surface
            self.view3d.set_mesh(mesh.vertices, mesh.faces, mesh.uv, *surface_frames(mesh),
                                 coverage=np.zeros(len(mesh.vertices)))  # no maps yet: points, not UVs
            self.view3d.set_maps(FLAT_MAP, FLAT_MAP)
            if frame:
                self.view3d.frame_face(*surface_view(mesh))
            self.view_buttons.button(1).setEnabled(True)
            self.view_buttons.button(0).setEnabled(False)
            self.show_view("3d")
            return
        self.view.set_map(face.normals)
        self.view.notice.setText("approximate face (photo)" if face.approximate else "")
        if face.mesh is not None:
            coverage = vertex_coverage(face)
            self.view3d.set_mesh(face.mesh.vertices, face.mesh.faces, face.mesh.uv,
                                 *vertex_frames(face, coverage), coverage=coverage)
            self.view3d.set_maps(face.normals, face.normals)
            if frame:
                self.view3d.frame_face(*face_view(face))
        self.view_buttons.button(0).setEnabled(True)
        self.view_buttons.button(1).setEnabled(face.mesh is not None)

    def _surface_loaded(self, mesh) -> None:
        """A mesh without UVs and landmarks: shown in 3D to pick its landmarks on the surface."""
        self.editor.set_surface(mesh)
        self._show_maps(None, frame=True)
        self.set_tool("landmarks")
        self.info.setText(f"bare mesh · {len(mesh.vertices)} vertices · no UVs or landmarks yet")
        self._say(f"no UVs or landmarks: click the eight landmarks on the mesh, {LANDMARK_NAMES[0]} first "
                  "(right-drag orbits)")

    def show_view(self, which: str) -> None:
        """The 2D map ("2d") or the mesh in 3D ("3d") below the tools."""
        index = 1 if which == "3d" else 0
        self.views.setCurrentIndex(index)
        button = self.view_buttons.button(index)
        if not button.isChecked():
            button.setChecked(True)
        if index == 1:
            self.markers.refresh()
        else:
            self.view.refresh()

    def _face_changed(self, face) -> None:
        shown = self._shown
        if face is not shown and (face is None or shown is None or face.normals is not shown.normals):
            self._show_maps(face)  # other maps: a re-parametrization, or undoing one
        if face is None:  # landmarks being picked on a bare mesh
            self._update_marks()
            self._enable()
            return
        self._shown = face
        placement = face.placement
        how = placement.fit_info.get("method", "")
        self.info.setText(f"{face.size}×{face.size} {getattr(face, 'kind', '')} · template {placement.template.id}"
                          f" · placed by {'hand' if placement.fit_info.get('edited') else how}"
                          + (" · APPROXIMATE (photo)" if face.approximate else ""))
        self._update_marks()
        self._enable()

    def _update_marks(self) -> None:
        self.mark_choice.blockSignals(True)
        for row, name in enumerate(LANDMARK_NAMES):
            point = self.editor.marks.get(name)
            coords = "" if point is None else ", ".join(f"{x:.3f}" for x in point)
            self.mark_choice.setItemText(row, f"✓ {name}  ({coords})" if point is not None else f"○ {name}  not set")
        self.mark_choice.setCurrentIndex(LANDMARK_NAMES.index(self.editor.selected))
        self.mark_choice.blockSignals(False)

    def _mark_chosen(self, row: int) -> None:
        if row >= 0:
            self.editor.select(LANDMARK_NAMES[row])

    def _reparametrize(self, points: dict) -> None:
        self._say("re-parametrizing the mesh over the ellipsoid fitted to the landmarks")
        self.load(landmarks={n: [float(x) for x in p] for n, p in points.items()})

    def _inspected(self, rgb) -> None:
        self.view.set_picture(rgb)
        self.editor.redraw()

    def _extracted(self, stats, uri: str) -> None:
        self.library.open_store(registry.split_entry_uri(uri)[0])
        self.library.select(uri)
        self.extracted.emit(stats, uri)

    def _say(self, message: str) -> None:
        self.bar.message.setText(message)

    def _sigmas_edited(self) -> None:
        try:
            self.scale.setRange(1, len(self.params().sigmas_at_1024))
        except ValueError as exc:
            self.error.emit("Extraction parameters", str(exc))

    def _history_changed(self, _index: int) -> None:
        if shiboken6.isValid(self.editor.undo):  # not while the stack is being destroyed
            self._enable()

    def _enable(self) -> None:
        idle, loaded = not self.bar.busy, self.face is not None
        self.load_button.setEnabled(idle)
        self.extract_button.setEnabled(idle and loaded)
        self.draw_button.setEnabled(idle and loaded)
        self.inspect_button.setEnabled(idle and loaded)
        for action in (self.replace_action, self.clear_action, self.save_marks_action, self.save_placement_action,
                       self.load_placement_action):
            action.setEnabled(idle and loaded)
        self.clear_action.setEnabled(idle and (loaded or self.editor.surface is not None))
        self.undo_button.setEnabled(idle and self.editor.undo.canUndo())
        self.redo_button.setEnabled(idle and self.editor.undo.canRedo())

    def _save_dialog(self, title: str, filters: str, save: Callable[[str], bool]) -> None:
        path, _ = QFileDialog.getSaveFileName(self, title, "", filters)
        if path:
            save(path)

    def _load_placement_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Load placement", "", "Placement (*.json)")
        if path:
            self.load_placement(path)
