#version 330
// Shading pass at the sampling grid resolution: L . T_real and L . T_full per grid sample, and the
// sample's surface (camera-frame point and normal at its pixel) for the upsampling pass.
// T arrays are sampler2DArray with 4 RGBA32F layers (coefficients 4k..4k+3 in layer k).
// Grid cell (gx, gy) is pixel (min(gx n + n/2, W-1), min(gy n + n/2, H-1)).
#include "common.glsl"
#include "light.glsl"
#include "surface.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2DArray u_T_real;
uniform sampler2DArray u_T_full;
uniform sampler2D u_grid_valid;   // (Hg, Wg) 1 = sample traced
uniform int u_spacing;
uniform ivec2 u_size;             // (W, H)
layout(location = 0) out vec4 o_real;    // rgb = L.T_real, a = camera z of the sample's surface
                                         //   (0 = unusable: not traced or no surface)
layout(location = 1) out vec4 o_full;    // rgb = L.T_full
layout(location = 2) out vec4 o_normal;  // camera-frame normal

vec3 shade(sampler2DArray T, ivec2 g) {
    return light_dot(texelFetch(T, ivec3(g, 0), 0), texelFetch(T, ivec3(g, 1), 0),
                     texelFetch(T, ivec3(g, 2), 0), texelFetch(T, ivec3(g, 3), 0));
}

void main() {
    ivec2 g = ivec2(gl_FragCoord.xy);
    ivec2 sp = min(g * u_spacing + u_spacing / 2, u_size - 1);
    vec3 P, n;
    bool has = surface(sp, P, n);
    bool ok = has && texelFetch(u_grid_valid, g, 0).r > 0.5;
    o_real = vec4(shade(u_T_real, g), ok ? P.z : 0.0);
    o_full = vec4(shade(u_T_full, g), 0.0);
    o_normal = vec4(n, 0.0);
}
#endif
