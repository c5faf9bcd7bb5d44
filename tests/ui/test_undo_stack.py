"""The document's `History` behind the session's `UndoStack` against Qt's own `QUndoStack`: the
same 2000 random operations (pushes of plain, mergeable and merge-refusing commands, undo, redo,
index moves, clean marks, clears) leave both in the same state, with the same `indexChanged` and
`cleanChanged` signals (autosave and the title's modified mark hang on them) and the undo/redo
availability and texts announced as they are.

QUndoStack needs no display or QApplication, so this runs wherever PySide6 imports."""

from __future__ import annotations

import random

from PySide6.QtGui import QUndoCommand, QUndoStack

from app.engine.history import Command, History
from app.ui.session import UndoStack

EXACT = ("indexChanged", "cleanChanged")
ANNOUNCED = {"canUndoChanged": "canUndo", "canRedoChanged": "canRedo", "undoTextChanged": "undoText",
             "redoTextChanged": "redoText"}


class Append(Command):
    def __init__(self, model: dict, value: int) -> None:
        super().__init__(f"Append {value}")
        self.model, self.value = model, value

    def redo(self) -> None:
        self.model["items"].append(self.value)

    def undo(self) -> None:
        assert self.model["items"].pop() == self.value


class SetKey(Command):
    """`model[key] = new`, merging with the previous set of the same key (its own merge id) unless
    `refuse` (an id that matches but a merge that says no)."""

    def __init__(self, model: dict, key: int, new: int, refuse: bool, tally: dict | None = None) -> None:
        super().__init__(f"Set {key} to {new}")
        self.model, self.key, self.old, self.new, self.refuse = model, key, model.get(key, 0), new, refuse
        self.merge_id = 100 + key
        self.tally = tally

    def redo(self) -> None:
        self.model[self.key] = self.new

    def undo(self) -> None:
        self.model[self.key] = self.old

    def merge_with(self, other: Command) -> bool:
        assert isinstance(other, SetKey) and other.key == self.key
        if self.tally is not None:
            self.tally["refused" if other.refuse else "merged"] += 1
        if other.refuse:
            return False
        self.new = other.new
        self.text = f"Set {self.key} to {self.new} (merged)"
        return True


class Wrapped(QUndoCommand):
    """A plain command as a QUndoCommand (id −1: never merges)."""

    def __init__(self, command: Command) -> None:
        super().__init__(command.text)
        self.command = command

    def redo(self) -> None:
        self.command.redo()

    def undo(self) -> None:
        self.command.undo()

    def id(self) -> int:
        return -1 if self.command.merge_id is None else self.command.merge_id

    def mergeWith(self, other: QUndoCommand) -> bool:
        merged = self.command.merge_with(other.command)
        self.setText(self.command.text)
        return merged


def _state(stack, model: dict) -> dict:
    return {"index": stack.index(), "count": stack.count(), "clean_index": stack.cleanIndex(),
            "clean": stack.isClean(), "can_undo": stack.canUndo(), "can_redo": stack.canRedo(),
            "undo_text": stack.undoText(), "redo_text": stack.redoText(),
            "model": {str(k): (list(v) if isinstance(v, list) else v) for k, v in model.items()}}


def _log(stack, exact: list, last: dict) -> None:
    """Record the exact signals in order and the last value of the others."""
    for name in EXACT:
        getattr(stack, name).connect(lambda value, name=name: exact.append((name, value)))
    for name in ANNOUNCED:
        getattr(stack, name).connect(lambda value, name=name: last.__setitem__(name, value))


def _stale(stack, last: dict) -> dict:
    """Announced values that are not the stack's state (a menu would show them wrongly)."""
    return {name: value for name, value in last.items() if value != getattr(stack, ANNOUNCED[name])()}


def test_history_follows_qundostack_on_2000_random_operations():
    rng = random.Random(14)
    qt_model, our_model = {"items": []}, {"items": []}
    qt_stack, ours = QUndoStack(), UndoStack(History())
    qt_signals, our_signals, qt_last, our_last = [], [], {}, {}
    _log(qt_stack, qt_signals, qt_last)
    _log(ours, our_signals, our_last)
    done = {"merged": 0, "refused": 0, "lost_clean": 0, "cleared": 0}
    for step in range(2000):
        op = rng.choices(["append", "set", "undo", "redo", "index", "clean", "reset", "clear"],
                         weights=[6, 8, 6, 4, 2, 2, 1, 0.3])[0]
        if op == "append":
            value = rng.randrange(1000)
            qt_stack.push(Wrapped(Append(qt_model, value)))
            ours.history.push(Append(our_model, value))
        elif op == "set":
            key, new, refuse = rng.randrange(3), rng.randrange(1000), rng.random() < 0.2
            qt_stack.push(Wrapped(SetKey(qt_model, key, new, refuse)))
            ours.history.push(SetKey(our_model, key, new, refuse, tally=done))
        elif op == "undo":
            qt_stack.undo()
            ours.undo()
        elif op == "redo":
            qt_stack.redo()
            ours.redo()
        elif op == "index":
            index = rng.randint(-2, qt_stack.count() + 2)
            qt_stack.setIndex(index)
            ours.setIndex(index)
        elif op == "clean":
            qt_stack.setClean()
            ours.setClean()
        elif op == "reset":
            qt_stack.resetClean()
            ours.resetClean()
        else:
            done["cleared"] += qt_stack.count() > 0
            qt_stack.clear()
            ours.clear()
        done["lost_clean"] += qt_stack.cleanIndex() == -1
        assert _state(ours, our_model) == _state(qt_stack, qt_model), f"step {step}: {op}"
        assert our_signals == qt_signals, f"step {step}: {op}"
        assert _stale(ours, our_last) == _stale(qt_stack, qt_last) == {}, f"step {step}: {op}"
        assert [ours.history.command(i).text for i in range(ours.count())] == \
               [qt_stack.text(i) for i in range(qt_stack.count())], f"step {step}: {op}"
    assert min(done.values()) >= 3, f"the random walk reached every rule: {done}"
    assert set(our_last) == set(ANNOUNCED)
