// The SH light L (16 x linear RGB, world frame) and its dot product with a transfer vector.
#pragma once

uniform vec3 u_light[16];

// sum_i T_i l_i for a transfer vector packed as 4 vec4.
vec3 light_dot(vec4 t0, vec4 t1, vec4 t2, vec4 t3) {
    vec3 s = vec3(0.0);
    for (int i = 0; i < 4; ++i) {
        s += t0[i] * u_light[i] + t1[i] * u_light[4 + i] + t2[i] * u_light[8 + i]
           + t3[i] * u_light[12 + i];
    }
    return s;
}
