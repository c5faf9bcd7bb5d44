"""The `wrinkles` command line (SPEC §12): argument parsing only; every command calls the engine.

Exit status 0 on success, 2 on bad usage or bad input with one line on stderr naming the
file and the problem. Outputs are written atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from app import __version__

EXPECTED_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError, KeyError)


class UsageError(ValueError):
    """Bad command-line usage that argparse cannot see."""


def _positive_size(text: str) -> int:
    try:
        size = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be a whole number, not {text!r}") from None
    if not 16 <= size <= 16384:
        raise argparse.ArgumentTypeError(f"--size {size} is outside 16..16384")
    return size


def _margin(text: str) -> int:
    try:
        margin = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--margin must be a whole number of texels, not {text!r}") from None
    if not 0 <= margin <= 4096:
        raise argparse.ArgumentTypeError(f"--margin {margin} is outside 0..4096")
    return margin


def _subdivide(text: str) -> str | int:
    from app.engine.export import subdivision_levels

    text = text.strip().lower()
    try:
        subdivision_levels(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--subdivide: {exc}") from None
    return int(text) if text.isdigit() else text


def _add_export_options(p: argparse.ArgumentParser, mesh: bool = True) -> None:
    """`--margin` (and `--subdivide` for commands that write a displaced mesh)."""
    from app.engine import conventions

    p.add_argument("--margin", type=_margin, default=None, metavar="PX",
                   help="pad each UV island of the exported maps outwards by PX texels (their nearest edge "
                   f"value; the flat normal beyond) so mipmaps and seams do not bleed (default "
                   f"{conventions.DEFAULT_MARGIN_PX} at N = {conventions.REFERENCE_SIZE}, scaled with N)")
    if mesh:
        p.add_argument("--subdivide", type=_subdivide, default="texel", metavar="none|texel|K",
                       help="displaced mesh: split its triangles where the height varies to about one vertex "
                       "per texel (texel, default), K times, or not at all (none); never beyond a cap of about two million "
                       "triangles (report.json says where it stopped)")


def _load_example(args, source: str | None = None):
    """The face given on the command line (`source`, default `args.source`) as `FaceMaps` (§2,
    §12 FACE/SOURCE arguments)."""
    from app.engine.faces import load_face

    source = Path(args.source if source is None else source)
    if not source.is_file():
        raise UsageError(f"{source}: no such file")
    if args.displacement is not None and args.displacement <= 0:
        raise UsageError(f"--displacement must be positive, not {args.displacement}")
    face = load_face(source, args.landmarks, **_load_options(args))
    if face.approximate:
        print(f"{source.name}: note: maps from a photo are an APPROXIMATION (normals from shading, "
              "h = -k (I - G*I)); lighting, albedo and glasses leak in", file=sys.stderr)
    if face.params.get("uv_orientation", {}).get("note"):
        print(f"{source.name}: note: {face.params['uv_orientation']['note']} "
              "(--[no-]flip-v, --[no-]flip-u to set it)", file=sys.stderr)
    return face


def _load_options(args) -> dict:
    """`load_face`'s keywords from the options of `_add_face_options` and `--size`."""
    return {"size": args.size, "flip_green": args.flip_green, "texture": args.texture, "uv": args.uv,
            "flip_v": args.flip_v, "flip_u": args.flip_u, "displacement": args.displacement, "photo": args.photo}


def _add_face_options(p: argparse.ArgumentParser) -> None:
    """The options of `_load_example`, shared by `maps` and `extract`."""
    from app.engine import conventions

    p.add_argument("--landmarks", metavar="L.json", help="landmarks: [x, y, z] for a mesh, [u, v] for an image, "
                   "a photo (its own u, v) or a mesh's own UVs")
    p.add_argument("--texture", metavar="IMG", help="mesh only: detail texture in the mesh's UVs (tangent-space "
                   "normal map, or grey displacement map)")
    p.add_argument("--uv", choices=("own", "ellipsoid"), default=None,
                   help="mesh only: its own UVs (default when it has them) or the fitted ellipsoid")
    p.add_argument("--flip-v", action=argparse.BooleanOptionalAction, default=None,
                   help="mesh only: read the mesh file's v the other way (--flip-v) or as it is (--no-flip-v) "
                   "against its texture and [u, v] landmarks; default: found from them and said on stderr")
    p.add_argument("--flip-u", action=argparse.BooleanOptionalAction, default=None,
                   help="mesh only: the same for u")
    p.add_argument("--photo", action="store_true", help="SOURCE is a photo (approximate: normals from shading)")
    p.add_argument("--displacement", type=float, metavar="STRENGTH", default=None,
                   help="SOURCE (or --texture) is a height image; STRENGTH = height of the full grey range in "
                   f"pixels of the map (of size N; the app's default is {conventions.DEFAULT_STRENGTH_PX:g} at "
                   f"N = {conventions.REFERENCE_SIZE}); with --photo, k of the height proxy")
    p.add_argument("--flip-green", action="store_true", help="the normal map is DirectX (−Y)")


def _progress_printer(quiet: bool):
    if quiet:
        return None
    start = time.perf_counter()

    def report(fraction: float, message: str) -> None:
        print(f"\r[{fraction * 100:5.1f}%] {time.perf_counter() - start:6.1f}s {message:<50}", end="",
              file=sys.stderr, flush=True)
        if fraction >= 1.0:
            print(file=sys.stderr)

    return report


def cmd_extract(args) -> int:
    from app.engine import profiles
    from app.engine.pipeline import extraction_size
    from stats_library.atomic import file_source
    from stats_library.registry import open_store

    store = open_store(args.store)
    from stats_library.stores.hdf5 import check_entry_name

    check_entry_name(args.name)
    if not args.overwrite and args.name in store.list():
        raise UsageError(f"{args.store}: entry '{args.name}' exists already (use --overwrite to replace it)")
    args.size = extraction_size(args.source, args.size)
    face = _load_example(args)
    stats = profiles.extract_statistics(
        face.normals, face.mask, face.placement, progress=_progress_printer(args.quiet),
        source=file_source(args.source),
        description=args.description or f"extracted from {Path(args.source).name}", extra_params=face.params)
    store.put(args.name, stats, overwrite=args.overwrite)
    print(f"{args.store}#{args.name}: {stats.n_scales} scales, {stats.n_cells} cells, "
          f"{int(stats.lines.sum())} traced lines, extent {[int(e) for e in stats.extent]} px")
    return 0


def cmd_maps(args) -> int:
    from app.engine import facemaps

    face = _load_example(args)
    facemaps.save_facemaps(face, args.output)
    inside = face.texel_size[face.mask]
    print(f"{args.output}: {face.kind} maps {face.size}×{face.size}, {int(face.mask.sum())} texels in the mask, "
          f"texel size {float(inside.min()):.4g}..{float(inside.max()):.4g}, template "
          f"{face.placement.template_id} placed by {face.placement.fit_info.get('method')}")
    return 0


def cmd_stats_list(args) -> int:
    from stats_library.registry import open_store

    store = open_store(args.store)
    for name in store.list():
        info = store.describe(name)
        note = "\tOUTDATED: extract it again" if info.get("outdated") else ""
        print(f"{name}\t{info['resolution']}px\t{info['n_scales']} scales\t{info['template_id']}\t"
              f"{info['source'].get('file', '')}\t{info['description']}{note}")
    return 0


def cmd_stats_show(args) -> int:
    from stats_library.registry import open_store, split_entry_uri

    store_uri, name = split_entry_uri(args.entry)
    stats = open_store(store_uri).get(name)
    summary = stats.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.entry}: {stats.description}")
    print(f"  resolution {stats.resolution} px, template {stats.template_id}, created {stats.created}")
    for source in stats.source.get("sources", [stats.source]):
        print(f"  source {source.get('file', '?')} sha256 {source.get('sha256', '?')[:12]}")
    print(f"  sigmas {[round(float(s), 2) for s in stats.sigmas_px]} px, extent {[int(e) for e in stats.extent]} px")
    if stats.provenance:
        from stats_library.recipes import OPERATOR_OPS, format_recipe

        kind = "recipe" if stats.provenance.get("op") in OPERATOR_OPS else "provenance"
        print(f"  {kind} {format_recipe(stats.provenance)}")
    print(f"  {'region':<14} {'cells':>5}  peak θ per scale (mrad)")
    for region, info in summary["regions"].items():
        peaks = " ".join(f"{p * 1000:6.2f}" for p in info["peak_theta"])
        print(f"  {region:<14} {info['cells']:>5}  {peaks}")
    return 0


def _output_entry(uri: str, overwrite: bool) -> str:
    """Check an operator's `-o STORE#NAME` before any computing: usable URI and name, and no
    existing entry unless `--overwrite` (the store's put refuses again, atomically)."""
    from stats_library.registry import open_store, split_entry_uri
    from stats_library.stores.hdf5 import check_entry_name

    store_uri, name = split_entry_uri(uri)
    check_entry_name(name)
    if not overwrite and name in open_store(store_uri).list():
        raise UsageError(f"{uri}: entry exists already (use --overwrite to replace it)")
    return uri


def _store_result(uri: str, stats, overwrite: bool) -> int:
    from stats_library.recipes import format_recipe
    from stats_library.registry import put_entry

    put_entry(uri, stats, overwrite=overwrite)
    print(f"{uri}: {format_recipe(stats.provenance)}")
    return 0


def _comma_list(text: str | None, what: str, convert=str) -> list | None:
    if text is None:
        return None
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise UsageError(f"{what} {text!r} has an empty item: expected e.g. {'1,2' if convert is int else 'forehead,glabella'}")
    try:
        return [convert(item) for item in items]
    except ValueError:
        raise UsageError(f"{what} {text!r} must be comma-separated whole numbers, e.g. 1,2") from None


def _region_list(text: str | None) -> list[str] | None:
    """`--regions forehead,cells:3,4,glabella` → ["forehead", "cells:3,4", "glabella"]: a bare
    number continues the `cells:` list before it (region names are never numbers)."""
    items = _comma_list(text, "--regions")
    if items is None:
        return None
    regions: list[str] = []
    for item in items:
        if item.isdigit() and regions and regions[-1].startswith("cells:"):
            regions[-1] += f",{item}"
        else:
            regions.append(item)
    return regions


def _weighted_entry(text: str) -> tuple[str, float]:
    """`STORE#NAME:W` → (STORE#NAME, W): the weight follows the last ':' after the '#' (store
    URIs contain ':' too, e.g. h5:lib.h5#A:0.5)."""
    import math

    store, sep, rest = text.rpartition("#")
    name, colon, weight = rest.rpartition(":")
    if not sep or not colon:
        raise UsageError(f"'{text}': expected STORE#NAME:WEIGHT, e.g. lib.h5#A:0.5")
    try:
        value = float(weight)
    except ValueError:
        raise UsageError(f"'{text}': weight {weight!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"'{text}': weight {weight!r} is not finite")
    return f"{store}#{name}", value


def cmd_stats_scale(args) -> int:
    from stats_library import operators
    from stats_library.registry import get_entry

    out = _output_entry(args.output, args.overwrite)
    regions = _region_list(args.regions)
    scales = _comma_list(args.scales, "--scales", int)
    result = operators.scale(get_entry(args.entry), args.factor, regions=regions, scales=scales)
    return _store_result(out, result, args.overwrite)


def cmd_stats_blend(args) -> int:
    from stats_library import operators
    from stats_library.registry import get_entry

    out = _output_entry(args.output, args.overwrite)
    weighted = [_weighted_entry(text) for text in args.entries]
    result = operators.blend([(get_entry(uri), weight) for uri, weight in weighted])
    return _store_result(out, result, args.overwrite)


def cmd_stats_mix(args) -> int:
    from stats_library import operators
    from stats_library.registry import get_entry

    out = _output_entry(args.output, args.overwrite)
    choices = []
    for text in args.region:
        key, sep, uri = text.partition("=")
        if not sep or not key or not uri:
            raise UsageError(f"--region '{text}': expected REGION=STORE#NAME, e.g. forehead=lib.h5#A")
        choices.append((key, uri))
    result = operators.mix([(key, get_entry(uri)) for key, uri in choices], default=get_entry(args.default))
    return _store_result(out, result, args.overwrite)


def cmd_stats_recipe(args) -> int:
    from stats_library.recipes import format_recipe
    from stats_library.registry import get_entry

    stats = get_entry(args.entry)
    print(json.dumps(stats.provenance, indent=2) if args.json else format_recipe(stats.provenance, indent=2))
    return 0


def cmd_stats_eval(args) -> int:
    from stats_library import operators, recipes
    from stats_library.registry import get_entry

    out = _output_entry(args.output, args.overwrite)
    if Path(args.recipe).is_file() or "#" not in args.recipe:
        recipe = recipes.load_recipe(args.recipe)
    else:
        recipe = get_entry(args.recipe).provenance
        if recipe.get("op") not in recipes.OPERATOR_OPS:
            raise UsageError(f"{args.recipe}: was not made by operators (provenance op {recipe.get('op')!r}), "
                             "so it has no recipe to re-evaluate")
    return _store_result(out, operators.evaluate(recipe), args.overwrite)


def cmd_demo(args) -> int:
    from app.engine import demo

    report = demo.run_demo(Path(args.output), size=args.size, progress=_progress_printer(args.quiet),
                           margin=args.margin, subdivide=args.subdivide)
    for name in report["outputs"]:
        print(Path(args.output) / name)
    return 0


def cmd_height(args) -> int:
    import math

    from app.engine import export, height, normalmaps
    from app.engine.imagefiles import ImageFileError, read_image

    output = Path(args.output)
    if output.suffix.lower() not in (".exr", ".png"):
        raise UsageError(f"{output}: height output must end in .exr (float32) or .png (16-bit + .json sidecar)")
    if not output.parent.is_dir():
        raise UsageError(f"{output}: folder {output.parent} does not exist")
    if args.texel_size is not None and not (math.isfinite(args.texel_size) and args.texel_size > 0):
        raise UsageError(f"--texel-size must be a positive number, not {args.texel_size}")
    normals, mask = normalmaps.load_normal_map(args.normalmap, flip_green=args.flip_green)
    if args.mask:
        values = read_image(args.mask)
        grey = values if values.ndim == 2 else values[..., 0]
        if grey.shape != mask.shape:
            raise ImageFileError(args.mask, f"mask is {grey.shape[1]}×{grey.shape[0]} but the normal map is "
                                            f"{mask.shape[1]}×{mask.shape[0]}")
        mask &= grey > 0.5
        if not mask.any():
            raise ImageFileError(args.mask, "mask selects no valid texel of the normal map")
    heights = height.integrate(normals, mask, texel_size=args.texel_size or 1.0, method=args.method)
    units = "px" if args.texel_size is None else "texel-size units"
    written = export.write_height(output, heights, units=units, mask=mask, margin=args.margin, header={
        "method": args.method, "texelSize": repr(args.texel_size or 1.0), "source": Path(args.normalmap).name})
    for path in written:
        print(path)
    return 0


def _face(args, source: str, landmarks: str | None = None):
    from app.engine.faces import load_face

    return load_face(source, landmarks=landmarks, size=args.size, flip_green=getattr(args, "flip_green", False))


def cmd_apply(args) -> int:
    from app.engine.pipeline import apply_strokes
    from app.engine.strokes import load_stroke_set
    from stats_library.atomic import file_sha256
    from stats_library.registry import open_store, split_entry_uri

    store_uri, name = split_entry_uri(args.stats)
    stats = open_store(store_uri).get(name)
    stroke_set = load_stroke_set(args.strokes)
    options = _synthesis_options(args)
    face = _load_example(args, args.face)
    inputs = {"face": {"file": str(args.face), "sha256": file_sha256(args.face)},
              "strokes": {"file": str(args.strokes), "sha256": file_sha256(args.strokes)},
              "statistics": args.stats}
    report = apply_strokes(face, stats, stroke_set, args.output, inputs=inputs, progress=_progress_printer(args.quiet),
                           **options)
    for output in report["outputs"]:
        print(Path(args.output) / output)
    return 0


def _synthesis_options(args) -> dict:
    """`apply_strokes`' keywords from the options of `_add_synthesis_options`."""
    if args.gain <= 0:
        raise UsageError(f"--gain must be positive, not {args.gain}")
    return {"mode": args.mode, "gain": args.gain, "height_method": args.height, "mesh_format": args.mesh_format,
            "displace": args.displace, "normal_convention": "directx" if args.directx else "opengl",
            "margin": args.margin, "subdivide": args.subdivide}


def _add_synthesis_options(p: argparse.ArgumentParser) -> None:
    """The synthesis and export options shared by `apply` and `batch apply`."""
    p.add_argument("--mode", choices=["sum", "paper"], default="sum", help="how scales combine (default sum)")
    p.add_argument("--gain", type=float, default=1.0, help="global synthesis gain (default 1)")
    p.add_argument("--height", choices=["lsq", "dm11", "fft"], default="lsq", help="normal-to-height method")
    p.add_argument("--mesh-format", choices=["obj", "ply", "glb"], default="obj", help="displaced mesh format")
    p.add_argument("--displace", choices=["delta", "full"], default="delta",
                   help="displace the mesh by what the strokes added (delta, default) or by all detail (full)")
    p.add_argument("--directx", action="store_true", help="write normal maps with DirectX (−Y) green")
    _add_export_options(p)


def _print_outcome(outcome) -> None:
    if outcome.status == "failed":
        print(f"wrinkles: error: {outcome.line()}", file=sys.stderr, flush=True)
    else:
        print(outcome.line(), flush=True)


def _batch_status(summary) -> int:
    print(summary.line())
    return 2 if summary.failed else 0


def cmd_batch_extract(args) -> int:
    from app import batch

    summary = batch.batch_extract(args.models, args.store, landmarks_dir=args.landmarks_dir, landmarks=args.landmarks,
                                  load_options=_load_options(args), scheduler=args.scheduler, workers=args.workers,
                                  on_outcome=_print_outcome)
    return _batch_status(summary)


def cmd_batch_apply(args) -> int:
    from app import batch

    summary = batch.batch_apply(args.faces, args.strokes, args.output, stats=args.stats, recipe=args.recipe,
                                size=args.size, landmarks_dir=args.landmarks_dir, flip_green=args.flip_green,
                                options=_synthesis_options(args), scheduler=args.scheduler, workers=args.workers,
                                on_outcome=_print_outcome)
    return _batch_status(summary)


def _add_cluster_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (e.g. tcp://host:8786) "
                   "instead of a local cluster; its workers must see the same files")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="local cluster: K worker processes of one thread (default: the CPU count)")


def cmd_strokes_transfer(args) -> int:
    import numpy as np

    from app.engine.strokes import load_stroke_set, save_stroke_set, strokes_placement, transfer_stroke_set

    stroke_set = load_stroke_set(args.strokes)
    source = _face(args, args.source, args.from_landmarks).placement
    target = _face(args, args.target, args.to_landmarks).placement
    if stroke_set.template is not None and "vertices" in stroke_set.template:
        drawn = strokes_placement(stroke_set, source.template)
        if not np.allclose(drawn.vertices, source.vertices, atol=1e-6):
            print(f"wrinkles: note: {args.strokes} was drawn on another placement than {args.source}'s; "
                  "using the one recorded in the stroke set", file=sys.stderr)
            source = drawn
    save_stroke_set(transfer_stroke_set(stroke_set, source, target), args.output)
    print(args.output)
    return 0


def cmd_gui(args) -> int:
    """The application (SPEC §8); `--self-test OUT.png` is its smoke check, `--smoke` the same
    with the screenshot thrown away (for bundles, where there may be nowhere to keep it)."""
    from app.ui.app import run

    if args.smoke:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="wrinkles-smoke-") as tmp:
            return run(None, str(Path(tmp) / "smoke.png"))
    return run(args.project, args.self_test)


def build_parser() -> argparse.ArgumentParser:
    from app.engine import conventions

    parser = argparse.ArgumentParser(prog="wrinkles", description="Wrinkle Studio: realistic facial wrinkles "
                                     "from sketchy drawings, augmented with statistics of example faces.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("gui", help="the application (also `wrinkles` with no command)")
    p.add_argument("project", metavar="PROJECT", nargs="?", help="project file (*.wrinkles) to open")
    p.add_argument("--self-test", metavar="OUT.png", help="open the demo, draw one stroke with synthetic pen "
                   "events, save a screenshot of the window and exit (0 = the app works)")
    p.add_argument("--smoke", action="store_true", help="the self-test without a screenshot: open the demo, "
                   "draw one stroke, exit 0 when the app works")
    p.set_defaults(func=cmd_gui)

    p = sub.add_parser("height", help="normal-to-height integration of a normal map (SPEC §7)")
    p.add_argument("normalmap", metavar="NORMALMAP", help="tangent-space normal map (PNG/JPEG/EXR)")
    p.add_argument("-o", "--output", required=True, metavar="HEIGHT.exr",
                   help="output: .exr (float32) or .png (16-bit, scale and midpoint in a .json beside it)")
    p.add_argument("--method", choices=("lsq", "dm11", "fft"), default="lsq",
                   help="lsq: least-squares Poisson (default); dm11: ray integration; fft: Frankot–Chellappa")
    p.add_argument("--mask", metavar="M.png", help="only texels where this image is brighter than 0.5")
    p.add_argument("--texel-size", type=float, default=None, metavar="L",
                   help="world length of one texel (default: heights in pixels)")
    p.add_argument("--flip-green", action="store_true", help="the normal map is DirectX (−Y)")
    _add_export_options(p, mesh=False)
    p.set_defaults(func=cmd_height)

    p = sub.add_parser("demo", help="the pipeline on the built-in demo face, headless")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the outputs")
    p.add_argument("--size", type=_positive_size, default=conventions.DEFAULT_SIZE,
                   help=f"map size N (default {conventions.DEFAULT_SIZE})")
    _add_export_options(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("extract", help="wrinkle statistics of an example face, stored as a library entry")
    p.add_argument("source", metavar="SOURCE", help="face-maps file (.h5), mesh, normal-map image (PNG/JPEG/EXR), "
                   "with --displacement a height/displacement image, or with --photo a photo")
    p.add_argument("-s", "--store", required=True, metavar="STORE", help="statistics store URI (h5:lib.h5 or lib.h5)")
    p.add_argument("-n", "--name", required=True, metavar="NAME", help="entry name")
    p.add_argument("--size", type=_positive_size, default=None, help="resample the maps to N × N first "
                   f"(default {conventions.DEFAULT_SIZE} for meshes, photos and images, whatever their own size; "
                   "a face-maps file keeps its own)")
    _add_face_options(p)
    p.add_argument("--description", metavar="TEXT", help="free text stored with the entry")
    p.add_argument("--overwrite", action="store_true", help="replace an existing entry of that name")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_extract)

    p = sub.add_parser("maps", help="face maps (SPEC §2) of a mesh, a normal-map image or a photo, as FACE.h5")
    p.add_argument("source", metavar="MODEL", help="mesh (OBJ, PLY, STL, OFF, GLB, GLTF), normal-map image, or "
                   "with --photo a photo")
    p.add_argument("-o", "--output", required=True, metavar="FACE.h5", help="face-maps file to write")
    p.add_argument("--size", type=_positive_size, default=conventions.DEFAULT_SIZE,
                   help=f"map size N (default {conventions.DEFAULT_SIZE})")
    _add_face_options(p)
    p.set_defaults(func=cmd_maps)

    p = sub.add_parser("apply", help="synthesize a stroke set on a face and export normal, height and mesh")
    p.add_argument("face", metavar="FACE", help="face-maps .h5 file, mesh (with --landmarks) or normal-map image")
    p.add_argument("--stats", required=True, metavar="STORE#NAME", help="statistics entry")
    p.add_argument("--strokes", required=True, metavar="S.json", help="stroke set (*.strokes.json)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the outputs")
    p.add_argument("--size", type=_positive_size, default=None,
                   help=f"map size N for meshes (default {conventions.DEFAULT_SIZE})")
    _add_face_options(p)
    _add_synthesis_options(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_apply)

    batch_cmd = sub.add_parser("batch", help="many faces at once on Dask (needs the 'batch' extra)")
    bsub = batch_cmd.add_subparsers(dest="batch_command", metavar="ACTION")
    p = bsub.add_parser("extract", help="statistics of many example faces into one library (entry = file stem)")
    p.add_argument("models", metavar="MODEL", nargs="+", help="face-maps files, meshes or images (as for extract)")
    p.add_argument("-s", "--store", required=True, metavar="STORE", help="statistics store URI")
    p.add_argument("--size", type=_positive_size, default=None, help="resample the maps to N × N first "
                   f"(default {conventions.DEFAULT_SIZE}; face-maps files keep their own)")
    p.add_argument("--landmarks-dir", metavar="DIR", help="landmarks of each MODEL as DIR/<stem>.json or "
                   "DIR/<stem>.landmarks.json (default: <stem>.landmarks.json beside it, else --landmarks)")
    _add_face_options(p)
    _add_cluster_options(p)
    p.set_defaults(func=cmd_batch_extract)
    p = bsub.add_parser("apply", help="one stroke set on many faces; outputs in DIR/<face stem>/")
    p.add_argument("faces", metavar="FACE", nargs="+", help="face-maps files, meshes or normal-map images")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--stats", metavar="STORE#NAME", help="statistics entry")
    which.add_argument("--recipe", metavar="R.json", help="statistics recipe (JSON), evaluated once per worker")
    p.add_argument("--strokes", required=True, metavar="S.json", help="stroke set (*.strokes.json)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for one sub-folder per face")
    p.add_argument("--size", type=_positive_size, default=None,
                   help=f"map size N for meshes (default {conventions.DEFAULT_SIZE})")
    p.add_argument("--landmarks-dir", metavar="DIR", help="landmarks of each FACE as DIR/<stem>.json or "
                   "DIR/<stem>.landmarks.json (default: <stem>.landmarks.json beside it)")
    p.add_argument("--flip-green", action="store_true", help="the faces' normal maps are DirectX (−Y)")
    _add_synthesis_options(p)
    _add_cluster_options(p)
    p.set_defaults(func=cmd_batch_apply)

    strokes_cmd = sub.add_parser("strokes", help="stroke sets")
    tsub = strokes_cmd.add_subparsers(dest="strokes_command", metavar="ACTION")
    p = tsub.add_parser("transfer", help="re-target a stroke set from one face to another (template cells)")
    p.add_argument("strokes", metavar="S.json")
    p.add_argument("--from", dest="source", required=True, metavar="FACE_A")
    p.add_argument("--to", dest="target", required=True, metavar="FACE_B")
    p.add_argument("--from-landmarks", metavar="L.json", help="landmarks of FACE_A when it is a mesh or image")
    p.add_argument("--to-landmarks", metavar="L.json", help="landmarks of FACE_B when it is a mesh or image")
    p.add_argument("--size", type=_positive_size, default=None, help="map size for meshes")
    p.add_argument("-o", "--output", required=True, metavar="S2.json")
    p.set_defaults(func=cmd_strokes_transfer)

    stats = sub.add_parser("stats", help="the statistics library")
    ssub = stats.add_subparsers(dest="stats_command", metavar="ACTION")
    p = ssub.add_parser("list", help="entries of a store")
    p.add_argument("store", metavar="STORE")
    p.set_defaults(func=cmd_stats_list)
    p = ssub.add_parser("show", help="one entry: metadata and per-region profile peaks")
    p.add_argument("entry", metavar="STORE#NAME")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_stats_show)
    p = ssub.add_parser("scale", help="operator: multiply the profiles of some regions/scales")
    p.add_argument("entry", metavar="STORE#A")
    p.add_argument("factor", metavar="FACTOR", type=float)
    p.add_argument("--regions", metavar="R1,R2", help="region names or cells:ID,ID (default all cells)")
    p.add_argument("--scales", metavar="1,2", help="scale numbers from 1 (default all scales)")
    p.set_defaults(func=cmd_stats_scale)
    p = ssub.add_parser("blend", help="operator: linear combination of entries")
    p.add_argument("entries", metavar="STORE#A:W", nargs="+", help="entry and its weight after the last ':'")
    p.set_defaults(func=cmd_stats_blend)
    p = ssub.add_parser("mix", help="operator: each region from its own entry")
    p.add_argument("--region", action="append", required=True, metavar="REGION=STORE#A",
                   help="region name (or cells:ID,ID) and its entry; repeatable")
    p.add_argument("--default", required=True, metavar="STORE#B", help="entry for every other cell")
    p.set_defaults(func=cmd_stats_mix)
    p = ssub.add_parser("eval", help="re-evaluate a recipe (a JSON file or an entry's provenance)")
    p.add_argument("recipe", metavar="RECIPE.json|STORE#NAME")
    p.set_defaults(func=cmd_stats_eval)
    for name in ("scale", "blend", "mix", "eval"):
        op = ssub.choices[name]
        op.add_argument("-o", "--output", required=True, metavar="STORE#C", help="entry to create")
        op.add_argument("--overwrite", action="store_true", help="replace an existing output entry")
    p = ssub.add_parser("recipe", help="the recipe (provenance) of an entry")
    p.add_argument("entry", metavar="STORE#NAME")
    p.add_argument("--json", action="store_true", help="the recipe as JSON")
    p.set_defaults(func=cmd_stats_recipe)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["gui"])
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("wrinkles: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except EXPECTED_ERRORS as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"wrinkles: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
