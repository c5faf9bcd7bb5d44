#version 330 core
// Writes (u, v, window depth, 1); the cleared background keeps alpha 0, meaning "off the mesh".
// The depth lets `Viewport.pick_point` un-project the surface point under a pixel.
in vec2 v_uv;
out vec4 frag_color;
void main() {
    frag_color = vec4(v_uv, gl_FragCoord.z, 1.0);
}
