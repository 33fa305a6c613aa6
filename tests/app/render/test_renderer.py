"""Renderer tests (headless EGL): projection convention, G-buffer, differential shadows, identity,
occlusion by real geometry, edge-aware upsampling, highlights, GLSL == numpy reference, golden."""

from __future__ import annotations

import numpy as np
import pytest

from app.render import GBuffer, Renderer, projection_matrix
from app.render.reference import render_reference
from app.render.renderer import _View
from core.config import RenderConfig
from core.frames import Intrinsics, project, transform_points
from core.light import sh
from core.scene.mesh import Material, VirtualMesh, VirtualScene, box, raycast_virtual_buffers
from tests.fixtures_gl import (
    RealMaps,
    Transfer,
    assert_images_close,
    build_box_case,
    check_golden,
    edge_pixels,
    grid_pixels,
    make_light,
    visible_surface_case,
)

W, H = 160, 120


@pytest.fixture
def renderer(gl_ctx):
    r = Renderer(gl_ctx, W, H, RenderConfig())
    yield r
    r.release()


def lum(img):
    return (img.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722]))


# ---------------------------------------------------------------------- projection convention
def test_projection_lands_on_core_pixel(renderer, rng):
    """A tiny square (+-0.2 px) around a 3D point covers exactly the pixel core.frames.project puts
    the point on (pixel centres at integer coordinates)."""
    intr = Intrinsics(150.0, 140.0, 81.3, 57.8, W, H)
    wfc = np.eye(4)
    wfc[:3, 3] = (0.1, -0.05, 0.2)
    objs, want = [], []
    for k in range(12):
        u = rng.integers(5, W - 5) + rng.uniform(-0.15, 0.15)
        v = rng.integers(5, H - 5) + rng.uniform(-0.15, 0.15)
        z = rng.uniform(0.5, 3.0)
        pc = np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])
        pw = transform_points(wfc, pc)
        uv, _ = project(transform_points(np.linalg.inv(wfc), pw), intr)
        assert np.allclose(uv, (u, v))
        s = 0.2 * z / intr.fx  # 0.2 px half-size at depth z
        quad = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]) + pc
        objs.append(VirtualMesh(transform_points(wfc, quad), [[0, 1, 2], [0, 2, 3]], np.eye(4), name=f"q{k}"))
        want.append((int(round(v)), int(round(u)), k + 1))
    gb = renderer.gbuffer(VirtualScene(objs), intr, wfc, np.zeros((H, W), np.float32))
    assert gb.mask.sum() == len(objs)
    for y, x, mid in want:
        assert gb.mask[y, x] and gb.material_id[y, x] == mid, (y, x)


def test_gbuffer_depth_of_a_plane_at_pixel_centres(renderer):
    """G-buffer depth of a slanted plane equals the ray-plane intersection through each pixel
    centre (x - cx)/fx, (y - cy)/fy."""
    intr = Intrinsics(130.0, 130.0, 79.5, 59.5, W, H)
    n = np.array([0.3, -0.4, -1.0])
    n /= np.linalg.norm(n)
    c = np.array([0.0, 0.0, 2.0])
    a = np.cross(n, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    quad = np.array([c + 5 * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    scene = VirtualScene([VirtualMesh(quad, [[0, 1, 2], [0, 2, 3]])])
    gb = renderer.gbuffer(scene, intr, np.eye(4), np.zeros((H, W), np.float32))
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    z = (n @ c) / (d @ n)
    assert gb.mask.all()
    assert np.abs(gb.depth - z).max() < 1e-4  # metres; float32 interpolation
    assert np.allclose(np.abs(gb.normals @ n), 1, atol=1e-5)
    assert (gb.normals @ n < 0).all() == (n @ -c > 0) or (gb.normals @ (-c) > 0).all()


def test_projection_matrix_matches_core_project():
    intr = Intrinsics(500.0, 480.0, 319.5, 239.5, 640, 480)
    P = projection_matrix(intr)
    pc = np.array([[0.1, -0.2, 1.5], [-0.4, 0.3, 2.5]])
    clip = np.c_[pc, np.ones(2)] @ P.T
    ndc = clip[:, :2] / clip[:, 3:]
    win = (ndc + 1) / 2 * np.array([640, 480])  # framebuffer coordinates, pixel i spans [i, i+1]
    uv, _ = project(pc, intr)
    assert np.allclose(win - 0.5, uv)


def test_gbuffer_matches_primary_rays(renderer, box_case):
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    d, n, m, mid = raycast_virtual_buffers(c.scene, c.intr, c.world_from_camera, c.real.depth)
    e = edge_pixels(m, n, mid)
    assert (gb.mask != m)[~e].sum() == 0
    both = gb.mask & m & ~e
    assert np.abs(gb.depth[both] - d[both]).max() < 1e-3
    assert (np.einsum("ij,ij->i", gb.normals[both], n[both]) > 0.999).all()
    assert (gb.material_id[both] == 1).all() and (gb.material_id[~gb.mask] == 0).all()
    assert np.allclose(gb.albedo[both], (0.7, 0.3, 0.2), atol=1e-6)
    assert gb.depth.dtype == np.float32 and gb.material_id.dtype == np.int32


# ---------------------------------------------------------------------- differential rendering
def test_box_darkens_the_floor_beside_and_under_it(renderer, box_case):
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = renderer.render(c.camera, gb, c.transfer, c.light, c.real)
    floor = ~gb.mask & c.real.valid
    pts = c.real.points
    # horizontal distance of floor points from the box footprint (box centred at x=0, z=hit_z)
    bz = c.scene.objects[0].vertices[:, 2].mean()
    dx = np.maximum(np.abs(pts[..., 0]) - 0.15, 0)
    dz = np.maximum(np.abs(pts[..., 2] - bz) - 0.15, 0)
    dist = np.hypot(dx, dz)
    ratio = (lum(out) + 1) / (lum(c.camera) + 1)
    near = floor & (dist < 0.04)
    mid = floor & (dist > 0.1) & (dist < 0.2)
    far = floor & (dist > 0.6)
    assert near.sum() > 50 and far.sum() > 1000
    assert ratio[near].mean() < 0.9, ratio[near].mean()  # contact shadow (brute force: ~0.82)
    assert ratio[near].mean() < ratio[mid].mean() < 1.0  # softer further away
    diff_far = np.abs(out.astype(int) - c.camera.astype(int)).max(-1)[far]
    assert diff_far.max() <= 1  # beyond the rays' reach nothing changes


def test_no_virtual_object_is_identity(renderer, box_case):
    c = box_case
    tr = Transfer(c.transfer.spacing, c.transfer.grid_T_real, c.transfer.grid_T_real.copy(), c.transfer.grid_valid)
    for scene in (VirtualScene([]), None):
        gb = renderer.gbuffer(scene, c.intr, c.world_from_camera, c.real.depth)
        assert not gb.mask.any()
        out = renderer.render(c.camera, gb, tr, c.light, c.real)
        assert np.abs(out.astype(int) - c.camera.astype(int)).max() <= 1
    hidden = VirtualScene([VirtualMesh(*box((0.3, 0.3, 0.3), (0, -0.15, 1.2)), visible=False)])
    gb = renderer.gbuffer(hidden, c.intr, c.world_from_camera, c.real.depth)
    out = renderer.render(c.camera, gb, tr, c.light, c.real)
    assert not gb.mask.any() and np.abs(out.astype(int) - c.camera.astype(int)).max() <= 1


def test_real_wall_in_front_hides_the_virtual_object(renderer, box_case):
    """Real depth: a wall at 0.8 m over the left half; the box (about 1.5 m away) vanishes there
    and the output there is the camera image."""
    c = box_case
    depth = c.real.depth.copy()
    depth[:, : W // 2] = 0.8
    real = RealMaps(depth, c.real.normals, c.real.points, c.real.valid)
    gb_free = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, depth)
    assert gb_free.mask[:, : W // 2].sum() > 100  # the box does reach into the left half
    assert not gb.mask[:, : W // 2].any()
    assert (gb.mask[:, W // 2 + 1:] == gb_free.mask[:, W // 2 + 1:]).all()
    tr = Transfer(c.transfer.spacing, c.transfer.grid_T_real, c.transfer.grid_T_real.copy(), c.transfer.grid_valid)
    out = renderer.render(c.camera, gb, tr, c.light, real)
    left = np.abs(out.astype(int) - c.camera.astype(int))[:, : W // 2 - 1]
    assert left.max() <= 1
    assert np.abs(out.astype(int) - c.camera.astype(int))[gb.mask].max() > 20  # box drawn on the right


def _step_edge_inputs(n=8):
    """Real scene: fronto-parallel wall at 1 m (left half) and 3 m (right half); shading ratio 1 on
    the left and 0.2 on the right."""
    intr = Intrinsics(140.0, 140.0, 79.5, 59.5, W, H)
    depth = np.where(np.arange(W)[None, :] < W // 2, 1.0, 3.0).astype(np.float32).repeat(H, 0)
    normals = np.broadcast_to(np.array([0, 0, -1], np.float32), (H, W, 3)).copy()
    gy, gx = grid_pixels(H, W, n)
    T = np.broadcast_to(sh.unoccluded_transfer(np.array([0, 0, -1.0])).astype(np.float32), gy.shape + (16,))
    factor = np.where(gx < W // 2, 1.0, 0.2).astype(np.float32)[..., None]
    tr = Transfer(n, T.copy(), (T * factor).astype(np.float32), np.ones(gy.shape, bool))
    real = RealMaps(depth, normals, None, depth > 0)
    return intr, real, tr


@pytest.mark.parametrize("spacing", [4, 8])
def test_upsampling_does_not_leak_across_a_depth_edge(gl_ctx, spacing):
    intr, real, tr = _step_edge_inputs(spacing)
    light = make_light((0, 0, -1))
    cam = np.full((H, W, 3), 140, np.uint8)
    r = Renderer(gl_ctx, W, H, RenderConfig(msaa=0))
    gb = r.gbuffer(None, intr, np.eye(4), real.depth)
    out = r.render(cam, gb, tr, light, real)
    maps = r.shading_maps()
    assert maps["known"].all()
    q = maps["full"].mean(-1) / maps["real"].mean(-1)
    assert np.abs(q[:, : W // 2] - 1.0).max() < 1e-4
    assert np.abs(q[:, W // 2:] - 0.2).max() < 1e-4
    assert (out[:, : W // 2] == cam[:, : W // 2]).all()
    # control: without the depth term the step leaks (the test can fail)
    r2 = Renderer(gl_ctx, W, H, RenderConfig(msaa=0, upsample_depth_sigma=1e3))
    gb2 = r2.gbuffer(None, intr, np.eye(4), real.depth)
    r2.render(cam, gb2, tr, light, real)
    m2 = r2.shading_maps()
    q2 = m2["full"].mean(-1) / m2["real"].mean(-1)
    assert np.abs(q2[:, W // 2 - 2] - 1.0).max() > 0.05
    r.release()
    r2.release()


def test_dense_samples_win(gl_ctx, box_case):
    c = box_case
    r = Renderer(gl_ctx, W, H, RenderConfig(msaa=0))
    gb = r.gbuffer(None, c.intr, c.world_from_camera, c.real.depth)
    Tg = c.transfer.grid_T_real
    px = np.array([[10, 100], [77, 90], [150, 110]], np.int32)
    dT = np.tile(Tg[0, 0][None], (3, 1)).astype(np.float32)
    tr = Transfer(c.transfer.spacing, Tg, Tg.copy(), c.transfer.grid_valid, px, dT, dT * 0.25)
    out = r.render(c.camera, gb, tr, c.light, c.real)
    maps = r.shading_maps()
    want = dT @ c.light.sh.astype(np.float32)
    got = maps["full"][px[:, 1], px[:, 0]]
    assert np.allclose(got, 0.25 * want, rtol=1e-5)
    ratio = lum(out[px[:, 1], px[:, 0]]) / lum(c.camera[px[:, 1], px[:, 0]])
    assert (ratio < 0.6).all()  # 0.25 in linear is about 0.53 in sRGB
    r.release()


def _sphere_scene(light_dir):
    import open3d as o3d

    s = o3d.geometry.TriangleMesh.create_sphere(radius=0.3, resolution=48)
    s.compute_vertex_normals()
    mat = Material(albedo=(0.05, 0.05, 0.05), specular=(0.1, 0.1, 0.1), shininess=80.0)
    pose = np.eye(4)
    pose[:3, 3] = (0, 0, 1.5)
    sphere = VirtualMesh(np.asarray(s.vertices), np.asarray(s.triangles), pose, mat,
                         normals=np.asarray(s.vertex_normals), name="sphere")
    v, f = box((0.2, 0.2, 0.2), (0.55, 0.25, 1.6))
    uvs = np.tile(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32), (6, 1))
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[(np.arange(8)[:, None] + np.arange(8)[None]) % 2 == 0] = (230, 200, 40)
    tex[(np.arange(8)[:, None] + np.arange(8)[None]) % 2 == 1] = (30, 60, 200)
    cube = VirtualMesh(v, f, np.eye(4), Material(albedo=(1, 1, 1), texture=tex), uvs=uvs, name="cube")
    scene = VirtualScene([sphere, cube])
    intr = Intrinsics(150.0, 150.0, 79.5, 59.5, W, H)
    wall = np.full((H, W), 3.0, np.float32)
    real = RealMaps(wall, np.broadcast_to(np.array([0, 0, -1], np.float32), (H, W, 3)).copy(), None, wall > 0)
    light = make_light(light_dir, radiance=3.0, ambient=0.1)
    return intr, scene, real, light


def _unoccluded_case(intr, scene, real, n=4):
    z, nrm, pts, vm = visible_surface_case(intr, np.eye(4), scene, real)
    gy, gx = grid_pixels(H, W, n)
    T = sh.unoccluded_transfer(nrm[gy, gx].astype(np.float64)).astype(np.float32)
    return Transfer(n, T, T.copy(), z[gy, gx] > 0)


def _predicted_highlight(light_dir, intr, c=np.array([0, 0, 1.5]), r=0.3):
    l = np.asarray(light_dir, float)
    l /= np.linalg.norm(l)
    p = c - np.array([0, 0, r])
    for _ in range(20):  # fixed point: normal = half vector at p
        v = -p / np.linalg.norm(p)
        h = (l + v) / np.linalg.norm(l + v)
        p = c + r * h
    uv, _ = project(p, intr)
    return uv


def _highlight_pixel(renderer, matte, light_dir):
    """(x, y) of the brightest specular-only pixel on the sphere (render minus matte render)."""
    intr, scene, real, light = _sphere_scene(light_dir)
    tr = _unoccluded_case(intr, scene, real)
    cam = np.full((H, W, 3), 100, np.uint8)
    outs = []
    for r in (renderer, matte):
        gb = r.gbuffer(scene, intr, np.eye(4), real.depth)
        outs.append(r.render(cam, gb, tr, light, real))
    spec = lum(outs[0]) - lum(outs[1])
    assert spec.max() < 250  # not saturated, so the maximum is well defined
    L = np.where(gb.material_id == 1, spec, -1)
    y, x = np.unravel_index(np.argmax(L), L.shape)
    return x, y, intr, light


@pytest.fixture
def matte(gl_ctx):
    r = Renderer(gl_ctx, W, H, RenderConfig(specular_scale=0.0))
    yield r
    r.release()


@pytest.mark.parametrize("light_dir", [(-1, -1, -1), (1, -1, -1), (0.3, 1.0, -1.5)])
def test_highlight_follows_the_dominant_light(renderer, matte, light_dir):
    x, y, intr, light = _highlight_pixel(renderer, matte, light_dir)
    assert np.allclose(light.dominant_direction, np.array(light_dir) / np.linalg.norm(light_dir), atol=1e-6)
    u, v = _predicted_highlight(light_dir, intr)
    assert np.hypot(x - u, y - v) <= 2.5, ((x, y), (u, v))


def test_highlight_moves_left_to_right(renderer, matte):
    xs = [_highlight_pixel(renderer, matte, d)[0] for d in ((-1, -0.5, -1), (1, -0.5, -1))]
    assert xs[0] < W / 2 - 5 < W / 2 + 5 < xs[1]


# ---------------------------------------------------------------------- GLSL vs numpy reference
@pytest.mark.parametrize("msaa", [0, 4])
def test_glsl_matches_numpy_reference_box(gl_ctx, box_case, msaa):
    c = box_case
    cfg = RenderConfig(msaa=msaa, exposure=1.3)
    r = Renderer(gl_ctx, W, H, cfg)
    gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = r.render(c.camera, gb, c.transfer, c.light, c.real)
    ref, maps = render_reference(c.camera, gb, c.transfer, c.light, c.real, c.intr,
                                 c.world_from_camera, c.scene, cfg, return_maps=True)
    gl_maps = r.shading_maps()
    assert (gl_maps["known"] == maps["known"]).all()
    k = maps["known"]
    assert np.abs(gl_maps["full"][k] - maps["full"][k]).max() < 1e-4
    assert np.abs(gl_maps["real"][k] - maps["real"][k]).max() < 1e-4
    e = edge_pixels(gb.mask, gb.normals, gb.material_id) if msaa else None
    # tolerance: <= 2/255 on 99 % of (non-edge) pixels, none worse than 4/255
    assert_images_close(f"reference_box_msaa{msaa}", out, ref, level=2, fraction=0.99, exclude=e, max_level=4)
    r.release()


def test_glsl_matches_numpy_reference_at_a_camera_gain(gl_ctx, box_case):
    """Both apply the frame's camera gain to the virtual radiance the same way."""
    from types import SimpleNamespace

    c = box_case
    cfg = RenderConfig(msaa=0)
    L = SimpleNamespace(sh=c.light.sh, dominant_direction=c.light.dominant_direction,
                        dominant_color=c.light.dominant_color, gain=0.6)
    r = Renderer(gl_ctx, W, H, cfg)
    gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = r.render(c.camera, gb, c.transfer, L, c.real)
    ref = render_reference(c.camera, gb, c.transfer, L, c.real, c.intr, c.world_from_camera,
                           c.scene, cfg)
    assert_images_close("reference_box_gain", out, ref, level=2, fraction=0.99, max_level=4)
    r.release()


def test_glsl_matches_numpy_reference_specular_textured(renderer):
    intr, scene, real, light = _sphere_scene((-1, -1, -1))
    tr = _unoccluded_case(intr, scene, real)
    cam = np.full((H, W, 3), 100, np.uint8)
    gb = renderer.gbuffer(scene, intr, np.eye(4), real.depth)
    assert set(np.unique(gb.material_id)) == {0, 1, 2}
    out = renderer.render(cam, gb, tr, light, real)
    ref = render_reference(cam, gb, tr, light, real, intr, np.eye(4), scene, renderer.cfg)
    e = edge_pixels(gb.mask, gb.normals, gb.material_id)
    # texture texel edges are edges too (bilinear filtering at MSAA sample positions)
    alb = gb.albedo
    te = np.zeros_like(e)
    te[:, 1:] |= np.abs(alb[:, 1:] - alb[:, :-1]).max(-1) > 0.05
    te[1:] |= np.abs(alb[1:] - alb[:-1]).max(-1) > 0.05
    assert_images_close("reference_sphere", out, ref, level=2, fraction=0.99, exclude=e | te, max_level=6)


# ---------------------------------------------------------------------- images, AA, display
def test_golden_box_on_floor(renderer, box_case):
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = renderer.render(c.camera, gb, c.transfer, c.light, c.real)
    check_golden("box_on_floor", out)


def test_a_frame_without_virtual_content_skips_multisampling_bitwise(gl_ctx, box_case):
    """With nothing virtual in view the composite goes straight into the resolved image: the
    same bytes as the multisampled path and as a renderer without MSAA, with no resolve."""
    c = box_case
    tr = Transfer(c.transfer.spacing, c.transfer.grid_T_real, c.transfer.grid_T_real.copy(), c.transfer.grid_valid)
    outs = {}
    for msaa in (0, 4):
        r = Renderer(gl_ctx, W, H, RenderConfig(msaa=msaa))
        gb = r.gbuffer(VirtualScene([]), c.intr, c.world_from_camera, c.real.depth)
        outs[msaa] = r.render(c.camera, gb, tr, c.light, c.real)
        if msaa:
            resolves = []
            real_draw = r.programs.draw_fullscreen
            r.programs.draw_fullscreen = lambda p, _n=resolves, _f=real_draw: (
                _n.append(1) if p.name == "resolve" else None) or _f(p)
            try:
                assert np.array_equal(r.render(c.camera, gb, tr, c.light, c.real), outs[msaa])
                assert resolves == []
                r._composite_real((0, 0, W, H))  # the multisampled path, forced
                r._composite_virtual(r._view, c.light, np.ascontiguousarray(c.light.sh).tobytes())
                r._encode((0, 0, W, H))
                assert resolves == [1] and np.array_equal(r._read_back(), outs[msaa])
            finally:
                r.programs.draw_fullscreen = real_draw
        r.release()
    assert np.array_equal(outs[0], outs[4])


def test_msaa_smooths_virtual_edges(gl_ctx, box_case):
    c = box_case
    tr = Transfer(c.transfer.spacing, c.transfer.grid_T_real, c.transfer.grid_T_real.copy(), c.transfer.grid_valid)
    levels = {}
    for msaa in (0, 4):
        r = Renderer(gl_ctx, W, H, RenderConfig(msaa=msaa))
        gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
        cam = np.zeros((H, W, 3), np.uint8)
        out = r.render(cam, gb, tr, c.light, c.real)
        ring = edge_pixels(gb.mask, gb.normals, gb.material_id, dilate=0) & ~gb.mask
        levels[msaa] = (out[ring].max(-1) > 0).mean()  # black background pixels touched by the box
        r.release()
    assert levels[0] == 0.0
    assert levels[4] > 0.15  # measured 0.24 (edges nearly aligned with pixel rows touch no sample)


def test_present_draws_flipped_into_a_target(gl_ctx, renderer, box_case):
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = renderer.render(c.camera, gb, c.transfer, c.light, c.real)
    tex = gl_ctx.texture((W, H), 4)
    fbo = gl_ctx.framebuffer([tex])
    renderer.present(fbo)
    img = np.frombuffer(fbo.read(components=3, alignment=1), np.uint8).reshape(H, W, 3)
    assert np.abs(img[::-1].astype(int) - out.astype(int)).max() <= 1  # window row 0 = bottom
    renderer.images.fbo_output.use()  # never leave a released framebuffer bound (moderngl rebinds it)
    fbo.release()
    tex.release()


# ---------------------------------------------------------------------- bad input
def test_bad_input_raises(gl_ctx, renderer, box_case):
    c = box_case
    with pytest.raises(ValueError, match="do not match"):
        renderer.gbuffer(c.scene, c.intr.scaled(0.5), c.world_from_camera, c.real.depth)
    with pytest.raises(ValueError, match="real_depth"):
        renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth[:10])
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    stale = GBuffer(gb.depth, gb.normals, gb.albedo, gb.material_id, gb.mask, token=-1)
    with pytest.raises(ValueError, match="latest gbuffer"):
        renderer.render(c.camera, stale, c.transfer, c.light, c.real)
    with pytest.raises(ValueError, match="camera_color"):
        renderer.render(c.camera.astype(np.float32), gb, c.transfer, c.light, c.real)
    bad = Transfer(8, c.transfer.grid_T_real, c.transfer.grid_T_full, c.transfer.grid_valid)
    with pytest.raises(ValueError, match="spacing"):
        renderer.render(c.camera, gb, bad, c.light, c.real)
    with pytest.raises(ValueError, match="msaa"):
        Renderer(gl_ctx, W, H, RenderConfig(msaa=16)) if gl_ctx.max_samples < 16 else (_ for _ in ()).throw(ValueError("msaa"))


def test_other_sizes_and_spacing(gl_ctx):
    """Non-multiple sizes (grid clamped at the border) still match the reference."""
    c = build_box_case(w=101, h=77, spacing=8, dense=False)
    cfg = RenderConfig(msaa=0)
    r = Renderer(gl_ctx, 101, 77, cfg)
    gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = r.render(c.camera, gb, c.transfer, c.light, c.real)
    ref = render_reference(c.camera, gb, c.transfer, c.light, c.real, c.intr, c.world_from_camera, c.scene, cfg)
    assert_images_close("reference_101x77", out, ref, level=2, fraction=0.99, max_level=4)
    r.release()


def test_real_shadow_removes_the_highlight(renderer, matte):
    """vis: where real geometry blocks the light (T_full much below the unoccluded transfer), the
    Blinn-Phong highlight fades with the diffuse shading."""
    intr, scene, real, light = _sphere_scene((-1, -1, -1))
    tr = _unoccluded_case(intr, scene, real)
    cam = np.full((H, W, 3), 100, np.uint8)
    peaks = []
    for f in (1.0, 0.1):
        t = Transfer(tr.spacing, tr.grid_T_real, (tr.grid_T_full * f).astype(np.float32), tr.grid_valid)
        spec = []
        for r in (renderer, matte):
            gb = r.gbuffer(scene, intr, np.eye(4), real.depth)
            spec.append(lum(r.render(cam, gb, t, light, real)))
        peaks.append((spec[0] - spec[1])[gb.material_id == 1].max())
    assert peaks[0] > 60 and peaks[1] < 0.5 * peaks[0], peaks


def test_gbuffer_as_virtual_buffers(renderer, box_case):
    pytest.importorskip("core.transfer.sampler")
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    vb = gb.to_virtual_buffers()
    assert vb.depth is gb.depth and vb.mask is gb.mask and vb.material_id is gb.material_id


def test_render_without_transfer(renderer, box_case):
    """Before the first sampler result: real pixels unchanged, virtual ones unoccluded closed form
    (matching the reference)."""
    c = box_case
    gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    out = renderer.render(c.camera, gb, None, c.light, c.real)
    assert not renderer.shading_maps()["known"].any()
    ref = render_reference(c.camera, gb, None, c.light, c.real, c.intr, c.world_from_camera, c.scene,
                           renderer.cfg)
    e = edge_pixels(gb.mask, gb.normals, gb.material_id)
    assert_images_close("no_transfer", out, ref, level=2, fraction=0.99, exclude=e, max_level=4)
    d = np.abs(out.astype(int) - c.camera.astype(int)).max(-1)
    assert d[~gb.mask & ~e].max() <= 1


@pytest.mark.parametrize("msaa", [0, 4])
def test_upsampling_in_the_affected_region_only_gives_the_same_image(gl_ctx, box_case, msaa):
    """upsample_region (the pipeline's setting): the upsampling pass runs in the box around the
    virtual object and the samples it shades; the AR image equals the whole-frame pass's (the
    reference) within 1 level, and the region is smaller than the frame. With nothing virtual
    and no shading change the pass is skipped and the image is the camera's."""
    c = box_case
    outs, regions = [], []
    for region in (False, True):
        r = Renderer(gl_ctx, W, H, RenderConfig(msaa=msaa))
        r.upsample_region = region
        gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
        outs.append(r.render(c.camera, gb, c.transfer, c.light, c.real))
        regions.append(r.last_region)
        if region:
            known = r.shading_maps()["known"]
            x, y, w, h = r.last_region
            assert not known[:y].any() and not known[y + h:].any()
            assert not known[:, :x].any() and not known[:, x + w:].any()
            gb0 = r.gbuffer(None, c.intr, c.world_from_camera, c.real.depth)
            same = Transfer(c.transfer.spacing, c.transfer.grid_T_real, c.transfer.grid_T_real.copy(),
                            c.transfer.grid_valid)
            out0 = r.render(c.camera, gb0, same, c.light, c.real)
            assert r.last_region == (0, 0, 0, 0)
            assert np.abs(out0.astype(int) - c.camera.astype(int)).max() <= 1
        r.release()
    assert regions[0] == (0, 0, W, H)
    x, y, w, h = regions[1]
    assert 0 < w * h < 0.9 * W * H
    assert np.abs(outs[0].astype(int) - outs[1].astype(int)).max() <= 1


def test_affected_region_box():
    from app.render.region import UPSAMPLE_RADIUS, affected_region

    n, Hg, Wg = 4, 30, 40
    T = np.zeros((Hg, Wg, 16), np.float32)
    Tf = T.copy()
    Tf[10, 20, 0] = -0.1  # one grid sample shaded differently, at pixel (20 * 4 + 2, 10 * 4 + 2)
    tr = Transfer(n, T, Tf, np.ones((Hg, Wg), bool))
    reach = int(np.ceil(n * UPSAMPLE_RADIUS)) + 1
    assert affected_region(tr, None, 160, 120) == (82 - reach, 42 - reach, 2 * reach + 1, 2 * reach + 1)
    # the virtual pixels' box joins it; clipped to the image
    assert affected_region(tr, (150, 0, 170, 5), 160, 120) == (82 - reach, 0, 160 - 82 + reach, 42 + reach + 1)
    tr0 = Transfer(n, T, T.copy(), np.ones((Hg, Wg), bool))
    assert affected_region(tr0, None, 160, 120) == (0, 0, 0, 0)
    Tf[10, 20, 0] = 0.0
    Tf[0, 0, 3] = 1.0
    invalid = np.ones((Hg, Wg), bool)
    invalid[0, 0] = False  # a differing entry where there is no sample does not count
    assert affected_region(Transfer(n, T, Tf, invalid), None, 160, 120) == (0, 0, 0, 0)


def test_virtual_radiance_follows_the_camera_gain(renderer, box_case):
    """The light estimate is in gain-corrected units; with the camera at gain g (auto exposure)
    the virtual pixels are g times as bright in linear units and the real ones (a ratio) stay."""
    from types import SimpleNamespace

    from core.frames import srgb_to_linear

    c = box_case
    out = {}
    for g in (None, 1.0, 0.6):
        L = SimpleNamespace(sh=c.light.sh, dominant_direction=c.light.dominant_direction,
                            dominant_color=c.light.dominant_color)
        if g is not None:
            L.gain = g
        gb = renderer.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
        out[g] = renderer.render(c.camera, gb, c.transfer, L, c.real)
    assert np.array_equal(out[1.0], out[None])  # no gain attribute = gain 1
    vm = c.extra["virtual_mask"]
    lin1 = srgb_to_linear(out[1.0])
    lin2 = srgb_to_linear(out[0.6])
    inner = vm & (lin1.min(-1) > 0.08) & (lin1.max(-1) < 0.99)  # not dark, not clipped
    assert inner.sum() > 200
    assert abs(np.median(lin2[inner] / lin1[inner]) - 0.6) < 0.02
    # real pixels: a ratio of two shadings under the same light, the gain cancels (away from
    # the multisampled silhouette, where virtual coverage blends in)
    import cv2

    near = cv2.dilate(vm.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    d = np.abs(out[0.6].astype(int) - out[1.0].astype(int)).max(-1)
    assert d[~near].max() <= 1


def test_msaa_limited_to_the_virtual_box_is_bitwise_the_whole_frame(gl_ctx, box_case, monkeypatch):
    """The multisampled pass covers only the box around the virtual pixels (Renderer._msaa_box):
    the same bytes as multisampling the whole frame, and the scissor it sets does not leak into
    the next frame (a second pose, whose box differs, against a fresh renderer)."""
    c = box_case
    moved = c.world_from_camera.copy()
    moved[:3, 3] += np.array([0.06, 0.0, 0.02])

    def frames(r):
        out = []
        for wfc in (c.world_from_camera, moved):
            gb = r.gbuffer(c.scene, c.intr, wfc, c.real.depth)
            out.append((r.render(c.camera, gb, c.transfer, c.light, c.real), r._msaa_box(r._view)))
        return out

    r = Renderer(gl_ctx, W, H, RenderConfig(msaa=4))
    boxed = frames(r)
    r.release()
    (first, box1), (second, box2) = boxed
    assert box1 != box2 and box1[2] * box1[3] < 0.5 * W * H  # a box, not the frame
    monkeypatch.setattr(Renderer, "_msaa_box", lambda self, view: (0, 0, self.width, self.height))
    r = Renderer(gl_ctx, W, H, RenderConfig(msaa=4))
    whole = frames(r)
    r.release()
    assert np.array_equal(first, whole[0][0])
    assert np.array_equal(second, whole[1][0])
    assert (first != second).any()


def test_gbuffer_read_inside_the_objects_screen_box_is_bitwise_the_whole_read(gl_ctx, box_case, monkeypatch):
    """The G-buffer is read back only inside the objects' projected bounding box
    (_View.screen_box): the same arrays as reading the whole frame, with the object in view,
    half out of the frame, out of it, and with the camera inside its box (whole-frame read)."""
    c = box_case
    poses = []
    for shift in ((0.0, 0.0, 0.0), (0.05, 0.02, 0.0), (0.8, 0.0, 0.0), (3.0, 0.0, 0.0)):
        p = c.world_from_camera.copy()
        p[:3, 3] += c.world_from_camera[:3, :3] @ np.array(shift)
        poses.append(p)
    inside = c.world_from_camera.copy()
    o = c.scene.objects[0]
    inside[:3, 3] = transform_points(o.world_from_object, o.vertices.mean(axis=0, keepdims=True))[0]
    poses.append(inside)

    def read(r):
        out = []
        for wfc in poses:
            gb = r.gbuffer(c.scene, c.intr, wfc, c.real.depth)
            out.append((gb, r._view.screen_box(), r._view.virtual_box))
        return out

    r = Renderer(gl_ctx, W, H, RenderConfig())
    boxed = read(r)
    r.release()
    monkeypatch.setattr(_View, "screen_box", lambda self: None)
    r = Renderer(gl_ctx, W, H, RenderConfig())
    whole = read(r)
    r.release()
    boxes = [b for _, b, _ in boxed]
    assert boxes[0][2] * boxes[0][3] < 0.5 * W * H and boxes[-1] is None
    assert boxes[3] == (0, 0, 0, 0) and 0 < boxes[2][2] < boxes[0][2]  # out of the frame; half out
    for (gb, _, vbox), (ref, _, ref_box) in zip(boxed, whole):
        for name in ("depth", "normals", "albedo", "material_id", "mask"):
            assert np.array_equal(getattr(gb, name), getattr(ref, name)), name
        assert vbox == ref_box
    assert boxed[0][0].mask.any() and boxed[2][0].mask.any() and not boxed[3][0].mask.any()


def test_the_shader_resolve_is_the_blits(gl_ctx, box_case):
    """The multisampled box is resolved by a shader pass (shaders/resolve.glsl) under the
    scissor; GL's resolving blit of the same target is the reference: equal inside the box."""
    c = box_case
    r = Renderer(gl_ctx, W, H, RenderConfig(msaa=4))
    gb = r.gbuffer(c.scene, c.intr, c.world_from_camera, c.real.depth)
    r.render(c.camera, gb, c.transfer, c.light, c.real)
    x, y, w, h = r._msaa_box(r._view)
    im = r.images
    ours = np.frombuffer(im.linear.read(), np.float16).reshape(H, W, 4)[y:y + h, x:x + w]
    tex = gl_ctx.texture((W, H), 4, dtype="f2")
    fbo = gl_ctx.framebuffer([tex])
    gl_ctx.copy_framebuffer(fbo, im.fbo_composite)
    blit = np.frombuffer(tex.read(), np.float16).reshape(H, W, 4)[y:y + h, x:x + w]
    edges = (ours != ours[:1, :1]).any(-1).sum()
    assert edges > 100  # the box holds the object, not a flat colour
    assert np.abs(ours.astype(np.float32) - blit.astype(np.float32)).max() <= 1e-3
    fbo.release()
    tex.release()
    r.release()
