"""The built-in help page (Help › Controls and workflow)."""

from __future__ import annotations

from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QTextBrowser,
    QVBoxLayout,
    QWidget,
)

HELP_HTML = """
<h2>Wrinkle Studio</h2>
<p>Sketch wrinkles on a face; statistics extracted from example faces shape them
(Kim et al., CGF 2015).</p>
<h3>Drawing</h3>
<ul>
<li>Pen or left mouse: draw a wrinkle — pressure sets its scale (mouse: the thickness setting).</li>
<li>Pen eraser end: erase the strokes under it.</li>
<li>2D map view (Ctrl+M): draw on the map; wheel zooms, right drag scales.</li>
<li>Strokes dock: select, hide, delete, pressure curve, smoothing, spacing, mirror.</li>
<li>Tablet test dock: live pressure and tilt — check the driver there first.</li>
</ul>
<h3>Camera and light</h3>
<ul>
<li>Right drag: orbit · Middle drag: pan · Wheel: zoom · Ctrl+0: reset.</li>
<li>Shift/Alt + left drag: move the light; Ctrl+1 grazing light (wrinkles read best), Ctrl+2 front.</li>
<li>Ctrl+D: split view original | result (drag the divider) · Ctrl+G: template overlay.</li>
</ul>
<h3>Statistics</h3>
<ul>
<li>Library dock: open stores by URI, preview entries as polar plots, “Use for drawing”.</li>
<li>Mixing dock: scale, blend and per-region mix; preview on the face, save as a new entry. In the
Mix tab, <i>Pick regions on face</i> gives the region under a click (3D view or 2D map) to the
<i>Assign</i> entry; the face is tinted by entry; Esc stops picking.</li>
<li>Extraction dock: load an example face (with a landmarks file or without), <i>Pick landmarks</i>
(click the eight points on the 2D map or, with <i>3D</i>, on the mesh — a scan without UVs starts
there; drag one on the map to move it), <i>Drag vertices</i> of the template (folded cells
turn red), Undo/Redo in the dock; inspect a scale (Θ, center-lines red, boundaries blue), extract
into STORE#NAME; <i>Draw on this face</i> opens it for drawing as placed. With focus in the dock,
Ctrl+Z undoes placement edits (elsewhere it undoes the drawing). Faces from photos are approximate.</li>
</ul>
<h3>Files</h3>
<ul>
<li>File › Open face… (Ctrl+Shift+O): draw on another face — mesh, normal map, displacement or photo —
with the same statistics; an unsaved drawing is offered for saving first.</li>
<li>File › Export stroke set / Import stroke set: strokes move to another face through template cells.</li>
<li>File › Export maps and mesh… (Ctrl+E): normal map (PNG16/EXR, OpenGL/DirectX), displacement
(full/delta), displaced mesh.</li>
<li>Projects autosave; after a crash the drawing is offered for recovery.</li>
</ul>
"""


def show_help(parent: QWidget) -> QDialog:
    """Open the help page (non-modal) and return it."""
    dialog = QDialog(parent)
    dialog.setWindowTitle("Wrinkle Studio — controls and workflow")
    text = QTextBrowser()
    text.setHtml(HELP_HTML)
    buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
    buttons.rejected.connect(dialog.close)
    layout = QVBoxLayout(dialog)
    layout.addWidget(text)
    layout.addWidget(buttons)
    dialog.resize(560, 560)
    dialog.show()
    return dialog
