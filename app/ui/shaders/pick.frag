#version 330 core
// Writes (u, v, window depth, 1); the cleared background keeps alpha 0, meaning "off the mesh".
// The depth lets `Viewport.pick_point` un-project the surface point under a pixel; parts the maps
// do not hold (coverage < 1) give UV (-1, -1), which `Viewport.pick` reports as off the face.
in vec2 v_uv;
in float v_coverage;
out vec4 frag_color;
void main() {
    // depth everywhere on the mesh; UV only where the maps hold the surface
    bool held = v_coverage > 0.999;
    frag_color = vec4(held ? v_uv : vec2(-1.0), gl_FragCoord.z, 1.0);
}
