"""Statistics of the real example face (Lee Perry-Smith displacement map, ../shared/data)."""

import numpy as np
import pytest

from app.engine import normalmaps, profiles, template
from app.engine.landmarks import read_landmarks
from app.engine.placement import place_template
from tests.conftest import REPO

LANDMARKS = REPO / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
DISPLACEMENT = "leeperrysmith/Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
STRENGTH_AT_1024 = 4.0


def _extract(shared_data, size):
    height = normalmaps.load_height_map(shared_data / DISPLACEMENT, size=size)
    normals = normalmaps.height_to_normals(height, STRENGTH_AT_1024 * size / 1024)
    placement = place_template(template.default_template(), read_landmarks(LANDMARKS))
    return profiles.extract_statistics(normals, np.ones((size, size), bool), placement)


def _region_profile(stats, names, s):
    """Line-weighted mean profile of a region's cells over all direction bins."""
    cells = np.isin(np.array(stats.cell_regions), names)
    lines = stats.lines[s][cells].astype(float)
    return (stats.theta[s][cells] * lines[..., None]).sum(axis=(0, 1)) / lines.sum()


def _mean_cell_peak(stats, names, s):
    cells = np.isin(np.array(stats.cell_regions), names)
    return stats.theta[s][cells].max(axis=(1, 2)).mean()


@pytest.fixture(scope="module")
def stats_1024(shared_data):
    return _extract(shared_data, 1024)


@pytest.mark.realdata
def test_glabella_and_forehead_profiles_are_stronger_than_cheeks(stats_1024):
    stats = stats_1024
    cheeks = ["cheek_L", "cheek_R"]
    for s in (1, 2, 3):
        ratio = _mean_cell_peak(stats, ["glabella"], s) / _mean_cell_peak(stats, cheeks, s)
        assert ratio > 2.0, f"scale {s + 1}: glabella/cheek profile peak ratio {ratio:.2f}"
    for s in (2, 3, 4):
        upper = _region_profile(stats, ["forehead", "glabella"], s).sum()
        lower = _region_profile(stats, cheeks, s).sum()
        assert upper > 1.15 * lower, f"scale {s + 1}: forehead+glabella/cheek profile area {upper / lower:.2f}"


@pytest.mark.realdata
def test_real_statistics_are_complete_and_plausible(stats_1024):
    stats = stats_1024
    assert stats.theta.shape == (6, 120, 8, 101)
    valid = profiles.valid_cells(stats.lines, stats.masked_cells)
    assert valid[:4, ~stats.masked_cells].all(), "every unmasked cell has traced lines at scales 1-4"
    assert valid[4:, ~stats.masked_cells].mean() > 0.8, "small cells may hold no center-line at σ = 18, 32"
    assert stats.lines[:, stats.masked_cells].sum() == 0
    peaks = stats.theta.max(axis=(1, 2, 3))
    assert np.all((peaks > 1e-3) & (peaks < 0.2)), peaks
    assert np.all(np.diff(stats.extent) >= 0) and stats.extent[-1] <= 100


@pytest.mark.realdata
@pytest.mark.slow
def test_extraction_runs_at_2048(shared_data, stats_1024):
    stats = _extract(shared_data, 2048)
    assert stats.theta.shape == (6, 120, 8, 201)
    assert stats.resolution == 2048
    assert stats.lines.sum() > 3 * stats_1024.lines.sum()
    for s in (1, 2, 3):
        ratio = _mean_cell_peak(stats, ["glabella"], s) / _mean_cell_peak(stats, ["cheek_L", "cheek_R"], s)
        assert ratio > 1.5
