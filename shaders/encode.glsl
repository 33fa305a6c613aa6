#version 330
// Output: exposure, then sRGB encoding of the resolved linear composite (written to RGBA8).
#include "common.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2D u_linear;
uniform float u_exposure;
layout(location = 0) out vec4 o_color;
void main() {
    vec3 c = texelFetch(u_linear, ivec2(gl_FragCoord.xy), 0).rgb * u_exposure;
    o_color = vec4(linear_to_srgb(c), 1.0);
}
#endif
