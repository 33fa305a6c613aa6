#version 330
// Compositing, virtual pixels (meshes drawn over the real composite into the multisampled target):
// albedo * (L.T_full) + Blinn-Phong specular from the dominant light:
//   ks * specular_scale * E * (s + 8) / (8 pi) * max(0, n.h)^s * max(0, n.l) * vis,
// E = dominant light radiance (per channel), l its direction, h = normalize(l + v),
// vis = clamp(lum(L.T_full) / lum(L.T_unoccluded(n)), 0, 1) (real geometry shadows the highlight).
// Where the upsampled shading is unknown, the unoccluded closed form is used (vis = 1).
#include "common.glsl"
#include "light.glsl"
#include "mesh.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2D u_shade_full;   // upsampled, a = known
uniform vec3 u_specular;          // linear RGB
uniform float u_shininess;
uniform float u_specular_scale;
uniform vec3 u_light_direction;   // world, unit, towards the light (0 = none)
uniform vec3 u_light_color;       // radiance per channel
uniform float u_ratio_min;
layout(location = 0) out vec4 o_color;
void main() {
    if (real_occludes()) discard;
    vec3 n = facing_normal();
    vec4 t0, t1, t2, t3;
    unoccluded_transfer(n, t0, t1, t2, t3);
    vec3 s_unocc = max(light_dot(t0, t1, t2, t3), 0.0);
    vec4 sf = texelFetch(u_shade_full, ivec2(gl_FragCoord.xy), 0);
    vec3 s = s_unocc;
    float vis = 1.0;
    if (sf.a > 0.5) {
        s = max(sf.rgb, 0.0);
        float lu = luminance(s_unocc);
        vis = lu >= u_ratio_min ? clamp(luminance(s) / lu, 0.0, 1.0) : 1.0;
    }
    vec3 v = normalize(u_camera_centre - v_world);
    vec3 l = u_light_direction;
    vec3 h = normalize(l + v);
    float nl = max(dot(n, l), 0.0);
    float nh = max(dot(n, h), 0.0);
    float norm = (u_shininess + 8.0) / (8.0 * PI);
    vec3 spec = u_specular * u_specular_scale * u_light_color * (norm * pow(nh, u_shininess) * nl * vis);
    o_color = vec4(material_albedo() * s + spec, 1.0);
}
#endif
