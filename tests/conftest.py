"""Shared fixtures: the real face data beside the repository, synthetic furrow surfaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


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
