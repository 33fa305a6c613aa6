"""GPU copies of the virtual meshes (core.scene.mesh.VirtualMesh) and the cache that keeps them.

One interleaved vertex buffer per mesh (position, normal, uv: 3f 3f 2f float32, object frame,
metres), a uint32 index buffer, one vertex array per mesh program and the albedo texture (sRGB
uint8, linear filtering, repeating) when the material has one.
"""

from __future__ import annotations

import moderngl
import numpy as np

from app.render.programs import Program
from core.frames import check_shape
from core.scene.mesh import VirtualMesh, VirtualScene


def mesh_key(mesh: VirtualMesh) -> tuple:
    """What a GPU copy depends on: the arrays' identities and shapes (a new array, a new
    upload)."""
    return (
        id(mesh.vertices),
        id(mesh.triangles),
        id(mesh.normals),
        id(mesh.uvs),
        id(mesh.material.texture),
        mesh.vertices.shape,
        mesh.triangles.shape,
    )


class MeshGPU:
    """Vertex/index buffers, VAOs (one per program, by program name) and albedo texture of one
    VirtualMesh."""

    def __init__(self, ctx: moderngl.Context, mesh: VirtualMesh, programs: list[Program]):
        v = mesh.vertices
        n = mesh.normals if mesh.normals is not None else np.zeros_like(v)
        uv = mesh.uvs if mesh.uvs is not None else np.zeros((len(v), 2), np.float32)
        data = np.concatenate([v, n, uv], axis=1).astype(np.float32)
        self.vbo = ctx.buffer(np.ascontiguousarray(data).tobytes())
        self.ibo = ctx.buffer(np.ascontiguousarray(mesh.triangles.astype(np.uint32)).tobytes())
        layout = [(self.vbo, "3f 3f 2f", "in_position", "in_normal", "in_uv")]
        self.vaos = {
            p.name: ctx.vertex_array(p.prog, layout, index_buffer=self.ibo, index_element_size=4)
            for p in programs
        }
        self.texture = None
        tex = mesh.material.texture
        if tex is not None:
            if mesh.uvs is None:
                raise ValueError(f"mesh {mesh.name!r}: material has a texture but the mesh has no uvs")
            t = np.ascontiguousarray(np.asarray(tex, dtype=np.uint8)[..., :3])
            check_shape(f"mesh {mesh.name!r} texture", t, (None, None, 3), np.uint8)
            self.texture = ctx.texture((t.shape[1], t.shape[0]), 3, t.tobytes(), alignment=1)
            self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self.texture.repeat_x = self.texture.repeat_y = True
        self.key = mesh_key(mesh)

    def release(self) -> None:
        for vao in self.vaos.values():
            vao.release()
        self.vbo.release()
        self.ibo.release()
        if self.texture is not None:
            self.texture.release()


class MeshCache:
    """MeshGPUs by id(mesh), uploaded on first use and again when `mesh_key` changes.

    programs : the programs that draw meshes (each mesh gets a VAO for each)
    """

    def __init__(self, ctx: moderngl.Context, programs: list[Program]):
        self.ctx = ctx
        self.programs = programs
        self._meshes: dict[int, MeshGPU] = {}

    def get(self, mesh: VirtualMesh) -> MeshGPU:
        g = self._meshes.get(id(mesh))
        if g is not None and g.key != mesh_key(mesh):
            g.release()
            g = None
        if g is None:
            g = MeshGPU(self.ctx, mesh, self.programs)
            self._meshes[id(mesh)] = g
        return g

    def draw(self, prog: Program, objects, clip_from_world: np.ndarray, camera_centre: np.ndarray,
             per_mesh) -> None:
        """Draw `objects` ((material id, VirtualMesh) pairs) with `prog`: the transforms, camera
        centre and material albedo / texture (unit 1) per mesh, then `per_mesh(prog, mat_id,
        mesh)` for the program's own uniforms."""
        for mat_id, mesh in objects:
            g = self.get(mesh)
            w_o = mesh.world_from_object
            prog["u_clip_from_object"] = clip_from_world @ w_o
            prog["u_world_from_object"] = w_o
            prog["u_normal_from_object"] = np.linalg.inv(w_o[:3, :3]).T
            prog["u_camera_centre"] = tuple(float(x) for x in camera_centre)
            m = mesh.material
            prog["u_albedo"] = tuple(float(x) for x in m.albedo)
            prog["u_has_texture"] = int(g.texture is not None)
            if g.texture is not None:
                g.texture.use(1)
            per_mesh(prog, mat_id, mesh)
            g.vaos[prog.name].render(moderngl.TRIANGLES)

    def release_unused(self, scene: VirtualScene | None) -> None:
        """Free GPU buffers of meshes no longer in `scene`."""
        keep = {id(o) for o in (scene.objects if scene else [])}
        for k in [k for k in self._meshes if k not in keep]:
            self._meshes.pop(k).release()

    def release(self) -> None:
        for g in self._meshes.values():
            g.release()
        self._meshes.clear()
