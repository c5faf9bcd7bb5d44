"""Choosing a face file and how to read it (SPEC §12 FACE and its options), shared by the
extraction dock and *File › Open face…*: source, kind, strength, size, the mesh options
(detail texture, UV mode, which way v runs) and the landmarks file. `face_ref()` is the project's face
reference; `loader.face_load_options` turns it into `facemaps.load_face` keywords.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.engine import conventions
from app.engine.faces import guess_image_kind, is_grey_image
from app.engine.meshes import MESH_SUFFIXES

KINDS = ("Normal map", "Displacement image", "Mesh", "Photo (approximate)")
NORMAL_MAP, DISPLACEMENT, MESH, PHOTO = KINDS
SIZES = (256, 512, 1024, 2048)
FACE_FILTER = "Faces (*.png *.jpg *.jpeg *.exr *.obj *.ply *.stl *.off *.glb *.gltf *.h5);;All files (*)"
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".exr"}
IMAGE_KINDS = {"normal-map": NORMAL_MAP, "displacement": DISPLACEMENT, "photo": PHOTO}


def path_row(edit: QLineEdit, browse: Callable[[], None]) -> QHBoxLayout:
    """A path field with a "…" browse button."""
    row = QHBoxLayout()
    button = QPushButton("…")
    button.setMaximumWidth(32)
    button.clicked.connect(browse)
    row.addWidget(edit, 1)
    row.addWidget(button)
    return row


class FaceSourceForm(QWidget):
    """The fields of one face source; `changed` when any of them changes, `problem(message)` when
    a chosen file cannot be read (one line naming it)."""

    changed = Signal()
    problem = Signal(str)

    def __init__(self, size: int = conventions.DEFAULT_SIZE, sizes: tuple[int, ...] = SIZES, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.source = QLineEdit()
        self.source.setPlaceholderText("normal map, displacement image, mesh, photo or face-maps file")
        self.kind = QComboBox()
        self.kind.addItems(list(KINDS))
        self.strength = QDoubleSpinBox()
        self.strength.setRange(0.01, 1000.0)
        self.strength.setValue(conventions.DEFAULT_STRENGTH_PX)
        self.strength.setSuffix(" px")
        self.strength.setToolTip("Displacement image or grey mesh texture: height in pixels of the full grey range")
        self.size = QComboBox()
        for n in sizes:
            self.size.addItem(str(n), n)
        self.size.setCurrentIndex(max(self.size.findData(size), 0))
        self.texture = QLineEdit()
        self.texture.setPlaceholderText("detail texture in the mesh's UVs (normal or displacement map; optional)")
        self.uv_mode = QComboBox()
        for label, mode in (("UV: auto", None), ("UV: own", "own"), ("UV: ellipsoid", "ellipsoid")):
            self.uv_mode.addItem(label, mode)
        self.uv_mode.setToolTip("The mesh's own UVs, or a parametrization over an ellipsoid fitted to the landmarks"
                                " (needs 3D landmarks); auto: own UVs when the mesh has them")
        self.flip_v = QComboBox()
        for label, flip in (("v: auto", None), ("v: as in file", False), ("v: flipped", True)):
            self.flip_v.addItem(label, flip)
        self.flip_v.setToolTip("Which way the mesh's v runs against its texture and [u, v] landmarks. Auto finds it "
                               "(the texture against the mesh's curvature, the landmarks against a face); the "
                               "other two set it (glTF read by trimesh often needs v flipped)")
        self.landmarks = QLineEdit()
        self.landmarks.setPlaceholderText("landmarks JSON ([u, v] for images, [x, y, z] or [u, v] for meshes)")
        kind = QHBoxLayout()
        kind.addWidget(self.kind, 2)
        kind.addWidget(QLabel("Strength"))
        kind.addWidget(self.strength, 1)
        kind.addWidget(QLabel("Size"))
        kind.addWidget(self.size)
        self.mesh_row = QWidget()
        mesh = QHBoxLayout(self.mesh_row)
        mesh.setContentsMargins(0, 0, 0, 0)
        mesh.addLayout(path_row(self.texture, self._browse_texture), 3)
        mesh.addWidget(self.uv_mode)
        mesh.addWidget(self.flip_v)
        self.form = QFormLayout(self)
        self.form.setContentsMargins(0, 0, 0, 0)
        self.form.addRow("Source", path_row(self.source, self._browse_source))
        self.form.addRow("Kind", kind)
        self.form.addRow("Mesh", self.mesh_row)
        self.form.addRow("Landmarks", path_row(self.landmarks, self._browse_landmarks))
        for signal in (self.source.textChanged, self.texture.textChanged, self.landmarks.textChanged):
            signal.connect(lambda _t: self._update())
        for signal in (self.kind.currentIndexChanged, self.size.currentIndexChanged, self.uv_mode.currentIndexChanged):
            signal.connect(lambda _i: self._update())
        self.strength.valueChanged.connect(lambda _v: self.changed.emit())
        self.flip_v.currentIndexChanged.connect(lambda _i: self.changed.emit())
        self.source.textChanged.connect(self._guess_kind)
        self._update()

    def face_ref(self) -> dict[str, Any]:
        """The face reference of a project (`{"path", "landmarks", "size", ...}`); raises ValueError
        with a one-line reason when the source is missing."""
        path = self.source.text().strip()
        if not path:
            raise ValueError("choose a face file first")
        kind = self.kind.currentText()
        ref: dict[str, Any] = {"path": path, "size": int(self.size.currentData())}
        if self.landmarks.text().strip():
            ref["landmarks"] = self.landmarks.text().strip()
        if kind == PHOTO:
            ref["photo"] = True
        elif kind == DISPLACEMENT:
            ref["displacement"] = float(self.strength.value())
        elif kind == MESH:
            texture = self.texture.text().strip()
            if texture:
                ref["texture"] = texture
            if self.uv_mode.currentData() is not None:
                ref["uv"] = self.uv_mode.currentData()
            if self.flip_v.currentData() is not None:
                ref["flip_v"] = bool(self.flip_v.currentData())
        return ref

    def texture_strength(self) -> float | None:
        """The strength for a grey mesh texture (a displacement map), if the texture is one."""
        ref = self.face_ref()
        if "texture" in ref and Path(ref["texture"]).is_file() and is_grey_image(ref["texture"]):
            return float(self.strength.value())
        return None

    def _update(self) -> None:
        mesh = self.kind.currentText() == MESH
        self.mesh_row.setVisible(mesh)
        self.form.setRowVisible(self.mesh_row, mesh)
        self.strength.setEnabled(self.kind.currentText() == DISPLACEMENT or (mesh and bool(self.texture.text().strip())))
        self.changed.emit()

    def _guess_kind(self, text: str) -> None:
        """Preset the kind for a newly chosen file: meshes by their suffix, images by a look at
        their colours (`facemaps.guess_image_kind`); the user can change it."""
        path = Path(text.strip())
        if path.suffix.lower() in MESH_SUFFIXES:
            self.kind.setCurrentText(MESH)
        elif path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
            try:
                kind = guess_image_kind(path)
            except (ValueError, OSError) as exc:  # not an image, over the pixel limit, unreadable
                self.problem.emit(str(exc))
                return
            self.kind.setCurrentText(IMAGE_KINDS[kind])

    def _browse_source(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Face", "", FACE_FILTER)
        if path:
            self.source.setText(path)

    def _browse_texture(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Detail texture", "", "Images (*.png *.jpg *.jpeg *.exr)")
        if path:
            self.texture.setText(path)

    def _browse_landmarks(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Landmarks", "", "Landmarks (*.json)")
        if path:
            self.landmarks.setText(path)


class OpenFaceDialog(QDialog):
    """*File › Open face…*: a face to draw on (a new, untitled project keeping the statistics)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Open face")
        self.form = FaceSourceForm(size=conventions.DEFAULT_SIZE, parent=self)
        self.message = QLabel("")
        self.message.setStyleSheet("color: #f0b050;")
        self.message.setWordWrap(True)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Open | QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self._accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(self.form)
        layout.addWidget(self.message)
        layout.addWidget(buttons)
        self.form.changed.connect(self.message.clear)
        self.form.problem.connect(self.message.setText)
        self.resize(640, 200)
        self.ref: dict[str, Any] | None = None

    def _accept(self) -> None:
        try:
            ref = self.form.face_ref()
            strength = self.form.texture_strength()
        except (ValueError, OSError) as exc:
            self.message.setText(str(exc))
            return
        if strength is not None:
            ref["displacement"] = strength
        if not Path(ref["path"]).is_file():
            self.message.setText(f"{ref['path']}: no such file")
            return
        self.ref = ref
        self.accept()
