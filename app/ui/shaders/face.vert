#version 330 core
// The face mesh with its per-vertex tangent frame (dP/du, dP/dv, normal) for normal mapping.
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec3 tangent_u;
layout(location = 3) in vec3 tangent_v;
layout(location = 4) in vec2 uv;
layout(location = 5) in float coverage;  // 1 where the maps hold this part of the surface

uniform mat4 mvp;
uniform mat4 model_view;

out vec3 v_normal;
out vec3 v_tangent_u;
out vec3 v_tangent_v;
out vec2 v_uv;
out float v_coverage;

void main() {
    mat3 rot = mat3(model_view);
    v_normal = rot * normal;
    v_tangent_u = rot * tangent_u;
    v_tangent_v = rot * tangent_v;
    v_uv = uv;
    v_coverage = coverage;
    gl_Position = mvp * vec4(position, 1.0);
}
