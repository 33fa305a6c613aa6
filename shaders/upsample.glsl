#version 330
// Joint bilateral upsampling of the grid shading maps to full resolution, guided by the visible
// surface (virtual G-buffer where virtual, else the real raycast). Weight of grid sample s for
// pixel p: tent(|p - s| / (n R)) per axis * exp(-0.5 ((n_p . (P_s - P_p)) / sigma_z)^2)
// * exp(-0.5 ((1 - n_p . n_s) / sigma_n)^2); P camera-frame points. The depth term is the distance
// of the sample from the pixel's tangent plane, so slanted surfaces keep their neighbours and depth
// steps do not bleed. Dense samples win. alpha = 1 where the shading is known.
// app/render/reference.py: upsample() is the numpy twin.
#include "common.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2D u_grid_real;    // (Hg, Wg): rgb = L.T_real, a = valid
uniform sampler2D u_grid_full;
uniform sampler2D u_dense_real;   // (H, W): a = 1 at dense samples
uniform sampler2D u_dense_full;
uniform sampler2D u_virtual_geometry;  // G-buffer 0: world normal, camera z (0 = none)
uniform sampler2D u_real_depth;        // metres, 0 = none
uniform sampler2D u_real_normal;       // world

uniform int u_spacing;
uniform ivec2 u_grid_size;     // (Wg, Hg)
uniform ivec2 u_size;          // (W, H)
uniform vec4 u_intrinsics;     // fx, fy, cx, cy
uniform mat3 u_camera_from_world;
uniform float u_inv_sigma_z;   // 1 / metres
uniform float u_inv_sigma_n;
uniform float u_radius;        // tent radius, grid cells
uniform float u_weight_min;

layout(location = 0) out vec4 o_real;
layout(location = 1) out vec4 o_full;

// visible surface at pixel p: camera-frame point and normal; false when there is none.
bool surface(ivec2 p, out vec3 P, out vec3 n) {
    vec4 g = texelFetch(u_virtual_geometry, p, 0);
    float z = g.a;
    vec3 nw = g.rgb;
    if (z <= 0.0) {
        z = texelFetch(u_real_depth, p, 0).r;
        nw = texelFetch(u_real_normal, p, 0).rgb;
    }
    n = u_camera_from_world * nw;
    P = vec3((vec2(p) - u_intrinsics.zw) / u_intrinsics.xy * z, z);
    return z > 0.0;
}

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
    vec2 gf = (vec2(p) - float(half_n)) / float(u_spacing);
    ivec2 g0 = ivec2(floor(gf)) - 1;
    vec3 acc_r = vec3(0.0), acc_f = vec3(0.0);
    float wsum = 0.0;
    for (int j = 0; j < 4; ++j) {
        for (int i = 0; i < 4; ++i) {
            ivec2 g = g0 + ivec2(i, j);
            if (any(lessThan(g, ivec2(0))) || any(greaterThanEqual(g, u_grid_size))) continue;
            ivec2 sp = min(g * u_spacing + half_n, u_size - 1);
            vec2 d = abs(vec2(p - sp)) / (float(u_spacing) * u_radius);
            float ws = max(0.0, 1.0 - d.x) * max(0.0, 1.0 - d.y);
            if (ws <= 0.0) continue;
            vec4 sr = texelFetch(u_grid_real, g, 0);
            if (sr.a < 0.5) continue;
            vec3 Ps, ns;
            if (!surface(sp, Ps, ns)) continue;
            float dz = dot(n, Ps - P) * u_inv_sigma_z;
            float dn = (1.0 - dot(n, ns)) * u_inv_sigma_n;
            float w = ws * exp(-0.5 * (dz * dz + dn * dn));
            acc_r += w * sr.rgb;
            acc_f += w * texelFetch(u_grid_full, g, 0).rgb;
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
