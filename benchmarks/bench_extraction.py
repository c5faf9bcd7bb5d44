"""Statistics extraction (SPEC §9: ≤ 3 s at N = 1024, ≤ 10 s at 2048, m = 6), beside SciPy's
`gaussian_filter` smoothing of the same normal map at the same six σ as the plain reference."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.ndimage import gaussian_filter

from benchmarks.harness import Figure, median_time, wanted

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "leeperrysmith"
TARGETS = {1024: 3.0, 2048: 10.0}


def example_face(size: int):
    """The Lee Perry-Smith displacement map when present, else the built-in demo face."""
    from app.engine import demo, normalmaps, template
    from app.engine.landmarks import read_landmarks
    from app.engine.placement import identity_placement, place_template

    disp = SHARED / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
    marks = Path(__file__).resolve().parents[1] / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
    if disp.is_file() and marks.is_file():
        height = normalmaps.load_height_map(disp, size=size)
        normals = normalmaps.height_to_normals(height, 4.0 * size / 1024)
        placement = place_template(template.default_template(), read_landmarks(marks))
        return normals, np.ones((size, size), bool), placement, "Lee Perry-Smith displacement"
    normals, mask = demo.demo_normals(size)
    return normals, mask, identity_placement(template.default_template()), "demo face"


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import profiles

    for size in (1024, 2048):
        name = f"extraction_{size}"
        if not wanted(name, select):
            continue
        normals, mask, placement, label = example_face(size)
        params = profiles.ExtractionParams()
        ours = median_time(lambda: profiles.extract_statistics(normals, mask, placement, params),
                           repeat=3 if size <= 1024 else 1)
        sigmas = params.sigmas_px(size)
        reference = median_time(lambda: [gaussian_filter(normals[..., c], s) for s in sigmas for c in range(3)],
                                repeat=1, warmup=0)
        yield Figure(name, ours, "s", reference, TARGETS[size],
                     note=f"{label}; reference: scipy gaussian_filter of 3 channels at 6 σ")
