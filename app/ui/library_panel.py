"""The statistics library dock (SPEC §5, §8): open stores by URI, list their entries, preview an
entry as polar plots per scale (Fig. 9/11) and choose the entry that drives synthesis.

Entries are read on demand and kept in memory by URI (`stats`); the polar images come from
`profiles.polar_image`, the same lookup synthesis uses.
"""

from __future__ import annotations

from typing import Any

import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.engine import profiles
from stats_library import registry
from stats_library.errors import StoreError
from stats_library.recipes import format_recipe
from stats_library.statistics import MASKED_REGION, StatisticsError, WrinkleStatistics

COLUMNS = ("Entry", "Source", "Resolution", "Template", "Recipe")
URI_ROLE = Qt.ItemDataRole.UserRole
POLAR_SIZE = 97
PLOT_COLUMNS = 3
TREE_HEIGHT = 160
COLORMAP = pg.colormap.get("inferno")


def source_text(source: dict[str, Any]) -> str:
    """One line naming an entry's example file(s)."""
    files = [s.get("file", "?") for s in source.get("sources", [source]) if s]
    return ", ".join(files) or "—"


class PolarPlots(pg.GraphicsLayoutWidget):
    """One polar plot per scale of one cell: θ colour-mapped over direction and distance, with
    iso-lines at ¼, ½ and ¾ of the plot's peak."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setBackground((24, 25, 28))
        self.plots: list[pg.PlotItem] = []
        self.images: list[pg.ImageItem] = []

    def show_cell(self, stats: WrinkleStatistics, cell: int) -> None:
        """Plot every scale of `cell`; axes are pixels of the statistics' map from the center-line."""
        self.clear()
        self.plots, self.images = [], []
        for s in range(stats.n_scales):
            coords, image = profiles.polar_image(stats, s, cell, POLAR_SIZE)
            peak = float(image.max())
            plot = self.addPlot(row=s // PLOT_COLUMNS, col=s % PLOT_COLUMNS)
            plot.setAspectLocked(True)
            plot.hideButtons()
            plot.setMenuEnabled(False)
            plot.setMouseEnabled(False, False)
            plot.setTitle(f"s{s + 1} σ {stats.sigmas_px[s]:.0f}px · {1000 * peak:.1f} mrad", size="8pt")
            plot.hideAxis("left")
            plot.getAxis("bottom").setStyle(tickLength=-4)
            plot.getAxis("bottom").setHeight(22)
            item = pg.ImageItem(image, axisOrder="row-major")
            item.setLookupTable(COLORMAP.getLookupTable(nPts=256))
            item.setLevels((0.0, peak if peak > 0 else 1.0))
            step = coords[1] - coords[0]
            item.setRect(coords[0] - step / 2, coords[0] - step / 2, coords[-1] - coords[0] + step,
                         coords[-1] - coords[0] + step)
            plot.addItem(item)
            for fraction in (0.25, 0.5, 0.75):
                if peak > 0:
                    iso = pg.IsocurveItem(image.T, level=fraction * peak, pen=pg.mkPen((120, 220, 255, 170), width=1))
                    iso.setParentItem(item)
            self.plots.append(plot)
            self.images.append(item)


class LibraryPanel(QWidget):
    """Open stores, the entries they hold, a polar preview of the selected one and "Use for drawing"."""

    use_requested = Signal(object, str)  # statistics, entry URI
    entries_changed = Signal()
    error = Signal(str, str)  # title, one-line message

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.stores: list[str] = []
        self.info: dict[str, dict[str, Any]] = {}
        self._stats: dict[str, WrinkleStatistics] = {}
        layout = QVBoxLayout(self)
        row = QHBoxLayout()
        self.uri = QLineEdit()
        self.uri.setPlaceholderText("h5:path/lib.h5, dir:path/, …")
        self.uri.returnPressed.connect(self._open_clicked)
        self.open_button = QPushButton("Open")
        self.open_button.clicked.connect(self._open_clicked)
        row.addWidget(self.uri, 1)
        row.addWidget(self.open_button)
        layout.addLayout(row)
        self.schemes = QLabel("schemes: " + ", ".join(f"{s}:" for s in registry.known_schemes()))
        self.schemes.setStyleSheet("color: #999;")
        layout.addWidget(self.schemes)
        self.tree = QTreeWidget()
        self.tree.setHeaderLabels(list(COLUMNS))
        self.tree.setRootIsDecorated(True)
        self.tree.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.tree.currentItemChanged.connect(lambda *_: self._preview())
        self.tree.itemDoubleClicked.connect(lambda *_: self.use_selected())
        self.tree.setMaximumHeight(TREE_HEIGHT)
        layout.addWidget(self.tree, 1)
        buttons = QHBoxLayout()
        self.use_button = QPushButton("Use for drawing")
        self.use_button.setToolTip("Re-synthesize every stroke with the selected entry (undoable)")
        self.use_button.clicked.connect(self.use_selected)
        self.active = QLabel("")
        self.active.setStyleSheet("color: #8fd18f;")
        buttons.addWidget(self.use_button)
        buttons.addWidget(self.active, 1)
        layout.addLayout(buttons)
        pick = QHBoxLayout()
        self.region = QComboBox()
        self.region.currentIndexChanged.connect(self._fill_cells)
        self.cell = QComboBox()
        self.cell.currentIndexChanged.connect(lambda _i: self._plot())
        pick.addWidget(QLabel("Region"))
        pick.addWidget(self.region, 1)
        pick.addWidget(QLabel("Cell"))
        pick.addWidget(self.cell)
        layout.addLayout(pick)
        self.polar = PolarPlots()
        self.polar.setMinimumHeight(300)
        layout.addWidget(self.polar, 3)
        self._previewed: str | None = None

    # ---- stores and entries --------------------------------------------------------

    def _open_clicked(self) -> None:
        text = self.uri.text().strip()
        if text and self.open_store(text):
            self.uri.clear()

    def open_store(self, uri: str) -> bool:
        """List the entries of the store at `uri` (again if it is open); False after an error dialog."""
        try:
            store = registry.open_store(uri)
            names = store.list()
            described = {f"{uri}#{name}": store.describe(name) for name in names}
        except (StoreError, StatisticsError, OSError, ValueError) as exc:
            self.error.emit("Open statistics store", f"{uri}: {exc}")
            return False
        if uri not in self.stores:
            self.stores.append(uri)
        self.info = {k: v for k, v in self.info.items() if not k.startswith(f"{uri}#")} | described
        for key in [k for k in self._stats if k.startswith(f"{uri}#") and k not in described]:
            del self._stats[key]
        self._rebuild()
        return True

    def refresh(self) -> None:
        """List every open store again (e.g. after an entry was saved)."""
        for uri in list(self.stores):
            self.open_store(uri)

    def entry_uris(self) -> list[str]:
        return list(self.info)

    def stats(self, uri: str) -> WrinkleStatistics:
        """The entry at `uri`, read once (raises `StoreError`/`StatisticsError`)."""
        if uri not in self._stats:
            self._stats[uri] = registry.get_entry(uri)
        return self._stats[uri]

    def selected_uri(self) -> str | None:
        item = self.tree.currentItem()
        return None if item is None else item.data(0, URI_ROLE)

    def select(self, uri: str) -> None:
        for item in self._items():
            if item.data(0, URI_ROLE) == uri:
                self.tree.setCurrentItem(item)

    def set_active(self, uri: str | None) -> None:
        """Mark the entry that drives synthesis (None: an unsaved preview or the built-in one)."""
        self.active.setText(f"drawing with {uri.rpartition('#')[2]}" if uri else "drawing with an unsaved preview")
        for item in self._items():
            font = item.font(0)
            font.setBold(item.data(0, URI_ROLE) == uri)
            item.setFont(0, font)

    def use_selected(self) -> None:
        uri = self.selected_uri()
        stats = self._read(uri) if uri else None
        if stats is not None:
            self.use_requested.emit(stats, uri)

    def _items(self) -> list[QTreeWidgetItem]:
        roots = [self.tree.topLevelItem(i) for i in range(self.tree.topLevelItemCount())]
        return [root.child(j) for root in roots for j in range(root.childCount())]

    def _rebuild(self) -> None:
        selected = self.selected_uri()
        self.tree.clear()
        for store in self.stores:
            root = QTreeWidgetItem([store])
            root.setFlags(Qt.ItemFlag.ItemIsEnabled)
            self.tree.addTopLevelItem(root)
            for uri, info in self.info.items():
                if uri.rpartition("#")[0] != store:
                    continue
                recipe = format_recipe(info.get("provenance")) if info.get("provenance") else "extracted"
                item = QTreeWidgetItem([info["name"], source_text(info.get("source", {})), str(info["resolution"]),
                                        info["template_id"], recipe])
                item.setData(0, URI_ROLE, uri)
                item.setToolTip(4, format_recipe(info.get("provenance"), indent=2) if info.get("provenance") else
                                info.get("description", ""))
                root.addChild(item)
            root.setExpanded(True)
        for column in range(len(COLUMNS) - 1):
            self.tree.resizeColumnToContents(column)
        if selected:
            self.select(selected)
        elif self._items():
            self.tree.setCurrentItem(self._items()[0])
        self.entries_changed.emit()

    def _read(self, uri: str) -> WrinkleStatistics | None:
        try:
            return self.stats(uri)
        except (StoreError, StatisticsError, OSError) as exc:
            self.error.emit("Read statistics entry", f"{uri}: {exc}")
            return None

    # ---- preview -------------------------------------------------------------------

    def _preview(self) -> None:
        uri = self.selected_uri()
        if uri is None or uri == self._previewed:
            return
        stats = self._read(uri)
        if stats is None:
            return
        self._previewed = uri
        keep = self.region.currentText()
        self.region.blockSignals(True)
        self.region.clear()
        self.region.addItems(sorted(set(stats.cell_regions) - {MASKED_REGION}))
        self.region.setCurrentText(keep if keep else "forehead")
        self.region.blockSignals(False)
        self._fill_cells()

    def _fill_cells(self) -> None:
        stats = self._current_stats()
        if stats is None:
            return
        cells = [i for i, r in enumerate(stats.cell_regions) if r == self.region.currentText()]
        busiest = max(cells, key=lambda c: int(stats.lines[:, c].sum()), default=None)
        self.cell.blockSignals(True)
        self.cell.clear()
        for c in cells:
            self.cell.addItem(f"{c} ({int(stats.lines[:, c].sum())} lines)", c)
        if busiest is not None:
            self.cell.setCurrentIndex(cells.index(busiest))
        self.cell.blockSignals(False)
        self._plot()

    def _current_stats(self) -> WrinkleStatistics | None:
        return self._stats.get(self._previewed) if self._previewed else None

    def _plot(self) -> None:
        stats, cell = self._current_stats(), self.cell.currentData()
        if stats is not None and cell is not None:
            self.polar.show_cell(stats, int(cell))
