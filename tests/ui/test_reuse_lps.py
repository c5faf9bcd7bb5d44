"""A stroke set drawn on the Lee Perry-Smith scan and re-used on Grace Hopper's photo (SPEC §6,
§8, §12): strokes drawn with real QTabletEvents on the 3D view of the real example face (the GLB
on its own UVs with its displacement texture as detail), exported through File ▸ Export stroke
set…, imported in a second window on the photo face, land in the same template cells at the same
in-cell coordinates; the imported strokes make wrinkles there, and one undo removes them.

Real data read in place from ../shared/data (skips when absent). "Infinite, 3D Head Scan by Lee
Perry-Smith, www.triplegangers.com / www.ir-ltd.net" (CC BY 3.0); Grace Hopper photo: public domain.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PySide6.QtGui import QVector3D

from app.engine import conventions as cv
from app.engine import strokes as st
from app.engine.cells import uv_to_cell_coords
from app.ui import synthetic
from app.ui.loader import DEMO
from app.ui.selftest import settle, wait_ready

pytestmark = pytest.mark.timeout(60)

DATA = Path(__file__).resolve().parents[1] / "data"
LPS_SIZE = 512
GH_SIZE = 256
DISP = "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
DISP_STRENGTH_PX = 2.0  # full grey range at N = 512 (the 4 px at 1024 of facemaps' default)
GRID_PX = 4  # widget-pixel step of the pick scan
MARGIN = 2  # grid steps a stroke keeps from the edge of its region

# (region, grid step (dx, dy) of the stroke's direction on screen, where in the region's screen
# box to draw it): a forehead line, a vertical glabella crease beside the midline (the midline is
# a cell edge) and a crow's-foot line running down-and-out from the subject's left eye corner
WANTED = (("forehead", (1, 0), (0.5, 0.5)), ("glabella", (0, 1), (0.3, 0.5)), ("crowsfeet_L", (1, 1), (0.5, 0.5)))


def _project(tmp_path: Path, name: str, face: dict) -> Path:
    from app.ui.project import PROJECT_FORMAT, PROJECT_VERSION, save_project

    path = tmp_path / f"{name}.wrinkles"
    save_project(path, {"format": PROJECT_FORMAT, "version": PROJECT_VERSION, "face": face,
                           "statistics": DEMO, "strokes": {"format": "wrinkle-strokes", "version": 1, "strokes": []}})
    return path


def _open(project: Path):
    from app.ui.main_window import MainWindow

    window = MainWindow(project, recovery=False)
    window.show()
    return window


def _close(window) -> None:
    window.confirm_close = False
    window.close()


def _frame_region(viewport, face, region: str) -> None:
    """Orbit and zoom the camera onto the template cells of `region` on the mesh, looking along
    their mean surface normal, so the region fills about half the view.

    The viewport's default camera suits the demo head (unit size, seen from the front); the scan
    is ~8 units tall and the view has no "frame the mesh" action, so the test sets the orbit
    camera (yaw, pitch, distance, target) the way a user would by orbiting, zooming and panning."""
    placement = face.placement
    labels = np.array(placement.template.cell_regions())
    corners = []
    for cell in np.flatnonzero(labels == region):
        r, c = placement.template.cell_rc(int(cell))
        corners.append(placement.vertices[r:r + 2, c:c + 2].reshape(-1, 2))
    uv = np.concatenate(corners)
    rows, cols = cv.uv_to_pixel(uv[:, 0], uv[:, 1], face.size)
    rows, cols = (np.clip(np.round(p).astype(int), 0, face.size - 1) for p in (rows, cols))
    on = face.mask[rows, cols]
    assert on.sum() >= 3, f"the {region} cells are not on the mesh"
    points = face.positions[rows[on], cols[on]].astype(np.float64)
    normal = face.frame[rows[on], cols[on], 2].astype(np.float64).mean(axis=0)
    normal /= np.linalg.norm(normal)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    half = 0.9 * float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    camera = viewport.camera
    camera.yaw = float(np.degrees(np.arctan2(-normal[0], normal[2])))
    camera.pitch = float(np.clip(np.degrees(np.arcsin(normal[1])), -40.0, 40.0))
    camera.target = QVector3D(*(float(x) for x in centre))
    camera.distance = half / float(np.tan(np.radians(camera.fov / 2.0)))
    viewport._camera_moved()
    settle(50)


def _scan(viewport, placement) -> dict[tuple[int, int], str]:
    """{(grid x, grid y): region} of the widget points whose pick lands inside a template cell."""
    regions = placement.template.cell_regions()
    keys, uvs = [], []
    for gy in range(viewport.height() // GRID_PX):
        for gx in range(viewport.width() // GRID_PX):
            uv = viewport.pick(gx * GRID_PX, gy * GRID_PX)
            if uv is not None:
                keys.append((gx, gy))
                uvs.append(uv)
    assert uvs, "the pick pass saw no mesh in the viewport"
    cell, a, b = uv_to_cell_coords(placement, np.array(uvs))
    inside = (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
    return {key: regions[c] for key, c, ok in zip(keys, cell, inside) if ok}


def _longest_run(hits: dict[tuple[int, int], str], region: str, step: tuple[int, int],
                 aim: tuple[float, float]) -> list[tuple[int, int]]:
    """A long straight run along `step` of grid points well inside `region` (every grid point
    within MARGIN steps is of the region too): of the runs at least 80 % as long as the longest,
    the one whose middle is nearest `aim` (fractions across the region's on-screen bounding box)."""
    near = range(-MARGIN, MARGIN + 1)
    cells = {k for k, r in hits.items() if r == region and
             all(hits.get((k[0] + dx, k[1] + dy)) == region for dx in near for dy in near)}
    assert cells, f"no widget point picks well inside the {region} cells; camera framing is off"
    box = np.array(list(cells))
    target = box.min(axis=0) + np.array(aim) * (box.max(axis=0) - box.min(axis=0))
    runs = []
    for start in cells:
        if (start[0] - step[0], start[1] - step[1]) in cells:
            continue  # not the start of a run
        run = [start]
        while (run[-1][0] + step[0], run[-1][1] + step[1]) in cells:
            run.append((run[-1][0] + step[0], run[-1][1] + step[1]))
        runs.append(run)
    longest = max(len(r) for r in runs)
    return min((r for r in runs if len(r) >= 0.8 * longest),
               key=lambda r: (float(np.hypot(*(np.mean(r, axis=0) - target))), r[0]))


def _draw(window, run: list[tuple[int, int]], samples: int = 28) -> st.Stroke:
    """A pen contact along the run (trimmed at both ends) with rising pressure; the new stroke."""
    before = {s.id for s in window.session.strokes}
    (x0, y0), (x1, y1) = (np.array(run[0]) * GRID_PX, np.array(run[-1]) * GRID_PX)
    t = np.linspace(0.1, 0.9, samples)
    points = [(float(x0 + (x1 - x0) * k), float(y0 + (y1 - y0) * k)) for k in t]
    pressures = [float(p) for p in np.linspace(0.25, 0.95, samples)]
    synthetic.pen_stroke(window.viewport, points, pressures)
    settle(30)
    new = [s for s in window.session.strokes if s.id not in before]
    assert len(new) == 1, f"one pen contact made {len(new)} strokes"
    return new[0]


def _export_via_menu(window, monkeypatch, path: Path) -> None:
    """File ▸ Export stroke set… with the save dialog answered by `path`."""
    from PySide6.QtWidgets import QFileDialog

    asked = []
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        staticmethod(lambda *a, **k: (asked.append(a) or str(path), "Stroke sets (*.strokes.json)")))
    file_menu = next(a.menu() for a in window.menuBar().actions() if a.text().replace("&", "") == "File")
    action = next(a for a in file_menu.actions() if a.text().replace("&", "") == "Export stroke set…")
    action.trigger()
    assert asked, "the menu action did not ask where to save"


def _changed(session) -> np.ndarray:
    return np.any(session.synth.output != session.synth.input, axis=-1)


@pytest.fixture
def faces(shared_data):
    lps, gh = shared_data / "leeperrysmith", shared_data / "photo_gracehopper"
    return ({"path": str(lps / "LeePerrySmith.glb"), "landmarks": str(DATA / "leeperrysmith_uv_landmarks.json"),
             "size": LPS_SIZE, "flip_v": True, "texture": str(lps / DISP), "displacement": DISP_STRENGTH_PX},
            {"path": str(gh / "grace_hopper.jpg"), "landmarks": str(DATA / "gracehopper_landmarks_uv.json"),
             "size": GH_SIZE, "photo": True})


def test_a_stroke_set_from_the_lps_scan_lands_in_the_same_cells_on_grace_hopper(qapp, tmp_path, monkeypatch,
                                                                                faces):
    from app.ui.project import read_project

    lps_face, gh_face = faces
    exported = tmp_path / "lps.strokes.json"

    # ---- draw on the real example face --------------------------------------------------------
    window = _open(_project(tmp_path, "lps", lps_face))
    try:
        assert wait_ready(window, 60_000), f"the LPS scan did not load: {window.statusBar().currentMessage()}"
        session = window.session
        face = session.face
        assert face.kind == "mesh-own-uv" and face.size == LPS_SIZE and face.mesh is not None
        assert face.params["texture"] == DISP and face.params["displacement_strength_px"] == DISP_STRENGTH_PX
        assert not window.approximate
        window.panel.mirror.setChecked(False)  # brush settings persist between runs: use known ones
        window.panel.smoothing.setValue(50)
        window.panel.spacing.setValue(1.0)
        settle(100)
        drawn = []
        for region, step, aim in WANTED:
            _frame_region(window.viewport, face, region)
            run = _longest_run(_scan(window.viewport, session.placement), region, step, aim)
            assert len(run) >= 6, f"the {region} cells are only {len(run)} grid points across on screen"
            stroke = _draw(window, run)
            cells = uv_to_cell_coords(session.placement, stroke.points[:, :2])[0]
            labels = np.array(session.placement.template.cell_regions())[cells]
            assert (labels == region).mean() >= 0.9, f"stroke meant for {region} fell in {sorted(set(labels))}"
            pressure = stroke.points[:, 2]
            assert len(pressure) >= 5 and np.all(np.diff(pressure) >= 0) and pressure[-1] > pressure[0] + 0.3, \
                "the pen's rising pressure was kept"
            drawn.append(stroke)
        assert [s.id for s in session.strokes] == [s.id for s in drawn]
        assert _changed(session).sum() > 300, "the strokes made wrinkles on the scan"
        source = session.placement

        _export_via_menu(window, monkeypatch, exported)
        saved = st.load_stroke_set(exported)
        assert [s.id for s in saved.strokes] == [s.id for s in drawn]
        for a, b in zip(saved.strokes, drawn):
            np.testing.assert_allclose(a.points, b.points, atol=1e-9)
        np.testing.assert_allclose(np.array(saved.template["vertices"]).reshape(source.vertices.shape),
                                   source.vertices, atol=1e-9)

        assert window.save_to(tmp_path / "lps-saved.wrinkles")
        doc, strokes = read_project(tmp_path / "lps-saved.wrinkles")
        assert doc["face"] == lps_face, "the face's texture and load options survive a project save"
        assert len(strokes.strokes) == len(drawn)
    finally:
        _close(window)

    # ---- re-use on a second face -----------------------------------------------------------
    other = _open(_project(tmp_path, "gh", gh_face))
    try:
        assert wait_ready(other, 60_000), f"the photo face did not load: {other.statusBar().currentMessage()}"
        target = other.session.placement
        assert other.session.face.approximate and other.session.size == GH_SIZE
        assert not np.allclose(target.vertices, source.vertices, atol=1e-3), "the two faces are placed differently"
        before = other.session.synth.output.copy()
        np.testing.assert_array_equal(before, other.session.synth.input)

        other.import_strokes(exported)
        settle(30)
        moved = other.session.strokes
        assert [s.id for s in moved] == [s.id for s in drawn]
        for a, b in zip(drawn, moved):
            cell_a, a_a, b_a = uv_to_cell_coords(source, a.points[:, :2])
            cell_b, a_b, b_b = uv_to_cell_coords(target, b.points[:, :2])
            inside = (a_a > 1e-3) & (a_a < 1 - 1e-3) & (b_a > 1e-3) & (b_a < 1 - 1e-3)
            assert inside.mean() >= 0.8, f"stroke {a.id} runs along cell edges (ambiguous cells)"
            np.testing.assert_array_equal(cell_a[inside], cell_b[inside])
            np.testing.assert_allclose(a_a[inside], a_b[inside], atol=1e-6)
            np.testing.assert_allclose(b_a[inside], b_b[inside], atol=1e-6)
            np.testing.assert_allclose(a.points[:, 2], b.points[:, 2])
            assert np.abs(a.points[:, :2] - b.points[:, :2]).max() > 0.01, f"stroke {a.id} was not moved"

        # wrinkles appear along every imported stroke and nowhere far from them
        from scipy import ndimage

        changed = _changed(other.session)
        near = np.ones(changed.shape, dtype=bool)
        reach = float(other.session.synth.reach.max()) + 2.0
        for stroke in moved:
            rows, cols = cv.uv_to_pixel(stroke.points[:, 0], stroke.points[:, 1], GH_SIZE)
            rows, cols = np.round(rows).astype(int), np.round(cols).astype(int)
            grown = ndimage.binary_dilation(changed, iterations=2)
            assert grown[rows, cols].mean() > 0.8, f"no wrinkle along imported stroke {stroke.id}"
            near[rows, cols] = False
        distance = ndimage.distance_transform_edt(near)
        assert changed.sum() > 100 and distance[changed].max() <= reach, "changes stay within the strokes' reach"

        other.session.undo.undo()
        assert other.session.strokes == []
        np.testing.assert_allclose(other.session.synth.output, before, atol=1e-6)
    finally:
        _close(other)
