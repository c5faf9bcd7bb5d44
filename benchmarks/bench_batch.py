"""Batch throughput (SPEC §12 `wrinkles batch apply`): faces per second on a local Dask cluster
of two workers, beside the plain reference of the same faces through `apply_strokes` one after
another in this process. Skipped with a note when the `batch` extra (Dask) is missing."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Iterator

from benchmarks.harness import Figure, wanted

FACES = 8
SIZE = 1024


def _inputs(folder: Path):
    """FACES normal-map images of the demo example face, its statistics entry and the demo sketch."""
    from app.engine import demo, imagefiles, profiles, template
    from app.engine.normalmaps import encode_normal_map
    from app.engine.placement import identity_placement
    from app.engine.strokes import save_stroke_set
    from stats_library.stores.hdf5 import HDF5Store

    normals, mask = demo.demo_normals(SIZE)
    stats = profiles.extract_statistics(normals, mask, identity_placement(template.default_template()))
    HDF5Store(folder / "lib.h5").put("demo", stats)
    image = folder / "face_0.png"
    imagefiles.write_png16(image, encode_normal_map(normals))
    faces = [image] + [folder / f"face_{i}.png" for i in range(1, FACES)]
    for face in faces[1:]:
        face.write_bytes(image.read_bytes())
    save_stroke_set(demo.demo_stroke_set(), folder / "sketch.strokes.json")
    return faces, f"h5:{folder / 'lib.h5'}#demo", folder / "sketch.strokes.json", stats


def run(select: list[str]) -> Iterator[Figure]:
    if not wanted("batch_apply_faces_per_s", select):
        return
    try:
        from app import batch

        batch.require_dask()
    except Exception as exc:  # the optional extra is absent: say so, measure nothing
        print(f"batch: skipped ({exc})")
        return
    from app.engine.faces import load_face
    from app.engine.pipeline import apply_strokes
    from app.engine.strokes import load_stroke_set

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        faces, entry, sketch, stats = _inputs(folder)
        t0 = time.perf_counter()
        for face in faces:
            apply_strokes(load_face(face, size=None), stats, load_stroke_set(sketch), folder / "seq" / face.stem)
        sequential = time.perf_counter() - t0
        t0 = time.perf_counter()
        summary = batch.batch_apply([str(f) for f in faces], sketch, folder / "batch", stats=entry, workers=2)
        parallel = time.perf_counter() - t0
        failed = [o for o in summary.outcomes if o.status != "done"]
        yield Figure("batch_apply_faces_per_s", FACES / parallel, "1/s", FACES / sequential, None, better="higher",
                     note=f"{FACES} faces at N = {SIZE}, 2 workers, cluster start included ({parallel:.1f} s; "
                          f"sequential apply_strokes {sequential:.1f} s){'; FAILED: ' + str(failed) if failed else ''}")
