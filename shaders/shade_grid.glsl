#version 330
// Shading pass at the sampling grid resolution: L . T_real and L . T_full per grid sample.
// T arrays are sampler2DArray with 4 RGBA32F layers (coefficients 4k..4k+3 in layer k).
#include "common.glsl"
#include "light.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2DArray u_T_real;
uniform sampler2DArray u_T_full;
uniform sampler2D u_grid_valid;   // (Hg, Wg) 1 = sample traced
layout(location = 0) out vec4 o_real;
layout(location = 1) out vec4 o_full;

vec3 shade(sampler2DArray T, ivec2 g) {
    return light_dot(texelFetch(T, ivec3(g, 0), 0), texelFetch(T, ivec3(g, 1), 0),
                     texelFetch(T, ivec3(g, 2), 0), texelFetch(T, ivec3(g, 3), 0));
}

void main() {
    ivec2 g = ivec2(gl_FragCoord.xy);
    float valid = texelFetch(u_grid_valid, g, 0).r > 0.5 ? 1.0 : 0.0;
    o_real = vec4(shade(u_T_real, g), valid);
    o_full = vec4(shade(u_T_full, g), valid);
}
#endif
