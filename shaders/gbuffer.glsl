#version 330
// G-buffer pass: virtual meshes at one sample per pixel. Fragments behind the real surface (the
// reconstruction's raycast depth) are discarded, so real occludes virtual.
// Outputs: 0 = (world normal facing the camera, camera z in metres), 1 = (linear albedo, material id).
#include "common.glsl"
#include "mesh.glsl"

#if defined FRAGMENT_SHADER
uniform float u_material_id;
layout(location = 0) out vec4 o_geometry;
layout(location = 1) out vec4 o_albedo;
void main() {
    if (real_occludes()) discard;
    o_geometry = vec4(facing_normal(), v_depth);
    o_albedo = vec4(material_albedo(), u_material_id);
}
#endif
