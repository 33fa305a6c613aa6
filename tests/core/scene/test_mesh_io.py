"""Mesh loading (core.scene.mesh_io): OBJ + MTL + texture, PLY, glTF; bad files raise."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest

from core.scene.mesh_io import SceneIOError, load_mesh, load_meshes

QUAD_OBJ = """mtllib quad.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl red
f 1/1/1 2/2/1 3/3/1
f 1/1/1 3/3/1 4/4/1
"""


def _write_obj(d, texture=True):
    (d / "quad.obj").write_text(QUAD_OBJ)
    (d / "quad.mtl").write_text(
        "newmtl red\nKd 0.8 0.1 0.1\nKs 0.5 0.4 0.3\nNs 50\n" + ("map_Kd tex.png\n" if texture else "")
    )
    tex = np.zeros((4, 4, 3), np.uint8)
    tex[:2] = (0, 0, 255)  # BGR red in the top rows
    tex[2:] = (255, 0, 0)  # blue in the bottom rows
    cv2.imwrite(str(d / "tex.png"), tex)
    return d / "quad.obj"


def test_obj_with_mtl_and_texture(tmp_path):
    vm = load_mesh(_write_obj(tmp_path))
    assert vm.triangles.shape == (2, 3) and vm.vertices.shape == (6, 3)  # unwelded per corner
    assert np.allclose(vm.material.albedo, (0.8, 0.1, 0.1))
    assert np.allclose(vm.material.specular, (0.5, 0.4, 0.3)) and vm.material.shininess == 50
    t = vm.material.texture
    assert t.shape == (4, 4, 3) and tuple(t[0, 0]) == (255, 0, 0) and tuple(t[3, 0]) == (0, 0, 255)
    # uv v up: the corner at y = 1 (top of the quad) has v = 1 and samples the top rows (red)
    top = vm.vertices[:, 1] > 0.5
    assert np.allclose(vm.uvs[top, 1], 1.0) and np.allclose(vm.uvs[~top, 1], 0.0)
    assert np.allclose(vm.normals, (0, 0, 1))


def test_obj_without_specular(tmp_path):
    (tmp_path / "quad.obj").write_text(QUAD_OBJ)
    (tmp_path / "quad.mtl").write_text("newmtl red\nKd 0.2 0.3 0.4\n")
    vm = load_mesh(tmp_path / "quad.obj", world_from_object=np.diag([1, 1, 1, 1.0]), name="q")
    assert np.allclose(vm.material.specular, 0) and vm.material.texture is None and vm.name == "q"


def test_ply_with_vertex_colours(tmp_path):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(0.2, 0.3, 0.4)
    m.paint_uniform_color((0.5, 0.5, 0.5))
    p = tmp_path / "box.ply"
    o3d.io.write_triangle_mesh(str(p), m)
    vm = load_mesh(p)
    assert vm.triangles.shape == (12, 3)
    assert np.allclose(vm.vertices.max(0) - vm.vertices.min(0), (0.2, 0.3, 0.4), atol=1e-6)
    assert np.allclose(vm.material.albedo, 0.214, atol=0.01)  # sRGB 0.5 linearised


def _write_gltf(path, base=(0.2, 0.4, 0.6), metallic=0.0, roughness=0.5):
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    uv = np.array([[0, 0], [1, 0], [1, 0.25], [0, 0.25]], np.float32)  # glTF: v down
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    blob = pos.tobytes() + nrm.tobytes() + uv.tobytes() + idx.tobytes()
    views = [(0, 48), (48, 48), (96, 32), (128, 12)]
    g = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                                    "indices": 3, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [*base, 1.0],
                                                "metallicFactor": metallic, "roughnessFactor": roughness}}],
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": o, "byteLength": n} for o, n in views],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"},
        ],
    }
    path.write_text(json.dumps(g))
    return path


def test_gltf_material_and_uv_convention(tmp_path):
    (vm,) = load_meshes(_write_gltf(tmp_path / "q.gltf"))
    assert np.allclose(vm.material.albedo, (0.2, 0.4, 0.6))
    assert np.allclose(vm.material.specular, 0.04)
    assert vm.material.shininess == pytest.approx(2 / 0.5**4 - 2)
    # glTF v = 0.25 (v down) becomes v = 0.75 in the OpenGL convention
    assert np.allclose(sorted(set(np.round(vm.uvs[:, 1], 4))), [0.75, 1.0])


def test_bad_files(tmp_path):
    with pytest.raises(SceneIOError, match="not found"):
        load_mesh(tmp_path / "none.obj")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(SceneIOError, match="unsupported"):
        load_mesh(tmp_path / "x.xyz")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(SceneIOError):
        load_mesh(tmp_path / "empty.obj")


def test_loaded_textured_mesh_renders(gl_ctx, tmp_path):
    """The OBJ quad, textured, in front of the camera: top rows red, bottom rows blue (uv and image
    row conventions agree end to end)."""
    from app.render import Renderer
    from core.frames import Intrinsics
    from core.scene.mesh import VirtualScene

    vm = load_mesh(_write_obj(tmp_path))
    vm.material.albedo = (1.0, 1.0, 1.0)
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1, -1, -1])  # quad's +y to image up, facing the camera
    pose[:3, 3] = (-0.5, 0.5, 1.0)
    vm.world_from_object = pose
    r = Renderer(gl_ctx, 64, 64)
    gb = r.gbuffer(VirtualScene([vm]), Intrinsics(40.0, 40.0, 31.5, 31.5, 64, 64), np.eye(4),
                   np.zeros((64, 64), np.float32))
    assert gb.mask[20:44, 20:44].all()
    assert gb.albedo[24, 32, 0] > 0.9 and gb.albedo[24, 32, 2] < 0.1  # upper half red
    assert gb.albedo[40, 32, 2] > 0.9 and gb.albedo[40, 32, 0] < 0.1  # lower half blue
    r.release()
