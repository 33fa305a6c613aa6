"""GL test fixtures (pytest plugin listed in tests/conftest.py).

`gl_ctx`: the session's headless EGL moderngl context; skips (by detected capability) when no EGL
context can be made, and asserts ctx.error == "GL_NO_ERROR" before and after each test using it.
Helpers: brute-force radiance transfer (Open3D RaycastingScene), the box-on-floor scene, and
golden-image comparison that writes image / reference / difference on failure.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
_CTX: dict = {}


def _session_context():
    if "ctx" not in _CTX and "error" not in _CTX:
        try:
            from app.render.context import create_context

            _CTX["ctx"] = create_context(headless=True)
        except Exception as e:  # noqa: BLE001 - capability probe: the reason goes into the skip
            _CTX["error"] = f"{type(e).__name__}: {e}"
    return _CTX.get("ctx"), _CTX.get("error")


@pytest.fixture(scope="session")
def gl_session_ctx():
    ctx, err = _session_context()
    if ctx is None:
        pytest.skip(f"no headless EGL OpenGL context: {err}")
    return ctx


@pytest.fixture
def gl_ctx(gl_session_ctx):
    """The shared moderngl context, made current (a Pipeline made by an earlier test has its own
    context, current since it was made), with GL error checks before and after the test."""
    ctx = gl_session_ctx
    ctx.__enter__()
    err = ctx.error
    assert err == "GL_NO_ERROR", f"GL error left by an earlier test: {err}"
    yield ctx
    err = ctx.error
    assert err == "GL_NO_ERROR", f"GL error raised during the test: {err}"


# ---------------------------------------------------------------------- stand-in data types
# (duck typing: the renderer reads only these attributes of core.transfer.sampler / core.light.estimator results)
@dataclass
class Transfer:
    spacing: int
    grid_T_real: np.ndarray
    grid_T_full: np.ndarray
    grid_valid: np.ndarray
    dense_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int32))
    dense_T_real: np.ndarray = field(default_factory=lambda: np.zeros((0, 16), np.float32))
    dense_T_full: np.ndarray = field(default_factory=lambda: np.zeros((0, 16), np.float32))


@dataclass
class Light:
    sh: np.ndarray
    dominant_direction: np.ndarray
    dominant_color: np.ndarray


@dataclass
class RealMaps:
    depth: np.ndarray
    normals: np.ndarray
    points: np.ndarray | None = None
    valid: np.ndarray | None = None


def make_light(direction, radiance=3.0, ambient=0.15) -> Light:
    """A directional light from `direction` (towards the light) plus uniform ambient radiance."""
    from core.light import sh

    L = sh.directional_light(direction, radiance)
    L[0] += ambient * 0.282095 * 4 * np.pi
    return Light(L, sh.dominant_direction(L), sh.dominant_radiance(L))


def grid_pixels(h: int, w: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (y, x) of every grid cell (the TransferResult convention), each (Hg, Wg) int."""
    gy = np.minimum(np.arange(-(-h // n)) * n + n // 2, h - 1)
    gx = np.minimum(np.arange(-(-w // n)) * n + n // 2, w - 1)
    return np.meshgrid(gy, gx, indexing="ij")


def brute_transfer(points, normals, meshes, n_dirs=256, max_len=0.5, offset=1e-3) -> np.ndarray:
    """T_i = (1/pi) sum_k V max(0, n.w_k) Y_i(w_k) 4 pi / N over Fibonacci directions, V = no hit of
    `meshes` [(vertices (V,3) world, triangles (F,3))] within `max_len` metres.
    points, normals : (M, 3) -> (M, 16) float32."""
    import open3d as o3d

    from core.directions import fibonacci_sphere
    from core.light import sh

    d = fibonacci_sphere(n_dirs).astype(np.float32)
    p = np.asarray(points, np.float32)
    nrm = np.asarray(normals, np.float32)
    M = len(p)
    vis = np.ones((M, n_dirs), bool)
    if meshes and M:
        rs = o3d.t.geometry.RaycastingScene()
        for v, f in meshes:
            rs.add_triangles(
                o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32))
            )
        o = np.repeat(p + nrm * offset, n_dirs, 0)
        rays = np.concatenate([o, np.tile(d, (M, 1))], 1).astype(np.float32)
        t = rs.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(M, n_dirs)
        vis = ~(t < max_len)
    cos = np.maximum(nrm @ d.T, 0)
    Y = sh.basis(d)
    return ((vis * cos) @ Y * (4.0 / n_dirs)).astype(np.float32)


@dataclass
class Case:
    """A rendered test set-up: inputs of Renderer.gbuffer / render and of the reference."""

    intr: object
    world_from_camera: np.ndarray
    scene: object
    real: RealMaps
    camera: np.ndarray
    light: Light
    transfer: Transfer | None = None
    extra: dict = field(default_factory=dict)


def floor_scene(w=160, h=120, with_box=True, box_size=0.3, pitch_deg=40.0):
    """Camera 1 m above a real floor (world y = 0, up = -y), pitched down; optional virtual box on
    the floor where the optical axis meets it. Returns (intr, world_from_camera, scene, real maps,
    floor mesh (V, F) world)."""
    from core.frames import Intrinsics
    from core.scene.mesh import Material, VirtualMesh, VirtualScene, box

    intr = Intrinsics(0.9 * w, 0.9 * w, (w - 1) / 2, (h - 1) / 2, w, h)
    th = np.radians(pitch_deg)
    s, c = np.sin(th), np.cos(th)
    wfc = np.eye(4)
    wfc[:3, :3] = np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # columns: camera x, y, z in world
    wfc[:3, 3] = (0, -1.0, 0)
    hit_z = 1.0 / s * c
    fv = np.array([[-4, 0, -2], [4, 0, -2], [4, 0, 8], [-4, 0, 8]], np.float32)
    ff = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    objs = []
    if with_box:
        v, f = box((box_size,) * 3, (0, -box_size / 2, hit_z))
        objs.append(VirtualMesh(v, f, np.eye(4), Material(albedo=(0.7, 0.3, 0.2)), name="box"))
    scene = VirtualScene(objs)
    real = raycast_real(intr, wfc, [(fv, ff)])
    return intr, wfc, scene, real, (fv, ff)


def raycast_real(intr, wfc, meshes) -> RealMaps:
    """Primary-ray depth (camera z) and world normals facing the camera of real meshes."""
    import open3d as o3d

    h, w = intr.height, intr.width
    rs = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        rs.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
    u, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    dc = np.stack([(u - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(u)], -1)
    dw = dc @ wfc[:3, :3].T.astype(np.float32)
    o = np.broadcast_to(wfc[:3, 3].astype(np.float32), dw.shape)
    ans = rs.cast_rays(o3d.core.Tensor(np.ascontiguousarray(np.concatenate([o, dw], -1).reshape(-1, 6))))
    t = ans["t_hit"].numpy().reshape(h, w)
    hit = np.isfinite(t)
    n = ans["primitive_normals"].numpy().reshape(h, w, 3)
    n = np.where((np.einsum("hwc,hwc->hw", n, dw) > 0)[..., None], -n, n)
    depth = np.where(hit, t, 0).astype(np.float32)
    normals = np.where(hit[..., None], n, 0).astype(np.float32)
    points = (o + dw * np.where(hit, t, 0)[..., None]).astype(np.float32)
    return RealMaps(depth, normals, points, hit)


def camera_image(real: RealMaps, light: Light, albedo_fn=None) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image of the real scene: albedo * L.T_unoccluded(n)."""
    from core.frames import linear_to_srgb8
    from core.light import sh

    T = sh.unoccluded_transfer(real.normals.astype(np.float64))
    S = np.maximum(T @ light.sh, 0)
    alb = np.full(real.depth.shape + (3,), 0.5)
    if albedo_fn is not None:
        alb = albedo_fn(real.points)
    return linear_to_srgb8(np.where(real.valid[..., None], alb * S, 0.02))


def checker_albedo(points: np.ndarray) -> np.ndarray:
    """Varied real albedo: a 10 cm checkerboard of two greys on the floor."""
    k = (np.floor(points[..., 0] / 0.1) + np.floor(points[..., 2] / 0.1)) % 2
    return np.where(k[..., None] > 0, 0.55, 0.35) * np.array([1.0, 0.95, 0.85])


def transfer_from_surface(z, normals, points, real_meshes, virtual_meshes, spacing, dense_mask=None,
                          n_dirs=256, max_len=0.5) -> Transfer:
    """Brute-force T_real (real occluders) and T_full (real + virtual) at the grid pixels and at
    the pixels of `dense_mask`, for the visible surface (z (H, W), normals / points (H, W, 3))."""
    h, w = z.shape
    gy, gx = grid_pixels(h, w, spacing)
    valid = z[gy, gx] > 0
    P, N = points[gy, gx].reshape(-1, 3), normals[gy, gx].reshape(-1, 3)
    Tr = brute_transfer(P, N, real_meshes, n_dirs, max_len).reshape(*gy.shape, 16)
    Tf = brute_transfer(P, N, real_meshes + virtual_meshes, n_dirs, max_len).reshape(*gy.shape, 16)
    Tr[~valid] = 0
    Tf[~valid] = 0
    tr = Transfer(spacing, Tr, Tf, valid)
    if dense_mask is not None and dense_mask.any():
        ys, xs = np.nonzero(dense_mask & (z > 0))
        tr.dense_pixels = np.stack([xs, ys], 1).astype(np.int32)
        tr.dense_T_real = brute_transfer(points[ys, xs], normals[ys, xs], real_meshes, n_dirs, max_len)
        tr.dense_T_full = brute_transfer(
            points[ys, xs], normals[ys, xs], real_meshes + virtual_meshes, n_dirs, max_len
        )
    return tr


def edge_pixels(mask: np.ndarray, normals: np.ndarray, material_id: np.ndarray, dilate=1) -> np.ndarray:
    """(H, W) bool: pixels next to a virtual silhouette or a normal / material discontinuity (where
    multisampled edges legitimately differ from a 1-sample reference)."""
    import cv2

    m = mask.astype(np.uint8)
    e = np.zeros(mask.shape, bool)
    for dy, dx in ((0, 1), (1, 0)):
        a = (slice(0, mask.shape[0] - dy), slice(0, mask.shape[1] - dx))
        b = (slice(dy, None), slice(dx, None))
        d = (m[a] != m[b]) | (material_id[a] != material_id[b])
        both = mask[a] & mask[b]
        d |= both & (np.einsum("hwc,hwc->hw", normals[a], normals[b]) < 0.999)
        e[a] |= d
        e[b] |= d
    k = np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8)
    return cv2.dilate(e.astype(np.uint8), k) > 0


def out_dir(name: str) -> Path:
    """Folder where failing image tests write their images (printed in the failure)."""
    base = Path(os.environ.get("PROBELESS_TEST_OUT", tempfile.gettempdir())) / "probeless-render-tests"
    d = base / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def save_triplet(name: str, image: np.ndarray, reference: np.ndarray) -> Path:
    """Write image, reference and amplified difference PNGs; returns the folder."""
    import cv2

    d = out_dir(name)
    diff = np.clip(np.abs(image.astype(int) - reference.astype(int)) * 8, 0, 255).astype(np.uint8)
    for stem, im in (("image", image), ("reference", reference), ("diff_x8", diff)):
        cv2.imwrite(str(d / f"{stem}.png"), np.ascontiguousarray(im[..., ::-1]))
    return d


def assert_images_close(name, image, reference, level=2, fraction=0.99, exclude=None, max_level=None):
    """At least `fraction` of the (non-excluded) pixels within `level` 8-bit levels in every
    channel, and all within `max_level` when given; on failure write the images and name them."""
    diff = np.abs(image.astype(int) - reference.astype(int)).max(-1)
    sel = np.ones(diff.shape, bool) if exclude is None else ~exclude
    ok = (diff[sel] <= level).mean()
    worst = int(diff[sel].max()) if sel.any() else 0
    if ok < fraction or (max_level is not None and worst > max_level):
        d = save_triplet(name, image, reference)
        pytest.fail(
            f"{name}: {ok:.4f} of pixels within {level}/255 (need {fraction}); worst {worst}/255; "
            f"image, reference and diff written to {d}"
        )


def check_golden(name: str, image: np.ndarray, level=2, fraction=0.99):
    """Compare with tests/golden/<name>.png; PROBELESS_UPDATE_GOLDEN=1 (re)writes it."""
    import cv2

    path = GOLDEN_DIR / f"{name}.png"
    if os.environ.get("PROBELESS_UPDATE_GOLDEN") == "1":
        GOLDEN_DIR.mkdir(exist_ok=True)
        cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1]))
    if not path.is_file():
        d = save_triplet(name, image, np.zeros_like(image))
        pytest.fail(f"golden image {path} missing (set PROBELESS_UPDATE_GOLDEN=1); image in {d}")
    ref = cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1]
    assert ref.shape == image.shape, f"golden {path} is {ref.shape}, image {image.shape}"
    assert_images_close(f"golden_{name}", image, ref, level, fraction)


def visible_surface_case(intr, wfc, scene, real: RealMaps):
    """Visible surface per pixel (virtual by primary rays, else real): z, normals, points (world),
    virtual mask."""
    from core.frames import backproject, transform_points
    from core.scene.mesh import raycast_virtual_buffers

    vd, vn, vm, _ = raycast_virtual_buffers(scene, intr, wfc, real.depth)
    z = np.where(vm, vd, real.depth).astype(np.float32)
    n = np.where(vm[..., None], vn, real.normals).astype(np.float32)
    pts = transform_points(wfc.astype(np.float32), backproject(z, intr))
    return z, n, pts, vm


def build_box_case(w=160, h=120, spacing=4, dense=True, light_dir=(0, -1, 0)) -> Case:
    """Virtual box on a real (checkered) floor under a light from above, with brute-force
    transfer at the grid (and dense samples around the box silhouette)."""
    import cv2

    intr, wfc, scene, real, floor = floor_scene(w, h)
    light = make_light(light_dir, radiance=3.0, ambient=0.15)
    cam = camera_image(real, light, checker_albedo)
    z, n, pts, vm = visible_surface_case(intr, wfc, scene, real)
    dmask = None
    if dense:
        k = np.ones((7, 7), np.uint8)
        m8 = vm.astype(np.uint8)
        dmask = (cv2.dilate(m8, k) - cv2.erode(m8, k)) > 0
    virt = [(o.world_vertices(), o.triangles) for o in scene.objects]
    tr = transfer_from_surface(z, n, pts, [floor], virt, spacing, dmask)
    return Case(intr, wfc, scene, real, cam, light, tr, {"floor": floor, "virtual_mask": vm, "points": pts})


@pytest.fixture(scope="session")
def box_case() -> Case:
    return build_box_case()
