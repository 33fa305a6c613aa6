// Colour conversion and real spherical harmonics (docs/DESIGN.md section 2), shared by the passes.
#pragma once

const float PI = 3.14159265358979;

// sRGB in [0, 1] -> linear (core.frames.srgb_to_linear).
vec3 srgb_to_linear(vec3 c) {
    vec3 lo = c / 12.92;
    vec3 hi = pow((c + 0.055) / 1.055, vec3(2.4));
    return mix(hi, lo, vec3(lessThanEqual(c, vec3(0.04045))));
}

// linear -> sRGB in [0, 1], clipped (core.frames.linear_to_srgb).
vec3 linear_to_srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    vec3 lo = c * 12.92;
    vec3 hi = 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055;
    return mix(hi, lo, vec3(lessThanEqual(c, vec3(0.0031308))));
}

float luminance(vec3 c) { return dot(c, vec3(0.2126, 0.7152, 0.0722)); }

// The 16 basis values Y_i(d), i = l(l+1)+m, packed as 4 vec4 (coefficients 0-3, 4-7, 8-11, 12-15).
void sh_basis(vec3 d, out vec4 y0, out vec4 y1, out vec4 y2, out vec4 y3) {
    float x = d.x, y = d.y, z = d.z;
    y0 = vec4(0.282095, 0.488603 * y, 0.488603 * z, 0.488603 * x);
    y1 = vec4(1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3.0 * z * z - 1.0), 1.092548 * x * z);
    y2 = vec4(0.546274 * (x * x - y * y), 0.590044 * y * (3.0 * x * x - y * y),
              2.890611 * x * y * z, 0.457046 * y * (5.0 * z * z - 1.0));
    y3 = vec4(0.373176 * z * (5.0 * z * z - 3.0), 0.457046 * x * (5.0 * z * z - 1.0),
              1.445306 * z * (x * x - y * y), 0.590044 * x * (x * x - 3.0 * y * y));
}

// Closed-form transfer of an unoccluded point, T_lm = (A_l / pi) Y_lm(n), A/pi = (1, 2/3, 1/4, 0).
void unoccluded_transfer(vec3 n, out vec4 t0, out vec4 t1, out vec4 t2, out vec4 t3) {
    sh_basis(n, t0, t1, t2, t3);
    t0 *= vec4(1.0, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0);
    t1 *= 0.25;
    t2 *= vec4(0.25, 0.0, 0.0, 0.0);
    t3 *= 0.0;
}
