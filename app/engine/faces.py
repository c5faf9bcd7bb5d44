"""Loading a face: `load_face` turns any face argument (a face-maps file, a mesh, a normal-map,
displacement or photo image) into `FaceMaps`; one loader per kind of source.

- `mesh_maps`: a mesh on its own UVs or over the fitted ellipsoid (paper §4.1), rasterized,
  with its smooth base frame and tangent-space normals.
- A mesh with a detail texture (tangent-space normal map, or displacement map turned into
  normals by `height_to_normals`): the texture was baked against the mesh's own interpolated
  shading normal and UV tangents, so it is applied on those (sampled at each texel's own UV)
  and the result re-expressed in the smooth base frame — on its own UVs and on the ellipsoid
  alike, so the mesh keeps its shape (nose, lids, lips) under its skin. Which way the own UVs
  run against the texture and [u, v] landmarks is found by `orientation.find_orientation`.
- `photo_maps`: the height proxy of a photo (paper §6.2, Fig. 19) — an APPROXIMATION (shading
  is not geometry).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from app.engine import conventions, normalmaps
from app.engine.align import align_mesh, landmark_array
from app.engine.ellipsoid import (
    LAMBDA_MAX,
    PHI_MAX,
    ellipsoid_coordinates,
    ellipsoid_uv,
    fit_ellipsoid,
    head_vertices,
    seam_faces,
)
from app.engine.facemaps import (
    FaceMaps,
    FaceMapsError,
    MeshData,
    flat_facemaps,
    load_facemaps,
    placement_for,
    resize_facemaps,
    surface_landmarks,
)
from app.engine.frames import base_frame, tangent_normals, unit_vectors
from app.engine.imagefiles import ImageFileError, image_format, image_size, read_exr_header, read_image
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, read_landmarks, validate_landmarks
from app.engine.meshes import (
    MESH_SUFFIXES,
    MeshError,
    load_mesh,
    mesh_uv,
    surface_to_uv,
    uv_to_surface,
    vertex_areas,
    vertex_normals,
    vertex_tangents,
)
from app.engine.orientation import DETECTION_SIZE, find_orientation, flip_uv
from app.engine.raster import rasterize
from stats_library.atomic import file_source

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
DISPLACEMENT_STRENGTH_AT_1024 = conventions.DEFAULT_STRENGTH_PX
"""Default height of a displacement texture's full grey range, px at N = 1024."""
PHOTO_SIGMA_AT_1024 = 32.0
"""σ of G_big of the photo height proxy, px at N = 1024."""
PHOTO_STRENGTH_AT_1024 = 8.0
"""Default k of the photo height proxy: px of height per unit of intensity, at N = 1024."""
MIN_IMAGE_PX = 16
"""Images smaller than this on either side are refused: no face fits in them."""


# ----------------------------------------------------------------------------------------
# Detail textures and photos
# ----------------------------------------------------------------------------------------


def check_image(path: str | os.PathLike, what: str) -> tuple[int, int]:
    """(width, height) of an image file that can hold a face: PNG, JPEG or EXR, within the pixel
    limit, at least `MIN_IMAGE_PX` a side; else `ImageFileError` naming the file and `what` it
    was to be (e.g. "normal map")."""
    if image_format(path) == "other":
        raise ImageFileError(path, f"not a PNG, JPEG or EXR image (for the {what})")
    width, height = image_size(path)
    if min(width, height) < MIN_IMAGE_PX:
        raise ImageFileError(path, f"image is {width}×{height} pixels; a {what} needs at least "
                                   f"{MIN_IMAGE_PX}×{MIN_IMAGE_PX}")
    return width, height


def is_grey_image(path: str | os.PathLike) -> bool:
    """Whether an image holds one grey channel (a height/displacement map), from its header."""
    image_size(path)  # refuses an image over the pixel limit in one clear line
    if image_format(path) == "exr":
        return len(read_exr_header(path)["channels"]) == 1
    from PIL import Image

    with Image.open(path) as im:
        return im.mode in ("1", "L", "LA", "I", "I;16", "I;16B", "F")


def guess_image_kind(path: str | os.PathLike) -> str:
    """What an image file most likely holds, from a small preview: "displacement" (one grey
    channel), "normal-map" (colours clustered around (0.5, 0.5, 1): mostly blue-violet) or
    "photo". A guess to preset a choice the user can change, not a judgement of the file; a
    file that is not a readable image (or over the pixel limit) raises `ImageFileError`."""
    if is_grey_image(path):
        return "displacement"
    if image_format(path) == "exr":
        return "normal-map"
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.draft("RGB", (64, 64))
            rgb = np.asarray(im.convert("RGB").resize((32, 32)), dtype=np.float64) / 255.0
    except (OSError, ValueError):
        return "normal-map"
    blueish = (rgb[..., 2] > 0.6) & (np.abs(rgb[..., 0] - 0.5) < 0.25) & (np.abs(rgb[..., 1] - 0.5) < 0.25)
    return "normal-map" if blueish.mean() > 0.6 else "photo"


def load_detail(path: str | os.PathLike, size: int, flip_green: bool = False,
                displacement: float | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """A detail texture as tangent-space (normals, mask) at `size`, and how it was read.

    A grey image (or any image with `displacement` given) is a height map whose full grey range
    is `displacement` px of the size-N map (default 4 px at 1024); a colour image is a
    tangent-space normal map.
    """
    check_image(path, "detail texture")
    if displacement is not None or is_grey_image(path):
        strength = conventions.scale_px(DISPLACEMENT_STRENGTH_AT_1024, size) if displacement is None else displacement
        height = normalmaps.load_height_map(path, size=size)
        mask = np.ones(height.shape, dtype=bool)
        return normalmaps.height_to_normals(height, strength), mask, {"displacement_strength_px": float(strength)}
    normals, mask = normalmaps.load_normal_map(path, size=size, flip_green=flip_green)
    return normals, mask, {"flip_green": bool(flip_green)}


def photo_to_map_uv(points_uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Photo [u, v] (u = (x+0.5)/W, v = 1 − (y+0.5)/H) → UV of the square map the photo is
    centred in (side max(W, H))."""
    side = max(width, height)
    off_x, off_y = (side - width) // 2, (side - height) // 2
    p = np.asarray(points_uv, dtype=np.float64)
    x = p[..., 0] * width - 0.5 + off_x
    y = (1.0 - p[..., 1]) * height - 0.5 + off_y
    return np.stack([(x + 0.5) / side, 1.0 - (y + 0.5) / side], axis=-1)


def map_to_photo_uv(points_uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """The inverse of `photo_to_map_uv`: map UV → the photo's own [u, v]."""
    side = max(width, height)
    off_x, off_y = (side - width) // 2, (side - height) // 2
    p = np.asarray(points_uv, dtype=np.float64)
    x = p[..., 0] * side - 0.5 - off_x
    y = (1.0 - p[..., 1]) * side - 0.5 - off_y
    return np.stack([(x + 0.5) / width, 1.0 - (y + 0.5) / height], axis=-1)


def photo_maps(path: str | os.PathLike, landmarks_uv: Mapping[str, Any] | None, size: int,
               strength: float | None = None, sigma_px: float | None = None) -> FaceMaps:
    """APPROXIMATE face maps of a photo (SPEC §2.7, paper §6.2, Fig. 19).

    Grey `I` (Rec. 709 luma) centred in a square map of side N, height proxy
    `h = −k (I − G_big * I)` (dark is deep; `k = strength` px per unit of intensity, default
    8 px at 1024; G_big σ 32 px at 1024, mask-aware), normals from its gradient. Shading is
    not geometry — lighting, albedo and glasses leak in — so the statistics are approximate.
    `landmarks_uv` are in the photo's own [u, v].
    """
    values = read_image(path)
    if normalmaps.normal_like_fraction(values) >= 0.9:
        raise ImageFileError(path, "looks like a tangent-space normal map (its texels decode to unit vectors facing "
                                   "out), not a photo: read it as a normal map")
    grey = values if values.ndim == 2 else values[..., :3] @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    h_px, w_px = grey.shape
    side = max(h_px, w_px)
    off_y, off_x = (side - h_px) // 2, (side - w_px) // 2
    canvas = np.zeros((side, side, 2), dtype=np.float32)
    canvas[off_y:off_y + h_px, off_x:off_x + w_px, 0] = grey
    canvas[off_y:off_y + h_px, off_x:off_x + w_px, 1] = 1.0
    square = normalmaps.resample(canvas, size)
    mask = square[..., 1] >= 0.5
    intensity = square[..., 0] / np.maximum(square[..., 1], 1e-6)
    k = conventions.scale_px(PHOTO_STRENGTH_AT_1024, size) if strength is None else float(strength)
    sigma = conventions.scale_px(PHOTO_SIGMA_AT_1024, size) if sigma_px is None else float(sigma_px)
    m = mask.astype(np.float64)
    big = ndimage.gaussian_filter(intensity * m, sigma) / np.maximum(ndimage.gaussian_filter(m, sigma), 1e-6)
    height = np.where(mask, -(intensity - big), 0.0)
    normals = normalmaps.height_to_normals(height, k, mask)
    marks = None
    if landmarks_uv is not None:
        raw = validate_landmarks(landmarks_uv, source="photo landmarks", dim=2)
        marks = {n: photo_to_map_uv(p, w_px, h_px) for n, p in raw.items()}
    return flat_facemaps(normals, mask, marks, kind="photo", approximate=True,
                         params={"photo_strength_px": k, "photo_sigma_px": sigma, "photo_size": [w_px, h_px],
                                 "note": "approximate: normals from shading (h = -k (I - G*I))"})


# ----------------------------------------------------------------------------------------
# Meshes to face maps
# ----------------------------------------------------------------------------------------


def mesh_maps(mesh, landmarks: Mapping[str, Any] | None, size: int, uv_mode: str | None = None,
              texture: str | os.PathLike | None = None, flip_v: bool | None = None, flip_green: bool = False,
              displacement: float | None = None, lambda_max: float = LAMBDA_MAX,
              phi_max: float = PHI_MAX, source: str = "mesh", *, flip_u: bool | None = None,
              landmarks_name: str = "the landmarks") -> FaceMaps:
    """Face maps of a mesh on its own UVs (`uv_mode="own"`) or over the fitted ellipsoid
    (`"ellipsoid"`; needs landmarks). Default: own UVs when the mesh has them.

    Landmarks are 3D points, or on a mesh with UVs [u, v] in its own UVs. `texture` is a detail
    texture in the mesh's own UVs (see `load_detail`), applied on the mesh's own interpolated
    normal and UV tangents and expressed in the smooth base frame. Which way the own UVs run
    against the texture and the [u, v] landmarks is found (`orientation.find_orientation`) unless
    `flip_v` / `flip_u` say it (True: v → 1 − v, u → 1 − u; False: as in the file).
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    normals = vertex_normals(mesh)
    file_uv = mesh_uv(mesh)
    mode = uv_mode or ("own" if file_uv is not None else "ellipsoid")
    if mode not in ("own", "ellipsoid"):
        raise ValueError(f"uv mode must be 'own' or 'ellipsoid', not {mode!r}")
    if file_uv is None and (mode == "own" or texture is not None):
        raise MeshError(f"{source}: mesh has no UVs (use the ellipsoid parametrization, without a texture)")
    marks = None if landmarks is None else landmark_array(landmarks)
    if marks is not None and marks.shape[1] == 2 and file_uv is None:
        raise LandmarkError(f"{source}: [u, v] landmarks need a mesh with UVs; give [x, y, z]")
    detail = detail_mask = None
    info: dict[str, Any] = {}
    if texture is not None:
        detail, detail_mask, info = load_detail(texture, size, flip_green, displacement)
    orient = None
    upright = mode == "own" and marks is not None and marks.shape[1] == 3  # the face upright in the maps
    if file_uv is not None and (texture is not None or (marks is not None and marks.shape[1] == 2) or upright):
        probe = probe_mask = None
        if texture is not None and detail is not None and detail_mask is not None:
            probe, probe_mask = (normalmaps.resample_normals(detail, detail_mask, DETECTION_SIZE)
                                 if size >= DETECTION_SIZE
                                 else load_detail(texture, DETECTION_SIZE, flip_green, displacement)[:2])
        orient = find_orientation(vertices, faces, normals, file_uv, probe, probe_mask,
                                  marks_uv=marks if marks is not None and marks.shape[1] == 2 else None,
                                  flip_u=flip_u, flip_v=flip_v,
                                  texture_name="the texture" if texture is None else Path(texture).name,
                                  landmarks_name=landmarks_name, source=source,
                                  upright_uv=surface_to_uv(mesh, file_uv, marks) if upright and marks is not None
                                  else None)
        flip_u, flip_v = orient.flip_u, orient.flip_v
    own_uv = None if file_uv is None else flip_uv(file_uv, bool(flip_u), bool(flip_v))
    if marks is not None and marks.shape[1] == 2:
        marks_xyz = uv_to_surface(vertices, faces, own_uv, marks)
        if np.isnan(marks_xyz).any():
            missing = [n for n, p in zip(LANDMARK_NAMES, marks_xyz) if np.isnan(p).any()]
            raise LandmarkError(f"{source}: landmarks {', '.join(missing)} are not on the mesh's UV layout")
        marks_uv_own = marks
    else:
        marks_xyz = marks
        marks_uv_own = None
    params: dict[str, Any] = {"uv": mode, "flip_v": bool(flip_v), "flip_u": bool(flip_u)}
    if orient is not None:
        params["uv_orientation"] = orient.params()
    skip = None
    depth = None
    if mode == "own":
        map_uv = own_uv
        if marks is not None and marks_uv_own is None:
            marks_uv_own = surface_to_uv(mesh, own_uv, marks_xyz)
        marks_uv = marks_uv_own
    else:
        if marks_xyz is None:
            raise LandmarkError(f"{source}: the ellipsoid parametrization needs landmarks (--landmarks)")
        aligned, sim = align_mesh(vertices, marks_xyz, source)
        head = head_vertices(aligned)
        if head.sum() < 9:
            raise MeshError(f"{source}: too few vertices above the chin to fit an ellipsoid")
        centre, axes = fit_ellipsoid(aligned[head], vertex_areas(vertices, faces)[head])
        lam, phi, radius = ellipsoid_coordinates(aligned, centre, axes)
        map_uv = ellipsoid_uv(lam, phi, lambda_max, phi_max)
        depth, skip = radius, seam_faces(lam, faces)
        ml, mp, _ = ellipsoid_coordinates(sim(marks_xyz), centre, axes)
        marks_uv = ellipsoid_uv(ml, mp, lambda_max, phi_max)
        params.update(lambda_max=lambda_max, phi_max=phi_max, ellipsoid_centre=centre.tolist(),
                      ellipsoid_axes=axes.tolist(), alignment_scale=sim.scale,
                      landmarks_xyz=np.asarray(marks_xyz, dtype=np.float64).tolist())
    attrs = [vertices, normals]
    if texture is not None:
        tu, tv = vertex_tangents(vertices, faces, own_uv)
        attrs += [own_uv, tu, tv]
    maps, mask = rasterize(map_uv, faces, np.concatenate(attrs, axis=1), size, depth, skip)
    if not mask.any():
        raise MeshError(f"{source}: no triangle falls inside the map (check the UVs or the landmarks)")
    positions, n_obj = maps[..., 0:3].astype(np.float64), unit_vectors(maps[..., 3:6].astype(np.float64))
    frame, texel = base_frame(positions, mask, n_obj)
    if texture is not None:
        params.update(texture=Path(texture).name, **info)
        n_obj, mask = _detail_to_object(detail, detail_mask, maps[..., 6:8], maps[..., 8:11], maps[..., 11:14],
                                        n_obj, mask)
        normals_ts = tangent_normals(frame, n_obj, mask)
    else:
        normals_ts = tangent_normals(frame, n_obj, mask)
    positions = positions.astype(np.float32)
    positions[~mask] = 0.0
    landmarks_uv = None if marks_uv is None else {n: marks_uv[i] for i, n in enumerate(LANDMARK_NAMES)}
    kind = "mesh-own-uv" if mode == "own" else "mesh-ellipsoid"
    return FaceMaps(normals_ts.astype(np.float32), mask, frame, texel, landmarks_uv, placement_for(landmarks_uv),
                    positions, MeshData(vertices, faces, map_uv, normals), kind, params=params)


def _detail_to_object(detail, detail_mask, own_uv, tu, tv, n_obj, mask):
    """Tangent-space detail (in the mesh's own UVs) sampled at each texel's own UV and taken to
    object space through the mesh's own orthonormalized tangent frame."""
    size = detail.shape[0]
    row, col = conventions.uv_to_pixel(own_uv[..., 0], own_uv[..., 1], size)
    coords = np.stack([row.ravel(), col.ravel()])
    sampled = np.stack([ndimage.map_coordinates(detail[..., i], coords, order=1, mode="nearest")
                        for i in range(3)], axis=-1).reshape(n_obj.shape)
    valid = ndimage.map_coordinates(detail_mask.astype(np.float32), coords, order=0, mode="nearest")
    t_hat = unit_vectors(tu - (tu * n_obj).sum(-1, keepdims=True) * n_obj)
    b_vec = tv - (tv * n_obj).sum(-1, keepdims=True) * n_obj
    b_hat = unit_vectors(b_vec - (b_vec * t_hat).sum(-1, keepdims=True) * t_hat)
    obj = unit_vectors(sampled[..., 0:1] * t_hat + sampled[..., 1:2] * b_hat + sampled[..., 2:3] * n_obj)
    return obj, mask & (valid.reshape(mask.shape) > 0.5)


# ----------------------------------------------------------------------------------------
# The one entry point
# ----------------------------------------------------------------------------------------


def load_face(source: str | os.PathLike, landmarks: str | os.PathLike | Mapping[str, Any] | None = None,
              size: int | None = 1024, flip_green: bool = False, texture: str | os.PathLike | None = None, *,
              uv: str | None = None, flip_v: bool | None = None, displacement: float | None = None,
              photo: bool = False, flip_u: bool | None = None) -> FaceMaps:
    """Any FACE argument (SPEC §12) as `FaceMaps` — the one function the app uses for faces.

    `source` is a face-maps `.h5` file (resampled if `size` differs), a mesh (OBJ, PLY, STL, OFF,
    GLB, GLTF; `landmarks` 3D, or [u, v] in its own UVs), a normal-map image (PNG/JPEG/EXR;
    `landmarks` [u, v]), with `displacement` a height image (STRENGTH px for the full grey
    range), or with `photo` a photo (APPROXIMATE; `landmarks` in the photo's [u, v],
    `displacement` sets k). `landmarks` is a SPEC §12 JSON path or a {name: point} dict.
    `size` None keeps an image's or face-maps file's own size (meshes and photos: 1024).
    Mesh-only: `texture` (detail normal/displacement map in the mesh's UVs), `uv` "own" or
    "ellipsoid", `flip_v` / `flip_u` (None: found from the texture and the [u, v] landmarks, see
    `mesh_maps`; the result is in `params["uv_orientation"]`). Images: frame = identity,
    texel_size = 1, placement from the UV landmarks, else the identity placement of the default template.
    Raises ValueError subclasses (`FaceMapsError`, `MeshError`, `LandmarkError`,
    `ImageFileError`) whose message names the file and the problem.
    """
    path = Path(source)
    if not path.is_file():
        raise FaceMapsError(f"{path}: no such file")
    marks = _read_marks(landmarks)
    try:
        return _load_face(path, marks, landmarks, size, flip_green, texture, uv, flip_v, displacement, photo,
                          flip_u)
    except LandmarkError as exc:  # placing or aligning on the landmarks failed: name their file
        if landmarks is None:
            raise
        name, message = _marks_name(landmarks), str(exc)
        for anonymous in ("landmarks: ", "photo landmarks: "):
            if name != "landmarks" and message.startswith(anonymous):
                raise LandmarkError(f"{name}: {message.removeprefix(anonymous)}") from None
        raise


def _load_face(path: Path, marks, landmarks, size, flip_green, texture, uv, flip_v, displacement,
               photo, flip_u) -> FaceMaps:
    if displacement is not None and displacement <= 0:
        raise ValueError(f"displacement strength must be positive, not {displacement}")
    src = file_source(path)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(HDF5_MAGIC):
        maps = load_facemaps(path)
        return maps if size is None else resize_facemaps(maps, int(size))
    if path.suffix.lower() in MESH_SUFFIXES:
        maps = mesh_maps(load_mesh(path), marks, 1024 if size is None else int(size), uv, texture, flip_v,
                         flip_green, displacement, source=path.name, flip_u=flip_u,
                         landmarks_name="the landmarks" if landmarks is None else _marks_name(landmarks))
        maps.source = src
        return maps
    kind = image_format(path)
    if kind == "other":
        meshes = ", ".join(s[1:].upper() for s in MESH_SUFFIXES)
        raise FaceMapsError(f"{path}: not a PNG, JPEG or EXR image, a mesh ({meshes}) or a face-maps file")
    if marks is not None and landmark_array(marks).shape[1] != 2:
        raise LandmarkError(f"{_marks_name(landmarks)}: landmarks of an image must be [u, v] pairs")
    check_image(path, "photo" if photo else "displacement map" if displacement is not None else "normal map")
    if photo:
        maps = photo_maps(path, marks, 1024 if size is None else int(size), displacement)
    elif displacement is not None:
        height = normalmaps.load_height_map(path, size=size)
        normals = normalmaps.height_to_normals(height, displacement)
        maps = flat_facemaps(normals, np.ones(height.shape, dtype=bool), marks, kind="displacement",
                             params={"displacement_strength_px": float(displacement)})
    else:
        normals, mask = normalmaps.load_normal_map(path, size=size, flip_green=flip_green)
        maps = flat_facemaps(normals, mask, marks, params={"flip_green": bool(flip_green)})
    maps.source = src
    return maps


def _read_marks(landmarks) -> dict[str, np.ndarray] | None:
    if landmarks is None:
        return None
    if isinstance(landmarks, Mapping):
        return validate_landmarks(landmarks)
    return read_landmarks(landmarks)


def _marks_name(landmarks) -> str:
    return "landmarks" if isinstance(landmarks, Mapping) else Path(landmarks).name


def source_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Map-UV landmarks in the coordinates the face's source file takes (`load_face`): the
    photo's own [u, v] for photos, 3D surface points for meshes over the ellipsoid (the very
    points the maps were made from while the landmarks are unchanged), else UV."""
    if maps.kind == "mesh-ellipsoid":
        loaded = maps.params.get("landmarks_xyz")
        same = maps.landmarks_uv is not None and all(
            np.array_equal(np.asarray(landmarks_uv[n]), maps.landmarks_uv[n]) for n in LANDMARK_NAMES)
        if loaded is not None and same:  # unchanged: the points the maps were made from, exactly
            return {n: np.asarray(p, dtype=np.float64) for n, p in zip(LANDMARK_NAMES, loaded)}
        return surface_landmarks(maps, landmarks_uv)
    marks = validate_landmarks(landmarks_uv, dim=2)
    if maps.kind == "photo":
        width, height = maps.params["photo_size"]
        return {n: map_to_photo_uv(p, int(width), int(height)) for n, p in marks.items()}
    return marks
