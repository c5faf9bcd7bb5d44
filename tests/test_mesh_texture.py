"""A mesh with a detail texture in its own UVs: the texture applied on the mesh's own shading
frame (analytic ground truth, and the Lee Perry-Smith head measured against its bare mesh), and
which way the UVs run against the texture and the [u, v] landmarks (found, both ways)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from app import cli
from app.engine import conventions
from app.engine.align import CANONICAL_LANDMARKS
from app.engine.cells import cell_index_map
from app.engine.faces import load_detail, load_face, mesh_maps
from app.engine.imagefiles import write_png16
from app.engine.landmarks import LANDMARK_NAMES, read_landmarks
from app.engine.normalmaps import load_height_map
from app.engine.orientation import ORIENTATIONS, OrientationError
from tests.conftest import LPS_UV, REPO

DISP = "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
TANGENT = "Infinite-Level_02_Tangent_SmoothUV.jpg"


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def grid_mesh(points: np.ndarray, uv: np.ndarray, normals: np.ndarray | None = None) -> trimesh.Trimesh:
    """A triangulated (G, G) grid of `points` with per-vertex `uv` (and normals)."""
    g = points.shape[0]
    idx = np.arange(g * g).reshape(g, g)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return trimesh.Trimesh(points.reshape(-1, 3), faces, process=False,
                           vertex_normals=None if normals is None else normals.reshape(-1, 3),
                           visual=trimesh.visual.TextureVisuals(uv=uv.reshape(-1, 2)))


# ---- the texture on the mesh's own shape: analytic ground truth --------------------------

RIDGE_SIDE, RIDGE_WIDTH, BUMP_STRENGTH, BUMP_CYCLES = 2.0, 0.035, 3.0, 5


def ridge(u, v):
    """z, ∂z/∂u, ∂z/∂v of a sharp ridge along v (a nose: 9 px wide at N = 256, far sharper than
    the smooth base frame) on a gentle dome, over the square P = (S u, S v, z)."""
    r = np.exp(-((u - 0.5) / RIDGE_WIDTH) ** 2) * np.exp(-((v - 0.55) / 0.2) ** 2)
    z = 0.35 * r - 0.3 * ((u - 0.5) ** 2 + (v - 0.5) ** 2)
    zu = 0.35 * r * (-2 * (u - 0.5) / RIDGE_WIDTH ** 2) - 0.6 * (u - 0.5)
    zv = 0.35 * r * (-2 * (v - 0.55) / 0.2 ** 2) - 0.6 * (v - 0.5)
    return z, zu, zv


def ridge_frame(u, v):
    """Analytic unit shading normal and UV tangents (T̂ = ∂P/∂u, B̂ = ∂P/∂v ⊥ T̂) of `ridge`."""
    _, zu, zv = ridge(u, v)
    pu = np.stack([np.full_like(u, RIDGE_SIDE), np.zeros_like(u), zu], -1)
    pv = np.stack([np.zeros_like(u), np.full_like(u, RIDGE_SIDE), zv], -1)
    n = np.cross(pu, pv)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    t = pu / np.linalg.norm(pu, axis=-1, keepdims=True)
    b = pv - (pv * t).sum(-1, keepdims=True) * t
    return t, b / np.linalg.norm(b, axis=-1, keepdims=True), n


def bump(u, v):
    """Grey height in [0.25, 0.75] and its u, v derivatives: an egg-crate texture."""
    k = 2 * np.pi * BUMP_CYCLES
    h = 0.5 + 0.25 * np.sin(k * u) * np.cos(0.8 * k * v)
    return h, 0.25 * k * np.cos(k * u) * np.cos(0.8 * k * v), -0.2 * k * np.sin(k * u) * np.sin(0.8 * k * v)


@pytest.fixture(scope="module")
def ridge_mesh():
    g = 257
    u, v = np.meshgrid(np.linspace(0, 1, g), np.linspace(0, 1, g))
    z, _, _ = ridge(u, v)
    _, _, n = ridge_frame(u, v)
    return grid_mesh(np.stack([RIDGE_SIDE * u, RIDGE_SIDE * v, z], -1), np.stack([u, v], -1), n)


def test_a_bump_texture_is_applied_on_the_meshs_own_shading_frame(ridge_mesh, tmp_path):
    """Face maps = the texture's normal on the mesh's analytic shading frame, in the base frame."""
    size = 256
    u, v = conventions.uv_grid(size)
    h, hu, hv = bump(u, v)
    write_png16(tmp_path / "bump.png", h)
    maps = mesh_maps(ridge_mesh, None, size, texture=tmp_path / "bump.png", displacement=BUMP_STRENGTH)
    assert maps.params["flip_u"] is False and maps.params["flip_v"] is False
    t, b, n = ridge_frame(u, v)
    detail = np.stack([-BUMP_STRENGTH * hu / size, -BUMP_STRENGTH * hv / size, np.ones_like(h)], -1)
    detail /= np.linalg.norm(detail, axis=-1, keepdims=True)
    on_mesh = detail[..., :1] * t + detail[..., 1:2] * b + detail[..., 2:] * n
    truth = np.einsum("...ij,...j->...i", maps.frame.astype(np.float64), on_mesh)
    error = angle_deg(maps.normals, truth)[maps.mask]
    assert np.median(error) < 0.05 and np.percentile(error, 99) < 1.0, \
        f"median {np.median(error):.3f}°, 99th percentile {np.percentile(error, 99):.3f}°"
    replaced = angle_deg(detail, truth)[maps.mask]  # the texture replacing the normals over the base frame
    assert np.percentile(replaced, 95) > 10.0, "the ridge is sharper than the base frame: the test must see it"


# ---- the Lee Perry-Smith head: mesh + texture against the bare mesh ----------------------

REGIONS = {"nose": ("nose",), "eyes": ("eye_L", "eye_R"), "mouth": ("mouth", "upper_lip", "lower_lip")}
LOW_PASS_AT_1024 = 8.0


def low_pass(normals: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    m = mask.astype(np.float64)
    weight = np.maximum(ndimage.gaussian_filter(m, sigma), 1e-9)
    out = np.stack([ndimage.gaussian_filter(normals[..., i] * m, sigma) / weight for i in range(3)], -1)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


def shape_lost(textured, bare, sigma: float) -> dict[str, np.ndarray]:
    """Angles (°) between the low-passed normals of the textured and the bare face maps, over the
    face (the placed template's cells) and in its nose, eye and mouth cells."""
    mask = textured.mask & bare.mask
    angle = angle_deg(low_pass(textured.normals, mask, sigma), low_pass(bare.normals, mask, sigma))
    cells = cell_index_map(bare.placement, bare.size)
    labels = np.where(cells >= 0, bare.placement.template.regions.ravel()[np.maximum(cells, 0)], "")
    face = mask & (cells >= 0)
    out = {"face": angle[face]}
    out.update({name: angle[face & np.isin(labels, keys)] for name, keys in REGIONS.items()})
    return out


@pytest.fixture(scope="module")
def lps_1024(shared_data):
    folder = shared_data / "leeperrysmith"
    bare = load_face(folder / "LeePerrySmith.glb", LPS_UV, size=1024)
    textured = load_face(folder / "LeePerrySmith.glb", LPS_UV, size=1024, texture=folder / DISP)
    return folder, bare, textured


@pytest.mark.realdata
@pytest.mark.slow
def test_lps_with_its_displacement_map_keeps_the_shape_of_the_bare_mesh(lps_1024):
    folder, bare, textured = lps_1024
    lost = shape_lost(textured, bare, LOW_PASS_AT_1024)
    assert np.percentile(lost["face"], 95) <= 2.0, f"95th percentile {np.percentile(lost['face'], 95):.2f}°"
    for name in REGIONS:
        assert np.median(lost[name]) <= 2.0, f"{name}: median {np.median(lost[name]):.2f}°"
    detail, detail_mask, _ = load_detail(folder / DISP, 1024)
    replaced = type(textured)(detail, textured.mask & detail_mask, textured.frame, textured.texel_size,
                              textured.landmarks_uv, textured.placement)
    before = shape_lost(replaced, bare, LOW_PASS_AT_1024)  # the texture replacing the mesh's normals
    assert np.percentile(before["face"], 95) > 15.0 and np.median(before["nose"]) > 15.0


@pytest.mark.realdata
def test_lps_with_its_normal_map_keeps_the_shape_of_the_bare_mesh(shared_data):
    """The tangent-space normal map holds some broad shading of its own (its low-passed tilt is
    3.5° at the 95th percentile): what the face maps add to the bare mesh is no more than that."""
    folder = shared_data / "leeperrysmith"
    size = 512
    bare = load_face(folder / "LeePerrySmith.glb", LPS_UV, size=size)
    textured = load_face(folder / "LeePerrySmith.glb", LPS_UV, size=size, texture=folder / TANGENT)
    sigma = LOW_PASS_AT_1024 * size / 1024
    lost = shape_lost(textured, bare, sigma)
    detail, detail_mask, _ = load_detail(folder / TANGENT, size)
    mask = bare.mask & detail_mask
    own_tilt = angle_deg(low_pass(detail, mask, sigma), np.array([0.0, 0.0, 1.0]))[mask]
    assert np.percentile(lost["face"], 95) <= np.percentile(own_tilt, 95) + 0.5
    assert np.median(lost["nose"]) <= 3.0


# ---- which way the UVs run: a synthetic face ---------------------------------------------

FACE_SIDE, FACE_RHO, DETAIL_SMOOTH = 3.0, 0.35, 0.04
FACE_BUMPS = ((0.3, 0.7, 0.02), (0.62, 0.35, 0.03), (0.7, 0.8, 0.025), (0.42, 0.22, 0.02), (0.2, 0.4, 0.03),
              (0.8, 0.55, 0.02))
"""(u, v, width) of small bumps the scan has and the mesh keeps only smoothed (not mirror-symmetric)."""


def face_surface(u, v, sharp: bool) -> np.ndarray:
    """Points of a face: depth interpolated through the canonical landmarks (x = S (u − ½),
    y = S (v − ½)) plus `FACE_BUMPS`, sharp (the scan) or smoothed by `DETAIL_SMOOTH` (the mesh)."""
    xy, depth = CANONICAL_LANDMARKS[:, :2], CANONICAL_LANDMARKS[:, 2]
    kernel = np.exp(-((xy[:, None] - xy[None]) ** 2).sum(-1) / FACE_RHO ** 2)
    coef = np.linalg.solve(kernel, depth)
    x, y = FACE_SIDE * (u - 0.5), FACE_SIDE * (v - 0.5)
    z = sum(c * np.exp(-((x - px) ** 2 + (y - py) ** 2) / FACE_RHO ** 2) for c, (px, py) in zip(coef, xy))
    for bu, bv, w in FACE_BUMPS:
        w2 = w ** 2 if sharp else w ** 2 + DETAIL_SMOOTH ** 2
        z = z + 0.15 * (w ** 2 / w2) * np.exp(-((u - bu) ** 2 + (v - bv) ** 2) / w2)
    return np.stack([x, y, z], -1)


FACE_MARKS = {n: CANONICAL_LANDMARKS[i, :2] / FACE_SIDE + 0.5 for i, n in enumerate(LANDMARK_NAMES)}
"""The landmarks in the texture's (upright) UVs."""


@pytest.fixture(scope="module")
def synthetic_face(tmp_path_factory):
    """The texture (what smoothing took from the scan, as a grey PNG) and a mesh builder whose UVs
    are stored mirrored as asked."""
    folder = tmp_path_factory.mktemp("face")
    u, v = conventions.uv_grid(512)
    lost = (face_surface(u, v, True) - face_surface(u, v, False))[..., 2]
    write_png16(folder / "detail.png", 0.5 + lost / (4 * np.abs(lost).max()))
    write_png16(folder / "noise.png", np.random.default_rng(1).uniform(0.3, 0.7, (512, 512)))
    g = 201
    gu, gv = np.meshgrid(np.linspace(0, 1, g), np.linspace(0, 1, g))
    points = face_surface(gu, gv, False)

    def mesh(flip_u: bool, flip_v: bool) -> trimesh.Trimesh:
        return grid_mesh(points, np.stack([1 - gu if flip_u else gu, 1 - gv if flip_v else gv], -1))

    return folder, mesh


@pytest.mark.parametrize("stored", ORIENTATIONS, ids=["as-is", "v", "u", "uv"])
@pytest.mark.parametrize("evidence", ["texture", "landmarks", "texture and landmarks"])
def test_the_orientation_is_found_from_the_texture_and_the_landmarks(synthetic_face, stored, evidence):
    folder, mesh = synthetic_face
    texture = folder / "detail.png" if "texture" in evidence else None
    marks = FACE_MARKS if "landmarks" in evidence else None
    maps = mesh_maps(mesh(*stored), marks, 128, texture=texture)
    found = maps.params["uv_orientation"]
    assert (maps.params["flip_u"], maps.params["flip_v"]) == stored
    assert found["found"] == {"u": evidence, "v": evidence}
    note = found.get("note")
    assert (note is None) == (stored == (False, False))
    if note:
        assert "flipped" in note and (texture is None or "detail.png" in note)
    if marks is not None:  # the maps are upright: the template sits on the face
        assert maps.placement.fit_info.get("method") != "identity"
        for name, p in FACE_MARKS.items():
            np.testing.assert_allclose(maps.landmarks_uv[name], p)


@pytest.mark.parametrize("stored", ORIENTATIONS, ids=["as-is", "v", "u", "uv"])
def test_3d_landmarks_stand_the_face_upright_in_the_maps(synthetic_face, stored):
    _, mesh = synthetic_face
    marks_xyz = {n: face_surface(*p, sharp=False) for n, p in FACE_MARKS.items()}
    maps = mesh_maps(mesh(*stored), marks_xyz, 128)
    assert (maps.params["flip_u"], maps.params["flip_v"]) == stored
    assert maps.params["uv_orientation"]["found"] == {"u": "landmarks", "v": "landmarks"}
    if stored != (False, False):
        assert "upright" in maps.params["uv_orientation"]["note"]
    for name, p in FACE_MARKS.items():
        np.testing.assert_allclose(maps.landmarks_uv[name], p, atol=1e-4)  # the points lie on the smooth surface


def test_a_texture_and_landmarks_that_disagree_stop_the_load(synthetic_face):
    folder, mesh = synthetic_face
    marks_in_mesh_uv = {n: np.array([p[0], 1 - p[1]]) for n, p in FACE_MARKS.items()}
    with pytest.raises(OrientationError) as caught:
        mesh_maps(mesh(False, True), marks_in_mesh_uv, 128, texture=folder / "detail.png", source="face.obj")
    message = str(caught.value)
    assert "\n" not in message and message.startswith("face.obj: detail.png fits the mesh's UVs with v flipped")
    assert "--flip-v" in message


def test_a_given_axis_is_kept_and_the_other_still_found(synthetic_face):
    folder, mesh = synthetic_face
    maps = mesh_maps(mesh(True, True), None, 128, texture=folder / "detail.png", flip_v=False)
    assert maps.params["flip_v"] is False and maps.params["uv_orientation"]["found"]["v"] == "given"
    assert maps.params["uv_orientation"]["found"]["u"] in ("texture", "as in the file")
    forced = mesh_maps(mesh(False, True), None, 128, texture=folder / "detail.png", flip_v=False, flip_u=False)
    assert forced.params["uv_orientation"]["found"] == {"u": "given", "v": "given"}
    assert "note" not in forced.params["uv_orientation"]


def test_a_texture_unrelated_to_the_mesh_is_read_as_in_the_file_and_said_so(synthetic_face):
    folder, mesh = synthetic_face
    maps = mesh_maps(mesh(False, True), None, 128, texture=folder / "noise.png")
    found = maps.params["uv_orientation"]
    assert found["found"] == {"u": "as in the file", "v": "as in the file"}
    assert maps.params["flip_v"] is False and found["note"].startswith("could not tell")
    assert max(abs(c) for c in found["texture_correlation"].values()) < 0.08


# ---- which way the UVs run: the Lee Perry-Smith head, both ways --------------------------


@pytest.fixture(scope="module")
def lps_mirrored_texture(shared_data, tmp_path_factory):
    """The displacement map mirrored in v (1024², 16-bit): it matches the GLB's UVs as trimesh reads them."""
    path = tmp_path_factory.mktemp("lps") / "disp_mirrored.png"
    write_png16(path, load_height_map(shared_data / "leeperrysmith" / DISP, 1024)[::-1])
    return path


@pytest.mark.realdata
def test_lps_texture_orientation_is_found_both_ways(shared_data, lps_mirrored_texture):
    glb = shared_data / "leeperrysmith" / "LeePerrySmith.glb"
    as_shipped = load_face(glb, LPS_UV, size=128, texture=glb.parent / DISP)
    found = as_shipped.params["uv_orientation"]
    assert as_shipped.params["flip_v"] is True and as_shipped.params["flip_u"] is False
    assert found["found"] == {"u": "texture and landmarks", "v": "texture and landmarks"}
    assert "v flipped" in found["note"] and DISP in found["note"]
    for name, p in read_landmarks(LPS_UV).items():  # on the front of the face, as read off the texture
        np.testing.assert_allclose(as_shipped.landmarks_uv[name], p)
    mirrored = load_face(glb, None, size=128, texture=lps_mirrored_texture)
    assert mirrored.params["flip_v"] is False and mirrored.params["flip_u"] is False
    assert mirrored.params["uv_orientation"]["found"] == {"u": "texture", "v": "texture"}
    with pytest.raises(OrientationError, match="disp_mirrored.png fits the mesh's UVs as they are but "
                                               "leeperrysmith_uv_landmarks.json fit them with v flipped"):
        load_face(glb, LPS_UV, size=128, texture=lps_mirrored_texture)
    given = load_face(glb, LPS_UV, size=128, texture=lps_mirrored_texture, flip_v=True)  # the override
    assert given.params["uv_orientation"]["found"]["v"] == "given"


@pytest.mark.realdata
def test_lps_landmarks_alone_find_the_orientation(shared_data):
    maps = load_face(shared_data / "leeperrysmith" / "LeePerrySmith.glb", LPS_UV, size=64)
    assert maps.params["flip_v"] is True and maps.params["uv_orientation"]["found"]["v"] == "landmarks"
    residual = maps.params["uv_orientation"]["landmark_residual"]
    assert residual["v"] < 0.15 and (residual["as-is"] is None or residual["as-is"] > 0.3)


@pytest.mark.realdata
@pytest.mark.slow
def test_cli_apply_on_the_lps_glb_with_texture_and_uv_landmarks_needs_no_flags(shared_data, tmp_path, capsys):
    folder = shared_data / "leeperrysmith"
    face = [str(folder / "LeePerrySmith.glb"), "--texture", str(folder / DISP), "--landmarks", str(LPS_UV),
            "--size", "128"]
    assert cli.main(["extract", *face, "-s", f"dir:{tmp_path / 'lib'}", "-n", "lps", "-q"]) == 0
    err = capsys.readouterr().err
    assert "LeePerrySmith.glb: note: read the mesh's UVs with v flipped" in err
    strokes = str(REPO / "docs" / "leeperrysmith_aging.strokes.json")
    assert cli.main(["apply", face[0], *face[1:], "--stats", f"dir:{tmp_path / 'lib'}#lps", "--strokes", strokes,
                     "-o", str(tmp_path / "out"), "-q", "--subdivide", "none"]) == 0
    assert "v flipped" in capsys.readouterr().err
    assert (tmp_path / "out" / "normal.png").is_file()
    assert cli.main(["maps", *face, "--no-flip-v", "--no-flip-u", "-o", str(tmp_path / "asis.h5")]) == 0
    assert "note" not in capsys.readouterr().err, "an override is not second-guessed"

