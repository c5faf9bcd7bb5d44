#version 330 core
// Picking pass: the mesh's UV per pixel.
layout(location = 0) in vec3 position;
layout(location = 4) in vec2 uv;
layout(location = 5) in float coverage;
uniform mat4 mvp;
out vec2 v_uv;
out float v_coverage;
void main() {
    v_uv = uv;
    v_coverage = coverage;
    gl_Position = mvp * vec4(position, 1.0);
}
