"""The page `probeless export-web` writes: one catalogue piece lit by an estimated light in
three.js, and the project's own render of the same view (reference.png) to compare with.

Frames. The page works in three.js axes (core.light.export.engine_from_world(up, "right"): +y = up,
the floor's normal when known). The piece's object frame (core.scene.catalogue: x right, y up,
z forward, origin at the footprint's centre on the floor) is used as three.js coordinates
unchanged, so in the world the piece stands at the origin with world_from_object = Mᵀ, and the
three.js camera (looking down its -z, +y up) is the OpenCV camera diag(1, -1, -1) of it.

Light on the page: the LightProbe gets the engines' SH (`export.engine_sh`, `to_threejs`), so a
Lambert surface gets albedo E(n)/π, what the project's renderer gives a virtual surface without
occlusion (app.render.reference.composite_virtual, closed-form transfer). The background is the
non-negative environment map (core.light.envmap.radiance_equirect). The dominant light casts the
shadow: a DirectionalLight of intensity 0 (its light is already in the probe) whose shadow map a
ShadowMaterial floor shows at opacity = the share of the floor's irradiance that the dominant light
gives (`shadow_opacity`). The project's Blinn-Phong highlight from the dominant light
(app.render.reference.composite_virtual) is added to three.js's Lambert shader
(`onBeforeCompile`); the piece does not shadow itself (docs/LIMITATIONS.md).
"""

from __future__ import annotations

import base64
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from app.render.context import create_context
from app.render.renderer import Renderer
from app.web import vendor
from core import images
from core.config import RenderConfig
from core.frames import Intrinsics, linear_to_srgb8
from core.light import envmap
from core.light import export as sh_export
from core.light import sh as shm
from core.scene.catalogue import CATALOGUE
from core.scene.mesh import VirtualMesh, VirtualScene, vertex_normals

HERE = Path(__file__).parent
#: the page's files besides the vendored three.js.
PAGE_FILES = ("index.html", "probeless-page.js", "probeless-light.js", "reference.png", "reference_mask.png")
#: environment map on the page, pixels (width x width / 2).
ENV_WIDTH = 256
#: vertical field of view of the page's camera, degrees.
FOV_Y_DEG = 45.0


@dataclass
class View:
    """The page's camera in three.js axes and the same camera for the project's renderer."""

    position: np.ndarray  # (3,) three.js
    target: np.ndarray  # (3,) three.js
    intrinsics: Intrinsics
    world_from_camera: np.ndarray  # (4, 4) OpenCV camera in the world


def piece_mesh(name: str):
    """(vertices (V, 3) float32, triangles (F, 3) int32, normals (V, 3) float32, Material) of a
    catalogue piece; KeyError naming the choices."""
    if name not in CATALOGUE:
        raise KeyError(f"unknown piece {name!r}; choose one of {', '.join(CATALOGUE)}")
    make, mat = CATALOGUE[name]
    v, t = make()
    return v, t, vertex_normals(v, t), mat


def camera_azimuth(direction_three: np.ndarray) -> float:
    """The page camera's azimuth about +y (degrees, 0 = looking from +z, the piece's front, 90 = from
    +x): of the front views -60..60, the one that sees the shadow best, i.e. whose horizontal
    direction c makes |s x c| + 0.5 s.c largest for the shadow's horizontal direction s (away from
    the light): beside the piece or towards the camera, not hidden behind it. 35 (front right) for
    a light (nearly) straight above."""
    d = np.asarray(direction_three, np.float64)
    h = np.hypot(d[0], d[2])
    if h < 0.2:
        return 35.0
    sx, sz = -d[0] / h, -d[2] / h

    def score(az):
        cx, cz = np.sin(np.radians(az)), np.cos(np.radians(az))
        return abs(sx * cz - sz * cx) + 0.5 * (sx * cx + sz * cz) - 1e-3 * abs(az - 35.0)

    return float(max(np.arange(-60.0, 61.0, 5.0), key=score))


def make_view(vertices: np.ndarray, M: np.ndarray, width: int, height: int,
              azimuth_deg: float = 35.0, elevation_deg: float = 22.0) -> View:
    """A camera looking at the piece from azimuth_deg about +y (0: from +z) and elevation_deg
    above, the whole piece in view. M : (3, 3) engine_from_world (three.js axes)."""
    lo, hi = vertices.min(0), vertices.max(0)
    target = np.array([0.0, 0.45 * hi[1], 0.0])
    radius = float(np.linalg.norm(hi - lo)) / 2
    fov = np.radians(FOV_Y_DEG)
    dist = 1.25 * radius / np.tan(fov / 2) * max(1.0, height / width)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    pos = target + dist * np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    z = (pos - target) / np.linalg.norm(pos - target)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    three_from_cam = np.stack([x, -y, -z], axis=1)  # OpenCV camera axes in three.js coordinates
    wfc = np.eye(4)
    wfc[:3, :3] = M.T @ three_from_cam
    wfc[:3, 3] = M.T @ pos
    f = (height / 2) / np.tan(fov / 2)
    intr = Intrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)
    return View(pos, target, intr, wfc)


def shadow_opacity(l: np.ndarray, direction: np.ndarray, radiance: np.ndarray,
                   up: np.ndarray) -> float:
    """Share (luminance) of the floor's irradiance E(up) that the dominant light (world direction,
    per-channel radiance as core.light.sh.dominant_radiance) gives: the darkening of its shadow,
    in [0, 0.95]; 0 when the light is below the floor's horizon."""
    e_floor = np.pi * (shm.unoccluded_transfer(np.asarray(up, np.float64)) @ l) @ shm.LUMINANCE
    e_dom = float(np.asarray(radiance) @ shm.LUMINANCE) * max(0.0, float(np.dot(direction, up)))
    if e_floor <= 0:
        return 0.0
    return float(np.clip(e_dom / e_floor, 0.0, 0.95))


def _half_rgba(img: np.ndarray) -> str:
    """(H, W, 3) float -> base64 of RGBA float16, rows from the bottom (a DataTexture's v = 0)."""
    h, w = img.shape[:2]
    rgba = np.ones((h, w, 4), np.float16)
    rgba[..., :3] = np.minimum(img[::-1], 65000).astype(np.float16)
    return base64.b64encode(rgba.tobytes()).decode("ascii")


def page_data(l, dominant_direction, dominant_color, up, piece: str, view: View, source: str) -> dict:
    """The JSON the page script reads (window.PROBELESS)."""
    M = sh_export.engine_from_world(up, "right")
    v, t, n, mat = piece_mesh(piece)
    d = np.asarray(dominant_direction, np.float64)
    env = envmap.radiance_equirect(l, ENV_WIDTH, ENV_WIDTH // 2, up)
    le, t_win = sh_export.engine_sh(l)
    return {
        "source": source,
        "world": envmap.WORLD,
        "up": np.asarray(up, float).tolist(),
        "sh9": sh_export.to_threejs(le, up).round(7).tolist(),
        "sh_window_t": t_win,
        "env": {"width": ENV_WIDTH, "height": ENV_WIDTH // 2, "half_rgba_base64": _half_rgba(env)},
        "dominant": {"direction": (M @ d).round(7).tolist(),
                     "color": np.asarray(dominant_color, float).round(7).tolist(),
                     "shadow_opacity": round(shadow_opacity(l, d, dominant_color, up), 4)},
        "piece": {"name": piece, "positions": v.reshape(-1).round(6).tolist(),
                  "normals": n.reshape(-1).round(6).tolist(), "indices": t.reshape(-1).tolist(),
                  "albedo": list(mat.albedo),
                  "specular": {"colour": list(mat.specular), "shininess": float(mat.shininess),
                               "scale": float(RenderConfig().specular_scale)},
                  "radius": float(np.linalg.norm(v.max(0) - v.min(0)) / 2)},
        "camera": {"position": view.position.round(7).tolist(), "target": view.target.round(7).tolist(),
                   "fov_y_deg": FOV_Y_DEG},
    }


def background(l, view: View) -> np.ndarray:
    """(H, W, 3) uint8 sRGB: the non-negative environment map of light l (16, 3) seen through the
    view's camera (`envmap.radiance_sh` evaluated along each pixel's ray, in world axes)."""
    intr = view.intrinsics
    ys, xs = np.mgrid[0 : intr.height, 0 : intr.width]
    rays = np.stack([(xs - intr.cx) / intr.fx, (ys - intr.cy) / intr.fy, np.ones_like(xs, float)], -1)
    rays = rays @ view.world_from_camera[:3, :3].T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    return linear_to_srgb8(np.clip(shm.evaluate(envmap.radiance_sh(l)[0], rays), 0, None))


def reference_render(l, dominant_direction, dominant_color, up, piece: str, view: View,
                     ctx=None) -> tuple[np.ndarray, np.ndarray]:
    """The project's own render (app.render.Renderer, headless EGL) of the piece from the page's
    view under the light, no samples (so the closed-form unoccluded shading), over the environment
    map as background: ((H, W, 3) uint8 sRGB, (H, W) bool piece mask)."""
    M = sh_export.engine_from_world(up, "right")
    v, t, n, mat = piece_mesh(piece)
    wfo = np.eye(4)
    wfo[:3, :3] = M.T
    scene = VirtualScene([VirtualMesh(v, t, wfo, mat, normals=n, name=piece)])
    intr = view.intrinsics
    W, H = intr.width, intr.height
    bg = background(l, view)
    own = ctx is None
    ctx = ctx or create_context(headless=True)
    try:
        r = Renderer(ctx, W, H, RenderConfig())
        gb = r.gbuffer(scene, intr, view.world_from_camera, np.zeros((H, W), np.float32))
        light = SimpleNamespace(sh=np.asarray(l, np.float64), dominant_direction=np.asarray(dominant_direction),
                                dominant_color=np.asarray(dominant_color), gain=1.0)
        img = r.render(bg, gb, None, light, SimpleNamespace(normals=np.zeros((H, W, 3), np.float32)))
        mask = np.asarray(gb.mask, bool).copy()
        r.release()
    finally:
        if own:
            ctx.release()
    return img, mask


def write_page(out_dir, l, dominant_direction, dominant_color, up, piece: str = "sofa",
               size=(640, 480), source: str = "", three_root=None, ctx=None,
               azimuth_deg: float | None = None) -> list[Path]:
    """The page into out_dir: index.html, probeless-page.js, probeless-light.js (the data),
    three/three.js + LICENSE (the vendored three.js as one classic script), reference.png (the
    project's render of the page's first view at `size`) and reference_mask.png (its piece pixels).
    azimuth_deg : the first view's azimuth (default `camera_azimuth`: the shadow in view).
    Returns the paths. The page needs no network: open index.html."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    l = np.asarray(l, np.float64)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    v = piece_mesh(piece)[0]
    M = sh_export.engine_from_world(up, "right")
    if azimuth_deg is None:
        azimuth_deg = camera_azimuth(M @ np.asarray(dominant_direction, float))
    view = make_view(v, M, *size, azimuth_deg=azimuth_deg)
    files = vendor.write_bundle(out, three_root)
    shutil.copyfile(HERE / "index.html", out / "index.html")
    shutil.copyfile(HERE / "page.js", out / "probeless-page.js")
    data = page_data(l, dominant_direction, dominant_color, up, piece, view, source)
    (out / "probeless-light.js").write_text("window.PROBELESS = " + json.dumps(data) + ";\n")
    img, mask = reference_render(l, dominant_direction, dominant_color, up, piece, view, ctx)
    images.write_png(out / "reference.png", img)
    images.write_png(out / "reference_mask.png", (mask[..., None] * np.uint8(255)).repeat(3, -1))
    return [out / "index.html", out / "probeless-page.js", out / "probeless-light.js", *files,
            out / "reference.png", out / "reference_mask.png"]
