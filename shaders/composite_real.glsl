#version 330
// Compositing, real pixels (drawn full-screen first): camera colour (linearised) times
// (L.T_full) / (L.T_real) per channel; the ratio is 1 where the denominator is below
// u_ratio_min or the shading is unknown. Output linear RGB.
#include "common.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2D u_camera;       // (H, W) sRGB uint8
uniform sampler2D u_shade_real;   // upsampled, a = known
uniform sampler2D u_shade_full;
uniform float u_ratio_min;
layout(location = 0) out vec4 o_color;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec3 c = srgb_to_linear(texelFetch(u_camera, p, 0).rgb);
    vec4 sr = texelFetch(u_shade_real, p, 0);
    vec3 ratio = vec3(1.0);
    if (sr.a > 0.5) {
        vec3 sf = max(texelFetch(u_shade_full, p, 0).rgb, 0.0);
        vec3 q = sf / max(sr.rgb, vec3(u_ratio_min));
        ratio = mix(vec3(1.0), q, vec3(greaterThanEqual(sr.rgb, vec3(u_ratio_min))));
    }
    o_color = vec4(c * ratio, 1.0);
}
#endif
