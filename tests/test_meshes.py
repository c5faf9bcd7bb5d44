"""Meshes: loading and refusals naming the file, scenes flattened with their transforms and UVs,
holes and several pieces accepted."""

import numpy as np
import pytest
import trimesh

from app.engine.meshes import MeshError, load_mesh, mesh_uv


@pytest.mark.parametrize("name, text, fragment", [
    ("empty.obj", "", "empty"),
    ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 1 3 4\n", "NaN or infinite"),
    ("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
    ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n", "degenerate"),
    ("junk.ply", "this is not a ply file\n", "cannot be read"),
    ("mesh.xyz", "1 2 3\n", "unknown mesh format"),
])
def test_load_mesh_refuses_bad_meshes_naming_the_file(tmp_path, name, text, fragment):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    assert name in str(info.value) and fragment in str(info.value)
    with pytest.raises(MeshError, match="file not found"):
        load_mesh(tmp_path / "missing.obj")


def test_glb_scene_is_flattened_with_transforms_and_uvs(tmp_path):
    scene = trimesh.Scene()
    for k in range(2):
        box = trimesh.creation.box()
        box.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(k).random((len(box.vertices), 2)))
        scene.add_geometry(box, node_name=f"box{k}", transform=trimesh.transformations.translation_matrix([3 * k, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 24 and len(mesh.vertices) in (16, 48)
    assert mesh.bounds[1, 0] == pytest.approx(3.5) and mesh.bounds[0, 0] == pytest.approx(-0.5)
    assert mesh_uv(mesh) is not None and mesh_uv(mesh).shape == (len(mesh.vertices), 2)


def test_holes_and_several_pieces_are_accepted(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=1)
    a.update_faces(np.arange(len(a.faces)) % 7 != 0)  # holes
    b = trimesh.creation.box()
    b.apply_translation([4, 0, 0])
    path = tmp_path / "pieces.ply"
    trimesh.util.concatenate([a, b]).export(path)
    assert len(load_mesh(path).faces) == len(a.faces) + len(b.faces)
