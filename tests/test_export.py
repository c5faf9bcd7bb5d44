"""Exports (SPEC §7): normal maps and heights round-trip through their files, displaced meshes
have the sampled offsets, and every write is atomic with one clear error on failure."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.engine import export, imagefiles
from app.engine.normalmaps import height_to_normals, load_normal_map
from benchmarks.bench_height import face_mask, ground_truth_height, texel_uv

SIZE = 64


@pytest.fixture(scope="module")
def heights():
    return ground_truth_height(SIZE).astype(np.float32)


def _files(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


# ----------------------------------------------------------------------------- heights


def test_height_exr_round_trip_is_exact(heights, tmp_path):
    written = export.write_height(tmp_path / "h.exr", heights, units="mm", header={"method": "lsq"})
    assert written == [tmp_path / "h.exr"] and _files(tmp_path) == {"h.exr"}
    back, info = export.read_height(tmp_path / "h.exr")
    assert back.dtype == np.float32 and np.array_equal(back, heights)
    header = imagefiles.read_exr_header(tmp_path / "h.exr")
    assert info["units"] == "mm" and header["units"] == "mm" and header["method"] == "lsq"
    assert imagefiles.read_image(tmp_path / "h.exr").ndim == 2


def test_height_png_round_trip_within_16_bits(heights, tmp_path):
    written = export.write_height(tmp_path / "h.png", heights, units="px")
    assert written == [tmp_path / "h.png", tmp_path / "h.json"] and _files(tmp_path) == {"h.png", "h.json"}
    sidecar = json.loads((tmp_path / "h.json").read_text())
    assert sidecar["scale"] == pytest.approx(float(heights.max() - heights.min()))
    assert sidecar["midpoint"] == pytest.approx(0.5 * float(heights.max() + heights.min()))
    assert sidecar["units"] == "px"
    text = imagefiles.read_png_text(tmp_path / "h.png")
    assert float(text["height:scale"]) == sidecar["scale"] and float(text["height:midpoint"]) == sidecar["midpoint"]
    grey = imagefiles.read_image(tmp_path / "h.png")
    assert grey.min() == 0.0 and grey.max() == 1.0          # the full 16-bit range is used
    back, _ = export.read_height(tmp_path / "h.png")
    assert np.max(np.abs(back - heights)) <= sidecar["scale"] * (0.5 / 65535 + 1e-6)
    (tmp_path / "h.json").unlink()                           # the tEXt chunks say the same
    assert np.array_equal(export.read_height(tmp_path / "h.png")[0], back)


def test_height_png_with_mask_and_flat_map(heights, tmp_path):
    mask = face_mask(SIZE)
    export.write_height(tmp_path / "m.png", np.where(mask, heights, 1e6), mask=mask)
    back, info = export.read_height(tmp_path / "m.png")
    assert info["scale"] == pytest.approx(float(heights[mask].max() - heights[mask].min()))
    assert np.max(np.abs(back[mask] - heights[mask])) <= info["scale"] / 65535
    export.write_height(tmp_path / "flat.png", np.full((8, 8), 3.0))
    assert np.allclose(export.read_height(tmp_path / "flat.png")[0], 3.0)


# ----------------------------------------------------------------------------- normal maps


@pytest.mark.parametrize("ext", ["png", "exr"])
@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_normal_map_round_trip(heights, tmp_path, ext, convention):
    mask = face_mask(SIZE)
    normals = height_to_normals(heights, 1.0, mask)
    path = tmp_path / f"n.{ext}"
    export.write_normal_map(path, normals, mask, convention=convention)
    assert _files(tmp_path) == {path.name}
    back, back_mask = load_normal_map(path, flip_green=convention == "directx")
    assert np.array_equal(back_mask, mask)
    tolerance = 1e-6 if ext == "exr" else 1e-4
    assert np.max(np.abs(back[mask] - normals[mask])) <= tolerance
    stored = imagefiles.read_image(path)[..., 1]
    green = stored if ext == "exr" else 2.0 * stored - 1.0
    sign = -1.0 if convention == "directx" else 1.0
    assert np.allclose(green[mask], sign * normals[mask][:, 1], atol=tolerance)


def test_normal_map_bad_arguments(heights, tmp_path):
    normals = height_to_normals(heights, 1.0)
    with pytest.raises(ValueError, match="convention"):
        export.write_normal_map(tmp_path / "n.png", normals, convention="vulkan")
    with pytest.raises(ValueError, match=r"n\.jpg"):
        export.write_normal_map(tmp_path / "n.jpg", normals)
    assert _files(tmp_path) == set()


# ----------------------------------------------------------------------------- meshes


def _grid_mesh(cells: int):
    """A flat square in z = 0 over [0, 1]² with u = x, v = y, normals +z."""
    t = np.linspace(0.0, 1.0, cells + 1)
    x, y = np.meshgrid(t, t)
    uv = np.column_stack([x.ravel(), y.ravel()])
    vertices = np.column_stack([uv, np.zeros(len(uv))])
    idx = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return vertices, faces, uv, np.tile([0.0, 0.0, 1.0], (len(uv), 1))


def _linear_height(size: int) -> np.ndarray:
    """h = 2u − 3v + 1 at the texel centres: bilinear sampling reproduces it inside the map."""
    u, v = texel_uv(size)
    return (2.0 * u - 3.0 * v + 1.0).astype(np.float32)


def test_displaced_mesh_offsets_at_texel_centres_and_reload(tmp_path):
    size = 16
    rng = np.random.default_rng(0)
    hmap = rng.normal(size=(size, size)).astype(np.float32)
    vertices, faces, _, normals = _grid_mesh(4)
    rows, cols = rng.integers(0, size, len(vertices)), rng.integers(0, size, len(vertices))
    uv = np.column_stack([(cols + 0.5) / size, 1.0 - (rows + 0.5) / size])
    tilted = np.tile([0.0, 0.6, 0.8], (len(vertices), 1)) * 2.0   # normalised inside
    mesh = export.displaced_mesh(vertices, faces, uv, tilted, hmap)
    expected = vertices + hmap[rows, cols][:, None] * np.array([0.0, 0.6, 0.8])
    assert np.allclose(mesh.vertices, expected, atol=1e-6)
    assert np.allclose(mesh.visual.uv, uv)

    flat = export.displaced_mesh(vertices, faces, uv, normals, hmap)
    for fmt in export.MESH_FORMATS:
        path = tmp_path / f"d.{fmt}"
        written = export.write_mesh(path, flat)
        assert path in written and all(p.is_file() for p in written)
        loaded = trimesh.load(path, force="mesh", process=False)
        order = np.lexsort(loaded.vertices[:, :2].T.round(5))
        ours = np.lexsort(flat.vertices[:, :2].T.round(5))
        assert np.allclose(loaded.vertices[order], flat.vertices[ours], atol=1e-5)
    assert _files(tmp_path) == {"d.obj", "d.mtl", "d.ply", "d.glb"}


def test_subdivision_to_texel_density_keeps_uv_consistent_offsets():
    size = 32
    hmap = _linear_height(size)
    vertices, faces, uv, normals = _grid_mesh(2)
    u, v = 0.05 + 0.9 * uv[:, 0], 0.05 + 0.9 * uv[:, 1]           # stay inside the texel centres
    coarse = export.displaced_mesh(vertices, faces, np.column_stack([u, v]), normals, hmap)
    fine = export.displaced_mesh(vertices, faces, np.column_stack([u, v]), normals, hmap,
                                 subdivide_to_texels=True)
    assert len(fine.vertices) > 16 * len(coarse.vertices)
    corners = fine.visual.uv[fine.faces]
    assert np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max() <= 1.0 / size
    fu, fv = fine.visual.uv[:, 0], fine.visual.uv[:, 1]
    assert np.allclose(fine.vertices[:, 0], (fu - 0.05) / 0.9) and np.allclose(fine.vertices[:, 1], (fv - 0.05) / 0.9)
    assert np.allclose(fine.vertices[:, 2], 2.0 * fu - 3.0 * fv + 1.0, atol=1e-5)
    capped = export.displaced_mesh(vertices, faces, uv, normals, hmap, subdivide_to_texels=True, max_vertices=100)
    assert len(capped.vertices) <= 100


def test_displaced_mesh_rejects_bad_input():
    vertices, faces, uv, normals = _grid_mesh(2)
    hmap = np.zeros((8, 8), np.float32)
    with pytest.raises(ValueError, match="zero-length"):
        export.displaced_mesh(vertices, faces, uv, np.zeros_like(normals), hmap)
    with pytest.raises(ValueError, match="outside"):
        export.displaced_mesh(vertices, faces + 100, uv, normals, hmap)
    bad = vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        export.displaced_mesh(bad, faces, uv, normals, hmap)


# ----------------------------------------------------------------------------- atomic writes


def test_failed_writes_leave_nothing(heights, tmp_path, monkeypatch):
    missing = tmp_path / "missing" / "h.png"
    with pytest.raises(export.ExportError, match="missing"):
        export.write_height(missing, heights)
    assert not missing.parent.exists()

    real_write_text = Path.write_text

    def disk_full(self, *args, **kwargs):
        if self.name.startswith(".h.json"):
            raise OSError(28, "No space left on device")
        return real_write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", disk_full)
    with pytest.raises(export.ExportError, match=r"h\.png: cannot write \(No space left on device\)"):
        export.write_height(tmp_path / "h.png", heights)
    assert _files(tmp_path) == set()                        # neither the PNG nor its sidecar

    real_write_bytes = Path.write_bytes

    def mtl_fails(self, data):
        if self.name.startswith(".d.mtl"):
            raise OSError(28, "No space left on device")
        return real_write_bytes(self, data)

    monkeypatch.setattr(Path, "write_bytes", mtl_fails)
    vertices, faces, uv, normals = _grid_mesh(2)
    mesh = export.displaced_mesh(vertices, faces, uv, normals, heights)
    with pytest.raises(export.ExportError, match=r"d\.obj: cannot write"):
        export.write_mesh(tmp_path / "d.obj", mesh)
    assert _files(tmp_path) == set()                        # neither the OBJ nor its MTL


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores folder permissions")
def test_read_only_folder(heights, tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        vertices, faces, uv, normals = _grid_mesh(2)
        mesh = export.displaced_mesh(vertices, faces, uv, normals, heights)
        for write in (lambda: export.write_height(folder / "h.exr", heights),
                      lambda: export.write_normal_map(folder / "n.png", height_to_normals(heights, 1.0)),
                      lambda: export.write_mesh(folder / "d.obj", mesh)):
            with pytest.raises(export.ExportError, match="ro/.*: cannot write"):
                write()
        assert _files(folder) == set()
    finally:
        folder.chmod(0o700)
