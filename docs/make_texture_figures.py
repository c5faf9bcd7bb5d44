"""Regenerate docs/mesh_texture_leeperrysmith.png from the real data in ../shared/data (read in
place): the Lee Perry-Smith head as face maps at N = 1024, rendered headless under a grazing
light (`previews.render_face`) — the bare mesh; with its 4096² displacement map as it was read
before (the texture replacing the mesh's normals over the smooth base frame: nose, lids and lips
go soft); and as it is read now (the texture applied on the mesh's own shading normal and
tangents, then expressed in the base frame). Top row the face, bottom row the eyes and nose
magnified. No flag is given: which way the GLB's v runs against the texture and the landmarks
is found (`orientation.find_orientation`). Prints the shape lost (low-passed normals at σ = 8 px
against the bare mesh) for both readings.

    python docs/make_texture_figures.py
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.engine import conventions, facemaps, previews  # noqa: E402
from app.engine.cells import cell_index_map  # noqa: E402
from app.engine.faces import load_detail, load_face  # noqa: E402

DOCS = Path(__file__).resolve().parent
DATA = next((folder / "shared" / "data" for folder in DOCS.parents if (folder / "shared" / "data").is_dir()),
            DOCS.parent.parent / "shared" / "data")
"""../shared/data beside the checkout (a worktree may sit deeper: the nearest one above)."""
LPS = DATA / "leeperrysmith"
LANDMARKS = DOCS.parent / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
DISP = "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
SIZE = conventions.DEFAULT_SIZE
LIGHT = (-0.35, 0.8, 0.35)
"""From above and the side, grazing: the nose, lid folds and lips cast their shading."""
CREDIT = "Infinite, 3D Head Scan by Lee Perry-Smith, www.triplegangers.com / www.ir-ltd.net (CC BY 3.0)"
REGIONS = {"nose": ("nose",), "eyes": ("eye_L", "eye_R"), "mouth": ("mouth", "upper_lip", "lower_lip")}


def _label(image: np.ndarray, text: str) -> np.ndarray:
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    draw.rectangle([0, 0, 7 * len(text) + 12, 20], fill=(20, 20, 20))
    draw.text((6, 4), text, fill=(235, 235, 235))
    return np.asarray(picture)


def _low_pass(normals: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    m = mask.astype(np.float64)
    weight = np.maximum(ndimage.gaussian_filter(m, sigma), 1e-9)
    out = np.stack([ndimage.gaussian_filter(normals[..., i] * m, sigma) / weight for i in range(3)], -1)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


def shape_lost(textured: facemaps.FaceMaps, bare: facemaps.FaceMaps, sigma: float = 8.0) -> dict[str, float]:
    """Median angle (°) between low-passed textured and bare normals per region, and the 95th
    percentile over the face (the placed template's cells)."""
    mask = textured.mask & bare.mask
    a, b = _low_pass(textured.normals, mask, sigma), _low_pass(bare.normals, mask, sigma)
    angle = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
    cells = cell_index_map(bare.placement, bare.size)
    labels = np.where(cells >= 0, bare.placement.template.regions.ravel()[np.maximum(cells, 0)], "")
    face = mask & (cells >= 0)
    out = {name: float(np.median(angle[face & np.isin(labels, keys)])) for name, keys in REGIONS.items()}
    out["face p95"] = float(np.percentile(angle[face], 95))
    return out


def main() -> Path:
    bare = load_face(LPS / "LeePerrySmith.glb", LANDMARKS, size=SIZE)
    textured = load_face(LPS / "LeePerrySmith.glb", LANDMARKS, size=SIZE, texture=LPS / DISP)
    print(f"orientation: {textured.params['uv_orientation']['note']}")
    detail, detail_mask, _ = load_detail(LPS / DISP, SIZE)
    mask = textured.mask & detail_mask
    before = dataclasses.replace(textured, normals=np.where(mask[..., None], detail, np.float32([0, 0, 1])),
                                 mask=mask)  # the texture replacing the normals over the base frame
    for name, maps in (("before", before), ("now", textured)):
        lost = shape_lost(maps, bare)
        print(f"{name}: " + ", ".join(f"{k} {v:.2f}°" for k, v in lost.items()))
    nose = facemaps.surface_points(bare, np.array([bare.landmarks_uv["nose_tip"]]))[0]
    panels = []
    for zoom, target in ((1.0, None), (2.6, nose)):
        for title, maps in (("bare mesh", bare), ("mesh + displacement map, before", before),
                            ("mesh + displacement map, now", textured)):
            image = previews.render_face(maps, maps.normals, size=640, zoom=zoom, target=target, light=LIGHT)
            panels.append(_label(image, title if zoom == 1.0 else f"{title} (eyes, nose)"))
    figure = previews.tile(panels, columns=3)
    picture = Image.fromarray(figure)
    strip = Image.new("RGB", (picture.width, 22), (255, 255, 255))
    ImageDraw.Draw(strip).text((6, 5), CREDIT, fill=(60, 60, 60))
    out = Image.new("RGB", (picture.width, picture.height + strip.height), (255, 255, 255))
    out.paste(picture, (0, 0))
    out.paste(strip, (0, picture.height))
    path = DOCS / "mesh_texture_leeperrysmith.png"
    out.save(path, optimize=True)
    print(path)
    return path


if __name__ == "__main__":
    main()
