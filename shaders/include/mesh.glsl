// Shared by the passes that draw virtual meshes: vertex transform (OpenCV pinhole projection with
// pixel centres at integers, image row 0 at framebuffer row 0), real-occludes-virtual test,
// material albedo.
#pragma once

#if defined VERTEX_SHADER
in vec3 in_position;   // object frame, metres
in vec3 in_normal;     // object frame
in vec2 in_uv;         // texture coordinates, OpenGL convention (v up, origin bottom-left)

uniform mat4 u_clip_from_object;
uniform mat4 u_world_from_object;
uniform mat3 u_normal_from_object;   // inverse transpose of the world_from_object rotation

out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out float v_depth;     // camera-frame z, metres

void main() {
    v_world = (u_world_from_object * vec4(in_position, 1.0)).xyz;
    v_normal = u_normal_from_object * in_normal;
    v_uv = in_uv;
    gl_Position = u_clip_from_object * vec4(in_position, 1.0);
    v_depth = gl_Position.w;
}
#endif

#if defined FRAGMENT_SHADER
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in float v_depth;

uniform sampler2D u_real_depth;      // (H, W) metres, 0 = no real surface
uniform float u_occlusion_margin;    // metres
uniform vec3 u_camera_centre;        // world
uniform vec3 u_albedo;               // linear RGB
uniform int u_has_texture;
uniform sampler2D u_albedo_texture;  // sRGB, row 0 = top of the image

// true when the real surface at this pixel lies in front of the virtual fragment.
bool real_occludes() {
    float real_z = texelFetch(u_real_depth, ivec2(gl_FragCoord.xy), 0).r;
    return real_z > 0.0 && real_z < v_depth - u_occlusion_margin;
}

// unit world normal facing the camera (double-sided surfaces).
vec3 facing_normal() {
    vec3 n = normalize(v_normal);
    return dot(n, u_camera_centre - v_world) < 0.0 ? -n : n;
}

vec3 material_albedo() {
    if (u_has_texture != 0) {
        vec3 t = texture(u_albedo_texture, vec2(v_uv.x, 1.0 - v_uv.y)).rgb;
        return u_albedo * srgb_to_linear(t);
    }
    return u_albedo;
}
#endif
