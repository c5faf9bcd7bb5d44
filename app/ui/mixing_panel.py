"""The mixing dock (paper §6.2, Fig. 17; SPEC §5): scale, blend and per-region mix of library
entries through `stats_library.operators`, previewed on the face and saved as a new entry whose
provenance is the recipe. In the Mix tab, *Pick regions on face* lets clicks on the 3D or 2D
view give the region under them to the *Assign* entry (`pick_at`), with the face tinted by the
entry each region takes (`tint_changed`)."""

from __future__ import annotations

import html

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.engine import overlay
from app.engine.cells import region_at
from app.engine.placement import Placement
from app.engine.template import MASKED_CELL
from stats_library import operators, registry
from stats_library.errors import StoreError
from stats_library.recipes import format_recipe
from stats_library.statistics import MASKED_REGION, StatisticsError, WrinkleStatistics

DEFAULT_CHOICE = "(default)"
LIVE_DELAY_MS = 300
MIX_TAB = 2
PICK_TEXT = "Pick regions on face"
PICKING_TEXT = "Picking… (Esc stops)"


def _entry_name(uri: str | None) -> str:
    return uri.rpartition("#")[2] if uri else "none"


def _swatch(rgb: tuple[int, int, int], mark: str, text: str) -> str:
    """A legend item: a coloured mark and its text (rich text)."""
    r, g, b = rgb
    return f'<span style="color:#{r:02x}{g:02x}{b:02x}">{mark}</span>&nbsp;{html.escape(text)}'


def _checked(widget: QListWidget) -> list:
    return [widget.item(i).data(Qt.ItemDataRole.UserRole) for i in range(widget.count())
            if widget.item(i).checkState() == Qt.CheckState.Checked]


class EntryCombo(QComboBox):
    """A choice among the library's entries (data = URI), optionally with a "(default)" choice."""

    def __init__(self, with_default: bool = False, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.with_default = with_default

    def fill(self, uris: list[str]) -> None:
        keep = self.currentData()
        self.blockSignals(True)
        self.clear()
        if self.with_default:
            self.addItem(DEFAULT_CHOICE, None)
        for uri in uris:
            self.addItem(uri.rpartition("#")[2], uri)
            self.setItemData(self.count() - 1, uri, Qt.ItemDataRole.ToolTipRole)
        index = self.findData(keep)
        self.setCurrentIndex(max(index, 0))
        self.blockSignals(False)

    def choose(self, uri: str | None) -> None:
        self.setCurrentIndex(self.findData(uri))


class MixingPanel(QWidget):
    """Builds one operator result from the controls of the current tab (`result()`)."""

    preview_requested = Signal(object)  # WrinkleStatistics to synthesize with (unsaved)
    saved = Signal(object, str)  # the stored result and its URI
    error = Signal(str, str)
    status = Signal(str)  # a short note for the status bar (region picking)
    tint_changed = Signal(object)  # RGBA uint8 (N, N, 4) of the entry per region while picking, or None

    def __init__(self, library, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.library = library
        self.combos: list[EntryCombo] = []
        self.last: WrinkleStatistics | None = None
        self.placement: Placement | None = None
        self.tint_size = 0
        self._tinted = False
        self.live = QCheckBox("Live")
        self.live.setToolTip("Preview on the face whenever a control changes")
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(LIVE_DELAY_MS)
        self._timer.timeout.connect(self.preview)
        self.live.toggled.connect(lambda on: on or self._timer.stop())
        self.recipe = QLabel("")  # before the tabs: building them already reports changes
        self.recipe.setWordWrap(True)
        self.recipe.setStyleSheet("color: #aaa;")
        layout = QVBoxLayout(self)
        self.tabs = QTabWidget()
        self.tabs.addTab(self._scale_tab(), "Scale")
        self.tabs.addTab(self._blend_tab(), "Blend")
        self.tabs.addTab(self._mix_tab(), "Mix")
        self.tabs.currentChanged.connect(lambda _i: self._changed())
        self.tabs.currentChanged.connect(self._tab_changed)
        layout.addWidget(self.tabs, 1)
        layout.addWidget(self.recipe)
        row = QHBoxLayout()
        self.preview_button = QPushButton("Preview on face")
        self.preview_button.clicked.connect(self.preview)
        row.addWidget(self.preview_button)
        row.addWidget(self.live)
        layout.addLayout(row)
        save = QHBoxLayout()
        self.target = QLineEdit()
        self.target.setPlaceholderText("STORE#NAME, e.g. h5:lib.h5#mixed")
        self.save_button = QPushButton("Save as new entry")
        self.save_button.clicked.connect(self.save)
        save.addWidget(self.target, 1)
        save.addWidget(self.save_button)
        layout.addLayout(save)
        library.entries_changed.connect(self.refill)
        self.refill()

    # ---- tabs ----------------------------------------------------------------------

    def _combo(self, with_default: bool = False) -> EntryCombo:
        combo = EntryCombo(with_default)
        combo.currentIndexChanged.connect(lambda _i: self._changed())
        self.combos.append(combo)
        return combo

    def _checklist(self) -> QListWidget:
        widget = QListWidget()
        widget.itemChanged.connect(lambda _item: self._changed())
        return widget

    def _scale_tab(self) -> QWidget:
        tab = QWidget()
        form = QFormLayout(tab)
        self.scale_entry = self._combo()
        self.scale_regions = self._checklist()
        self.scale_regions.setToolTip("None checked: every region")
        self.scale_scales = self._checklist()
        self.scale_scales.setToolTip("None checked: every scale")
        self.scale_factor = QDoubleSpinBox()
        self.scale_factor.setRange(0.0, 10.0)
        self.scale_factor.setSingleStep(0.1)
        self.scale_factor.setValue(1.5)
        self.scale_factor.valueChanged.connect(lambda _v: self._changed())
        form.addRow("Entry", self.scale_entry)
        form.addRow("Regions", self.scale_regions)
        form.addRow("Scales", self.scale_scales)
        form.addRow("Factor", self.scale_factor)
        return tab

    def _blend_tab(self) -> QWidget:
        tab = QWidget()
        layout = QVBoxLayout(tab)
        self.blend_table = QTableWidget(0, 2)
        self.blend_table.setHorizontalHeaderLabels(["Entry", "Weight"])
        self.blend_table.horizontalHeader().setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        self.blend_table.verticalHeader().hide()
        layout.addWidget(self.blend_table, 1)
        row = QHBoxLayout()
        add, remove = QPushButton("Add entry"), QPushButton("Remove entry")
        add.clicked.connect(lambda: self.add_blend_row())
        remove.clicked.connect(self._remove_blend_row)
        row.addWidget(add)
        row.addWidget(remove)
        layout.addLayout(row)
        for _ in range(2):
            self.add_blend_row(weight=0.5)
        return tab

    def add_blend_row(self, uri: str | None = None, weight: float = 0.5) -> None:
        row = self.blend_table.rowCount()
        self.blend_table.insertRow(row)
        combo = self._combo()
        combo.fill(self.library.entry_uris())
        if uri is not None:
            combo.choose(uri)
        spin = QDoubleSpinBox()
        spin.setRange(-5.0, 5.0)
        spin.setSingleStep(0.05)
        spin.setDecimals(3)
        spin.setValue(weight)
        spin.valueChanged.connect(lambda _v: self._changed())
        self.blend_table.setCellWidget(row, 0, combo)
        self.blend_table.setCellWidget(row, 1, spin)
        self._changed()

    def _remove_blend_row(self) -> None:
        row = self.blend_table.currentRow() if self.blend_table.currentRow() >= 0 else self.blend_table.rowCount() - 1
        if row >= 0:
            self.combos.remove(self.blend_table.cellWidget(row, 0))
            self.blend_table.removeRow(row)
            self._changed()

    def set_blend(self, pairs: list[tuple[str, float]]) -> None:
        """Fill the blend table with (entry URI, weight) rows."""
        while self.blend_table.rowCount():
            self.blend_table.selectRow(0)
            self._remove_blend_row()
        for uri, weight in pairs:
            self.add_blend_row(uri, weight)
        self.tabs.setCurrentIndex(1)

    def _mix_tab(self) -> QWidget:
        tab = QWidget()
        form = QFormLayout(tab)
        self.mix_default = self._combo()
        self.mix_table = QTableWidget(0, 2)
        self.mix_table.setHorizontalHeaderLabels(["Region", "Entry"])
        self.mix_table.horizontalHeader().setSectionResizeMode(1, QHeaderView.ResizeMode.Stretch)
        self.mix_table.verticalHeader().hide()
        self.mix_assign = EntryCombo(with_default=True)
        self.mix_assign.setToolTip("The entry a clicked region takes")
        self.mix_assign.currentIndexChanged.connect(lambda _i: self._update_tint())
        self.combos.append(self.mix_assign)
        self.pick_button = QPushButton(PICK_TEXT)
        self.pick_button.setCheckable(True)
        self.pick_button.setToolTip("Click regions on the 3D or 2D view to give them the Assign entry (Esc stops)")
        self.pick_button.toggled.connect(lambda on: self.pick_button.setText(PICKING_TEXT if on else PICK_TEXT))
        self.pick_button.toggled.connect(lambda _on: self._update_tint())
        assign = QHBoxLayout()
        assign.addWidget(self.mix_assign, 1)
        assign.addWidget(self.pick_button)
        self.legend = QLabel("")
        self.legend.setWordWrap(True)
        self.legend.setTextFormat(Qt.TextFormat.RichText)
        self.legend.hide()
        form.addRow("Default", self.mix_default)
        form.addRow("Assign", assign)
        form.addRow(self.legend)
        form.addRow(self.mix_table)
        return tab

    def set_mix_region(self, region: str, uri: str | None) -> None:
        """Take `region` from entry `uri` (None: from the default entry)."""
        for row in range(self.mix_table.rowCount()):
            if self.mix_table.item(row, 0).text() == region:
                self.mix_table.cellWidget(row, 1).choose(uri)
        self.tabs.setCurrentIndex(MIX_TAB)

    # ---- region picking ------------------------------------------------------------

    def set_face(self, placement: Placement, size: int) -> None:
        """The face's template placement and map size, for picking and the region tint."""
        self.placement, self.tint_size = placement, int(size)
        self._update_tint()

    def pick_at(self, uv: tuple[float, float] | None) -> None:
        """Give the region under `uv` (a click in pick mode) to the Assign entry."""
        if self.placement is None:
            return
        region = None if uv is None else region_at(self.placement, uv)
        if region is None:
            self.status.emit("no template region there: click on the face")
            return
        if region == MASKED_CELL:
            self.status.emit("a masked cell: eyes, nose and mouth take no statistics")
            return
        rows = [self.mix_table.item(r, 0).text() for r in range(self.mix_table.rowCount())]
        if region not in rows:
            self.status.emit(f"region {region} is not in the mix table (open a store with entries first)")
            return
        self.set_mix_region(region, self.mix_assign.currentData())
        self.mix_table.selectRow(rows.index(region))
        self.status.emit(f"{region} takes {self.mix_assign.currentText()}")

    def _mix_choices(self) -> list[tuple[str, str | None]]:
        return [(self.mix_table.item(r, 0).text(), self.mix_table.cellWidget(r, 1).currentData())
                for r in range(self.mix_table.rowCount())]

    def _update_tint(self) -> None:
        """Show (or hide) the entry each region takes, on the face and in the legend."""
        if not (self.tabs.currentIndex() == MIX_TAB and self.pick_button.isChecked() and self.placement is not None):
            if self._tinted:
                self._tinted = False
                self.legend.hide()
                self.tint_changed.emit(None)
            return
        uris = self.library.entry_uris()
        default = self.mix_default.currentData()
        taken = {region: uris.index(uri) for region, uri in self._mix_choices()
                 if uri is not None and uri != default and uri in uris}
        assign = self.mix_assign.currentData()
        used = sorted(set(taken.values()) | ({uris.index(assign)} if assign in uris and assign != default else set()))
        items = [_swatch((221, 221, 221), "□", f"{_entry_name(default)} (default)")]
        items += [_swatch(overlay.entry_color(i), "■", _entry_name(uris[i])) for i in used]
        self.legend.setText("&nbsp;&nbsp; ".join(items))
        self.legend.show()
        self._tinted = True
        self.tint_changed.emit(overlay.mix_tint(self.placement, self.tint_size, taken))

    def _tab_changed(self, index: int) -> None:
        if index != MIX_TAB:
            self.pick_button.setChecked(False)

    # ---- entries -------------------------------------------------------------------

    def refill(self) -> None:
        """Offer the library's current entries in every choice; regions and scales follow the first entry."""
        uris = self.library.entry_uris()
        for combo in self.combos:
            combo.fill(uris)
        reference = self._stats(uris[0]) if uris else None
        if reference is not None:
            regions = sorted(set(reference.cell_regions) - {MASKED_REGION})
            if [self.mix_table.item(r, 0).text() for r in range(self.mix_table.rowCount())] != regions:
                self._fill_regions(regions, reference.n_scales)
        self._update_tint()

    def _fill_regions(self, regions: list[str], n_scales: int) -> None:
        for combo in [self.mix_table.cellWidget(r, 1) for r in range(self.mix_table.rowCount())]:
            self.combos.remove(combo)
        self.mix_table.setRowCount(0)
        for row, region in enumerate(regions):
            self.mix_table.insertRow(row)
            label = QTableWidgetItem(region)
            label.setFlags(Qt.ItemFlag.ItemIsEnabled)
            self.mix_table.setItem(row, 0, label)
            combo = self._combo(with_default=True)
            combo.fill(self.library.entry_uris())
            self.mix_table.setCellWidget(row, 1, combo)
        for widget, values in ((self.scale_regions, regions), (self.scale_scales, range(1, n_scales + 1))):
            widget.blockSignals(True)
            widget.clear()
            for value in values:
                item = QListWidgetItem(str(value) if isinstance(value, str) else f"scale {value}")
                item.setData(Qt.ItemDataRole.UserRole, value)
                item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
                item.setCheckState(Qt.CheckState.Unchecked)
                widget.addItem(item)
            widget.blockSignals(False)

    def _stats(self, uri: str | None) -> WrinkleStatistics | None:
        if uri is None:
            return None
        try:
            return self.library.stats(uri)
        except (StoreError, StatisticsError, OSError) as exc:
            self.error.emit("Read statistics entry", f"{uri}: {exc}")
            return None

    # ---- results -------------------------------------------------------------------

    def result(self) -> WrinkleStatistics:
        """The operator result of the current tab (raises `StatisticsError`/`StoreError` with a one-line reason)."""
        tab = self.tabs.currentIndex()
        if tab == 0:
            return operators.scale(self.library.stats(self._uri(self.scale_entry)), self.scale_factor.value(),
                                   _checked(self.scale_regions) or None, _checked(self.scale_scales) or None)
        if tab == 1:
            rows = range(self.blend_table.rowCount())
            return operators.blend([(self.library.stats(self._uri(self.blend_table.cellWidget(r, 0))),
                                     self.blend_table.cellWidget(r, 1).value()) for r in rows])
        chosen = [(region, self.library.stats(uri)) for region, uri in self._mix_choices() if uri is not None]
        return operators.mix(chosen, self.library.stats(self._uri(self.mix_default)))

    def _uri(self, combo: EntryCombo) -> str:
        if combo.currentData() is None:
            raise StatisticsError("no library entry is chosen (open a store first)")
        return combo.currentData()

    def _compute(self, quiet: bool = False) -> WrinkleStatistics | None:
        """The current result, its recipe shown under the tabs (entry names; full URIs in the tooltip);
        a failure is shown there too, and reported unless `quiet`."""
        try:
            self.last = self.result()
        except (StatisticsError, StoreError, OSError) as exc:
            self.last = None
            self.recipe.setText(f"⚠ {self._short(str(exc))}")
            self.recipe.setToolTip(str(exc))
            if not quiet:
                self.error.emit("Mix statistics", self._short(str(exc)))
            return None
        text = format_recipe(self.last.provenance)
        self.recipe.setText(self._short(text))
        self.recipe.setToolTip(text)
        return self.last

    def _short(self, text: str) -> str:
        """`text` with each library entry's `STORE#NAME` written as its NAME (for reading, not for parsing)."""
        for uri in sorted(self.library.entry_uris(), key=len, reverse=True):
            text = text.replace(uri, uri.rpartition("#")[2])
        return text

    def _changed(self) -> None:
        self._update_tint()
        if self.live.isChecked():
            self._timer.start()
        else:
            self._compute(quiet=True)  # the recipe, or why it cannot be made, as soon as a control changes

    def preview(self) -> None:
        """Synthesize the face's strokes with the current result (nothing is saved)."""
        stats = self._compute()
        if stats is not None:
            self.preview_requested.emit(stats)

    def save(self) -> None:
        """Store the current result at the target `STORE#NAME`, its recipe as provenance."""
        uri = self.target.text().strip()
        stats = self._compute()
        if stats is None:
            return
        try:
            store, name = registry.split_entry_uri(uri)
            if name in registry.open_store(store).list():
                raise StoreError(f"entry '{name}' exists already; choose another name")
            registry.put_entry(uri, stats)
        except (StoreError, StatisticsError, OSError) as exc:
            self.error.emit("Save statistics entry", f"{uri or 'no target'}: {exc}")
            return
        self.library.open_store(registry.split_entry_uri(uri)[0])
        self.saved.emit(stats, uri)

