"""The virtual scene as plain data: triangle meshes with world poses and materials.

No GL here: the renderer (app/render) uploads these; the radiance-transfer sampler traces rays
against them (Open3D RaycastingScene). Vertices in the object frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from core.frames import check_shape, rotate_vectors, transform_points


@dataclass
class Material:
    """Surface material. Colours are linear RGB in [0, 1]."""

    #: diffuse albedo, linear RGB.
    albedo: tuple[float, float, float] = (0.6, 0.6, 0.6)
    #: Blinn-Phong specular colour, linear RGB (0 = matte).
    specular: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Blinn-Phong exponent.
    shininess: float = 32.0
    #: optional (H, W, 3) uint8 sRGB albedo texture (then `uvs` on the mesh are required).
    texture: np.ndarray | None = None
    name: str = ""


@dataclass
class VirtualMesh:
    """One virtual object.

    vertices : (V, 3) float32, object frame, metres
    triangles : (F, 3) int32, counter-clockwise seen from outside
    world_from_object : (4, 4) float64 pose
    normals : optional (V, 3) float32 per-vertex normals, object frame (computed when None)
    uvs : optional (V, 2) float32 texture coordinates
    """

    vertices: np.ndarray
    triangles: np.ndarray
    world_from_object: np.ndarray = field(default_factory=lambda: np.eye(4))
    material: Material = field(default_factory=Material)
    normals: np.ndarray | None = None
    uvs: np.ndarray | None = None
    name: str = ""
    visible: bool = True

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int32)
        check_shape(f"{self.name or 'mesh'} vertices", self.vertices, (None, 3))
        check_shape(f"{self.name or 'mesh'} triangles", self.triangles, (None, 3))
        self.world_from_object = np.asarray(self.world_from_object, dtype=np.float64)
        if self.normals is None:
            self.normals = vertex_normals(self.vertices, self.triangles)

    def world_vertices(self) -> np.ndarray:
        """(V, 3) float32 vertices in world coordinates."""
        return transform_points(self.world_from_object.astype(np.float32), self.vertices)

    def world_normals(self) -> np.ndarray:
        """(V, 3) float32 unit normals in world coordinates."""
        n = rotate_vectors(self.world_from_object.astype(np.float32), self.normals)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


@dataclass
class VirtualScene:
    """The set of virtual objects; `objects` order defines material ids (1-based; 0 = real)."""

    objects: list[VirtualMesh] = field(default_factory=list)

    def visible_objects(self) -> list[VirtualMesh]:
        return [o for o in self.objects if o.visible]


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals. (V, 3) float32 and (F, 3) int32 -> (V, 3) float32 unit."""
    v = vertices.astype(np.float64)
    f = triangles
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)


def box(size=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box with flat faces (24 vertices so normals stay sharp).
    Returns vertices (24, 3) float32, triangles (12, 3) int32, outward CCW."""
    sx, sy, sz = (np.asarray(size, dtype=np.float64) / 2.0)
    c = np.asarray(center, dtype=np.float64)
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, w = [a for a in range(3) if a != axis]
            quad = []
            for du, dw in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[u] = du
                p[w] = dw
                quad.append(p)
            quad = np.array(quad)
            nrm = np.zeros(3)
            nrm[axis] = sign
            e1, e2 = quad[1] - quad[0], quad[2] - quad[0]
            if np.dot(np.cross(e1, e2), nrm) < 0:
                quad = quad[::-1]
            faces.append(quad)
    verts = np.concatenate(faces) * np.array([sx, sy, sz]) + c
    tris = []
    for i in range(6):
        b = 4 * i
        tris += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
    return verts.astype(np.float32), np.array(tris, dtype=np.int32)


def raycast_virtual_buffers(scene: VirtualScene, intr, world_from_camera: np.ndarray,
                            real_depth: np.ndarray | None = None):
    """Virtual depth / normal / mask buffers by primary rays (Open3D RaycastingScene), the GL-free
    counterpart of the renderer's G-buffer readback.

    Returns (depth (H, W) float32 metres along z, 0 = none; normals (H, W, 3) float32 world;
    mask (H, W) bool virtual visible in front of `real_depth`; material_id (H, W) int32, 1-based,
    0 = real).
    """
    h, w = intr.height, intr.width
    depth = np.zeros((h, w), np.float32)
    normals = np.zeros((h, w, 3), np.float32)
    mat_id = np.zeros((h, w), np.int32)
    objs = [o for o in scene.objects if o.visible] if scene is not None else []
    if not objs:
        return depth, normals, np.zeros((h, w), bool), mat_id
    rs = o3d.t.geometry.RaycastingScene()
    gid_to_mat = {}
    for i, o in enumerate(scene.objects):
        if not o.visible:
            continue
        gid = rs.add_triangles(o3d.core.Tensor(o.world_vertices()), o3d.core.Tensor(o.triangles.astype(np.uint32)))
        gid_to_mat[gid] = i + 1
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    R = world_from_camera[:3, :3].astype(np.float32)
    d_world = d_cam @ R.T
    o = np.broadcast_to(world_from_camera[:3, 3].astype(np.float32), d_world.shape)
    rays = np.concatenate([o, d_world], -1).reshape(-1, 6)
    ans = rs.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))
    t = ans["t_hit"].numpy().reshape(h, w)  # along d_cam whose z = 1: t is the z depth
    hit = np.isfinite(t)
    n = ans["primitive_normals"].numpy().reshape(h, w, 3)
    gids = ans["geometry_ids"].numpy().reshape(h, w)
    depth[hit] = t[hit]
    # face normals towards the camera
    flip = np.einsum("hwc,hwc->hw", n, d_world) > 0
    n = np.where(flip[..., None], -n, n)
    normals[hit] = n[hit]
    lut = np.zeros(max(gid_to_mat) + 2, np.int32)
    for g, m in gid_to_mat.items():
        lut[g] = m
    mat_id[hit] = lut[np.clip(gids[hit], 0, len(lut) - 1)]
    mask = hit.copy()
    if real_depth is not None:
        rd = np.asarray(real_depth, np.float32)
        mask &= (rd <= 0) | (depth < rd)
    return depth, normals, mask, np.where(mask, mat_id, 0)
