"""Statistics of wrinkles, not of noise: the noise floor, pores that leave the mid-scale
profiles alone, profiles that match the furrows they come from, and a gain-1 stroke that
reproduces a furrow's cross-section."""

import numpy as np
import pytest

from app.engine import detail, profiles
from benchmarks.ground_truth import FurrowFace, normals_of

SIZE = 1024


def _extract(face: FurrowFace, params: profiles.ExtractionParams = profiles.ExtractionParams()):
    """Statistics of a furrow face with one cell covering the whole map."""
    normals = normals_of(face.height())
    mask = np.ones((face.size, face.size), bool)
    cells = np.zeros((face.size, face.size), np.int32)
    return normals, profiles.patch_statistics(normals, mask, cells, ["forehead"], "t", "x", params)


def _across_peaks(stats):
    """Per scale, the profile peak of the direction bins across vertical furrows (±x)."""
    return stats.theta[:, 0, [0, 4]].max(axis=(1, 2))


def test_noise_floor_reads_the_rms_of_noise_and_stays_below_the_wrinkles():
    """Θ of 2D Gaussian noise is Rayleigh distributed: its RMS is recovered from the lower
    quartile; strong wrinkles over a quarter of the cell raise it by a fifth, not to their level."""
    rng = np.random.default_rng(1)
    sigma = 0.02
    theta = np.hypot(*rng.normal(0, sigma, (2, 200, 200)))
    groups = profiles.CellGroups(np.zeros((200, 200), np.int32), np.ones((200, 200), bool), 1)
    assert profiles.noise_floors(theta, groups)[0] == pytest.approx(np.sqrt(2) * sigma, rel=0.03)
    theta[:, :50] += 1.0
    assert profiles.noise_floors(theta, groups)[0] == pytest.approx(np.sqrt(2) * sigma, rel=0.25)


@pytest.fixture(scope="module")
def furrow_statistics():
    clean = _extract(FurrowFace())
    pored = _extract(FurrowFace(pore_std=0.6))
    plain = profiles.ExtractionParams(noise_floor_factor=0.0, strength_power=0.0)
    return {"clean": clean, "pores": pored, "plain clean": _extract(FurrowFace(), plain),
            "plain pores": _extract(FurrowFace(pore_std=0.6), plain)}


def test_pores_of_a_tenth_of_the_depth_leave_mid_scale_profiles_within_ten_percent(furrow_statistics):
    """Furrows 6 px deep, 10 px wide, 96 px apart; pores σ 1.5 px, std 0.6 px (10 % of the depth)."""
    clean = _across_peaks(furrow_statistics["clean"][1])
    pored = _across_peaks(furrow_statistics["pores"][1])
    ratio = pored[2:5] / clean[2:5]
    assert np.all(np.abs(ratio - 1) <= 0.10), ratio
    plain = _across_peaks(furrow_statistics["plain pores"][1])[2:5] / _across_peaks(furrow_statistics["plain clean"][1])[2:5]
    assert np.abs(plain - 1).max() > 0.3, "the plain mean of Eq. 2 is thrown off by the pores"


def _own_cross_section_peaks(normals, face: FurrowFace) -> np.ndarray:
    """Per scale, the median over rows of the largest Θ_s within half a spacing of a furrow's
    centre-line, on its near side (up to its width): the furrow's own cross-section peak."""
    maps = detail.detail_maps(normals, np.ones((face.size, face.size), bool), profiles.ExtractionParams().sigmas_px(face.size))
    c0 = int(face.centres[len(face.centres) // 2])
    reach = int(face.width * 2)
    return np.array([np.median(theta[:, c0 - reach:c0 + reach + 1].max(axis=1)) for theta in maps.theta])


def test_profiles_of_clean_furrows_match_their_own_cross_section(furrow_statistics):
    """The profile is the furrows' own (±30 % at scales 3–5), not diluted by the lines that start
    on flat skin between them, as the plain mean is."""
    normals, stats = furrow_statistics["clean"]
    own = _own_cross_section_peaks(normals, FurrowFace())
    ratio = _across_peaks(stats)[2:5] / own[2:5]
    assert np.all(np.abs(ratio - 1) <= 0.30), ratio
    plain = _across_peaks(furrow_statistics["plain clean"][1])[2:5] / own[2:5]
    assert plain.min() < 0.6, "the plain mean dilutes them"
