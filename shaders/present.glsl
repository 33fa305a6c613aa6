#version 330
// Draw the finished AR image (row 0 = top) into a window's default framebuffer (row 0 = bottom).
#include "fullscreen.glsl"

#if defined FRAGMENT_SHADER
in vec2 v_uv;
uniform sampler2D u_image;
layout(location = 0) out vec4 o_color;
void main() {
    o_color = vec4(texture(u_image, vec2(v_uv.x, 1.0 - v_uv.y)).rgb, 1.0);
}
#endif
