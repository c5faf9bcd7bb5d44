"""The main window's menu bar (File, Edit, View, Help) wired to the window's commands, and where
Edit ▸ Undo and Redo go: the extraction dock's placement history while the focus is in that dock,
else the drawing's."""

from __future__ import annotations

from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QApplication, QMainWindow


def add_action(window: QMainWindow, menu, text: str, slot, shortcut=None, checkable: bool = False,
               checked: bool = False) -> QAction:
    """An action of `window` in `menu`: `slot` gets `triggered`, or `toggled` when checkable."""
    action = QAction(text, window)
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


def build_menus(window: QMainWindow) -> None:
    """The menu bar; the actions the window reads later become its attributes (`undo_action`,
    `result_action`, `split_action`, `strokes_action`, `overlay_action`, `map_action`,
    `tablet_action`) and `recent_menu` is the File ▸ Open recent submenu."""
    bar = window.menuBar()
    file = bar.addMenu("&File")
    add_action(window, file, "&Open project…", window.open_dialog, QKeySequence.StandardKey.Open)
    add_action(window, file, "Open &face…", window.open_face_dialog, "Ctrl+Shift+O")
    window.recent_menu = file.addMenu("Open &recent")
    add_action(window, file, "&Save", window.save, QKeySequence.StandardKey.Save)
    add_action(window, file, "Save &as…", window.save_as, QKeySequence.StandardKey.SaveAs)
    file.addSeparator()
    add_action(window, file, "&Import stroke set…", window.import_dialog)
    add_action(window, file, "&Export stroke set…", window.export_dialog)
    add_action(window, file, "Export &maps and mesh…", window.open_export, "Ctrl+E")
    file.addSeparator()
    add_action(window, file, "&Quit", window.close, QKeySequence.StandardKey.Quit)

    edit = bar.addMenu("&Edit")
    window.undo_action = add_action(window, edit, "&Undo", lambda: undo(window), QKeySequence.StandardKey.Undo)
    window.redo_action = add_action(window, edit, "&Redo", lambda: redo(window), QKeySequence.StandardKey.Redo)
    edit.addSeparator()
    add_action(window, edit, "&Delete selected strokes", lambda: window.panel.delete_selected(),
               QKeySequence.StandardKey.Delete)

    view = bar.addMenu("&View")
    viewport = window.viewport
    window.result_action = add_action(window, view, "Show &wrinkles (result)", viewport.set_show_result, "Ctrl+T",
                                      checkable=True, checked=True)
    window.split_action = add_action(window, view, "&Split A/B view (original | result)", window._toggle_split,
                                     "Ctrl+D", checkable=True)
    window.strokes_action = add_action(window, view, "&Stroke overlay (colour = thickness)", window._show_strokes,
                                       "Ctrl+K", checkable=True, checked=True)
    window.overlay_action = add_action(window, view, "&Template overlay", window._toggle_overlay, "Ctrl+G",
                                       checkable=True)
    window.map_action = window.map_dock.toggleViewAction()
    window.map_action.setText("2D &map view")
    window.map_action.setShortcut(QKeySequence("Ctrl+M"))
    window.map_action.toggled.connect(window.map_dock.setVisible)  # setChecked() shows it too, not only a click
    view.addAction(window.map_action)
    view.addSeparator()
    add_action(window, view, "&Grazing light", lambda: viewport.set_light(100.0, 65.0), "Ctrl+1")
    add_action(window, view, "&Front light", lambda: viewport.set_light(90.0, 20.0), "Ctrl+2")
    add_action(window, view, "Reset &camera", viewport.reset_camera, "Ctrl+0")
    window.tablet_action = window.tablet_dock.toggleViewAction()
    window.tablet_action.setText("&Tablet test panel")
    view.addAction(window.tablet_action)
    help_menu = bar.addMenu("&Help")
    add_action(window, help_menu, "&Controls and workflow", window._show_controls, QKeySequence.StandardKey.HelpContents)
    help_menu.addAction(window.tablet_action)


def undo_stack(window: QMainWindow):
    """The extraction dock's placement history while focus is in that dock, else the drawing's."""
    focus = QApplication.focusWidget()
    if focus is not None and window.extraction.isAncestorOf(focus):
        return window.extraction.editor.undo
    return window.session.undo if window.session is not None else None


def undo(window: QMainWindow) -> None:
    stack = undo_stack(window)
    if stack is not None:
        stack.undo()


def redo(window: QMainWindow) -> None:
    stack = undo_stack(window)
    if stack is not None:
        stack.redo()
