#version 330 core
// Dark vertical gradient behind the head (and the split view's divider line).
in vec2 v_pos;
uniform vec3 top;
uniform vec3 bottom;
uniform float split_x;  // the split view's divider in window pixels (< 0: none)
out vec4 frag_color;
void main() {
    vec3 color = mix(bottom, top, clamp(v_pos.y, 0.0, 1.0));
    if (split_x >= 0.0 && abs(gl_FragCoord.x - split_x) < 1.0) color = vec3(0.95);
    frag_color = vec4(color, 1.0);
}
