"""The `wrinkles` command line (SPEC §12): argument parsing only; every command calls the engine.

Exit status 0 on success, 2 on bad usage or bad input with one line on stderr naming the
file and the problem. Outputs are written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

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


def _load_example(args) -> tuple:
    """Normals and mask of an example face given on the command line (§2, §12 `extract`)."""
    import numpy as np

    from app.engine import normalmaps
    from app.engine.imagefiles import image_format

    source = Path(args.source)
    if not source.is_file():
        raise UsageError(f"{source}: no such file")
    if args.photo:
        raise UsageError(f"{source}: statistics from photos (--photo) are not available yet in this version")
    kind = image_format(source)
    if kind == "other":
        raise UsageError(f"{source}: not a PNG, JPEG or EXR image (face-maps files and meshes are not "
                         f"supported yet in this version)")
    if args.displacement is not None:
        if args.displacement <= 0:
            raise UsageError(f"--displacement must be positive, not {args.displacement}")
        height = normalmaps.load_height_map(source, size=args.size)
        normals = normalmaps.height_to_normals(height, args.displacement)
        mask = np.ones(height.shape, dtype=bool)
        return normals, mask, {"displacement_strength_px": args.displacement}
    normals, mask = normalmaps.load_normal_map(source, size=args.size, flip_green=args.flip_green)
    return normals, mask, {"flip_green": bool(args.flip_green)}


def _placement(landmarks: str | None):
    from app.engine import template as tpl

    t = tpl.default_template()
    if landmarks is None:
        return tpl.identity_placement(t)
    marks = tpl.read_landmarks(landmarks)
    if any(len(p) != 2 for p in marks.values()):
        raise UsageError(f"{landmarks}: landmarks of an image must be [u, v] pairs")
    return tpl.place_template(t, marks)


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
    from stats_library.registry import open_store

    store = open_store(args.store)
    from stats_library.stores.hdf5 import check_entry_name

    check_entry_name(args.name)
    if not args.overwrite and args.name in store.list():
        raise UsageError(f"{args.store}: entry '{args.name}' exists already (use --overwrite to replace it)")
    normals, mask, extra = _load_example(args)
    placement = _placement(args.landmarks)
    stats = profiles.extract_statistics(
        normals, mask, placement, progress=_progress_printer(args.quiet), source=profiles.file_source(args.source),
        description=args.description or f"extracted from {Path(args.source).name}", extra_params=extra)
    store.put(args.name, stats, overwrite=args.overwrite)
    print(f"{args.store}#{args.name}: {stats.n_scales} scales, {stats.n_cells} cells, "
          f"{int(stats.lines.sum())} traced lines, extent {[int(e) for e in stats.extent]} px")
    return 0


def cmd_stats_list(args) -> int:
    from stats_library.registry import open_store

    store = open_store(args.store)
    for name in store.list():
        info = store.describe(name)
        print(f"{name}\t{info['resolution']}px\t{info['n_scales']} scales\t{info['template_id']}\t"
              f"{info['source'].get('file', '')}\t{info['description']}")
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
    print(f"  source {stats.source.get('file', '?')} sha256 {stats.source.get('sha256', '?')[:12]}")
    print(f"  sigmas {[round(float(s), 2) for s in stats.sigmas_px]} px, extent {[int(e) for e in stats.extent]} px")
    print(f"  {'region':<14} {'cells':>5}  peak θ per scale (mrad)")
    for region, info in summary["regions"].items():
        peaks = " ".join(f"{p * 1000:6.2f}" for p in info["peak_theta"])
        print(f"  {region:<14} {info['cells']:>5}  {peaks}")
    return 0


def cmd_demo(args) -> int:
    from app.engine import demo

    report = demo.run_demo(Path(args.output), size=args.size, progress=_progress_printer(args.quiet))
    for name in report["outputs"]:
        print(Path(args.output) / name)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wrinkles", description="Wrinkle Studio: realistic facial wrinkles "
                                     "from sketchy drawings, augmented with statistics of example faces.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__import__('app').__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("demo", help="the pipeline on the built-in demo face, headless")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the outputs")
    p.add_argument("--size", type=_positive_size, default=1024, help="map size N (default 1024)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("extract", help="wrinkle statistics of an example face, stored as a library entry")
    p.add_argument("source", metavar="SOURCE", help="normal-map image (PNG/JPEG/EXR) or, with --displacement, "
                   "a height/displacement image")
    p.add_argument("-s", "--store", required=True, metavar="STORE", help="statistics store URI (h5:lib.h5 or lib.h5)")
    p.add_argument("-n", "--name", required=True, metavar="NAME", help="entry name")
    p.add_argument("--size", type=_positive_size, default=None, help="resample the maps to N × N first")
    p.add_argument("--landmarks", metavar="L.json", help="landmarks in UV ([u, v]) to place the template")
    p.add_argument("--photo", action="store_true", help="SOURCE is a photo (approximate)")
    p.add_argument("--displacement", type=float, metavar="STRENGTH", default=None,
                   help="SOURCE is a height image; STRENGTH = height of the full grey range in pixels of the map")
    p.add_argument("--flip-green", action="store_true", help="the normal map is DirectX (−Y)")
    p.add_argument("--description", metavar="TEXT", help="free text stored with the entry")
    p.add_argument("--overwrite", action="store_true", help="replace an existing entry of that name")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_extract)

    stats = sub.add_parser("stats", help="the statistics library")
    ssub = stats.add_subparsers(dest="stats_command", metavar="ACTION")
    p = ssub.add_parser("list", help="entries of a store")
    p.add_argument("store", metavar="STORE")
    p.set_defaults(func=cmd_stats_list)
    p = ssub.add_parser("show", help="one entry: metadata and per-region profile peaks")
    p.add_argument("entry", metavar="STORE#NAME")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_stats_show)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("wrinkles: interrupted", file=sys.stderr)
        return 130
    except EXPECTED_ERRORS as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"wrinkles: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
