"""`wrinkles batch extract|apply` on a local Dask cluster (issue 9): equal to the single
commands, a killed worker, a corrupt face, re-runs that skip finished work."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the 'batch' extra (dask[distributed]) is not installed")

from app import batch, cli  # noqa: E402
from app.engine import demo, imagefiles, profiles, template  # noqa: E402
from app.engine.normalmaps import encode_normal_map  # noqa: E402
from app.engine.placement import identity_placement  # noqa: E402
from app.engine.strokes import save_stroke_set  # noqa: E402
from stats_library.stores.hdf5 import HDF5Store  # noqa: E402
from tests.conftest import REPO  # noqa: E402

pytestmark = pytest.mark.slow

SIZES = (128, 160, 192, 224)
GAIN = "12"
LANDMARKS = REPO / "tests" / "data" / "leeperrysmith_uv_landmarks.json"


@pytest.fixture(scope="module")
def client():
    """One local cluster for the module: two worker processes of one thread."""
    with batch.dask_client(workers=2) as active:
        yield active


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """Small faces (demo normal maps of several sizes; one with landmarks beside it), a
    statistics entry and the demo stroke set."""
    folder = tmp_path_factory.mktemp("batch_assets")
    faces = []
    for size in SIZES:
        normals, _ = demo.demo_normals(size)
        path = folder / f"face{size}.png"
        imagefiles.write_png16(path, encode_normal_map(normals))
        faces.append(path)
    shutil.copy(LANDMARKS, folder / f"face{SIZES[-1]}.landmarks.json")
    normals, mask = demo.demo_normals(128)
    stats = profiles.extract_statistics(normals, mask, identity_placement(template.default_template()))
    HDF5Store(folder / "lib.h5").put("example", stats)
    save_stroke_set(demo.demo_stroke_set(), folder / "sketch.strokes.json")
    return {"folder": folder, "faces": faces, "stats": f"{folder / 'lib.h5'}#example",
            "strokes": folder / "sketch.strokes.json"}


def _batch_apply(assets, faces, out, **run):
    return batch.batch_apply(faces, assets["strokes"], out, stats=assets["stats"], options={"gain": float(GAIN)},
                             **run)


@pytest.fixture(scope="module")
def applied(assets, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch_out")
    summary = _batch_apply(assets, assets["faces"], out, client=client)
    return out, summary


def test_batch_apply_equals_single_apply(assets, applied, tmp_path):
    out, summary = applied
    assert [o.status for o in summary.outcomes] == ["done"] * len(SIZES), summary.line()
    for face in assets["faces"]:
        single = tmp_path / face.stem
        extra = ["--landmarks", str(LANDMARKS)] if face.stem.endswith(str(SIZES[-1])) else []
        assert cli.main(["apply", str(face), "--stats", assets["stats"], "--strokes", str(assets["strokes"]),
                         "-o", str(single), "--gain", GAIN, "-q", *extra]) == 0
        for name in ("normal.exr", "height.exr", "height_delta.exr"):
            ours, theirs = imagefiles.read_image(out / face.stem / name), imagefiles.read_image(single / name)
            assert np.array_equal(ours, theirs), f"{face.name} {name}"
        report = json.loads((out / face.stem / "report.json").read_text())
        assert report["counts"] == json.loads((single / "report.json").read_text())["counts"]
    moved = json.loads((out / f"face{SIZES[-1]}" / "report.json").read_text())
    assert moved["parameters"]["strokes_retargeted"], "the landmarks beside the face were used"
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "no temporary folders left"


def test_batch_apply_with_a_recipe(assets, applied, client, tmp_path):
    from stats_library import operators
    from stats_library.registry import get_entry, put_entry

    scaled = operators.scale(get_entry(assets["stats"]), 2.0, regions=["forehead"])
    recipe = tmp_path / "forehead_x2.json"
    recipe.write_text(json.dumps(scaled.provenance))
    put_entry(f"{tmp_path / 'evaluated.h5'}#x2", scaled)
    face = assets["faces"][1]
    summary = batch.batch_apply([face], assets["strokes"], tmp_path / "out", recipe=recipe,
                                options={"gain": float(GAIN)}, client=client)
    assert [o.status for o in summary.outcomes] == ["done"], summary.line()
    assert cli.main(["apply", str(face), "--stats", f"{tmp_path / 'evaluated.h5'}#x2", "--strokes",
                     str(assets["strokes"]), "-o", str(tmp_path / "single"), "--gain", GAIN, "-q"]) == 0
    ours = imagefiles.read_image(tmp_path / "out" / face.stem / "normal.exr")
    assert np.array_equal(ours, imagefiles.read_image(tmp_path / "single" / "normal.exr"))
    unscaled = imagefiles.read_image(applied[0] / face.stem / "normal.exr")
    assert np.abs(ours - unscaled).max() > 1e-4, "the recipe's forehead × 2 changed the result"


def test_rerun_skips_finished_faces(assets, applied, client):
    out, _ = applied
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    again = _batch_apply(assets, assets["faces"], out, client=client)
    assert [o.status for o in again.outcomes] == ["skipped"] * len(SIZES)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == stamps
    (out / assets["faces"][0].stem / "report.json").unlink()
    redo = _batch_apply(assets, assets["faces"], out, client=client)
    assert sorted(o.status for o in redo.outcomes) == ["done"] + ["skipped"] * (len(SIZES) - 1)
    assert (out / assets["faces"][0].stem / "report.json").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_failed_face_is_reported_and_the_others_finish(assets, client, tmp_path, capsys):
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(assets["faces"][0].read_bytes()[:200])
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    good = assets["faces"][:2]
    out = tmp_path / "out"
    args = ["batch", "apply", str(good[0]), str(corrupt), str(text), str(good[1]), "--stats", assets["stats"],
            "--strokes", str(assets["strokes"]), "-o", str(out), "--gain", GAIN,
            "--scheduler", client.scheduler.address]
    assert cli.main(args) == 2
    captured = capsys.readouterr()
    errors = captured.err.strip().splitlines()
    assert len(errors) == 2 and all(line.startswith("wrinkles: error: ") for line in errors)
    assert any("corrupt.png" in line for line in errors) and any("notes.png" in line for line in errors)
    assert "2 done, 0 skipped, 2 failed" in captured.out
    assert sorted(p.name for p in out.iterdir()) == sorted(face.stem for face in good)


def test_batch_extract_into_one_library(assets, client, tmp_path):
    models = assets["faces"][:3]
    lib = tmp_path / "scans.h5"
    summary = batch.batch_extract(models, str(lib), client=client, load_options={"size": 128})
    assert [o.status for o in summary.outcomes] == ["done"] * 3, summary.line()
    assert HDF5Store(lib).list() == sorted(m.stem for m in models)
    assert cli.main(["extract", str(models[1]), "-s", str(tmp_path / "single.h5"), "-n", "one", "-q",
                     "--size", "128"]) == 0
    ours, theirs = HDF5Store(lib).get(models[1].stem), HDF5Store(tmp_path / "single.h5").get("one")
    assert np.array_equal(ours.theta, theirs.theta) and np.array_equal(ours.lines, theirs.lines)
    assert ours.source == theirs.source
    again = batch.batch_extract(models, str(lib), client=client, load_options={"size": 128})
    assert [o.status for o in again.outcomes] == ["skipped"] * 3


def test_a_killed_worker_does_not_lose_a_face(assets, client, tmp_path):
    """SIGKILL a busy worker once the first face is done; its faces are rescheduled."""
    faces = []
    for i in range(6):
        faces.append(tmp_path / f"f{i}.png")
        shutil.copy(assets["faces"][i % 2 + 2], faces[-1])
    killed = []

    def kill_busy_worker(outcome):
        if killed or outcome.status != "done":
            return
        pids = client.run(os.getpid)
        busy = [address for address, keys in client.processing().items() if keys]
        victim = busy[0] if busy else next(iter(pids))
        killed.append((victim, bool(busy)))
        os.kill(pids[victim], signal.SIGKILL)

    out = tmp_path / "out"
    summary = _batch_apply(assets, faces, out, client=client, on_outcome=kill_busy_worker)
    assert killed and killed[0][1], "a worker was killed while it had a face"
    assert [o.status for o in summary.outcomes] == ["done"] * len(faces), [o.line() for o in summary.outcomes]
    assert sorted(p.name for p in out.iterdir()) == sorted(f.stem for f in faces)
    reference = imagefiles.read_image(out / "f0" / "normal.exr")
    assert np.array_equal(reference, imagefiles.read_image(out / "f2" / "normal.exr"))


def test_without_dask_the_command_says_how_to_install(assets, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)
    args = ["batch", "apply", str(assets["faces"][0]), "--stats", assets["stats"], "--strokes",
            str(assets["strokes"]), "-o", str(tmp_path / "out")]
    assert cli.main(args) == 2
    assert capsys.readouterr().err.strip() == f"wrinkles: error: {batch.BATCH_EXTRA_MESSAGE}"
    assert not (tmp_path / "out").exists()


def test_inputs_with_one_stem_are_refused(assets, tmp_path, capsys):
    other = tmp_path / "again"
    other.mkdir()
    shutil.copy(assets["faces"][0], other / assets["faces"][0].name)
    args = ["batch", "extract", str(assets["faces"][0]), str(other / assets["faces"][0].name), "-s",
            str(tmp_path / "l.h5")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "same name" in err
