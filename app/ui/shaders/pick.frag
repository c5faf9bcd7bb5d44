#version 330 core
// Writes (u, v, 0, 1); the cleared background keeps alpha 0, meaning "off the mesh".
in vec2 v_uv;
out vec4 frag_color;
void main() {
    frag_color = vec4(v_uv, 0.0, 1.0);
}
