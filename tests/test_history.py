"""The undo history and change events (app/engine/history.py), without Qt: QUndoStack's rules
for pushing, merging, the clean state and the texts (tests/ui/test_undo_stack.py checks them
against the real QUndoStack on random operations)."""

from __future__ import annotations

import pytest

from app.engine.history import Command, Event, History


class Append(Command):
    def __init__(self, log: list[int], value: int) -> None:
        super().__init__(f"Append {value}")
        self.log, self.value = log, value

    def redo(self) -> None:
        self.log.append(self.value)

    def undo(self) -> None:
        assert self.log.pop() == self.value


class SetValue(Command):
    """`state["x"] = new`; consecutive sets merge (like the gain slider)."""

    merge_id = 7

    def __init__(self, state: dict[str, int], new: int) -> None:
        super().__init__(f"Set {new}")
        self.state, self.old, self.new = state, state["x"], new

    def redo(self) -> None:
        self.state["x"] = self.new

    def undo(self) -> None:
        self.state["x"] = self.old

    def merge_with(self, other: Command) -> bool:
        assert isinstance(other, SetValue)
        self.new = other.new
        return True


class Failing(Command):
    def redo(self) -> None:
        raise ValueError("cannot apply")


def _recorded(history: History) -> list[tuple]:
    events: list[tuple] = []
    history.index_changed.connect(lambda index: events.append(("index", index)))
    history.clean_changed.connect(lambda clean: events.append(("clean", clean)))
    return events


def test_event_calls_callbacks_in_order_and_disconnects():
    event, calls = Event(), []
    first = event.connect(lambda x: calls.append(("first", x)))
    event.connect(lambda x: calls.append(("second", x)))
    event.emit(1)
    event.disconnect(first)
    event.emit(2)
    assert calls == [("first", 1), ("second", 1), ("second", 2)]
    with pytest.raises(ValueError):
        event.disconnect(first)


def test_push_applies_and_drops_the_redo_tail():
    log: list[int] = []
    history = History()
    events = _recorded(history)
    for value in (1, 2, 3):
        history.push(Append(log, value))
    assert log == [1, 2, 3] and history.index == history.count == 3
    assert events[:2] == [("index", 1), ("clean", False)]
    history.undo()
    history.undo()
    assert log == [1] and history.redo_text() == "Append 2" and history.undo_text() == "Append 1"
    history.push(Append(log, 9))
    assert log == [1, 9] and history.count == 2 and not history.can_redo()
    history.redo()  # nothing left to redo
    assert log == [1, 9]
    history.set_index(-5)
    assert log == [] and history.index == 0 and history.is_clean()
    history.set_index(99)
    assert log == [1, 9] and history.index == 2
    assert history.undo_text() == "Append 9" and history.redo_text() == ""


def test_consecutive_sets_merge_except_across_the_clean_state():
    state = {"x": 0}
    history = History()
    events = _recorded(history)
    for value in (1, 2, 3):
        history.push(SetValue(state, value))
    assert history.count == 1 and state["x"] == 3
    assert events == [("index", 1), ("clean", False), ("index", 1), ("index", 1)], "a merge still reports"
    history.set_clean()
    history.push(SetValue(state, 4))
    assert history.count == 2, "a set right after a save is its own step"
    history.push(SetValue(state, 5))
    assert history.count == 2
    history.undo()
    assert state["x"] == 3 and history.is_clean()
    history.undo()
    assert state["x"] == 0


def test_clean_state_is_lost_when_its_commands_are_dropped():
    log: list[int] = []
    history = History()
    history.push(Append(log, 1))
    history.push(Append(log, 2))
    history.set_clean()
    history.undo()
    history.push(Append(log, 3))
    assert history.clean_index == -1 and not history.is_clean()
    history.set_index(0)
    assert not history.is_clean()


def test_reset_clean_and_clear():
    log: list[int] = []
    history = History()
    events = _recorded(history)
    history.reset_clean()
    assert events == [("clean", False)] and not history.is_clean()
    history.clear()  # an empty history is left as it is, modified flag included
    assert not history.is_clean() and events == [("clean", False)]
    history.push(Append(log, 1))
    history.undo()
    events.clear()
    history.clear()
    assert log == [] and history.count == 0 and history.is_clean()
    assert events == [("index", 0), ("clean", True)]


def test_a_command_that_fails_is_not_recorded():
    log: list[int] = []
    history = History()
    history.push(Append(log, 1))
    history.undo()
    with pytest.raises(ValueError, match="cannot apply"):
        history.push(Failing("broken"))
    assert history.count == 1 and history.index == 0 and history.redo_text() == "Append 1"
