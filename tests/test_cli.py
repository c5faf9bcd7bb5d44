"""The `wrinkles` command line (SPEC §12): extract, stats list/show, demo, and bad input."""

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
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", f"h5:{lib}", "-n", "demo", "-q"]) == 0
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
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", f"h5:{lib}", "-n", "old", "-q"]) == 0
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
                     "--displacement", str(strength), "-q"]) == 0
    assert cli.main(["extract", str(folder / "face_normal.png"), "-s", str(lib), "-n", "n", "-q"]) == 0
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
                     "--landmarks", str(marks), "-q"]) == 0
    placement = np.array(HDF5Store(lib).get("lm").params["placement"])
    assert placement.shape == (11 * 13, 2)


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
