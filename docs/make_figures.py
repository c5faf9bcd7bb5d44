"""Regenerate the pictures in docs/ from the real data in ../shared/data (read in place).

    python docs/make_figures.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from app.engine import conventions, normalmaps, previews, profiles

DOCS = Path(__file__).resolve().parent
DATA = DOCS.parent.parent / "shared" / "data" / "leeperrysmith"


def figure7_leeperrysmith(size: int = 1024) -> Path:
    """Fig. 7 view of the Lee Perry-Smith brows and forehead, scales 2–5 (rows)."""
    height = normalmaps.load_height_map(DATA / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg", size=size)
    normals = normalmaps.height_to_normals(height, 4.0 * size / 1024)
    params = profiles.ExtractionParams()
    r0, c0 = (int(x) for x in conventions.uv_to_pixel(0.40, 0.80, size))
    span = int(conventions.scale_px(112, size))
    window = (slice(r0, r0 + span), slice(c0, c0 + 2 * span))
    figure = previews.figure7(normals, np.ones((size, size), bool), params.sigmas_px(size)[1:5],
                              params.max_length_px(size), window)
    image = Image.fromarray(figure)
    image = image.resize((image.width * 2, image.height * 2), Image.NEAREST)
    out = DOCS / "figure7_leeperrysmith.png"
    image.save(out, optimize=True)
    return out


def demo_preview(size: int = 1024) -> Path:
    """The demo head before and after the demo sketch (`wrinkles demo`'s preview.png)."""
    import tempfile

    from app.engine.demo import run_demo

    with tempfile.TemporaryDirectory() as tmp:
        run_demo(Path(tmp), size=size)
        image = Image.open(Path(tmp) / "preview.png")
        out = DOCS / "demo_preview.png"
        image.save(out, optimize=True)
    return out


if __name__ == "__main__":
    print(figure7_leeperrysmith())
    print(demo_preview())
