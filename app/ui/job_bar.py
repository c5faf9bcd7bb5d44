"""A progress bar, a Cancel button and a message line that run one `Job` at a time (SPEC §8:
long work in workers with progress and cancel)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.ui.loader import Job


class JobBar(QWidget):
    """`run(work, on_done)` starts `work(say)` in a `Job`; `finished(ok)` when it has ended."""

    job_started = Signal(object)  # the Job, before it runs (tests hook its signals here)
    finished = Signal(bool)  # True when the work ran to its end
    error = Signal(str, str)  # title, one-line message

    def __init__(self, title: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.title = title
        self.job: Job | None = None
        self.updates = 0
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setTextVisible(False)  # no "0%" while idle
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.message = QLabel("")
        self.message.setStyleSheet("color: #aaa;")
        row = QHBoxLayout()
        row.addWidget(self.progress, 1)
        row.addWidget(self.cancel_button)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(row)
        layout.addWidget(self.message)

    @property
    def busy(self) -> bool:
        return self.job is not None

    def run(self, work: Callable[[Callable[[float, str], None]], Any], on_done: Callable[[Any], None],
            what: str) -> bool:
        """Start `work` unless a job is running; `on_done(result)` runs on the UI thread."""
        if self.job is not None:
            self.error.emit(self.title, f"{what}: wait for the running job or cancel it")
            return False
        self.updates = 0
        self.progress.setValue(0)
        self.progress.setTextVisible(True)
        self.message.setText(what)
        self.cancel_button.setEnabled(True)
        job = self.job = Job(work, self)
        job.progress.connect(self._progress)
        job.done.connect(lambda result: self._end(f"{what}: done", True, lambda: on_done(result)))
        job.failed.connect(lambda message: self._end(f"{what}: failed", False, lambda: self.error.emit(self.title,
                                                                                                       message)))
        job.cancelled.connect(lambda: self._end(f"{what}: cancelled", False, None))
        self.job_started.emit(job)
        job.start()
        return True

    def cancel(self) -> None:
        """Stop the running job at its next progress report."""
        if self.job is not None:
            self.job.cancel()
            self.message.setText("cancelling…")

    def stop(self) -> None:
        """Cancel and wait for the running job (closing the window)."""
        if self.job is not None:
            self.job.cancel()
            self.job.wait()

    def _progress(self, fraction: float, message: str) -> None:
        self.updates += 1
        self.progress.setValue(round(fraction * 100))
        self.message.setText(message)

    def _end(self, message: str, ok: bool, then: Callable[[], None] | None) -> None:
        job, self.job = self.job, None
        if job is not None:
            job.wait()
            job.deleteLater()
        self.cancel_button.setEnabled(False)
        self.progress.setValue(0)  # idle: an empty bar; the message says how the job ended
        self.progress.setTextVisible(False)
        self.message.setText(message)
        if then is not None:
            then()
        self.finished.emit(ok)
