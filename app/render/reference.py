"""Numpy reference of the renderer's shading and compositing maths (the slow, obviously correct
twin of shaders/shade_grid, shade_dense, upsample, composite_real, composite_virtual, encode).

Same inputs, same outputs as `Renderer.render`, plus the scene / camera that the renderer keeps
from its gbuffer() call. Functions on full-resolution (H, W, ...) float32 arrays, linear RGB, one
per step of `Renderer.render`: `shade_samples` (shade_grid + shade_dense), `upsample`,
`composite_real`, `composite_virtual`, `encode`; `render_reference` runs them in that order.

Maths (docs/DESIGN.md section 2):
  shading        S = sum_i T_i l_i per grid / dense sample (S_real from T_real, S_full from T_full)
  upsampling     for pixel p with visible surface (P_p, n_p) (camera frame; virtual G-buffer where
                 virtual, else the real raycast) at grid coordinate f = (p - n//2) / n and the grid
                 samples s of the 3x3 window around floor(f + 0.5):
                 w_s = tent(|x_p - x_s| / (n R)) tent(|y_p - y_s| / (n R))
                       * exp(-0.5 ((n_p . (P_s - P_p)) / sigma_z)^2 - 0.5 ((1 - n_p . n_s) / sigma_n)^2)
                 over valid samples with a surface; S_p = sum w S_s / sum w, known where
                 sum w > TOL.render_upsample_weight_min; dense samples win at their pixels.
  real pixels    I_lin * max(S_full, 0) / S_real per channel; 1 where S_real < ratio floor or the
                 shading is unknown.
  virtual pixels albedo * S + ks * specular_scale * E * (s + 8)/(8 pi) * max(0, n.h)^s * max(0, n.l)
                 * vis, S = max(S_full, 0) (unknown: the unoccluded closed form L.T_unocc(n)),
                 vis = clamp(lum(S) / lum(L.T_unocc(n)), 0, 1), l = dominant direction,
                 E = dominant colour, h = normalize(l + v), v towards the camera centre.
  output         sRGB8(exposure * linear).
"""

from __future__ import annotations

import numpy as np

from app.render.region import UPSAMPLE_RADIUS
from core.config import RenderConfig
from core.frames import Intrinsics, linear_to_srgb8, srgb_to_linear
from core.light import sh as shm
from core.light.estimator import at_camera_gain
from core.tolerances import TOL

_LUM = np.array([0.2126, 0.7152, 0.0722], np.float32)


def shade(T: np.ndarray, light_sh: np.ndarray) -> np.ndarray:
    """T : (..., 16) transfer, light_sh : (16, 3) -> (..., 3) float32 L.T (linear RGB)."""
    return (np.asarray(T, np.float32) @ np.asarray(light_sh, np.float32)).astype(np.float32)


def shade_samples(transfer, light_sh: np.ndarray):
    """L.T of the transfer's samples (shade_grid + shade_dense): grid S_real, S_full (Hg, Wg, 3)
    float32 and valid (Hg, Wg) bool; the dense pixels (D, 2) (x, y), int64 when there are any,
    and their S_real, S_full (D, 3) float32 (None when there are none)."""
    gr = shade(transfer.grid_T_real, light_sh)
    gf = shade(transfer.grid_T_full, light_sh)
    valid = getattr(transfer, "grid_valid", None)
    valid = np.ones(gr.shape[:2], bool) if valid is None else np.asarray(valid, bool)
    dpx = getattr(transfer, "dense_pixels", None)
    dr = df = None
    if dpx is not None and len(dpx):
        dpx = np.asarray(dpx, np.int64)
        dr = shade(transfer.dense_T_real, light_sh)
        df = shade(transfer.dense_T_full, light_sh)
    return gr, gf, valid, dpx, dr, df


def visible_surface(gbuffer, real_depth: np.ndarray, real_normals: np.ndarray):
    """Per pixel the visible surface: virtual where gbuffer.mask, else real.
    Returns z (H, W) float32 metres (0 = none), normals (H, W, 3) float32 world."""
    m = np.asarray(gbuffer.mask, bool)
    z = np.where(m, gbuffer.depth, real_depth).astype(np.float32)
    n = np.where(m[..., None], gbuffer.normals, real_normals).astype(np.float32)
    return z, n


def upsample(
    grid_S_real: np.ndarray,
    grid_S_full: np.ndarray,
    grid_valid: np.ndarray,
    spacing: int,
    z: np.ndarray,
    normals_world: np.ndarray,
    intrinsics: Intrinsics,
    camera_from_world: np.ndarray,
    cfg: RenderConfig,
    dense_pixels: np.ndarray | None = None,
    dense_S_real: np.ndarray | None = None,
    dense_S_full: np.ndarray | None = None,
):
    """Joint bilateral upsampling (module docstring).

    grid_S_real, grid_S_full : (Hg, Wg, 3) float32; grid_valid : (Hg, Wg) bool
    z : (H, W) float32 metres (0 = no surface); normals_world : (H, W, 3) float32
    dense_pixels : (D, 2) int (x, y); dense_S_* : (D, 3)
    Returns S_real, S_full (H, W, 3) float32 and known (H, W) bool.
    """
    H, W = z.shape
    Hg, Wg = grid_valid.shape
    n = int(spacing)
    half = n // 2
    R = camera_from_world[:3, :3].astype(np.float32)
    nc = normals_world.astype(np.float32) @ R.T
    xs = np.arange(W, dtype=np.float32)
    ys = np.arange(H, dtype=np.float32)
    Px = (xs[None, :] - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx) * z
    Py = (ys[:, None] - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy) * z
    P = np.stack([Px, Py, z], -1).astype(np.float32)
    px = np.arange(W)[None, :].repeat(H, 0)
    py = np.arange(H)[:, None].repeat(W, 1)
    gx0 = np.floor((px - half) / n + 0.5).astype(np.int64) - 1
    gy0 = np.floor((py - half) / n + 0.5).astype(np.int64) - 1
    acc_r = np.zeros((H, W, 3), np.float32)
    acc_f = np.zeros((H, W, 3), np.float32)
    wsum = np.zeros((H, W), np.float32)
    inv_sz = np.float32(1.0 / cfg.upsample_depth_sigma)
    inv_sn = np.float32(1.0 / cfg.upsample_normal_sigma)
    has = z > 0
    for j in range(3):
        for i in range(3):
            gx, gy = gx0 + i, gy0 + j
            inside = (gx >= 0) & (gy >= 0) & (gx < Wg) & (gy < Hg)
            gxc, gyc = np.clip(gx, 0, Wg - 1), np.clip(gy, 0, Hg - 1)
            sx = np.minimum(gxc * n + half, W - 1)
            sy = np.minimum(gyc * n + half, H - 1)
            dx = np.abs(px - sx).astype(np.float32) / np.float32(n * UPSAMPLE_RADIUS)
            dy = np.abs(py - sy).astype(np.float32) / np.float32(n * UPSAMPLE_RADIUS)
            ws = np.maximum(0, 1 - dx) * np.maximum(0, 1 - dy)
            ok = inside & has & (ws > 0) & grid_valid[gyc, gxc] & (z[sy, sx] > 0)
            dz = np.einsum("hwc,hwc->hw", nc, P[sy, sx] - P) * inv_sz
            dn = (1 - np.einsum("hwc,hwc->hw", nc, nc[sy, sx])) * inv_sn
            w = np.where(ok, ws * np.exp(-0.5 * (dz * dz + dn * dn)), 0).astype(np.float32)
            acc_r += w[..., None] * grid_S_real[gyc, gxc]
            acc_f += w[..., None] * grid_S_full[gyc, gxc]
            wsum += w
    known = wsum > TOL.render_upsample_weight_min
    safe = np.where(known, wsum, 1)[..., None]
    S_real = np.where(known[..., None], acc_r / safe, 0).astype(np.float32)
    S_full = np.where(known[..., None], acc_f / safe, 0).astype(np.float32)
    if dense_pixels is not None and len(dense_pixels):
        x, y = dense_pixels[:, 0], dense_pixels[:, 1]
        S_real[y, x] = dense_S_real
        S_full[y, x] = dense_S_full
        known[y, x] = True
    return S_real, S_full, known


def composite_real(camera_color: np.ndarray, S_real: np.ndarray, S_full: np.ndarray,
                   known: np.ndarray) -> np.ndarray:
    """Every pixel as a real one: (H, W, 3) float32 linear camera x ratio (module docstring)."""
    eps = np.float32(TOL.ratio_denominator_min)
    cam = srgb_to_linear(camera_color)
    ok = known[..., None] & (S_real >= eps)
    ratio = np.where(ok, np.maximum(S_full, 0) / np.maximum(S_real, eps), 1).astype(np.float32)
    return cam * ratio


def composite_virtual(
    lin: np.ndarray,
    gbuffer,
    S_full: np.ndarray,
    known: np.ndarray,
    light,
    intrinsics: Intrinsics,
    world_from_camera: np.ndarray,
    scene,
    cfg: RenderConfig,
) -> None:
    """The virtual pixels (gbuffer.mask) of the linear composite `lin` (H, W, 3) float32, in place:
    albedo x shading + Blinn-Phong from the dominant light (module docstring)."""
    m = np.asarray(gbuffer.mask, bool)
    if not m.any():
        return
    eps = np.float32(TOL.ratio_denominator_min)
    nrm = gbuffer.normals[m].astype(np.float32)
    s_unocc = np.maximum(shade(shm.unoccluded_transfer(nrm), light.sh), 0)
    kn = known[m]
    s = np.where(kn[:, None], np.maximum(S_full[m], 0), s_unocc)
    lu = s_unocc @ _LUM
    vis = np.where(kn & (lu >= eps), np.clip((s @ _LUM) / np.maximum(lu, eps), 0, 1), 1)
    ys, xs = np.nonzero(m)
    zz = gbuffer.depth[m].astype(np.float64)
    pc = np.stack(
        [(xs - intrinsics.cx) / intrinsics.fx * zz, (ys - intrinsics.cy) / intrinsics.fy * zz, zz],
        -1,
    )
    wfc = np.asarray(world_from_camera, np.float64)
    pw = pc @ wfc[:3, :3].T + wfc[:3, 3]
    v = wfc[:3, 3] - pw
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), TOL.unit_norm_min)
    ldir = np.asarray(light.dominant_direction, np.float64)
    h = ldir + v
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), TOL.unit_norm_min)
    nl = np.maximum(nrm @ ldir, 0)
    nh = np.maximum(np.einsum("ij,ij->i", nrm, h), 0)
    ids = gbuffer.material_id[m]
    mats = [o.material for o in scene.objects]
    ks = np.array([(0, 0, 0)] + [mt.specular for mt in mats], np.float64)[ids]
    sp = np.array([1.0] + [mt.shininess for mt in mats], np.float64)[ids]
    norm = (sp + 8) / (8 * np.pi)
    spec = (
        ks
        * cfg.specular_scale
        * np.asarray(light.dominant_color, np.float64)[None, :]
        * (norm * nh**sp * nl * vis)[:, None]
    )
    lin[m] = (gbuffer.albedo[m] * s + spec).astype(np.float32)


def encode(lin: np.ndarray, exposure: float) -> np.ndarray:
    """Linear (H, W, 3) float32 -> (H, W, 3) uint8 sRGB of exposure x lin."""
    return linear_to_srgb8(lin * np.float32(exposure))


def render_reference(
    camera_color: np.ndarray,
    gbuffer,
    transfer,
    light,
    real_maps,
    intrinsics: Intrinsics,
    world_from_camera: np.ndarray,
    scene,
    cfg: RenderConfig | None = None,
    return_maps: bool = False,
):
    """The whole shading + compositing chain in numpy: (H, W, 3) uint8 sRGB, and with
    `return_maps` also the dict of upsampled maps (real, full, known) like Renderer.shading_maps()."""
    cfg = cfg or RenderConfig()
    light = at_camera_gain(light)
    sh = np.asarray(light.sh, np.float32)
    if transfer is None:  # no samples: shading unknown everywhere
        h, w = camera_color.shape[:2]
        S_real = S_full = np.zeros((h, w, 3), np.float32)
        known = np.zeros((h, w), bool)
    else:
        gr, gf, valid, dpx, dr, df = shade_samples(transfer, sh)
        real_depth = np.asarray(real_maps.depth, np.float32)
        z, nw = visible_surface(gbuffer, real_depth, np.asarray(real_maps.normals, np.float32))
        cfw = np.linalg.inv(np.asarray(world_from_camera, np.float64))
        S_real, S_full, known = upsample(
            gr, gf, valid, transfer.spacing, z, nw, intrinsics, cfw, cfg, dpx, dr, df
        )
    lin = composite_real(camera_color, S_real, S_full, known)
    composite_virtual(lin, gbuffer, S_full, known, light, intrinsics, world_from_camera, scene, cfg)
    out = encode(lin, cfg.exposure)
    if return_maps:
        return out, {"real": S_real, "full": S_full, "known": known}
    return out
