"""Bad images are refused with one line naming the file and what is wrong (exit 2 in the CLI):
too small, not an image, or clearly not a map of the chosen kind — an albedo as a normal map, a
colour image as a height map, a normal map as a photo or a height map."""

from __future__ import annotations

import numpy as np
import pytest

from app import cli
from app.engine import demo, imagefiles
from app.engine.faces import MIN_IMAGE_PX, load_face
from app.engine.imagefiles import ImageFileError, write_png16
from app.engine.normalmaps import (
    MIN_NORMAL_FRACTION,
    encode_normal_map,
    load_height_map,
    load_normal_map,
    normal_like_fraction,
)

LPS = "leeperrysmith"


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad")
    (folder / "notes.png").write_text("not an image at all\n")
    write_png16(folder / "one.png", np.full((1, 1, 3), 0.5))
    write_png16(folder / "thin.png", np.full((MIN_IMAGE_PX - 1, 64, 3), [0.5, 0.5, 1.0]))
    write_png16(folder / "smallest.png", np.full((MIN_IMAGE_PX, MIN_IMAGE_PX, 3), [0.5, 0.5, 1.0]))
    normals, mask = demo.demo_normals(64)
    write_png16(folder / "normals.png", encode_normal_map(normals, mask))
    rng = np.random.default_rng(3)
    write_png16(folder / "colour.png", rng.uniform(0.0, 1.0, (64, 64, 3)))
    grey = rng.uniform(0.3, 0.7, (64, 64))
    write_png16(folder / "grey_rgb.png", np.repeat(grey[..., None], 3, axis=2))
    return folder


@pytest.mark.parametrize("name, options, fragment", [
    ("notes.png", {}, "not a PNG, JPEG or EXR image"),
    ("one.png", {}, f"image is 1×1 pixels; a normal map needs at least {MIN_IMAGE_PX}×{MIN_IMAGE_PX}"),
    ("one.png", {"displacement": 2.0}, "a displacement map needs at least"),
    ("one.png", {"photo": True}, "a photo needs at least"),
    ("thin.png", {}, f"image is 64×{MIN_IMAGE_PX - 1} pixels"),
    ("colour.png", {}, "not a tangent-space normal map"),
    ("colour.png", {"displacement": 2.0}, "% of its pixels coloured), not a grey height map"),
    ("normals.png", {"displacement": 2.0}, "looks like a tangent-space normal map"),
    ("normals.png", {"photo": True}, "looks like a tangent-space normal map"),
])  # fmt: skip
def test_a_bad_face_image_is_refused_naming_it(images, name, options, fragment):
    with pytest.raises(ValueError) as caught:
        load_face(images / name, size=64, **options)
    message = str(caught.value)
    assert fragment in message and message.startswith(str(images / name)) and "\n" not in message


def test_good_images_of_every_kind_still_load(images):
    assert load_face(images / "smallest.png", size=None).size == MIN_IMAGE_PX
    assert load_face(images / "normals.png", size=64).mask.any()
    assert load_face(images / "grey_rgb.png", size=64, displacement=2.0).kind == "displacement"
    assert load_face(images / "colour.png", size=64, photo=True).approximate  # a colour photo is a photo


def test_the_normal_map_check_separates_maps_from_colour_images(images):
    normals = imagefiles.read_image(images / "normals.png")
    assert normal_like_fraction(normals) == pytest.approx(1.0)
    assert normal_like_fraction(imagefiles.read_image(images / "colour.png")) < 0.3  # uniform noise: 24 %
    assert normal_like_fraction(imagefiles.read_image(images / "grey_rgb.png")) < 0.05
    assert np.isnan(normal_like_fraction(np.zeros((8, 8, 3))))  # all padding: nothing to judge
    tilted = np.zeros((32, 32, 3))
    tilted[...] = [0.9, 0.5, 0.6]  # (0.8, 0, 0.2): about unit length but 78° from +z
    assert normal_like_fraction(tilted) == 0.0 < MIN_NORMAL_FRACTION
    assert load_height_map(images / "grey_rgb.png").shape == (64, 64), "a grey height saved as RGB is fine"


def test_a_bad_detail_texture_is_refused_naming_it(images, bumped_sphere):
    from app.engine.faces import mesh_maps

    mesh, _ = bumped_sphere
    import trimesh

    uv = np.column_stack([mesh.vertices[:, 0], mesh.vertices[:, 1]])
    uv = (uv - uv.min(0)) / np.ptp(uv, axis=0)
    textured = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False,
                               visual=trimesh.visual.TextureVisuals(uv=uv))
    for name, fragment in (("notes.png", "not a PNG, JPEG or EXR image (for the detail texture)"),
                           ("one.png", "a detail texture needs at least"),
                           ("colour.png", "not a tangent-space normal map")):
        with pytest.raises(ImageFileError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
            mesh_maps(textured, None, 64, texture=images / name, flip_u=False, flip_v=False)


@pytest.mark.realdata
def test_the_lps_albedo_is_not_a_normal_map_and_its_maps_are(shared_data):
    folder = shared_data / LPS
    with pytest.raises(ImageFileError, match=r"Map-COL.jpg: not a tangent-space normal map: 1% of its texels"):
        load_normal_map(folder / "Map-COL.jpg")
    with pytest.raises(ImageFileError, match="not a tangent-space normal map"):
        load_normal_map(folder / "Map-SPEC.jpg")  # grey stored as RGB: a mid-grey "normal" has no length
    with pytest.raises(ImageFileError, match="a colour image"):
        load_height_map(folder / "Map-COL.jpg")
    with pytest.raises(ImageFileError, match="looks like a tangent-space normal map"):
        load_face(folder / "Infinite-Level_02_Tangent_SmoothUV.jpg", size=64, photo=True)
    with pytest.raises(ImageFileError, match="Map-COL.jpg: not a tangent-space normal map"):
        load_face(folder / "LeePerrySmith.glb", size=64, texture=folder / "Map-COL.jpg")
    assert normal_like_fraction(imagefiles.read_image(folder / "Infinite-Level_02_Tangent_SmoothUV.jpg")) > 0.99


@pytest.mark.parametrize("name, extra", [("notes.png", []), ("one.png", []), ("colour.png", []),
                                         ("colour.png", ["--displacement", "2"]), ("normals.png", ["--photo"])])
def test_cli_refuses_a_bad_image_in_one_line_with_exit_2(images, tmp_path, capsys, name, extra):
    output = tmp_path / "face.h5"
    assert cli.main(["maps", str(images / name), *extra, "--size", "64", "-o", str(output)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(images / name) in err[0]
    assert not output.exists()
