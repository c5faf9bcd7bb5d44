"""The whole pipeline end to end, for `wrinkles apply` and `wrinkles demo`.

face maps → statistics → strokes (re-targeted to the face's placement) → synthesis →
normal map → height (full and delta) → exports, with timings and counts in `report.json`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from app.engine import conventions, export, height, synthesis
from app.engine.strokes import StrokeSet, strokes_placement, transfer_stroke_set
from stats_library.atomic import atomic_write_text

ProgressCallback = Callable[[float, str], None]


def extraction_size(source: str | Path, size: int | None) -> int | None:
    """The map size an example is extracted at: `size` if given, else a face-maps file's own
    (None) and `conventions.DEFAULT_SIZE` for anything else — meshes, photos and images alike,
    so a 4096² scan costs what a 1024² one does unless asked for."""
    if size is not None:
        return int(size)
    import h5py

    return None if Path(source).is_file() and h5py.is_hdf5(source) else conventions.DEFAULT_SIZE


def retarget(stroke_set: StrokeSet, placement) -> tuple[StrokeSet, bool]:
    """The stroke set on the face's placement: transferred through template-cell coordinates
    when it was drawn on another placement (SPEC §6); `True` when it was moved."""
    drawn_on = strokes_placement(stroke_set, placement.template)
    if np.allclose(drawn_on.vertices, placement.vertices, atol=1e-9):
        return stroke_set, False
    return transfer_stroke_set(stroke_set, drawn_on, placement), True


def apply_strokes(face, stats, stroke_set: StrokeSet, out_dir: str | Path, *, mode: str = "sum", gain: float = 1.0,
                  height_method: str = "lsq", mesh_format: str = "obj", displace: str = "delta",
                  normal_convention: str = "opengl", margin: int | None = None, subdivide: str | int = "texel",
                  inputs: dict[str, Any] | None = None, progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Synthesize `stroke_set` on `face` (FaceMaps) with `stats` and write every output.

    Outputs: `normal.exr`, `normal.png`, `height.exr`, `height.png` (+ `height.json`; the
    `full` height), `height_delta.exr` (what the strokes added), `displaced.<fmt>` when the
    face has a mesh (displaced by the `displace` height along its normals, subdivided as
    `subdivide` says, see `export.displaced_mesh`), `report.json`. Maps are padded around
    their UV islands by `margin` texels (default `conventions.margin_px(N)`).
    """
    export.subdivision_levels(subdivide)
    margin = export.margin_texels(margin, face.size)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda fraction, message: None)
    timings: dict[str, float] = {}

    say(0.0, "placing strokes")
    strokes, moved = retarget(stroke_set, face.placement)

    say(0.1, "synthesis")
    t0 = time.perf_counter()
    engine = synthesis.Synthesizer(face.normals, face.mask, stats, face.placement, mode=mode, gain=gain)
    engine.set_strokes(strokes.strokes)
    timings["synthesis"] = time.perf_counter() - t0
    changed = int((np.abs(engine.output - engine.input).max(axis=-1) > 1e-7).sum())

    written: list[Path] = []
    say(0.4, "normal maps")
    t0 = time.perf_counter()
    for name in ("normal.exr", "normal.png"):
        written.append(export.write_normal_map(out / name, engine.output, face.mask, normal_convention, margin))
    timings["normal_export"] = time.perf_counter() - t0

    say(0.5, f"height ({height_method})")
    t0 = time.perf_counter()
    full = height.integrate(engine.output, face.mask, face.texel_size, height_method)
    delta = height.delta_height(engine.output, engine.input, face.mask, face.texel_size, height_method)
    timings["height"] = time.perf_counter() - t0
    units = "px" if face.mesh is None else "mesh units"
    for name, values in (("height.exr", full), ("height.png", full), ("height_delta.exr", delta)):
        written += export.write_height(out / name, values, units, face.mask, margin=margin)
    counts: dict[str, Any] = {}

    if face.mesh is not None:
        say(0.8, "displaced mesh")
        t0 = time.perf_counter()
        mesh = export.displaced_mesh(face.mesh.vertices, face.mesh.faces, face.mesh.uv, face.mesh.vertex_normals,
                                     delta if displace == "delta" else full, subdivide=subdivide, mask=face.mask)
        written += export.write_mesh(out / f"displaced.{mesh_format}", mesh, mesh_format)
        timings["mesh"] = time.perf_counter() - t0
        info = mesh.metadata["subdivision"]
        counts.update({"mesh_vertices": int(len(mesh.vertices)), "mesh_triangles": info["triangles"],
                       "source_triangles": info["source_triangles"], "subdivision_levels": info["levels"],
                       "subdivision_capped": info["capped"]})

    report = {
        "command": "apply",
        "inputs": inputs or {},
        "statistics": {"resolution": stats.resolution, "template_id": stats.template_id,
                       "source": stats.source, "description": stats.description,
                       "provenance": stats.provenance},
        "parameters": {"size": face.size, "mode": mode, "gain": gain, "height_method": height_method,
                       "displace": displace, "normal_convention": normal_convention,
                       "margin_px": margin, "subdivide": str(subdivide), "strokes_retargeted": moved},
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
        "counts": {"strokes": len(strokes.strokes), "points": int(sum(len(s.points) for s in strokes.strokes)),
                   "texels_changed": changed, "texels": int(face.mask.sum()), **counts},
        "outputs": sorted({p.name for p in written} | {"report.json"}),
    }
    atomic_write_text(out / "report.json", json.dumps(report, indent=2))
    say(1.0, "done")
    return report
