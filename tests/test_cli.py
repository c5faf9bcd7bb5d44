"""The `wrinkles` command line (SPEC §12): extract, stats list/show, demo, apply (margin,
subdivision, report), the shared defaults, and bad input."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from app import cli
from app.engine import demo, imagefiles
from app.engine.normalmaps import encode_normal_map
from stats_library.stores.hdf5 import HDF5Store
from tests.conftest import REPO

SIZE = 256


@pytest.fixture(scope="module")
def example_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("example")
    normals, _ = demo.demo_normals(SIZE)
    imagefiles.write_png16(folder / "face_normal.png", encode_normal_map(normals))
    height = demo.demo_height(SIZE)
    grey = (height - height.min()) / (height.max() - height.min())
    imagefiles.write_png16(folder / "face_height.png", grey)
    return folder, float(height.max() - height.min())


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_extract_list_show(example_files, tmp_path, capsys):
    folder, _ = example_files
    lib = tmp_path / "lib.h5"
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", f"h5:{lib}", "-n", "demo", "-q",
                     "--size", str(SIZE)]) == 0
    assert "demo" in capsys.readouterr().out
    stats = HDF5Store(lib).get("demo")
    assert stats.resolution == SIZE and stats.lines.sum() > 1000
    assert stats.source["file"] == "face_normal.png"
    assert stats.source["sha256"] == _digest(folder / "face_normal.png")

    assert cli.main(["stats", "list", str(lib)]) == 0
    assert capsys.readouterr().out.startswith("demo\t256px")
    assert cli.main(["stats", "show", f"{lib}#demo", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["resolution"] == SIZE and "forehead" in shown["regions"]
    assert cli.main(["stats", "show", f"{lib}#demo"]) == 0
    assert "forehead" in capsys.readouterr().out


def test_entries_of_an_older_library_are_listed_outdated_and_refused(example_files, tmp_path, capsys):
    import h5py

    folder, _ = example_files
    lib = tmp_path / "lib.h5"
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", f"h5:{lib}", "-n", "old", "-q",
                     "--size", str(SIZE)]) == 0
    with h5py.File(lib, "a") as f:
        f.attrs["version"] = 1
        del f["entries/old/noise_floor"]
    capsys.readouterr()
    assert cli.main(["stats", "list", str(lib)]) == 0
    assert "OUTDATED" in capsys.readouterr().out
    assert cli.main(["stats", "show", f"{lib}#old"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "face_normal.png" in err and "wrinkles extract" in err and "Traceback" not in err


def test_extract_displacement_matches_normal_map_statistics(example_files, tmp_path):
    folder, strength = example_files
    lib = tmp_path / "lib.h5"
    assert cli.main(["extract", str(folder / "face_height.png"), "-s", str(lib), "-n", "h",
                     "--displacement", str(strength), "-q", "--size", str(SIZE)]) == 0
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", str(lib), "-n", "n", "-q",
                     "--size", str(SIZE)]) == 0
    store = HDF5Store(lib)
    a, b = store.get("h"), store.get("n")
    assert a.params["displacement_strength_px"] == pytest.approx(strength)
    for s in range(4):
        ra, rb = a.theta[s].max(), b.theta[s].max()
        assert abs(ra - rb) < 0.1 * rb, "the height image and its normal map describe the same face"


def test_extract_with_landmarks_places_the_template(example_files, tmp_path):
    folder, _ = example_files
    lib = tmp_path / "lib.h5"
    marks = REPO / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", str(lib), "-n", "lm",
                     "--landmarks", str(marks), "-q", "--size", str(SIZE)]) == 0
    placement = np.array(HDF5Store(lib).get("lm").params["placement"])
    assert placement.shape == (11 * 13, 2)


def test_extract_resamples_images_to_the_default_size_and_keeps_face_maps(example_files, demo_assets, tmp_path,
                                                                         monkeypatch):
    """Images (like meshes and photos) are read at `conventions.DEFAULT_SIZE` unless --size says
    otherwise; a face-maps file keeps its own size."""
    from app.engine import conventions, faces

    folder, _ = example_files
    asked = []

    def stop_after_asking(source, landmarks=None, **options):
        asked.append(options["size"])
        raise ValueError("stop here")

    monkeypatch.setattr(faces, "load_face", stop_after_asking)
    for source, extra in ((folder / "face_normal.png", []), (demo_assets / "face.h5", []),
                          (folder / "face_normal.png", ["--size", "128"])):
        assert cli.main(["extract", str(source), "-s", str(tmp_path / "l.h5"), "-n", "x", "-q", *extra]) == 2
    assert asked == [conventions.DEFAULT_SIZE, None, 128]
    assert f"default {conventions.DEFAULT_SIZE} for meshes, photos and images" in " ".join(
        cli.build_parser()._subparsers._group_actions[0].choices["extract"].format_help().split())


def test_dialogs_and_cli_share_the_defaults():
    from app.engine import conventions

    parser = cli.build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert commands["maps"].get_default("size") == commands["demo"].get_default("size") == conventions.DEFAULT_SIZE
    for name in ("apply", "demo"):
        assert commands[name].get_default("subdivide") == "texel" and commands[name].get_default("margin") is None
    assert conventions.margin_px(1024) == conventions.DEFAULT_MARGIN_PX == 16 and conventions.margin_px(2048) == 32
    guide = (REPO / "docs" / "user-guide.md").read_text(encoding="utf-8")
    assert f"--displacement {conventions.DEFAULT_STRENGTH_PX:g}" in guide
    assert f"{conventions.DEFAULT_MARGIN_PX} texels" in guide and f"{conventions.DEFAULT_SIZE}" in guide


@pytest.mark.parametrize("args, fragment", [
    (["extract", "{missing}", "-s", "{lib}", "-n", "x"], "no such file"),
    (["extract", "{text}", "-s", "{lib}", "-n", "x"], "not a PNG, JPEG or EXR"),
    (["extract", "{normal}", "-s", "zip:{lib}", "-n", "x"], "known schemes"),
    (["extract", "{normal}", "-s", "{lib}", "-n", "bad/name"], "bad/name"),
    (["extract", "{normal}", "-s", "{lib}", "-n", "existing"], "exists already"),
    (["extract", "{normal}", "-s", "{lib}", "-n", "x", "--landmarks", "{text}"], "notes.txt"),
    (["extract", "{normal}", "-s", "{lib}", "-n", "x", "--displacement", "-3"], "--displacement"),
    (["stats", "show", "{lib}#nothere"], "nothere"),
    (["stats", "show", "{lib}"], "STORE#NAME"),
    (["stats", "list", "{text_h5}"], "fake.h5"),
])
def test_bad_input_one_clear_line_and_nothing_changed(example_files, tmp_path, capsys, args, fragment):
    folder, _ = example_files
    lib = tmp_path / "lib.h5"
    existing = HDF5Store(lib)
    normals, mask = demo.demo_normals(64)
    from app.engine import profiles, template
    from app.engine.placement import identity_placement

    existing.put("existing", profiles.extract_statistics(normals, mask, identity_placement(
        template.default_template())))
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "fake.h5").write_text("not hdf5")
    before = {p.name: _digest(p) for p in tmp_path.iterdir()}
    names = dict(missing=str(tmp_path / "missing.png"), lib=str(lib), text=str(tmp_path / "notes.txt"),
                 normal=str(folder / "face_normal.png"), text_h5=str(tmp_path / "fake.h5"))
    assert cli.main([a.format(**names) for a in args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("wrinkles: error: ")
    assert fragment in err
    assert {p.name: _digest(p) for p in tmp_path.iterdir()} == before


def test_demo_writes_every_output(tmp_path):
    import trimesh

    out = tmp_path / "demo"
    assert cli.main(["demo", "-o", str(out), "--size", "256", "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    for name in ["normal.exr", "normal.png", "height.exr", "height.png", "height.json", "height_delta.exr",
                 "displaced.obj", "face.h5", "library.h5", "demo.strokes.json", "figure7.png", "preview.png"]:
        assert name in report["outputs"], name
    for name in report["outputs"]:
        assert (out / name).is_file(), name
    assert report["extraction"]["traced_lines"] > 1000
    assert report["counts"]["strokes"] == 8 and report["counts"]["texels_changed"] > 1000
    assert report["parameters"]["margin_px"] == 4 and report["parameters"]["subdivide"] == "texel"
    assert report["counts"]["mesh_triangles"] > report["counts"]["source_triangles"]
    normals = imagefiles.read_image(out / "normal.png")
    assert normals.shape == (256, 256, 3)
    mesh = trimesh.load(out / "displaced.obj", force="mesh", process=False)
    assert len(mesh.vertices) > 1000
    assert HDF5Store(out / "library.h5").list() == [demo.DEMO_ENTRY]
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "no temporary files left"


def test_console_entry_point_exit_codes(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "app", "--version"], capture_output=True, text=True)
    assert ok.returncode == 0 and "wrinkles" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "app", "extract", str(tmp_path / "x.png"), "-s",
                          str(tmp_path / "l.h5"), "-n", "a"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr and "x.png" in bad.stderr
    usage = subprocess.run([sys.executable, "-m", "app", "extract"], capture_output=True, text=True)
    assert usage.returncode == 2


@pytest.fixture(scope="module")
def demo_assets(tmp_path_factory):
    """A small demo run: face maps, library and stroke set to drive `apply` and `transfer`."""
    out = tmp_path_factory.mktemp("demo_assets")
    assert cli.main(["demo", "-o", str(out), "--size", "256", "-q"]) == 0
    return out


def test_apply_writes_normal_height_mesh_and_report(demo_assets, tmp_path):
    out = tmp_path / "applied"
    args = ["apply", str(demo_assets / "face.h5"), "--stats", f"{demo_assets / 'library.h5'}#{demo.DEMO_ENTRY}",
            "--strokes", str(demo_assets / "demo.strokes.json"), "-o", str(out), "--gain", "12", "-q",
            "--mesh-format", "ply"]
    assert cli.main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["counts"]["strokes"] == 8 and report["parameters"]["gain"] == 12
    assert report["inputs"]["face"]["sha256"] == _digest(demo_assets / "face.h5")
    for name in ("normal.exr", "normal.png", "height.exr", "height.png", "height_delta.exr", "displaced.ply"):
        assert (out / name).is_file(), name
    ours = imagefiles.read_image(out / "normal.exr")
    theirs = imagefiles.read_image(demo_assets / "normal.exr")
    assert np.abs(ours - theirs).max() > 1e-3, "a different gain gives a different map"
    assert report["parameters"]["margin_px"] == 4 and report["parameters"]["subdivide"] == "texel"
    counts = report["counts"]
    assert counts["mesh_triangles"] > counts["source_triangles"] and counts["subdivision_levels"] >= 1


def test_apply_margin_and_subdivide_options(demo_assets, tmp_path):
    import trimesh

    from app.engine import export, facemaps, normalmaps

    face = facemaps.load_facemaps(demo_assets / "face.h5")
    cut = tmp_path / "cut.h5"
    face.mask[:, :40] = False                                  # an island border the padding must cover
    facemaps.save_facemaps(face, cut)
    out = tmp_path / "applied"
    args = ["apply", str(cut), "--stats", f"{demo_assets / 'library.h5'}#{demo.DEMO_ENTRY}",
            "--strokes", str(demo_assets / "demo.strokes.json"), "-o", str(out), "-q", "--gain", "12",
            "--margin", "6", "--subdivide", "none"]
    assert cli.main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["parameters"]["margin_px"] == 6 and report["parameters"]["subdivide"] == "none"
    assert report["counts"]["mesh_triangles"] == report["counts"]["source_triangles"] == len(face.mesh.faces)
    stored = imagefiles.read_image(out / "normal.png")
    assert not (stored == 0.0).all(axis=-1).any()
    assert np.allclose(stored[:, 40 - 6], stored[:, 40], atol=1e-4)          # padded from the edge
    assert np.allclose(stored[:, : 40 - 7], (0.5, 0.5, 1.0), atol=1e-4)      # flat beyond the margin
    assert np.array_equal(normalmaps.load_normal_map(out / "normal.png")[1], face.mask)
    delta, _ = export.read_height(out / "height_delta.exr")
    assert np.all(delta[:, : 40 - 7] == 0.0)
    mesh = trimesh.load(out / "displaced.obj", process=False)
    assert len(mesh.faces) == len(face.mesh.faces)
    assert cli.main(args[:-2] + ["--subdivide", "2", "-o", str(tmp_path / "twice")]) == 0
    twice = json.loads((tmp_path / "twice" / "report.json").read_text())["counts"]
    assert twice["subdivision_levels"] == 2 and twice["mesh_triangles"] > twice["source_triangles"]


def test_apply_bad_input_changes_nothing(demo_assets, tmp_path, capsys):
    out = tmp_path / "applied"
    bad = tmp_path / "bad.strokes.json"
    bad.write_text('{"format": "wrinkle-strokes", "version": 9, "strokes": []}')
    args = ["apply", str(demo_assets / "face.h5"), "--stats", f"{demo_assets / 'library.h5'}#{demo.DEMO_ENTRY}",
            "--strokes", str(bad), "-o", str(out)]
    assert cli.main(args) == 2
    assert "bad.strokes.json" in capsys.readouterr().err and not out.exists()


def test_strokes_transfer_between_faces(demo_assets, tmp_path):
    from app.engine import strokes, template
    from app.engine.cells import uv_to_cell_coords
    from app.engine.landmarks import read_landmarks
    from app.engine.placement import identity_placement, place_template

    face_b = tmp_path / "face_b.png"
    normals, _ = demo.demo_normals(256)
    imagefiles.write_png16(face_b, encode_normal_map(normals))
    marks = REPO / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
    moved = tmp_path / "moved.strokes.json"
    assert cli.main(["strokes", "transfer", str(demo_assets / "demo.strokes.json"), "--from",
                     str(demo_assets / "face.h5"), "--to", str(face_b), "--to-landmarks", str(marks),
                     "-o", str(moved)]) == 0
    before = strokes.load_stroke_set(demo_assets / "demo.strokes.json")
    after = strokes.load_stroke_set(moved)
    source = identity_placement(template.default_template())
    target = place_template(template.default_template(), read_landmarks(marks))
    for a, b in zip(before.strokes, after.strokes):
        ca, ua, va = uv_to_cell_coords(source, a.points[:, :2])
        cb, ub, vb = uv_to_cell_coords(target, b.points[:, :2])
        assert np.array_equal(ca, cb)
        np.testing.assert_allclose(ua, ub, atol=1e-9)
        np.testing.assert_allclose(va, vb, atol=1e-9)
