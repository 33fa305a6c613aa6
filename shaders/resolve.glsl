#version 330
// Multisample resolve of the compositing target, drawn under the scissor of the box that was
// multisampled: the mean of each pixel's samples (what a resolving blit gives, at the cost of the
// box alone).
#include "common.glsl"
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
uniform sampler2DMS u_composite;
uniform int u_samples;
layout(location = 0) out vec4 o_color;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 s = vec4(0.0);
    for (int i = 0; i < u_samples; ++i) {
        s += texelFetch(u_composite, p, i);
    }
    o_color = s / float(u_samples);
}
#endif
