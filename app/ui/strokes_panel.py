"""The Strokes dock: list, select, hide, delete, per-stroke gain, global gain, brush settings,
pressure curve."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QDoubleSpinBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from app.engine.strokes import IDENTITY_CURVE, PressureCurve
from app.ui.curve_editor import CurveEditor

GAIN_STEPS = 400
GAIN_MAX = 4.0
"""The global gain slider runs from 0 to GAIN_MAX (1: the example's own strength)."""


def _slider(maximum: int, value: int) -> QSlider:
    s = QSlider(Qt.Orientation.Horizontal)
    s.setRange(0, maximum)
    s.setValue(value)
    return s


class StrokesPanel(QWidget):
    """Edits go through the session (undoable); the panel re-reads the session when it changes."""

    brush_changed = Signal()  # smoothing, spacing, thickness or mirror moved (persisted by the window)

    def __init__(self, pen_input, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.pen = pen_input
        self.session = None
        self._syncing = False
        layout = QVBoxLayout(self)

        brush = QGroupBox("Brush")
        form = QFormLayout(brush)
        self.thickness = _slider(100, 50)
        self.thickness.setToolTip("Pressure used when drawing with a mouse (a pen uses its own pressure)")
        self.smoothing = _slider(95, 50)
        self.smoothing.setToolTip("Stabilizer: how strongly pen jitter is smoothed")
        self.spacing = QDoubleSpinBox()
        self.spacing.setRange(0.0, 20.0)
        self.spacing.setSingleStep(0.5)
        self.spacing.setSuffix(" px")
        self.spacing.setValue(1.0)
        self.spacing.setToolTip("Smallest distance between stroke points, in texels of the map")
        self.mirror = QCheckBox("Mirror about the face's midline")
        self.taper_start, self.taper_end = QDoubleSpinBox(), QDoubleSpinBox()
        taper = QHBoxLayout()
        for box, where in ((self.taper_start, "start"), (self.taper_end, "end")):
            box.setRange(0.0, 300.0)
            box.setSingleStep(5.0)
            box.setSuffix(" px")
            box.setPrefix(f"{where} ")
            box.setToolTip(f"Extra fade-in/out at the {where} of each new stroke, in pixels of a 1024 map "
                           "(every wrinkle already fades over a length tied to its scale)")
            taper.addWidget(box)
        self.curve = CurveEditor()
        self.curve_reset = QPushButton("Linear")
        self.curve_reset.setToolTip("Reset the pressure curve to linear")
        form.addRow("Mouse thickness", self.thickness)
        form.addRow("Smoothing", self.smoothing)
        form.addRow("Spacing", self.spacing)
        form.addRow("Taper", taper)
        form.addRow(self.mirror)
        form.addRow("Pressure curve", self.curve_reset)
        form.addRow(self.curve)
        layout.addWidget(brush)

        strokes = QGroupBox("Strokes")
        box = QVBoxLayout(strokes)
        self.list = QListWidget()
        self.list.setSelectionMode(QListWidget.SelectionMode.ExtendedSelection)
        box.addWidget(self.list)
        row = QHBoxLayout()
        self.stroke_gain = QDoubleSpinBox()
        self.stroke_gain.setRange(0.0, 10.0)
        self.stroke_gain.setSingleStep(0.1)
        self.stroke_gain.setPrefix("gain ")
        self.stroke_gain.setEnabled(False)
        self.delete_button = QPushButton("Delete")
        self.delete_button.setEnabled(False)
        row.addWidget(self.stroke_gain)
        row.addWidget(self.delete_button)
        box.addLayout(row)
        global_row = QHBoxLayout()
        self.gain = _slider(GAIN_STEPS, round(GAIN_STEPS / GAIN_MAX))
        self.gain_label = QLabel()
        global_row.addWidget(QLabel("Global gain"))
        global_row.addWidget(self.gain, 1)
        global_row.addWidget(self.gain_label)
        box.addLayout(global_row)
        layout.addWidget(strokes, 1)

        self.thickness.valueChanged.connect(self._brush_moved)
        self.smoothing.valueChanged.connect(self._brush_moved)
        self.spacing.valueChanged.connect(self._brush_moved)
        self.mirror.toggled.connect(self._brush_moved)
        self.taper_start.valueChanged.connect(self._brush_moved)
        self.taper_end.valueChanged.connect(self._brush_moved)
        self.list.itemChanged.connect(self._visibility_toggled)
        self.list.itemSelectionChanged.connect(self._selection_changed)
        self.delete_button.clicked.connect(self.delete_selected)
        self.stroke_gain.editingFinished.connect(self._stroke_gain_edited)
        self.gain.valueChanged.connect(self._gain_moved)
        self.curve.edited.connect(lambda points: self.session.set_curve(PressureCurve(points)))
        self.curve_reset.clicked.connect(lambda: self.session.set_curve(IDENTITY_CURVE))
        self.setEnabled(False)

    # ---- binding -------------------------------------------------------------------

    def set_session(self, session) -> None:
        self.session = session
        session.strokes_changed.connect(self.refresh)
        self._brush_moved()
        self.setEnabled(True)
        self.refresh()

    def brush_settings(self) -> dict:
        return {"mouse_pressure": self.thickness.value() / 100.0, "smoothing": self.smoothing.value() / 100.0,
                "spacing_px": self.spacing.value(), "mirror": self.mirror.isChecked(),
                "taper_start_px": self.taper_start.value(), "taper_end_px": self.taper_end.value()}

    def apply_brush_settings(self, values: dict) -> None:
        """Set the brush controls from saved settings (unknown or missing keys are left alone)."""
        if "mouse_pressure" in values:
            self.thickness.setValue(round(float(values["mouse_pressure"]) * 100))
        if "smoothing" in values:
            self.smoothing.setValue(round(float(values["smoothing"]) * 100))
        if "spacing_px" in values:
            self.spacing.setValue(float(values["spacing_px"]))
        if "mirror" in values:
            self.mirror.setChecked(str(values["mirror"]).lower() in {"1", "true"})
        for key, box in (("taper_start_px", self.taper_start), ("taper_end_px", self.taper_end)):
            if key in values:
                box.setValue(float(values[key]))

    def _brush_moved(self, *_args) -> None:
        values = self.brush_settings()
        self.pen.mouse_pressure = values["mouse_pressure"]
        if self.session is not None:
            self.session.smoothing = min(values["smoothing"], 0.95)
            self.session.spacing_px = values["spacing_px"]
            self.session.mirror = values["mirror"]
            self.session.taper = (values["taper_start_px"] / 1024.0, values["taper_end_px"] / 1024.0)
        self.brush_changed.emit()

    # ---- list ----------------------------------------------------------------------

    def refresh(self) -> None:
        """Rebuild the list from the session, keeping the selection."""
        selected = set(self.selected_ids())
        self._syncing = True
        self.list.clear()
        for number, stroke in enumerate(self.session.strokes, start=1):
            mirror = " ⇋" if stroke.mirror else ""
            item = QListWidgetItem(f"Stroke {number}{mirror}  ·  {len(stroke.points)} points  ·  gain {stroke.gain:.2f}")
            item.setData(Qt.ItemDataRole.UserRole, stroke.id)
            item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
            item.setCheckState(Qt.CheckState.Checked if stroke.visible else Qt.CheckState.Unchecked)
            item.setToolTip("Untick to hide the stroke")
            self.list.addItem(item)
            item.setSelected(stroke.id in selected)
        gain = self.session.synth.gain
        self.gain.setValue(round(min(gain, GAIN_MAX) / GAIN_MAX * GAIN_STEPS))
        self.gain_label.setText(f"{gain:.1f}")
        self.curve.set_curve(self.session.synth.curve)
        self._syncing = False
        self._selection_changed()

    def selected_ids(self) -> list[str]:
        return [item.data(Qt.ItemDataRole.UserRole) for item in self.list.selectedItems()]

    def _selection_changed(self) -> None:
        ids = self.selected_ids()
        self.delete_button.setEnabled(bool(ids))
        self.stroke_gain.setEnabled(len(ids) == 1)
        if len(ids) == 1:
            self.stroke_gain.blockSignals(True)
            self.stroke_gain.setValue(self.session.stroke(ids[0]).gain)
            self.stroke_gain.blockSignals(False)

    def _visibility_toggled(self, item: QListWidgetItem) -> None:
        if not self._syncing:
            visible = item.checkState() == Qt.CheckState.Checked
            self.session.set_brush(item.data(Qt.ItemDataRole.UserRole), visible=visible)

    def _stroke_gain_edited(self) -> None:
        ids = self.selected_ids()
        if len(ids) == 1:
            self.session.set_brush(ids[0], gain=float(self.stroke_gain.value()))

    def delete_selected(self) -> None:
        self.session.delete(self.selected_ids())

    def _gain_moved(self, value: int) -> None:
        if not self._syncing and self.session is not None:
            gain = value / GAIN_STEPS * GAIN_MAX
            self.gain_label.setText(f"{gain:.1f}")
            self.session.set_gain(gain)
