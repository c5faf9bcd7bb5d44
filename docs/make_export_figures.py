"""Regenerate docs/export_displaced_mesh.png from the real data in ../shared/data (read in place):
the displaced mesh that `wrinkles apply` exports for the Lee Perry-Smith head and the aging
sketch, loaded back from its OBJ file and rendered alone — its own geometry, no normal map —
under a grazing light, beside the normal-mapped head it should match.

    python docs/make_export_figures.py

Columns: the head shaded with the synthesized normal map (the target); the mesh as exported
before (the source's 9 279 vertices displaced by the global `delta` solve; its files had no
normals, so it is shaded with smooth normals of its geometry, as a renderer would); the mesh
as exported now (subdivided to texel density where the height varies, local `delta`), shaded
with the normals in its file; and the same with smooth normals of its geometry alone. The
statistics are extracted from Grace Hopper's photo and drawn at gain 1, as in
docs/make_wrinkle_figures.py, at the default map size N = 1024.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.engine import conventions, export, facemaps, height, previews, profiles, synthesis  # noqa: E402
from app.engine.faces import load_face
from app.engine.strokes import load_stroke_set  # noqa: E402

DOCS = Path(__file__).resolve().parent
DATA = next((folder / "shared" / "data" for folder in DOCS.parents if (folder / "shared" / "data").is_dir()),
            DOCS.parent.parent / "shared" / "data")
"""../shared/data beside the checkout (a worktree may sit deeper: the nearest one above)."""
TESTS = DOCS.parent / "tests" / "data"
SIZE = conventions.DEFAULT_SIZE
LIGHT = (-0.15, 0.9, 0.35)
"""From above, grazing: a furrow's upper wall is lit, its lower wall in shadow."""
CREDIT = ("Head: Infinite, 3D Head Scan by Lee Perry-Smith, www.triplegangers.com / www.ir-ltd.net (CC BY 3.0); "
          "statistics from Commodore Grace M. Hopper, US Navy photo by James S. Davis (public domain)")


def _label(image: np.ndarray, text: str) -> np.ndarray:
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    draw.rectangle([0, 0, 7 * len(text) + 12, 20], fill=(20, 20, 20))
    draw.text((6, 4), text, fill=(235, 235, 235))
    return np.asarray(picture)


def _old_delta(output: np.ndarray, head) -> np.ndarray:
    """The `delta` height as it was exported before: the slope change integrated over the whole mask."""
    ox, oy = height.slopes(output, head.texel_size, head.mask)
    ix, iy = height.slopes(head.normals, head.texel_size, head.mask)
    return height.integrate_slopes(ox - ix, oy - iy, head.mask, "lsq")


def _reloaded(path: Path, own_normals: bool) -> facemaps.MeshData:
    """An exported mesh file read back: with the normals written in it (what renderers shade
    with) or, without `own_normals`, smooth normals of its geometry alone (welded at seams)."""
    import trimesh

    mesh = trimesh.load(path, process=False)  # (force="mesh" would drop the file's normals)
    if isinstance(mesh, trimesh.Scene):
        (mesh,) = mesh.geometry.values()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    uv = np.asarray(mesh.visual.uv, dtype=np.float64)
    if own_normals:
        return facemaps.MeshData(vertices, faces, uv, np.asarray(mesh.vertex_normals, dtype=np.float64))
    _, pid = np.unique(vertices, axis=0, return_inverse=True)
    pid = pid.ravel()
    corners = vertices[faces]
    area_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    sums = np.zeros((pid.max() + 1, 3))
    for k in range(3):
        np.add.at(sums, pid[faces[:, k]], area_normals)
    normals = sums[pid] / np.maximum(np.linalg.norm(sums[pid], axis=1, keepdims=True), 1e-12)
    return facemaps.MeshData(vertices, faces, uv, normals)


def main() -> Path:
    head = load_face(DATA / "leeperrysmith" / "LeePerrySmith.glb", TESTS / "leeperrysmith_uv_landmarks.json",
                              size=SIZE, flip_v=True)
    photo = load_face(DATA / "photo_gracehopper" / "grace_hopper.jpg", TESTS / "gracehopper_landmarks_uv.json",
                               size=SIZE, photo=True)
    stats = profiles.extract_statistics(photo.normals, photo.mask, photo.placement)
    strokes = load_stroke_set(DOCS / "leeperrysmith_aging.strokes.json").strokes
    output = synthesis.synthesize(head.normals, head.mask, stats, head.placement, strokes)
    m = head.mesh
    meshes = {
        "before": export.displaced_mesh(m.vertices, m.faces, m.uv, m.vertex_normals, _old_delta(output, head),
                                        subdivide="none"),
        "now": export.displaced_mesh(m.vertices, m.faces, m.uv, m.vertex_normals,
                                     height.delta_height(output, head.normals, head.mask, head.texel_size),
                                     subdivide="texel", mask=head.mask),
    }
    loaded = {}
    with tempfile.TemporaryDirectory(prefix="wrinkles-export-figure-") as tmp:
        for name, mesh in meshes.items():
            path = Path(tmp) / f"{name}.obj"
            export.write_mesh(path, mesh)
            loaded[name] = _reloaded(path, own_normals=name == "now")
            if name == "now":
                loaded["geometry"] = _reloaded(path, own_normals=False)
    titles = {"before": f"exported before, {len(meshes['before'].faces):,} triangles, no normals",
              "now": f"exported now, {len(meshes['now'].faces):,} triangles, its normals",
              "geometry": "now, normals of its geometry alone"}
    views = [("whole head", dict(zoom=1.0)), ("forehead", dict(zoom=2.6, pan=(0.0, 0.33))),
             ("crow's feet", dict(zoom=4.0, pan=(-0.3, 0.03))), ("nasolabial", dict(zoom=3.2, pan=(-0.1, -0.2)))]
    tiles = []
    for view_name, view in views:
        tiles.append(_label(previews.render_face(head, output, size=400, light=LIGHT, **view),
                            f"{view_name}: normal map (target)"))
        for name, mesh in loaded.items():
            tiles.append(_label(previews.render_face(head, head.normals, size=400, light=LIGHT, mesh=mesh, **view),
                                f"{view_name}: {titles[name]}"))
    picture = previews.tile(tiles, 4)
    credit = np.full((22, picture.shape[1], 3), 255, np.uint8)
    image = Image.fromarray(np.concatenate([picture, credit]))
    ImageDraw.Draw(image).text((6, picture.shape[0] + 5), CREDIT, fill=(60, 60, 60))
    out = DOCS / "export_displaced_mesh.png"
    image.save(out, optimize=True)
    return out


if __name__ == "__main__":
    print(main())
