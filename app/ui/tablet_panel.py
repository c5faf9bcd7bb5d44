"""The tablet test dock (SPEC §8): live pen pressure, tilt and pointer type from `PenInput`
events, so an artist can check the tablet driver before drawing."""

from __future__ import annotations

from PySide6.QtWidgets import QFormLayout, QLabel, QProgressBar, QWidget

PRESSURE_STEPS = 1000


class TabletPanel(QWidget):
    """Connect `show_sample` to every `PenInput.pen_sample`."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.samples = 0
        self.pressure = QProgressBar()
        self.pressure.setRange(0, PRESSURE_STEPS)
        self.pressure.setFormat("%p %")
        self.tilt = QLabel("—")
        self.pointer = QLabel("no pen event yet: touch the 3D or 2D view with the pen")
        self.pointer.setWordWrap(True)
        self.count = QLabel("0")
        form = QFormLayout(self)
        form.addRow("Pressure", self.pressure)
        form.addRow("Tilt x / y", self.tilt)
        form.addRow("Pointer", self.pointer)
        form.addRow("Events", self.count)

    def show_sample(self, pressure: float, x_tilt: float, y_tilt: float, pointer: str) -> None:
        """One tablet event's values."""
        self.samples += 1
        self.pressure.setValue(round(pressure * PRESSURE_STEPS))
        self.tilt.setText(f"{x_tilt:+.0f}° / {y_tilt:+.0f}°")
        self.pointer.setText(pointer + (" (erases)" if pointer == "Eraser" else ""))
        self.count.setText(str(self.samples))
