// The visible surface at a full-resolution pixel: the virtual G-buffer where a virtual surface is
// visible, else the real raycast. Camera-frame point (metres) and unit normal.
#pragma once

uniform sampler2D u_virtual_geometry;  // G-buffer 0: world normal, camera z (0 = none)
uniform sampler2D u_real_depth;        // metres, 0 = none
uniform sampler2D u_real_normal;       // world
uniform vec4 u_intrinsics;             // fx, fy, cx, cy
uniform mat3 u_camera_from_world;

// false when the pixel sees no surface.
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
