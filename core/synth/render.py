"""Renderer of the synthetic sequences: visibility-aware diffuse SH shading and Kinect-like depth.

Independent of the project's radiance-transfer sampler (core.transfer.sampler): the transfer
T_i(x) = (1/pi) sum_k V(x, w_k) max(0, n.w_k) Y_i(w_k) (4 pi / K) of docs/DESIGN.md section 2 is
computed here with Open3D RaycastingScene and K = 1024 long (unbounded) rays per vertex.

Fast path: the transfer of the static scene is computed once per vertex of the finely tessellated
procedural mesh (and cached on disk); per frame each pixel's primary hit (primitive id and
barycentrics from RaycastingScene.cast_rays) interpolates the per-vertex radiance T_v . l. A moving
object (the `dynamic` sequence) gets its own per-vertex transfer each time it moves, and the static
vertices whose rays it blocks are corrected exactly: only (vertex, direction) pairs whose ray can
meet the object's bounding sphere are re-traced, against the object alone.

Slow reference (`reference_shading`): per pixel, a fresh direction set of many rays traced against
the whole scene, no interpolation. Tests compare the two.

Arrays: points/normals (V, 3) float32 world; transfer (V, 16) float32; images (H, W, 3) float32
linear RGB; depth (H, W) float32 metres, 0 = invalid.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from core import geometry
from core.directions import fibonacci_sphere
from core.frames import Intrinsics, linear_to_srgb8
from core.light import sh
from core.synth.room import Mesh

#: transfer directions per vertex (spherical Fibonacci, world frame, equal weights 4 pi / K).
K_TRANSFER = 1024
#: ray origins are offset along the normal by this much (m): far below the 1 cm tessellation,
#: far above float32 rounding of coordinates of a few metres (~1e-7 m).
ORIGIN_OFFSET = 5e-4
#: coarse direction clusters for the moving-object correction (cluster centres, Fibonacci).
N_CLUSTERS = 64
#: rays per chunk when tracing (memory: 6 float32 per ray).
RAY_CHUNK = 2_000_000


def make_scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene:
    """RaycastingScene holding `mesh` (geometry id 0)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)),
    )
    return scene


def _occluded(scenes, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(M,) bool: the ray (origin (M, 3), unit dir (M, 3)) hits any of `scenes`."""
    out = np.zeros(len(origins), bool)
    for s0 in range(0, len(origins), RAY_CHUNK):
        rays = np.concatenate(
            [origins[s0 : s0 + RAY_CHUNK], dirs[s0 : s0 + RAY_CHUNK]], axis=1
        ).astype(np.float32)
        t = o3d.core.Tensor(rays)
        hit = np.zeros(len(rays), bool)
        for sc in scenes:
            hit |= sc.test_occlusions(t).numpy().astype(bool)
        out[s0 : s0 + RAY_CHUNK] = hit
    return out


def transfer(
    scenes, points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, chunk: int = 2048
) -> tuple[np.ndarray, np.ndarray]:
    """Visibility-aware transfer of surface points.

    points, normals : (V, 3) float32 world; dirs : (K, 3) float32 unit, equal solid angle.
    Returns (T (V, 16) float32, visible bits (V, ceil(K/8)) uint8 packed: bit k set when
    n.w_k > 0 and the ray towards w_k escapes).
    """
    K = len(dirs)
    Y = sh.basis(dirs.astype(np.float64)).astype(np.float32)  # (K, 16)
    T = np.zeros((len(points), 16), np.float32)
    bits = np.zeros((len(points), (K + 7) // 8), np.uint8)
    for s0 in range(0, len(points), chunk):
        p = points[s0 : s0 + chunk]
        n = normals[s0 : s0 + chunk]
        cos = n @ dirs.T  # (c, K)
        up = cos > 0
        vi, ki = np.nonzero(up)
        vis = np.zeros_like(up)
        vis[vi, ki] = ~_occluded(scenes, p[vi] + ORIGIN_OFFSET * n[vi], dirs[ki])
        T[s0 : s0 + chunk] = (np.where(vis, cos, 0.0) @ Y) * np.float32(4.0 / K)
        bits[s0 : s0 + chunk] = np.packbits(vis, axis=1)
    return T, bits


@dataclass
class DirectionClusters:
    """Directions grouped by nearest coarse centre. centres (C, 3), cos_halfangle (C,) of the
    largest member angle, members (C, M) int32 padded with -1."""

    centres: np.ndarray
    half_angle: np.ndarray
    members: np.ndarray

    @staticmethod
    def build(dirs: np.ndarray, n_clusters: int = N_CLUSTERS) -> DirectionClusters:
        c = fibonacci_sphere(n_clusters).astype(np.float64)
        lab = np.argmax(dirs.astype(np.float64) @ c.T, axis=1)
        m = np.bincount(lab, minlength=n_clusters).max()
        members = np.full((n_clusters, m), -1, np.int32)
        half = np.zeros(n_clusters)
        for j in range(n_clusters):
            idx = np.nonzero(lab == j)[0]
            members[j, : len(idx)] = idx
            if len(idx):
                half[j] = np.arccos(np.clip(dirs[idx] @ c[j], -1, 1)).max()
        return DirectionClusters(c.astype(np.float32), half, members)


def blocked_delta(
    obj_scene,
    centre: np.ndarray,
    radius: float,
    points: np.ndarray,
    normals: np.ndarray,
    bits: np.ndarray,
    dirs: np.ndarray,
    clusters: DirectionClusters,
) -> np.ndarray:
    """Transfer change (V, 16) float32 of static points (V, 3) when a moving object (its own
    RaycastingScene, bounding sphere centre (3,), radius m) is added: minus the contribution of
    every direction that was visible (`bits` from `transfer`) and now hits the object. Exact: every
    pair whose ray can meet the bounding sphere is re-traced."""
    K = len(dirs)
    delta = np.zeros((len(points), 16), np.float32)
    to = centre[None, :].astype(np.float32) - points
    dist = np.linalg.norm(to, axis=1)
    cand = np.nonzero(np.einsum("ij,ij->i", to, normals) > -radius)[0]
    if len(cand) == 0:
        return delta
    inside = dist[cand] <= radius
    u = to[cand] / np.maximum(dist[cand], 1e-9)[:, None]
    alpha = np.where(inside, np.pi, np.arcsin(np.clip(radius / np.maximum(dist[cand], 1e-9), 0, 1)))
    lim = np.cos(np.minimum(alpha[:, None] + clusters.half_angle[None, :], np.pi))
    vi, ci = np.nonzero(u @ clusters.centres.T >= lim - 1e-6)  # candidate (vertex, cluster)
    ks = clusters.members[ci]  # (P, M)
    vv = np.repeat(vi, ks.shape[1])
    kk = ks.ravel()
    ok = kk >= 0
    vv, kk = vv[ok], kk[ok]
    g = cand[vv]
    w = dirs[kk]
    cos = np.einsum("ij,ij->i", normals[g], w)
    in_cone = np.einsum("ij,ij->i", u[vv], w) >= np.cos(alpha[vv]) - 1e-6
    was_vis = (bits[g, kk >> 3] >> (7 - (kk & 7))) & 1
    keep = (cos > 0) & in_cone & (was_vis == 1)
    g, kk, cos = g[keep], kk[keep], cos[keep]
    if len(g) == 0:
        return delta
    hit = _occluded([obj_scene], points[g] + ORIGIN_OFFSET * normals[g], dirs[kk])
    g, kk, cos = g[hit], kk[hit], cos[hit]
    Y = sh.basis(dirs[kk].astype(np.float32))
    wgt = (cos * np.float32(4.0 / K))[:, None] * Y  # (H, 16)
    for i in range(16):
        delta[:, i] = -np.bincount(g, weights=wgt[:, i], minlength=len(points))
    return delta


@functools.lru_cache(maxsize=8)
def _pixel_dirs(intr: Intrinsics) -> np.ndarray:
    """(H*W, 3) float32 camera-frame ray directions (x, y, 1) through pixel centres (computed in
    float64, rounded once)."""
    return geometry.camera_rays(intr, np.float64).reshape(-1, 3).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _pixel_dir_norms(intr: Intrinsics) -> np.ndarray:
    """(H*W,) float32 lengths of the `_pixel_dirs` (rotation does not change them)."""
    return np.linalg.norm(_pixel_dirs(intr), axis=1)


def camera_rays(intr: Intrinsics, world_from_camera: np.ndarray) -> np.ndarray:
    """(H*W, 6) float32 rays (origin, direction) through pixel centres; the direction has camera
    z component 1, so RaycastingScene's t_hit is the depth z in metres."""
    d_cam = _pixel_dirs(intr)
    R = np.asarray(world_from_camera, np.float64)[:3, :3].astype(np.float32)
    rays = np.empty((len(d_cam), 6), np.float32)  # every element written below
    rays[:, :3] = np.asarray(world_from_camera, np.float64)[:3, 3].astype(np.float32)
    rays[:, 3:] = geometry.rotate_reference(d_cam, R)  # d_world = R d_cam
    return rays


@dataclass
class Primary:
    """Primary visibility of one camera over a list of layers (meshes).

    layer : (H*W,) int8, -1 = no hit; prim : (H*W,) int64 triangle id in its layer; bary : (H*W, 3)
    float32 barycentric weights of the triangle's vertices; depth : (H*W,) float32 z metres
    (0 = no hit); cos_view : (H*W,) float32 |n_geom . ray| (unit)."""

    layer: np.ndarray
    prim: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    cos_view: np.ndarray
    #: per-layer (pixel indices, triangle vertex ids (S, 3), albedo (S, 3)), filled by `shade`.
    _gather: dict = field(default_factory=dict)


def primary(scenes, intr: Intrinsics, world_from_camera: np.ndarray) -> Primary:
    """Cast one ray per pixel against each scene of `scenes` and keep the nearest hit."""
    rays = camera_rays(intr, world_from_camera)
    t = o3d.core.Tensor(rays)
    n = len(rays)
    best_t = np.full(n, np.inf, np.float32)
    layer = np.full(n, -1, np.int8)
    prim = np.zeros(n, np.int64)
    uv = np.zeros((n, 2), np.float32)
    nrm = np.zeros((n, 3), np.float32)
    for j, sc in enumerate(scenes):
        r = sc.cast_rays(t)
        th = r["t_hit"].numpy()
        closer = np.isfinite(th) & (th < best_t)
        best_t[closer] = th[closer]
        layer[closer] = j
        prim[closer] = r["primitive_ids"].numpy()[closer].astype(np.int64)
        uv[closer] = r["primitive_uvs"].numpy()[closer]
        nrm[closer] = r["primitive_normals"].numpy()[closer]
    hit = layer >= 0
    bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1).astype(np.float32)
    d = rays[:, 3:]
    cos_view = np.abs(np.einsum("ij,ij->i", nrm, d)) / _pixel_dir_norms(intr)
    depth = np.where(hit, best_t, 0.0).astype(np.float32)
    return Primary(layer, prim, bary, depth, np.where(hit, cos_view, 0.0).astype(np.float32))


def shade(
    prim: Primary,
    meshes: list[Mesh],
    transfers_t: list[np.ndarray],
    albedo_parts: np.ndarray,
    light: np.ndarray,
    shape: tuple[int, int],
) -> np.ndarray:
    """(H, W, 3) float32 linear radiance albedo * (T . l), T interpolated from vertices, clamped
    at 0 (band-limited light can ring negative).

    transfers_t : per mesh (16, V) float32, the transposed per-vertex transfer (contiguous: the
    (3, 16) @ (16, V) product is ~8x faster than (V, 16) @ (16, 3) here); albedo_parts : (P, 3)
    per part id; light (16, 3)."""
    out = np.zeros((len(prim.layer), 3), np.float32)
    lt = np.ascontiguousarray(np.asarray(light, np.float32).T)  # (3, 16)
    for j, (m, Tt) in enumerate(zip(meshes, transfers_t)):
        if j not in prim._gather:
            sel = np.nonzero(prim.layer == j)[0]
            pr = prim.prim[sel]
            tri = m.triangles[pr]
            bary = prim.bary[sel]
            prim._gather[j] = (
                sel,
                [np.ascontiguousarray(tri[:, k]) for k in range(3)],
                [np.ascontiguousarray(bary[:, k]) for k in range(3)],
                albedo_parts[m.tri_part[pr]],
            )
        sel, tri, b, alb = prim._gather[j]
        if len(sel) == 0:
            continue
        rad_v = lt @ Tt  # (3, V)
        rad = np.take(rad_v, tri[0], axis=1) * b[0]
        rad += np.take(rad_v, tri[1], axis=1) * b[1]
        rad += np.take(rad_v, tri[2], axis=1) * b[2]
        out[sel] = alb * rad.T
    return np.maximum(out, 0.0).reshape(shape[0], shape[1], 3)


# ----------------------------------------------------------------------------------------------
# Sensor models


@dataclass(frozen=True)
class KinectDepthModel:
    """Kinect v1 (structured light) depth noise. Axial noise after Nguyen, Izadi, Lovell (3DIMPVT
    2012): sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2 m
    (theta the angle between the surface normal and the viewing ray); disparity quantisation of
    1/8 pixel with focal length 580 px and baseline 0.075 m (Khoshelham and Elberink 2012: depth
    step = z^2 / (8 f b), 2.9 mm at 1 m, 11.5 mm at 2 m); holes where the ray is grazing and outside
    the working range."""

    sigma_base: float = 0.0012  # m
    sigma_quad: float = 0.0019  # m per m^2 beyond 0.4 m
    sigma_angle: float = 0.0001  # m sqrt(m)
    focal_px: float = 580.0
    baseline: float = 0.075  # m
    subpixel: float = 8.0  # disparity steps per pixel
    min_depth: float = 0.4  # m
    max_depth: float = 4.0  # m
    min_cos_view: float = 0.15  # |n . v| below this: no return (grazing)

    def sigma(self, z: np.ndarray, cos_view: np.ndarray) -> np.ndarray:
        """(N,) axial noise std in metres for depth z (N,) m and |n . v| (N,)."""
        th = np.arccos(np.clip(cos_view, 0.0, 1.0))
        ang = th * th / np.maximum(np.pi / 2 - th, 1e-3) ** 2
        return (
            self.sigma_base
            + self.sigma_quad * (z - self.min_depth) ** 2
            + self.sigma_angle / np.sqrt(np.maximum(z, 1e-3)) * ang
        )

    def apply(self, z: np.ndarray, cos_view: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """True depth z (H, W) float32 m (0 = no surface), |n . v| (H, W) -> noisy, quantised depth
        (H, W) float32 m with holes (0)."""
        valid = (z >= self.min_depth) & (z <= self.max_depth) & (cos_view >= self.min_cos_view)
        zn = z + self.sigma(z, cos_view).astype(np.float32) * rng.standard_normal(
            z.shape, np.float32
        )
        fb = self.focal_px * self.baseline
        valid &= zn > self.min_depth * 0.5
        disp = np.where(valid, fb / np.where(valid, zn, 1.0), 1.0)
        disp_q = np.maximum(np.round(disp * self.subpixel), 1.0) / self.subpixel
        zq = (fb / disp_q).astype(np.float32)
        valid &= zq <= self.max_depth
        return np.where(valid, zq, 0.0).astype(np.float32)


@dataclass(frozen=True)
class ColourNoise:
    """Sensor noise on linear radiance v: std sqrt(read^2 + shot * v) (read noise + photon noise),
    then 8-bit sRGB encoding. At v = 0.5 the std is 0.0073 linear, about 1 sRGB level."""

    read: float = 0.002
    shot: float = 1e-4

    def apply(self, lin: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) float32 linear -> (H, W, 3) uint8 sRGB with noise."""
        std = np.sqrt(self.read**2 + self.shot * np.maximum(lin, 0.0)).astype(np.float32)
        noisy = lin + std * rng.standard_normal(lin.shape, np.float32)
        return encode_srgb8(noisy)


_SRGB_LUT: np.ndarray | None = None
_LUT_N = 65536


def encode_srgb8(lin: np.ndarray) -> np.ndarray:
    """Linear float -> uint8 sRGB through a 16-bit lookup table (same as frames.linear_to_srgb8
    within one level at bin edges; 10x faster than the power law on 640x480)."""
    global _SRGB_LUT
    if _SRGB_LUT is None:
        _SRGB_LUT = linear_to_srgb8((np.arange(_LUT_N, dtype=np.float64) + 0.5) / _LUT_N)
    idx = (np.clip(lin, 0.0, 1.0) * (_LUT_N - 1) + 0.5).astype(np.int32)
    return _SRGB_LUT[idx]


# ----------------------------------------------------------------------------------------------
# Slow reference


def reference_shading(
    mesh: Mesh,
    albedo_parts: np.ndarray,
    light: np.ndarray,
    intr: Intrinsics,
    world_from_camera: np.ndarray,
    n_rays: int = 2048,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force shading of every pixel: primary hit, normal interpolated from the vertex
    normals, `n_rays` directions (a randomly rotated Fibonacci set, not the renderer's) traced
    against the whole `mesh` (world frame), transfer by the docs/DESIGN.md formula, albedo * T . l.
    Returns ((H, W, 3) float32 linear radiance clamped at 0, (H, W) bool hit mask). Slow: for
    small images in tests."""
    scene = make_scene(mesh)
    p = primary([scene], intr, world_from_camera)
    hit = np.nonzero(p.layer >= 0)[0]
    rays = camera_rays(intr, world_from_camera)[hit]
    x = rays[:, :3] + p.depth[hit, None] * rays[:, 3:]
    tri = mesh.triangles[p.prim[hit]]
    b = p.bary[hit]
    n = (mesh.normals[tri] * b[:, :, None]).sum(1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    dirs = (fibonacci_sphere(n_rays).astype(np.float64) @ q.T).astype(np.float32)
    T, _ = transfer([scene], x.astype(np.float32), n.astype(np.float32), dirs, chunk=512)
    rad = np.maximum(albedo_parts[mesh.tri_part[p.prim[hit]]] * (T @ light.astype(np.float32)), 0)
    out = np.zeros((len(p.layer), 3), np.float32)
    out[hit] = rad
    return out.reshape(intr.height, intr.width, 3), (p.layer >= 0).reshape(intr.height, intr.width)
