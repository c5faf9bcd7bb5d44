"""The export dialog (SPEC §7, issue 8 item 5): the current normal map (16-bit PNG or float EXR,
OpenGL or DirectX green), a displacement (`full` or `delta`, method lsq/dm11/fft; EXR or PNG +
sidecar) and the displaced mesh (OBJ/PLY/GLB, subdivided none/to texel density/K times), with
the maps' UV islands padded by a margin, written atomically by a worker with progress."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from app.engine import conventions, export, height
from app.ui.job_bar import JobBar

Say = Callable[[float, str], None]


def _combo(items: tuple[str, ...]) -> QComboBox:
    combo = QComboBox()
    combo.addItems(list(items))
    return combo


class ExportDialog(QDialog):
    """Options as SPEC §7; `export()` starts the worker; `exported(paths)` when all files are written."""

    exported = Signal(list)
    error = Signal(str, str)

    def __init__(self, session, folder: Path, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Export")
        self.session = session
        self.folder = QLineEdit(str(folder))
        self.base = QLineEdit("wrinkles")
        self.normal = QCheckBox("Normal map")
        self.normal.setChecked(True)
        self.normal_format = _combo(("png", "exr"))
        self.convention = _combo(("opengl", "directx"))
        self.height = QCheckBox("Displacement")
        self.height.setChecked(True)
        self.height_kind = _combo(("delta", "full"))
        self.height_kind.setToolTip("delta: what the strokes added; full: all detail of the map")
        self.method = _combo(height.METHODS)
        self.height_format = _combo(("exr", "png"))
        self.mesh = QCheckBox("Displaced mesh (by the displacement)")
        self.mesh.setChecked(session.face.mesh is not None)
        self.mesh.setEnabled(session.face.mesh is not None)
        self.mesh_format = _combo(export.MESH_FORMATS)
        self.subdivide = _combo(("texel", "none", "1", "2", "3"))
        self.subdivide.setToolTip("Split the mesh's triangles where the displacement varies: to about one vertex "
                                  "per texel of the map (texel), not at all (none), or that many times")
        self.margin = QSpinBox()
        self.margin.setRange(0, 1024)
        self.margin.setValue(conventions.margin_px(session.face.size))
        self.margin.setSuffix(" px")
        self.margin.setToolTip("Pad each UV island of the maps outwards by this many texels (their edge values; "
                               f"the flat normal beyond): {conventions.DEFAULT_MARGIN_PX} at N = "
                               f"{conventions.REFERENCE_SIZE}, scaled with N")
        browse = QPushButton("…")
        browse.setMaximumWidth(32)
        browse.clicked.connect(self._browse)
        folder_row = QHBoxLayout()
        folder_row.addWidget(self.folder, 1)
        folder_row.addWidget(browse)
        form = QFormLayout()
        form.addRow("Folder", folder_row)
        form.addRow("Name", self.base)
        form.addRow(self.normal, self._row(self.normal_format, self.convention))
        form.addRow(self.height, self._row(self.height_kind, self.method, self.height_format))
        form.addRow(self.mesh, self._row(self.mesh_format, self.subdivide))
        form.addRow("Margin", self.margin)
        self.bar = JobBar("Export")
        self.bar.error.connect(self.error)
        self.export_button = QPushButton("Export")
        self.export_button.clicked.connect(self.export)
        self.bar.finished.connect(lambda _ok: self.export_button.setEnabled(True))
        close = QPushButton("Close")
        close.clicked.connect(self.close)
        buttons = QHBoxLayout()
        buttons.addStretch(1)
        buttons.addWidget(self.export_button)
        buttons.addWidget(close)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(self.bar)
        layout.addLayout(buttons)

    @staticmethod
    def _row(*widgets: QWidget) -> QHBoxLayout:
        row = QHBoxLayout()
        for widget in widgets:
            row.addWidget(widget)
        return row

    def export(self) -> bool:
        """Write the chosen outputs in a worker (the arrays are copied first: drawing may go on)."""
        folder = Path(self.folder.text().strip()).expanduser()
        if not folder.is_dir():
            self.error.emit("Export", f"{folder}: no such folder")
            return False
        base = self.base.text().strip() or "wrinkles"
        synth, face = self.session.synth, self.session.face
        output, original, mask, texel = synth.output.copy(), synth.input.copy(), face.mask, face.texel_size
        mesh = face.mesh if self.mesh.isChecked() and face.mesh is not None else None
        units = "px" if face.mesh is None else "mesh units"
        normal = (self.normal_format.currentText(), self.convention.currentText()) if self.normal.isChecked() else None
        kind, method, fmt = self.height_kind.currentText(), self.method.currentText(), self.height_format.currentText()
        want_height = self.height.isChecked()
        mesh_format, subdivide = self.mesh_format.currentText(), self.subdivide.currentText()
        margin = self.margin.value()

        def work(say: Say) -> list[Path]:
            written: list[Path] = []
            if normal is not None:
                say(0.05, "normal map")
                written.append(export.write_normal_map(folder / f"{base}_normal.{normal[0]}", output, mask, normal[1],
                                                       margin))
            if want_height or mesh is not None:
                say(0.2, f"height ({kind}, {method})")
                h = (height.delta_height(output, original, mask, texel, method) if kind == "delta"
                     else height.integrate(output, mask, texel, method))
                if want_height:
                    say(0.6, "writing height")
                    written += export.write_height(folder / f"{base}_height_{kind}.{fmt}", h, units, mask,
                                                   {"method": method, "output": kind}, margin)
                if mesh is not None:
                    say(0.7, "displaced mesh")
                    moved = export.displaced_mesh(mesh.vertices, mesh.faces, mesh.uv, mesh.vertex_normals, h,
                                                  subdivide=subdivide, mask=mask)
                    say(0.85, f"writing {mesh_format.upper()}")
                    written += export.write_mesh(folder / f"{base}_displaced.{mesh_format}", moved, mesh_format)
            say(1.0, f"wrote {len(written)} file(s)")
            return written

        started = self.bar.run(work, lambda paths: self.exported.emit(list(paths)), f"export to {folder}")
        if started:
            self.export_button.setEnabled(False)
        return started

    def closeEvent(self, event: Any) -> None:
        self.bar.stop()
        super().closeEvent(event)

    def _browse(self) -> None:
        path = QFileDialog.getExistingDirectory(self, "Export folder", self.folder.text())
        if path:
            self.folder.setText(path)
