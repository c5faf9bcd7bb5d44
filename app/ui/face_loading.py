"""The window's face loading: one `Loader` (app/ui/loader.py) at a time behind a progress bar and
a Cancel button in the status bar, while the current session stays usable.

A cancelled load is dropped at once (its results are ignored) but kept referenced until its
worker ends its current step; `worker_finished` tells when any worker is gone.
"""

from __future__ import annotations

import time
from typing import Any

from PySide6.QtCore import QObject, Signal
from PySide6.QtWidgets import QProgressBar, QPushButton

from app.ui.loader import Loader


class FaceLoading(QObject):
    """Starts loads and reports them: `loaded(assets, pending)`, `failed(message)`, `progressed(message)`."""

    loaded = Signal(object, object)  # Assets, and the `pending` dict given to `start`
    failed = Signal(str)
    progressed = Signal(str)  # the message of a loading step, for the status bar
    worker_finished = Signal()  # a worker thread ended (a cancelled one too)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.loader: Loader | None = None
        self.cancelled: list[Loader] = []  # cancelled loads still finishing their current step
        self.pending: dict[str, Any] = {}
        self.started = time.perf_counter()
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setMaximumWidth(240)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop loading; the current face and drawing stay")
        self.cancel_button.hide()

    @property
    def busy(self) -> bool:
        return self.loader is not None

    def start(self, face_ref: Any, stats_ref: str, pending: dict[str, Any] | None) -> bool:
        """Load face and statistics in a worker; False (and nothing started) while another load runs.

        `pending` is handed back with the assets once loaded."""
        if self.loader is not None:
            return False
        self.pending = pending or {}
        self.started = time.perf_counter()
        self.progress.show()
        self.cancel_button.show()
        self.progress.setValue(0)
        loader = self.loader = Loader(face_ref, stats_ref, self)
        loader.progress.connect(lambda fraction, message: loader is self.loader and self._on_progress(fraction, message))
        loader.loaded.connect(lambda assets: loader is self.loader and self._on_loaded(assets))
        loader.failed.connect(lambda message: loader is self.loader and self._on_failed(message))
        loader.finished.connect(lambda: self._forget(loader))
        loader.start()
        return True

    def cancel(self) -> bool:
        """Stop the load in progress (False if there is none); nothing of it is reported any more."""
        loader, self.loader = self.loader, None
        if loader is None:
            return False
        loader.cancel()
        if loader.isRunning():
            self.cancelled.append(loader)
        self.pending = {}
        self._done()
        return True

    def _forget(self, loader: Loader) -> None:
        if loader in self.cancelled:
            self.cancelled.remove(loader)
        loader.deleteLater()
        self.worker_finished.emit()

    def _done(self) -> None:
        self.progress.hide()
        self.cancel_button.hide()

    def _on_progress(self, fraction: float, message: str) -> None:
        self.progress.setValue(int(fraction * 100))
        self.progressed.emit(message)

    def _on_failed(self, message: str) -> None:
        self.loader = None
        self._done()
        self.failed.emit(message)

    def _on_loaded(self, assets: Any) -> None:
        self.loader = None
        pending, self.pending = self.pending, {}
        self._done()
        self.loaded.emit(assets, pending)
