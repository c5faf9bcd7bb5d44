"""Shared fixtures: the real face data beside the repository, synthetic furrow surfaces, an
analytic bumped sphere, a small template and the helpers that look at placed templates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.engine.align import CANONICAL_LANDMARKS
from app.engine.cells import uv_to_cell_coords
from app.engine.ellipsoid import LAMBDA_MAX, PHI_MAX
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.placement import Placement
from app.engine.template import Template, default_template, load_template

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
LPS_UV = REPO / "tests" / "data" / "leeperrysmith_uv_landmarks.json"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data` (read in place, never copied); skips when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real face data not found at {SHARED_DATA} (see SPEC §11)")
    return SHARED_DATA


def normals_from_height(height: np.ndarray) -> np.ndarray:
    """Tangent-space normals of a height field in pixels (x right, y up), central differences."""
    hx = np.gradient(height, axis=1)
    hy = -np.gradient(height, axis=0)
    n = np.stack([-hx, -hy, np.ones_like(height)], axis=-1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def gaussian_furrow(distance: np.ndarray, depth: float, width: float) -> np.ndarray:
    """`-a·exp(-x²/w²)`: the valley of SPEC §11's synthetic ground truth."""
    return -depth * np.exp(-(distance / width) ** 2)


# ---- an analytic bumped sphere (the ellipsoid parametrization and face-maps files)

SPHERE_RADIUS, BUMP_HEIGHT, BUMP_WIDTH = 3.0, 0.012, 0.09
SPHERE_BUMPS = [(lc, pc) for lc in (-0.5, 0.0, 0.5) for pc in (-0.45, 0.0, 0.45)]


def sphere_bumps(lam, phi):
    """h, ∂h/∂λ, ∂h/∂φ of the radial bump pattern (relative to SPHERE_RADIUS)."""
    h = np.zeros_like(lam)
    hl = np.zeros_like(lam)
    hp = np.zeros_like(lam)
    for lc, pc in SPHERE_BUMPS:
        g = BUMP_HEIGHT * np.exp(-((lam - lc) ** 2 + (phi - pc) ** 2) / BUMP_WIDTH ** 2)
        h += g
        hl += g * -2 * (lam - lc) / BUMP_WIDTH ** 2
        hp += g * -2 * (phi - pc) / BUMP_WIDTH ** 2
    return h, hl, hp


def sphere_direction(lam, phi):
    return np.stack([np.cos(phi) * np.sin(lam), np.sin(phi), np.cos(phi) * np.cos(lam)], axis=-1)


@pytest.fixture(scope="module")
def bumped_sphere():
    """A lat-long sphere patch of radius SPHERE_RADIUS with radial bumps, analytic vertex normals,
    and landmarks that make the alignment a pure scale + translation."""
    scale, shift = 2.0, np.array([0.3, -0.2, 0.1])
    centre = shift + scale * np.array([0.0, 0.0, -1.0])
    m = 420
    lam, phi = np.meshgrid(np.linspace(-1.05, 1.05, m) * LAMBDA_MAX, np.linspace(-1.05, 1.05, m) * PHI_MAX)
    h, hl, hp = sphere_bumps(lam, phi)
    d = sphere_direction(lam, phi)
    east = np.stack([np.cos(lam), np.zeros_like(lam), -np.sin(lam)], axis=-1)
    north = np.stack([-np.sin(phi) * np.sin(lam), np.cos(phi), -np.sin(phi) * np.cos(lam)], axis=-1)
    normal = d - (hl / ((1 + h) * np.cos(phi)))[..., None] * east - (hp / (1 + h))[..., None] * north
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    vertices = centre + (SPHERE_RADIUS * (1 + h))[..., None] * d
    idx = np.arange(m * m).reshape(m, m)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    mesh = trimesh.Trimesh(vertices.reshape(-1, 3), faces, vertex_normals=normal.reshape(-1, 3), process=False)
    marks = {n: p for n, p in zip(LANDMARK_NAMES, CANONICAL_LANDMARKS * scale + shift)}
    return mesh, marks


# ---- a small template and helpers that look at placed templates


def small_template_doc(rows: int = 3, cols: int = 4) -> dict:
    """A regular rows × cols template over [0.2, 0.8]² with anchors inside it."""
    us = np.linspace(0.2, 0.8, cols + 1)
    vs = np.linspace(0.8, 0.2, rows + 1)
    verts = [[[float(u), float(v)] for u in us] for v in vs]
    regions = [["cheek_L"] * cols for _ in range(rows)]
    regions[1][1] = "nose"
    masked = [[lab == "nose" for lab in row] for row in regions]
    anchors = {
        "eye_outer_L": [0.65, 0.65], "eye_inner_L": [0.55, 0.66], "eye_inner_R": [0.45, 0.66],
        "eye_outer_R": [0.35, 0.65], "nose_tip": [0.5, 0.55], "mouth_L": [0.58, 0.4],
        "mouth_R": [0.42, 0.4], "chin": [0.5, 0.28],
    }  # fmt: skip
    return {
        "format": "wrinkle-template", "version": 1, "id": "small-test", "rows": rows,
        "cols": cols, "vertices": verts, "regions": regions, "masked": masked, "anchors": anchors,
    }  # fmt: skip


def write_file(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


@pytest.fixture
def small_template(tmp_path) -> Template:
    return load_template(write_file(tmp_path / "small.json", small_template_doc()))


def perturbed_placement(template: Template, amount: float, seed: int = 0) -> Placement:
    rng = np.random.default_rng(seed)
    v = np.array(template.vertices)
    step = np.abs(np.diff(v[..., 0], axis=1)).min()
    v = v + rng.uniform(-amount, amount, v.shape) * step
    p = Placement(template, v)
    assert p.non_convex_cells().size == 0
    return p


def cells_near(placement: Placement, uv, radius: float) -> set[int]:
    """Cells containing `uv` or any point of a small circle around it."""
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    pts = np.vstack([[uv], np.asarray(uv) + radius * np.stack([np.cos(ang), np.sin(ang)], 1)])
    cell, a, b = uv_to_cell_coords(placement, pts)
    inside = (a >= -1e-9) & (a <= 1 + 1e-9) & (b >= -1e-9) & (b <= 1 + 1e-9)
    return {int(c) for c in cell[inside]}


def regions_near(placement: Placement, uv, radius: float = 0.01) -> set[str]:
    regions = placement.template.regions.ravel()
    return {str(regions[c]) for c in cells_near(placement, uv, radius)}


def point_in_polygon(x, y, poly) -> bool:
    inside = False
    n = len(poly)
    for k in range(n):
        x1, y1 = poly[k]
        x2, y2 = poly[(k + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def segment_distance(p, a, b) -> float:
    d = b - a
    t = np.clip(np.dot(p - a, d) / np.dot(d, d), 0, 1)
    return float(np.linalg.norm(a + t * d - p))


@pytest.fixture(scope="module")
def anchor_marks():
    """UV landmarks near the default template's anchors (a face slightly smaller than the template)."""
    return {n: np.array(p) * 0.9 + 0.05 for n, p in default_template().anchors.items()}
