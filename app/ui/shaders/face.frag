#version 330 core
// Tangent-space normal mapping in view space with one movable light; the map's rows run from
// the top (v = 1), hence t = 1 - v. The overlay textures (template grid, strokes) are blended on
// top. Where the maps do not hold the surface (coverage < 1 at any corner, or off the map) the
// mesh is shaded by its own frame alone. In the split view, pixels left of split_x (window pixels) show the original map.
in vec3 v_normal;
in vec3 v_tangent_u;
in vec3 v_tangent_v;
in vec2 v_uv;
in float v_coverage;

uniform sampler2D normal_map;
uniform sampler2D original_map;
uniform sampler2D overlay;
uniform sampler2D stroke_overlay;
uniform vec3 light_dir;      // view space, towards the light
uniform vec3 albedo;
uniform float ambient;
uniform bool show_overlay;
uniform bool show_strokes;
uniform float split_x;        // < 0: no split

out vec4 frag_color;

void main() {
    vec3 n = normalize(v_normal);
    vec3 t = normalize(v_tangent_u - n * dot(n, v_tangent_u));
    vec3 b = normalize(v_tangent_v - n * dot(n, v_tangent_v) - t * dot(t, v_tangent_v));
    vec2 st = vec2(v_uv.x, 1.0 - v_uv.y);
    bool left = split_x >= 0.0 && gl_FragCoord.x < split_x;
    // Parts the maps do not hold (off the map, or folded under another layer) show the bare mesh.
    float held = (v_coverage > 0.999 && all(greaterThanEqual(st, vec2(0.0))) && all(lessThanEqual(st, vec2(1.0))))
                 ? 1.0 : 0.0;
    vec3 m = left ? texture(original_map, st).xyz : texture(normal_map, st).xyz;
    m = mix(vec3(0.0, 0.0, 1.0), m, held);
    vec3 shading_normal = normalize(m.x * t + m.y * b + m.z * n);
    if (!gl_FrontFacing) shading_normal = -shading_normal;
    vec3 l = normalize(light_dir);
    vec3 view = vec3(0.0, 0.0, 1.0);
    vec3 h = normalize(l + view);
    float diffuse = max(dot(shading_normal, l), 0.0);
    float specular = pow(max(dot(shading_normal, h), 0.0), 40.0) * 0.12;
    vec3 color = albedo * (ambient + (1.0 - ambient) * diffuse) + vec3(specular);
    if (show_overlay) {
        vec4 o = texture(overlay, st);
        color = mix(color, o.rgb, o.a * held);
    }
    if (show_strokes) {
        vec4 o = texture(stroke_overlay, st);
        color = mix(color, o.rgb, o.a * held);
    }
    if (split_x >= 0.0 && abs(gl_FragCoord.x - split_x) < 1.0) color = vec3(0.95);
    frag_color = vec4(pow(color, vec3(1.0 / 2.2)), 1.0);
}
