"""Undo history of plain command objects, and plain change events (no Qt).

`History` follows the rules of Qt's `QUndoStack`, so a Qt adapter can stand in for one in the
UI: pushing runs the command and drops the undone commands above the current index; a command
pushed right after one with the same merge id may merge into it (unless the history is clean
right there); the clean index is where the document was last saved (unreachable once the
commands leading back to it are dropped). Macros, obsolete commands and an undo limit are not
provided: the drawing's commands use none of them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class Event:
    """Callbacks called in connection order with the event's arguments (a minimal observer)."""

    def __init__(self) -> None:
        self._callbacks: list[Callable[..., Any]] = []

    def connect(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        """Call `callback` on every `emit`; returns it (usable as a decorator)."""
        self._callbacks.append(callback)
        return callback

    def disconnect(self, callback: Callable[..., Any]) -> None:
        """Stop calling `callback` (ValueError if it is not connected)."""
        self._callbacks.remove(callback)

    def emit(self, *args: Any) -> None:
        """Call every connected callback with `args` (callbacks connected meanwhile wait for the next emit)."""
        for callback in list(self._callbacks):
            callback(*args)


class Command:
    """One undoable edit: `redo` applies it, `undo` reverts it; `text` names it in menus.

    `merge_id` (None: never merges) and `merge_with` are `QUndoCommand.id` and `mergeWith`:
    a command pushed right after one with the same id is offered to it, and is dropped if
    `merge_with` returns True (the earlier command then stands for both)."""

    merge_id: int | None = None

    def __init__(self, text: str = "") -> None:
        self.text = text

    def redo(self) -> None:
        """Apply the edit (also when it is first pushed)."""

    def undo(self) -> None:
        """Revert the edit."""

    def merge_with(self, other: Command) -> bool:
        """Absorb `other` (pushed right after this command, same `merge_id`); True if done."""
        return False


class History:
    """A list of commands and the index of the next one to redo (`QUndoStack`'s rules).

    Events: `index_changed(index)` after every push, undo, redo, index move or clear (also
    after a push that merged, though the index stayed); `clean_changed(clean)` when
    `is_clean()` flips."""

    def __init__(self) -> None:
        self._commands: list[Command] = []
        self._index = 0
        self._clean_index = 0
        self.index_changed = Event()
        self.clean_changed = Event()

    # ---- queries -------------------------------------------------------------------

    @property
    def index(self) -> int:
        """Commands `[0, index)` are applied; `[index, count)` are undone and can be redone."""
        return self._index

    @property
    def count(self) -> int:
        return len(self._commands)

    @property
    def clean_index(self) -> int:
        """The index at the last `set_clean` (0 at first; -1 once it can no longer be reached)."""
        return self._clean_index

    def command(self, index: int) -> Command:
        return self._commands[index]

    def is_clean(self) -> bool:
        """Whether the document is as it was at the last `set_clean` (e.g. a save)."""
        return self._index == self._clean_index

    def can_undo(self) -> bool:
        return self._index > 0

    def can_redo(self) -> bool:
        return self._index < len(self._commands)

    def undo_text(self) -> str:
        """The text of the command `undo` would revert ("" if none)."""
        return self._commands[self._index - 1].text if self._index > 0 else ""

    def redo_text(self) -> str:
        """The text of the command `redo` would apply ("" if none)."""
        return self._commands[self._index].text if self._index < len(self._commands) else ""

    # ---- edits ---------------------------------------------------------------------

    def push(self, command: Command) -> None:
        """Apply `command` and make it the newest step; the undone commands above are dropped.

        If `command.redo` raises, the history is left as it was and the error propagates."""
        command.redo()
        previous = self._commands[self._index - 1] if self._index > 0 else None
        del self._commands[self._index:]
        if self._clean_index > self._index:
            self._clean_index = -1  # the saved state was among the dropped commands
        if (previous is not None and previous.merge_id is not None and previous.merge_id == command.merge_id
                and self._index != self._clean_index and previous.merge_with(command)):
            self.index_changed.emit(self._index)
            return
        self._commands.append(command)
        self._move(self._index + 1)

    def undo(self) -> None:
        """Revert the command before the index (nothing if there is none)."""
        if self._index == 0:
            return
        self._commands[self._index - 1].undo()
        self._move(self._index - 1)

    def redo(self) -> None:
        """Re-apply the command at the index (nothing if there is none)."""
        if self._index == len(self._commands):
            return
        self._commands[self._index].redo()
        self._move(self._index + 1)

    def set_index(self, index: int) -> None:
        """Undo or redo commands one by one until `index` (clamped to `[0, count]`) is reached."""
        index = min(max(index, 0), len(self._commands))
        current = self._index
        while current < index:
            self._commands[current].redo()
            current += 1
        while current > index:
            current -= 1
            self._commands[current].undo()
        self._move(index)

    def set_clean(self) -> None:
        """Mark the current index as the saved state."""
        self._move(self._index, clean=True)

    def reset_clean(self) -> None:
        """Forget the saved state: the document reads as modified until the next `set_clean`."""
        was_clean = self.is_clean()
        self._clean_index = -1
        if was_clean:
            self.clean_changed.emit(False)

    def clear(self) -> None:
        """Drop every command without undoing it; the empty history is clean (nothing if it is empty)."""
        if not self._commands:
            return
        was_clean = self.is_clean()
        self._commands.clear()
        self._index = 0
        self._clean_index = 0
        self.index_changed.emit(0)
        if not was_clean:
            self.clean_changed.emit(True)

    def _move(self, index: int, clean: bool = False) -> None:
        """Set the index (and with `clean` the clean index there), emitting what changed."""
        was_clean = self.is_clean()
        if index != self._index:
            self._index = index
            self.index_changed.emit(index)
        if clean:
            self._clean_index = index
        if self.is_clean() != was_clean:
            self.clean_changed.emit(self.is_clean())
