#version 330
// Joint bilateral upsampling of the grid shading maps to full resolution, guided by the visible
// surface (virtual G-buffer where virtual, else the real raycast). For pixel p at continuous grid
// coordinate f = (p - n/2) / n, the 3x3 grid samples s around round(f) weigh
//   tent(|p - s| / (n R)) per axis * exp(-0.5 ((n_p . (P_s - P_p)) / sigma_z)^2
//                                        - 0.5 ((1 - n_p . n_s) / sigma_n)^2),
// P camera-frame points, n normals (R = 1.5 grid cells: every sample with a non-zero tent weight
// is in the window). The depth term is the distance of the sample from the pixel's tangent plane,
// so slanted surfaces keep their neighbours and depth steps do not bleed. Dense samples win.
// alpha = 1 where the shading is known. app/render/reference.py: upsample() is the numpy twin.
#include "common.glsl"
#include "surface.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2D u_grid_real;    // (Hg, Wg): rgb = L.T_real, a = sample's camera z (0 = unusable)
uniform sampler2D u_grid_full;
uniform sampler2D u_grid_normal;  // camera-frame normal of each sample
uniform sampler2D u_dense_real;   // (H, W): a = 1 at dense samples
uniform sampler2D u_dense_full;

uniform int u_spacing;
uniform ivec2 u_grid_size;     // (Wg, Hg)
uniform ivec2 u_size;          // (W, H)
uniform float u_inv_sigma_z;   // 1 / metres
uniform float u_inv_sigma_n;
uniform float u_radius;        // tent radius, grid cells
uniform float u_weight_min;

layout(location = 0) out vec4 o_real;
layout(location = 1) out vec4 o_full;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 dr = texelFetch(u_dense_real, p, 0);
    if (dr.a > 0.5) {
        o_real = vec4(dr.rgb, 1.0);
        o_full = vec4(texelFetch(u_dense_full, p, 0).rgb, 1.0);
        return;
    }
    vec3 P, n;
    if (!surface(p, P, n)) {
        o_real = vec4(0.0);
        o_full = vec4(0.0);
        return;
    }
    int half_n = u_spacing / 2;
    vec2 f = (vec2(p) - float(half_n)) / float(u_spacing);
    ivec2 gc = ivec2(floor(f + 0.5));
    float inv_extent = 1.0 / (float(u_spacing) * u_radius);
    vec3 acc_r = vec3(0.0), acc_f = vec3(0.0);
    float wsum = 0.0;
    for (int j = -1; j <= 1; ++j) {
        for (int i = -1; i <= 1; ++i) {
            ivec2 g = gc + ivec2(i, j);
            bool inside = all(greaterThanEqual(g, ivec2(0))) && all(lessThan(g, u_grid_size));
            ivec2 gg = clamp(g, ivec2(0), u_grid_size - 1);
            ivec2 sp = min(gg * u_spacing + half_n, u_size - 1);
            vec2 d = abs(vec2(p - sp)) * inv_extent;
            float ws = inside ? max(0.0, 1.0 - d.x) * max(0.0, 1.0 - d.y) : 0.0;
            vec4 sr = texelFetch(u_grid_real, gg, 0);
            vec3 Ps = vec3((vec2(sp) - u_intrinsics.zw) / u_intrinsics.xy * sr.a, sr.a);
            vec3 ns = texelFetch(u_grid_normal, gg, 0).xyz;
            float dz = dot(n, Ps - P) * u_inv_sigma_z;
            float dn = (1.0 - dot(n, ns)) * u_inv_sigma_n;
            float w = sr.a > 0.0 ? ws * exp(-0.5 * (dz * dz + dn * dn)) : 0.0;
            acc_r += w * sr.rgb;
            acc_f += w * texelFetch(u_grid_full, gg, 0).rgb;
            wsum += w;
        }
    }
    if (wsum > u_weight_min) {
        o_real = vec4(acc_r / wsum, 1.0);
        o_full = vec4(acc_f / wsum, 1.0);
    } else {
        o_real = vec4(0.0);
        o_full = vec4(0.0);
    }
}
#endif
