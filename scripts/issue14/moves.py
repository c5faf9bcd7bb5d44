"""Where every top-level definition of the old app/engine/facemaps.py and template.py went
(issue 14): new module -> names. `_unit` and `_non_convex_cells` were made public (RENAMES)."""

FACEMAPS = {
    "meshes": ["MESH_SUFFIXES", "MeshError", "load_mesh", "_mesh_pieces", "_concatenate", "_check_mesh",
               "triangle_areas", "vertex_areas", "mesh_uv", "vertex_normals", "vertex_tangents",
               "uv_to_surface", "surface_to_uv"],
    "align": ["MAX_ALIGN_RESIDUAL", "_CANONICAL_MM", "_normalized", "CANONICAL_LANDMARKS", "Similarity",
              "umeyama", "landmark_array", "align_mesh"],
    "ellipsoid": ["LAMBDA_MAX", "PHI_MAX", "FIT_RADIUS", "fit_ellipsoid", "head_vertices",
                  "ellipsoid_coordinates", "ellipsoid_uv", "seam_faces"],
    "raster": ["BAND_ROWS", "_EDGE_TOL", "rasterize", "rasterize_coverage", "_tri_rows", "_bin_kernel",
               "_raster_kernel", "_interpolate_kernel"],
    "frames": ["FRAME_SIGMA_AT_1024", "masked_smooth", "base_frame", "orthonormal_frame", "tangent_normals",
               "_unit"],
    "facemaps": ["FORMAT", "VERSION", "FaceMapsError", "MeshData", "FaceMaps", "flat_facemaps", "placement_for",
                 "with_landmarks", "surface_points", "surface_landmarks", "_ARRAYS", "_MESH_ARRAYS",
                 "save_facemaps", "load_facemaps", "_read_facemaps", "resize_facemaps"],
    "faces": ["HDF5_MAGIC", "DISPLACEMENT_STRENGTH_AT_1024", "PHOTO_SIGMA_AT_1024", "PHOTO_STRENGTH_AT_1024",
              "is_grey_image", "guess_image_kind", "load_detail", "photo_to_map_uv", "map_to_photo_uv",
              "photo_maps", "mesh_maps", "_detail_to_object", "load_face", "_load_face", "_read_marks",
              "_marks_name", "source_landmarks"],
    "views": ["COVERAGE_TEXELS", "vertex_coverage", "vertex_frames", "surface_mesh", "surface_frames",
              "surface_view", "face_view"],
}
TEMPLATE = {
    "landmarks": ["LANDMARK_NAMES", "LandmarkError", "validate_landmarks", "read_landmarks", "write_landmarks"],
    "template": ["TEMPLATE_FORMAT", "TEMPLATE_VERSION", "DEFAULT_TEMPLATE_ID", "MASKED_REGIONS", "REGIONS",
                 "MASKED_CELL", "TemplateError", "Template", "_fail", "_parse_template", "load_template",
                 "default_template", "_quad_turns", "_non_convex_cells"],
    "placement": ["PLACEMENT_FORMAT", "PLACEMENT_VERSION", "PlacementError", "Placement", "identity_placement",
                  "nearest_vertex", "_cell_areas", "_tps_kernel", "_tps_fit", "_affine_fit", "AnchorWarp",
                  "_TPS_LAMBDAS", "_MAX_AREA_CHANGE", "fit_anchor_warp", "place_template", "placement_to_dict",
                  "placement_from_dict", "save_placement", "load_placement"],
    "cells": ["_INSIDE_TOL", "_inv_bilinear", "_pixel_range", "_quad_pixels", "_cell_scan_kernel",
              "_dual_scan_kernel", "_seg_dist2", "_p_ext", "_inv_extended", "_uv_to_cell_kernel",
              "_dual_points_kernel", "cell_index_map", "extended_dual_graph", "dual_graph_weights",
              "dual_weights_at", "uv_to_cell_coords", "cell_coords_to_uv", "region_at"],
}
RENAMES = {("facemaps", "_unit"): "unit_vectors", ("template", "_non_convex_cells"): "non_convex_cells"}
OLD = {"facemaps": FACEMAPS, "template": TEMPLATE}


def new_home(old_module: str, name: str) -> tuple[str, str] | None:
    """(new module, new name) of a name of an old module, or None if it was not defined there."""
    for module, names in OLD[old_module].items():
        if name in names:
            return module, RENAMES.get((old_module, name), name)
    return None
