"""The extraction dock (paper §4, Fig. 5/7; SPEC §8): load an example face (normal map,
displacement image with a strength, mesh or photo) with its landmarks, see the template placed on
it, extract its statistics in a worker into a store entry `STORE#NAME`, and inspect one scale as
Θ_s with center-lines (red) and boundaries (blue).

A cancelled extraction writes nothing: the entry is stored (atomically) only after the last
progress report.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from app.engine import facemaps, previews, profiles
from app.ui.job_bar import JobBar
from app.ui.map_view import MapView
from stats_library import registry
from stats_library.errors import StoreError

KINDS = ("Normal map", "Displacement image", "Mesh", "Photo (approximate)")
SIZES = (256, 512, 1024)
SAVE_AT = 0.97

Say = Callable[[float, str], None]


def _path_row(edit: QLineEdit, browse: Callable[[], None]) -> QHBoxLayout:
    row = QHBoxLayout()
    button = QPushButton("…")
    button.setMaximumWidth(32)
    button.clicked.connect(browse)
    row.addWidget(edit, 1)
    row.addWidget(button)
    return row


class ExtractionPanel(QWidget):
    """Source, landmarks, size and target entry; Load, Extract, Inspect share one `JobBar`."""

    extracted = Signal(object, str)  # the stored statistics and its URI
    error = Signal(str, str)

    def __init__(self, library, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.library = library
        self.face: Any = None
        self.params = profiles.ExtractionParams()
        self.source = QLineEdit()
        self.source.setPlaceholderText("normal map, displacement image, mesh or photo")
        self.kind = QComboBox()
        self.kind.addItems(list(KINDS))
        self.strength = QDoubleSpinBox()
        self.strength.setRange(0.01, 1000.0)
        self.strength.setValue(8.0)
        self.strength.setSuffix(" px")
        self.strength.setToolTip("Displacement image: height in pixels of the full grey range")
        self.landmarks = QLineEdit()
        self.landmarks.setPlaceholderText("landmarks JSON (optional for maps: default placement)")
        self.size = QComboBox()
        for n in SIZES:
            self.size.addItem(str(n), n)
        self.size.setCurrentIndex(SIZES.index(512))
        self.target = QLineEdit()
        self.target.setPlaceholderText("STORE#NAME, e.g. h5:~/wrinkles.h5#my_face")
        form = QFormLayout()
        form.addRow("Source", _path_row(self.source, self._browse_source))
        form.addRow("Kind", self.kind)
        form.addRow("Strength", self.strength)
        form.addRow("Landmarks", _path_row(self.landmarks, self._browse_landmarks))
        form.addRow("Size", self.size)
        form.addRow("Save as", self.target)
        self.load_button = QPushButton("Load && place template")
        self.load_button.clicked.connect(self.load)
        self.extract_button = QPushButton("Extract")
        self.extract_button.setToolTip("Extract the statistics and store them as the entry 'Save as'")
        self.extract_button.clicked.connect(self.extract)
        buttons = QHBoxLayout()
        buttons.addWidget(self.load_button)
        buttons.addWidget(self.extract_button)
        self.scale = QSpinBox()
        self.scale.setRange(1, len(self.params.sigmas_at_1024))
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
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(buttons)
        layout.addLayout(inspect)
        layout.addWidget(self.bar)
        layout.addWidget(self.info)
        layout.addWidget(self.view, 1)
        self.kind.currentIndexChanged.connect(lambda _i: self._enable())
        self._enable()

    # ---- actions -------------------------------------------------------------------

    def load(self) -> bool:
        """Load the source face in a worker and show it with the template placed on it."""
        path, marks = self.source.text().strip(), self.landmarks.text().strip() or None
        if not path:
            self.error.emit("Extraction", "choose a source file first")
            return False
        kind, size = self.kind.currentText(), int(self.size.currentData())
        strength = self.strength.value() if kind == KINDS[1] else None

        def work(say: Say):
            say(0.1, f"loading {Path(path).name}")
            return facemaps.load_face(path, marks, size=size, displacement=strength, photo=kind == KINDS[3])

        return self._run(work, self._loaded, f"load {Path(path).name}")

    def extract(self) -> bool:
        """Extract the loaded face's statistics in a worker and store them as the target entry."""
        uri = self.target.text().strip()
        if self.face is None:
            self.error.emit("Extraction", "load a source face first")
            return False
        try:
            store, name = registry.split_entry_uri(uri)
            if name in registry.open_store(store).list():
                raise StoreError(f"{uri} exists already; choose another name")
        except (StoreError, OSError) as exc:
            self.error.emit("Extraction", str(exc))
            return False
        face, params = self.face, self.params
        source = dict(getattr(face, "source", {}) or {})

        def work(say: Say):
            stats = profiles.extract_statistics(face.normals, face.mask, face.placement, params,
                                                progress=lambda f, m: say(SAVE_AT * f, m), source=source,
                                                description=f"extracted from {source.get('file', 'a face')}")
            say(SAVE_AT, f"saving {uri}")
            registry.put_entry(uri, stats)
            return stats

        return self._run(work, lambda stats: self._extracted(stats, uri), f"extract {name}")

    def inspect(self) -> bool:
        """Compute the Fig. 7 view of the chosen scale in a worker and show it."""
        if self.face is None:
            self.error.emit("Extraction", "load a source face first")
            return False
        face, scale = self.face, self.scale.value() - 1
        sigmas, max_len = self.params.sigmas_px(face.size), self.params.max_length_px(face.size)

        def work(say: Say):
            say(0.1, f"scale {scale + 1}: detail maps, center-lines and boundaries")
            return previews.scale_inspection(face.normals, face.mask, sigmas, max_len, scale)

        return self._run(work, self._inspected, f"inspect scale {scale + 1}")

    def stop(self) -> None:
        self.bar.stop()

    # ---- results -------------------------------------------------------------------

    def _run(self, work, on_done, what: str) -> bool:
        started = self.bar.run(work, on_done, what)
        self._enable()
        return started

    def _loaded(self, face) -> None:
        self.face = face
        self.view.set_map(face.normals)
        self.view.set_template(face.placement.vertices)
        self.view.notice.setText("approximate face (photo)" if face.approximate else "")
        self.info.setText(f"{face.size}×{face.size} {getattr(face, 'kind', '')} · template "
                          f"{face.placement.template.id}" + (" · APPROXIMATE (photo)" if face.approximate else ""))

    def _inspected(self, rgb) -> None:
        self.view.set_picture(rgb)
        self.view.set_template(self.face.placement.vertices)

    def _extracted(self, stats, uri: str) -> None:
        self.library.open_store(registry.split_entry_uri(uri)[0])
        self.library.select(uri)
        self.extracted.emit(stats, uri)

    def _enable(self) -> None:
        idle = not self.bar.busy
        self.load_button.setEnabled(idle)
        self.extract_button.setEnabled(idle and self.face is not None)
        self.inspect_button.setEnabled(idle and self.face is not None)
        self.strength.setEnabled(self.kind.currentText() == KINDS[1])

    def _browse_source(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Example face", "", "Faces (*.png *.jpg *.jpeg *.exr *.obj *.ply "
                                              "*.stl *.off *.glb *.gltf *.h5);;All files (*)")
        if path:
            self.source.setText(path)

    def _browse_landmarks(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Landmarks", "", "Landmarks (*.json)")
        if path:
            self.landmarks.setText(path)
