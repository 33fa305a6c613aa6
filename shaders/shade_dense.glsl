#version 330
// Shading of the dense (adaptive) samples: one point per sample, scattered into full-resolution
// shading maps; alpha = 1 marks a dense sample (it wins over the upsampled grid).
#include "common.glsl"
#include "light.glsl"

#if defined VERTEX_SHADER
in vec2 in_pixel;                      // (x, y) image pixel
in vec4 in_tr0, in_tr1, in_tr2, in_tr3; // T_real
in vec4 in_tf0, in_tf1, in_tf2, in_tf3; // T_full
uniform vec2 u_size;                   // (W, H)
flat out vec3 v_real;
flat out vec3 v_full;
void main() {
    v_real = light_dot(in_tr0, in_tr1, in_tr2, in_tr3);
    v_full = light_dot(in_tf0, in_tf1, in_tf2, in_tf3);
    gl_Position = vec4(2.0 * (in_pixel + 0.5) / u_size - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
}
#endif

#if defined FRAGMENT_SHADER
flat in vec3 v_real;
flat in vec3 v_full;
layout(location = 0) out vec4 o_real;
layout(location = 1) out vec4 o_full;
void main() {
    o_real = vec4(v_real, 1.0);
    o_full = vec4(v_full, 1.0);
}
#endif
