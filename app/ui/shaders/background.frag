#version 330 core
// Dark vertical gradient behind the head.
in vec2 v_pos;
uniform vec3 top;
uniform vec3 bottom;
out vec4 frag_color;
void main() {
    frag_color = vec4(mix(bottom, top, clamp(v_pos.y, 0.0, 1.0)), 1.0);
}
