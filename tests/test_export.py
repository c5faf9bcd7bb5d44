"""Exports (SPEC §7): normal maps and heights round-trip through their files with their islands
padded and the flat normal outside, displaced meshes have the sampled offsets and are subdivided
where the height varies without cracks, and every write is atomic with one clear error on failure."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.engine import conventions, export, imagefiles
from app.engine.normalmaps import MASK_TEXT_KEY, height_to_normals, load_normal_map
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


def _plain_nearest(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every texel to the nearest mask texel and the set of those nearest (brute force)."""
    inside = np.argwhere(mask)
    every = np.argwhere(np.ones(mask.shape, bool))
    d = np.linalg.norm(every[:, None, :] - inside[None, :, :], axis=-1)
    nearest = d.min(axis=1)
    return nearest.reshape(mask.shape), (d <= nearest[:, None] + 1e-9).reshape(*mask.shape, len(inside))


def test_pad_islands_takes_the_nearest_island_value_within_the_margin():
    rng = np.random.default_rng(3)
    mask = np.zeros((24, 24), bool)
    mask[3:9, 4:10] = True
    mask[14:20, 12:22] = True                               # two islands, 5 texels apart
    values = rng.normal(size=(24, 24, 2)).astype(np.float32)
    padded = export.pad_islands(values, mask, 3.0, fill=(7.0, 7.0))
    distance, nearest = _plain_nearest(mask)
    inside_values = values[mask]
    for r in range(24):
        for c in range(24):
            if mask[r, c]:
                assert np.array_equal(padded[r, c], values[r, c])
            elif distance[r, c] <= 3.0:
                candidates = inside_values[nearest[r, c]]
                assert any(np.array_equal(padded[r, c], v) for v in candidates), (r, c)
            else:
                assert np.array_equal(padded[r, c], [7.0, 7.0])
    assert np.array_equal(export.pad_islands(values, np.ones((24, 24), bool), 3.0), values)
    with pytest.raises(ValueError, match="no texel"):
        export.pad_islands(values, np.zeros((24, 24), bool), 3.0)


def test_heights_are_padded_around_islands(heights, tmp_path):
    mask = face_mask(SIZE)
    distance, _ = _plain_nearest(mask)
    export.write_height(tmp_path / "h.exr", np.where(mask, heights, 0.0), mask=mask, margin=3)
    back, _ = export.read_height(tmp_path / "h.exr")
    expected = export.pad_islands(heights, mask, 3, fill=0.0)
    assert np.array_equal(back, expected)
    ring = ~mask & (distance <= 3)
    assert ring.any() and np.all(back[ring] != 0.0) and np.all(back[distance > 3] == 0.0)
    export.write_height(tmp_path / "h.png", heights, mask=mask, margin=3)
    grey, info = export.read_height(tmp_path / "h.png")
    assert np.max(np.abs(grey[ring] - expected[ring])) <= info["scale"] / 65535
    assert np.allclose(grey[distance > 3], info["midpoint"], rtol=0, atol=info["scale"] / 65535)
    export.write_height(tmp_path / "default.exr", np.where(mask, heights, 0.0), mask=mask)
    default = export.read_height(tmp_path / "default.exr")[0]
    assert np.array_equal(default, export.pad_islands(heights, mask, conventions.margin_px(SIZE), fill=0.0))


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


@pytest.mark.parametrize("ext", ["png", "exr"])
def test_normal_map_outside_is_padded_then_flat_never_black(heights, tmp_path, ext):
    mask = face_mask(SIZE)
    normals = height_to_normals(heights, 1.0, mask)
    path = export.write_normal_map(tmp_path / f"n.{ext}", normals, mask, margin=4)
    stored = imagefiles.read_image(path)
    vectors = stored if ext == "exr" else 2.0 * stored - 1.0
    tolerance = 1e-6 if ext == "exr" else 1e-4
    assert not (stored == 0.0).all(axis=-1).any(), "no texel decodes as (-1, -1, -1)"
    assert np.allclose(np.linalg.norm(vectors, axis=-1), 1.0, atol=2 * tolerance)
    distance, _ = _plain_nearest(mask)
    padded = export.pad_islands(normals, mask, 4, fill=(0.0, 0.0, 1.0))
    ring = ~mask & (distance <= 4)
    assert np.max(np.abs(vectors[ring] - padded[ring])) <= tolerance
    assert np.max(np.abs(vectors[distance > 4] - [0.0, 0.0, 1.0])) <= tolerance
    back, back_mask = load_normal_map(path)
    assert np.array_equal(back_mask, mask)                  # the stored mask, not black texels
    assert np.all(back[~mask] == [0.0, 0.0, 1.0])


def test_a_corrupt_stored_mask_is_refused_naming_the_file(heights, tmp_path):
    normals = height_to_normals(heights, 1.0)
    imagefiles.write_png16(tmp_path / "n.png", (normals + 1.0) / 2.0, text={MASK_TEXT_KEY: "64x64:zlib-base64:!!"})
    with pytest.raises(imagefiles.ImageFileError, match=r"n\.png.*stored mask"):
        load_normal_map(tmp_path / "n.png")
    mask = face_mask(SIZE)
    export.write_normal_map(tmp_path / "m.png", normals, mask)
    text = imagefiles.read_png_text(tmp_path / "m.png")[MASK_TEXT_KEY]
    imagefiles.write_png16(tmp_path / "small.png", np.full((32, 32, 3), (0.5, 0.5, 1.0), np.float32),
                         text={MASK_TEXT_KEY: text})
    with pytest.raises(imagefiles.ImageFileError, match=r"small\.png.*64×64"):
        load_normal_map(tmp_path / "small.png")


def test_normal_map_bad_arguments(heights, tmp_path):
    normals = height_to_normals(heights, 1.0)
    with pytest.raises(ValueError, match="convention"):
        export.write_normal_map(tmp_path / "n.png", normals, convention="vulkan")
    with pytest.raises(ValueError, match=r"n\.jpg"):
        export.write_normal_map(tmp_path / "n.jpg", normals)
    with pytest.raises(ValueError, match="margin"):
        export.write_normal_map(tmp_path / "n.png", normals, face_mask(SIZE), margin=-1)
    with pytest.raises(ValueError, match="mask"):
        export.write_normal_map(tmp_path / "n.png", normals, np.ones((8, 8), bool))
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
    mesh = export.displaced_mesh(vertices, faces, uv, tilted, hmap, subdivide="none")
    expected = vertices + hmap[rows, cols][:, None] * np.array([0.0, 0.6, 0.8])
    assert np.allclose(mesh.vertices, expected, atol=1e-6)
    assert np.allclose(mesh.visual.uv, uv)
    assert mesh.metadata["subdivision"] == {"mode": "none", "levels": 0, "capped": False, "source_triangles": 32,
                                            "triangles": 32}

    flat = export.displaced_mesh(vertices, faces, uv, normals, hmap, subdivide="none")
    for fmt in export.MESH_FORMATS:
        path = tmp_path / f"d.{fmt}"
        written = export.write_mesh(path, flat)
        assert path in written and all(p.is_file() for p in written)
        loaded = trimesh.load(path, force="mesh", process=False)
        order = np.lexsort(loaded.vertices[:, :2].T.round(5))
        ours = np.lexsort(flat.vertices[:, :2].T.round(5))
        assert np.allclose(loaded.vertices[order], flat.vertices[ours], atol=1e-5)
    assert _files(tmp_path) == {"d.obj", "d.mtl", "d.ply", "d.glb"}
    obj = trimesh.load(tmp_path / "d.obj", process=False)      # the shading normals are in the file
    assert np.allclose(obj.vertex_normals, flat.vertex_normals, atol=1e-6)


def _bump(size: int, centre=(0.3, 0.6), width: float = 0.06, depth: float = 0.02) -> np.ndarray:
    """A Gaussian dimple that is exactly 0 further than 3 widths from its centre."""
    u, v = texel_uv(size)
    r2 = ((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / width ** 2
    return np.where(r2 < 9.0, -depth * np.exp(-r2), 0.0).astype(np.float32)


def _edge_use(faces: np.ndarray) -> np.ndarray:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)


def test_texel_subdivision_where_the_height_varies_without_t_junctions():
    size = 64
    hmap = _bump(size)
    vertices, faces, uv, normals = _grid_mesh(4)
    fine = export.displaced_mesh(vertices, faces, uv, normals, hmap)
    info = fine.metadata["subdivision"]
    assert info["mode"] == "texel" and info["levels"] >= 4 and not info["capped"]
    assert info["triangles"] == len(fine.faces) > 8 * len(faces)
    corners = fine.visual.uv[fine.faces]
    longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max(axis=1) * size
    varying = export.varying_texels(hmap)
    touches = export._touches(np.pad(np.cumsum(np.cumsum(varying, 0), 1), ((1, 0), (1, 0))), fine.visual.uv,
                              fine.faces, size)
    assert touches.any() and longest[touches].max() <= export.TEXEL_EDGE    # texel density where it varies
    far = fine.visual.uv[fine.faces].mean(axis=1)
    assert longest[(far[:, 0] > 0.75) & (far[:, 1] < 0.25)].min() > 10.0   # untouched far away
    edges, uses = _edge_use(fine.faces)
    assert uses.max() == 2                                    # conforming: no edge split on one side only
    border = fine.vertices[edges[uses == 1]]
    on_square = np.isclose(border[..., :2], 0.0) | np.isclose(border[..., :2], 1.0)
    assert np.all(on_square.any(axis=-1))                     # the only open edges are the square's
    assert np.allclose(fine.vertices[: len(vertices)] - vertices,
                       export.sample_height(hmap, uv)[:, None] * normals)   # originals keep their order
    u, v = fine.visual.uv.T
    assert np.allclose(fine.vertices[:, :2], np.column_stack([u, v]))   # a plane stays a plane (Phong)
    assert np.allclose(fine.vertices[:, 2], export.sample_height(hmap, fine.visual.uv), atol=1e-7)
    twice = export.displaced_mesh(vertices, faces, uv, normals, hmap, subdivide=2)
    assert twice.metadata["subdivision"]["levels"] == 2 and len(faces) < len(twice.faces) <= 16 * len(faces)
    assert len(export.displaced_mesh(vertices, faces, uv, normals, np.zeros_like(hmap)).faces) == len(faces)
    capped = export.displaced_mesh(vertices, faces, uv, normals, hmap, max_triangles=200)
    assert len(capped.faces) <= 200 and capped.metadata["subdivision"]["capped"]


def test_subdivision_matches_a_plain_reference_on_one_triangle():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    faces = np.array([[0, 1, 2]])
    uv = vertices[:, :2].copy()
    normals = np.array([[-0.3, -0.3, 1.0], [0.3, 0.0, 1.0], [0.0, 0.3, 1.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    v, f, t, n, pid, levels, capped = export.subdivide_mesh(vertices, faces, uv, normals, np.ones((4, 4), bool), 4,
                                                            levels=1)
    assert levels == 1 and not capped and len(f) == 4 and len(v) == 6

    def phong(a, b):
        q = 0.5 * (vertices[a] + vertices[b])
        project = [q - np.dot(q - vertices[k], normals[k]) * normals[k] for k in (a, b)]
        return q + export.PHONG_SHAPE * (0.5 * (project[0] + project[1]) - q)

    for a, b in ((0, 1), (1, 2), (0, 2)):
        k = int(np.argmin(np.linalg.norm(t - 0.5 * (uv[a] + uv[b]), axis=1)))
        assert np.allclose(v[k], phong(a, b)) and np.allclose(t[k], 0.5 * (uv[a] + uv[b]))
        mean = normals[a] + normals[b]
        assert np.allclose(n[k], mean / np.linalg.norm(mean))
    area = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(area[:, 2] > 0)                            # every piece keeps the winding


def test_phong_midpoints_follow_a_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    uv = np.column_stack([0.5 + 0.45 * vertices[:, 0], 0.5 + 0.45 * vertices[:, 1]])
    kept = export.PHONG_SHAPE
    radii = {}
    for shape in (0.0, kept):
        export.PHONG_SHAPE = shape
        try:
            v, *_ = export.subdivide_mesh(vertices, faces, uv, vertices, np.ones((16, 16), bool), 16, levels=1)
        finally:
            export.PHONG_SHAPE = kept
        radii[shape] = np.abs(np.linalg.norm(v[len(vertices):], axis=1) - 1.0).max()
    assert radii[kept] < 0.5 * radii[0.0]


def test_seams_split_alike_and_move_together():
    """Two halves of a square with their own copies of the vertices on the seam x = 0.5 (and
    their own UVs, as UV islands have): subdivided and displaced, no crack opens."""
    size = 64
    left_v, left_f, _, left_n = _grid_mesh(2)
    left_v = left_v * [0.5, 1.0, 1.0]
    right_v = left_v + [0.5, 0.0, 0.0]
    vertices = np.concatenate([left_v, right_v])
    faces = np.concatenate([left_f, left_f + len(left_v)])
    uv = np.concatenate([left_v[:, :2] * [0.9, 0.9] + 0.02, (right_v[:, :2] - [0.5, 0.0]) * [0.9, 0.9] + [0.5, 0.02]])
    normals = np.concatenate([left_n, left_n])
    hmap = np.zeros((size, size), np.float32)
    hmap[:, size // 2 - 12: size // 2 + 12] = _bump(size, centre=(0.5, 0.5), width=0.2, depth=0.05)[:, size // 2 - 12:
                                                                                                   size // 2 + 12]
    mesh = export.displaced_mesh(vertices, faces, uv, normals, hmap)
    before = export.subdivide_mesh(vertices, faces, uv, normals, export.varying_texels(hmap), size)[0]
    _, ids = np.unique(before.round(12), axis=0, return_inverse=True)
    ids = ids.ravel()
    for group in np.unique(ids):
        members = np.flatnonzero(ids == group)
        assert np.allclose(mesh.vertices[members], mesh.vertices[members[0]], atol=1e-12)
    seam = np.isclose(before[:, 0], 0.5)
    assert seam.sum() >= 2 * 9 and len(np.unique(ids[seam])) * 2 == seam.sum()


def test_shading_normals_follow_the_displacement_and_keep_the_source_smoothness():
    size = 64
    vertices, faces, uv, _ = _grid_mesh(4)
    bent = np.column_stack([0.3 * (uv[:, 0] - 0.5), np.zeros(len(uv)), np.ones(len(uv))])
    bent /= np.linalg.norm(bent, axis=1, keepdims=True)                  # smooth normals of a curved surface
    flat = export.displaced_mesh(vertices, faces, uv, bent, np.zeros((size, size), np.float32))
    assert np.allclose(flat.vertex_normals, bent)                      # nothing moved: the source's normals
    hmap = _bump(size, depth=0.05)
    mesh = export.displaced_mesh(vertices, faces, uv, np.tile([0.0, 0.0, 1.0], (len(uv), 1)), hmap)
    geometric = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).vertex_normals
    inner = np.all((mesh.visual.uv > 0.05) & (mesh.visual.uv < 0.95), axis=1)
    cos = np.einsum("ij,ij->i", geometric[inner], mesh.vertex_normals[inner])
    assert cos.min() > np.cos(np.radians(2.0)) and np.degrees(np.arccos(geometric[:, 2].min())) > 10.0


def test_subdivide_values():
    assert [export.subdivision_levels(x) for x in ("none", "texel", "TEXEL", "3", 2, 0)] == [0, None, None, 3, 2, 0]
    for bad in ("loop", "-1", 1.5, True, 99):
        with pytest.raises(ValueError, match="subdivide"):
            export.subdivision_levels(bad)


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
