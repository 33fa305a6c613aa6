"""Deferred differential renderer (moderngl GLSL): G-buffer, SH shading maps, depth/normal-aware
upsampling, differential compositing, sRGB output.

Passes per frame (shaders/<name>.glsl):
  gbuffer            virtual meshes, 1 sample/pixel, real-occludes-virtual by the raycast depth
                     -> GBuffer (numpy readback; feeds the radiance-transfer sampler)
  shade_grid         L.T_real and L.T_full at the sampling grid (Hg, Wg)
  shade_dense        the dense samples' L.T, scattered as points into full-resolution maps
  upsample           joint bilateral upsampling to (H, W), dense samples win
  composite_real     camera * (L.T_full)/(L.T_real) for every pixel (linear)
  composite_virtual  meshes again, multisampled: albedo * L.T_full + Blinn-Phong (dominant light)
  encode             MSAA resolve, exposure, sRGB -> RGBA8 (readback to (H, W, 3) uint8)
All images live with image row 0 at framebuffer row 0 (no flips on upload or readback);
`present()` flips when drawing into a window. The programs are in app/render/passes.py, the GL
resources in app/render/targets.py and app/render/meshes.py, the affected region in
app/render/region.py; app/render/reference.py is the numpy twin of the shading and compositing
maths, step by step.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import NamedTuple

import moderngl
import numpy as np

from app.render.meshes import MeshCache
from app.render.passes import RendererPrograms
from app.render.region import affected_region, mask_box
from app.render.targets import DenseSamples, GridTargets, ImageTargets
from core.config import RenderConfig
from core.frames import Intrinsics, check_shape
from core.light.estimator import at_camera_gain
from core.scene.mesh import VirtualScene
from core.transfer.sampler import VirtualBuffers

#: near / far clip planes of the virtual camera, metres.
NEAR, FAR = 0.01, 100.0

_token = itertools.count(1)


@dataclass
class GBuffer:
    """Virtual-content buffers of one view (duck-types core.transfer.sampler.VirtualBuffers).

    depth : (H, W) float32, camera z in metres, 0 = no virtual surface visible
    normals : (H, W, 3) float32, world, unit, facing the camera (0 where no virtual)
    albedo : (H, W, 3) float32, linear RGB (texture applied)
    material_id : (H, W) int32, 1-based index into scene.objects, 0 = real
    mask : (H, W) bool, a virtual surface is visible (in front of the real one)
    token : identifies the Renderer.gbuffer() call that made it (render() needs the matching one)
    """

    depth: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    material_id: np.ndarray
    mask: np.ndarray
    token: int = 0

    def to_virtual_buffers(self):
        """The same arrays as a core.transfer.sampler.VirtualBuffers (the sampler's input type)."""
        return VirtualBuffers(self.depth, self.normals, self.mask, self.material_id)


def projection_matrix(intr: Intrinsics, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """(4, 4) float64 clip_from_camera for OpenCV camera axes and pixel-centre-at-integer
    intrinsics, with image row v at framebuffer row v (window y = v + 0.5): pixel (u, v) of
    core.frames.project lands on framebuffer pixel (floor(u + 0.5), floor(v + 0.5))."""
    W, H = intr.width, intr.height
    return np.array(
        [
            [2 * intr.fx / W, 0, 2 * (intr.cx + 0.5) / W - 1, 0],
            [0, 2 * intr.fy / H, 2 * (intr.cy + 0.5) / H - 1, 0],
            [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, 1, 0],
        ],
        dtype=np.float64,
    )


@dataclass
class _View:
    """The camera and content of one gbuffer() call, which the matching render() draws again.

    world_from_camera, camera_from_world, clip_from_world : (4, 4) float64
    camera_centre : (3,) float64 world, metres
    objects : (material id, VirtualMesh) of the visible objects, ids 1-based into scene.objects
    virtual_box : mask_box of the G-buffer's virtual pixels (None: none), set after its readback
    """

    token: int
    intrinsics: Intrinsics
    world_from_camera: np.ndarray
    camera_from_world: np.ndarray
    clip_from_world: np.ndarray
    camera_centre: np.ndarray
    objects: list
    virtual_box: tuple[int, int, int, int] | None = None

    @classmethod
    def of(cls, scene: VirtualScene | None, intrinsics: Intrinsics,
           world_from_camera: np.ndarray) -> _View:
        camera_from_world = np.linalg.inv(world_from_camera)
        objects = []
        if scene is not None:
            objects = [(i + 1, o) for i, o in enumerate(scene.objects) if o.visible]
        return cls(
            token=next(_token),
            intrinsics=intrinsics,
            world_from_camera=world_from_camera,
            camera_from_world=camera_from_world,
            clip_from_world=projection_matrix(intrinsics) @ camera_from_world,
            camera_centre=world_from_camera[:3, 3],
            objects=objects,
        )

    def screen_box(self) -> tuple[int, int, int, int] | None:
        """(x, y, w, h) framebuffer box that holds every pixel the objects can cover: their
        object-frame bounding boxes' corners projected, grown by a pixel; (0, 0, 0, 0) when they
        are all outside the frame, None (the whole frame) when a corner is not in front of the
        near plane or there are no objects."""
        if not self.objects:
            return None
        intr = self.intrinsics
        W, H = intr.width, intr.height
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        for _, o in self.objects:
            v = o.vertices
            if len(v) == 0:
                continue
            a, b = v.min(axis=0).astype(np.float64), v.max(axis=0).astype(np.float64)
            corners = np.array([[x, y, z, 1.0] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
            pc = corners @ (self.camera_from_world @ o.world_from_object).T
            if (pc[:, 2] <= NEAR).any():
                return None
            uv = np.stack([intr.fx * pc[:, 0] / pc[:, 2] + intr.cx, intr.fy * pc[:, 1] / pc[:, 2] + intr.cy], 1)
            lo, hi = np.minimum(lo, uv.min(axis=0)), np.maximum(hi, uv.max(axis=0))
        if not np.isfinite(lo).all():
            return (0, 0, 0, 0)
        # framebuffer pixel of image point u is floor(u + 0.5) (projection_matrix)
        x0, y0 = (max(int(np.floor(c + 0.5)) - 1, 0) for c in lo)
        x1 = min(int(np.floor(hi[0] + 0.5)) + 1, W - 1)
        y1 = min(int(np.floor(hi[1] + 0.5)) + 1, H - 1)
        if x1 < x0 or y1 < y0:
            return (0, 0, 0, 0)
        return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)


class _Samples(NamedTuple):
    """A frame's transfer samples on the GPU: grid spacing n (pixels), the grid's textures and the
    number of dense samples in the dense vertex buffer."""

    spacing: int
    grid: GridTargets
    dense: int


def _msaa_samples(cfg: RenderConfig, ctx: moderngl.Context) -> int:
    """Samples per pixel of the compositing target (0 = no multisampling)."""
    samples = cfg.msaa if cfg.msaa > 1 else 0
    if samples > ctx.max_samples:
        raise ValueError(
            f"render.msaa = {cfg.msaa} exceeds this GL's max samples ({ctx.max_samples})"
        )
    return samples


#: pixels added on each side of the virtual pixels' box for the multisampled pass
MSAA_BOX_MARGIN = 2


class Renderer:
    """Renders AR frames into offscreen framebuffers of `ctx` (any moderngl.Context: headless EGL
    or a window's).

    width, height : image size, pixels (must match the intrinsics passed per frame)
    cfg : RenderConfig (msaa, exposure, upsampling sigmas, specular scale)
    timing : call ctx.finish() after each pass and record wall-clock ms per pass in `.ms`
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        width: int,
        height: int,
        cfg: RenderConfig | None = None,
        timing: bool = False,
    ):
        self.ctx = ctx
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Renderer: image size must be positive, got {width}x{height}")
        self.cfg = cfg or RenderConfig()
        self.cfg.validate("RenderConfig")
        self.samples = _msaa_samples(self.cfg, ctx)
        self.timing = timing
        #: joint bilateral upsampling only inside the affected region (the box around the pixels
        #: a virtual object covers or shades, `affected_region`); outside it the shading maps
        #: stay "unknown" (ratio 1: the camera image), which is what the full pass gives there
        #: (equal L.T_real and L.T_full), so the AR image agrees (tested). False = the whole
        #: frame, for complete shading_maps() (the live app's shading view, tests).
        self.upsample_region = False
        self.last_region: tuple[int, int, int, int] | None = None
        self.ms: dict[str, float] = {}
        t0 = time.perf_counter()
        self.programs = RendererPrograms(ctx)
        self.compile_ms = (time.perf_counter() - t0) * 1e3
        self.programs.build_fullscreen(ctx)
        self.programs.set_constants(self.cfg, self.width, self.height)
        self.programs.resolve["u_samples"] = max(self.samples, 1)
        self.images = ImageTargets(ctx, (self.width, self.height), self.samples)
        self._grid: GridTargets | None = None  # made for a grid shape, remade when it changes
        self._dense = DenseSamples(ctx, self.programs.shade_dense)
        self._meshes = MeshCache(ctx, self.programs.meshes)
        self._view: _View | None = None  # the latest gbuffer() call's

    def _tick(self, name: str, t0: float) -> float:
        if self.timing:
            self.ctx.finish()
            t1 = time.perf_counter()
            self.ms[name] = (t1 - t0) * 1e3
            return t1
        return t0

    def release_unused(self, scene: VirtualScene | None) -> None:
        """Free GPU buffers of meshes no longer in `scene`."""
        self._meshes.release_unused(scene)

    # ------------------------------------------------------------------ G-buffer
    def gbuffer(
        self,
        scene: VirtualScene | None,
        intrinsics: Intrinsics,
        world_from_camera: np.ndarray,
        real_depth: np.ndarray,
    ) -> GBuffer:
        """G-buffer pass of the virtual scene seen from `world_from_camera` (4, 4), real surfaces
        given by `real_depth` (H, W) float32 metres (0 = none) hide virtual fragments behind them.
        Returns the numpy GBuffer (the GPU copy stays for render())."""
        W, H = self.width, self.height
        if (intrinsics.width, intrinsics.height) != (W, H):
            raise ValueError(
                f"intrinsics {intrinsics.width}x{intrinsics.height} do not match the renderer {W}x{H}"
            )
        world_from_camera = np.asarray(world_from_camera, dtype=np.float64)
        check_shape("world_from_camera", world_from_camera, (4, 4))
        real_depth = np.asarray(real_depth)
        check_shape("real_depth", real_depth, (H, W))
        t0 = time.perf_counter()
        view = _View.of(scene, intrinsics, world_from_camera)
        self.images.real_depth.write(np.ascontiguousarray(real_depth, dtype=np.float32).tobytes())
        self._draw_gbuffer(view)
        t0 = self._tick("gbuffer", t0)
        gb = self._read_gbuffer(view)
        self._tick("gbuffer_readback", t0)
        self._view = view
        return gb

    def _draw_gbuffer(self, view: _View) -> None:
        """The visible meshes into fbo_gbuffer, depth-tested, behind-real fragments discarded."""
        ctx, im = self.ctx, self.images
        im.fbo_gbuffer.use()
        im.fbo_gbuffer.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if not view.objects:
            return
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.depth_func = "<"
        im.real_depth.use(0)
        self._meshes.draw(
            self.programs.gbuffer,
            view.objects,
            view.clip_from_world,
            view.camera_centre,
            lambda p, mat_id, mesh: p.__setitem__("u_material_id", float(mat_id)),
        )
        ctx.disable(moderngl.DEPTH_TEST)

    def _read_gbuffer(self, view: _View) -> GBuffer:
        """Read fbo_gbuffer back as a GBuffer, only inside the box the objects can cover
        (`_View.screen_box`; the rest is the clear colour, zero); sets view.virtual_box."""
        H, W = self.height, self.width
        fbo = self.images.fbo_gbuffer
        box = view.screen_box() or (0, 0, W, H)
        x, y, w, h = box
        depth = np.zeros((H, W), np.float32)
        normals = np.zeros((H, W, 3), np.float32)
        albedo = np.zeros((H, W, 3), np.float32)
        material_id = np.zeros((H, W), np.int32)
        view.virtual_box = None
        if w > 0 and h > 0:
            geo, alb = (np.frombuffer(fbo.read(viewport=box, components=4, attachment=a, dtype="f4"),
                                      np.float32).reshape(h, w, 4) for a in (0, 1))
            win = np.s_[y:y + h, x:x + w]
            depth[win] = geo[..., 3]
            normals[win] = geo[..., :3]
            albedo[win] = alb[..., :3]
            inside = geo[..., 3] > 0
            material_id[win] = np.where(inside, np.rint(alb[..., 3]), 0)
            b = mask_box(inside)
            if b is not None:
                view.virtual_box = (b[0] + x, b[1] + y, b[2] + x, b[3] + y)
        return GBuffer(depth=depth, normals=normals, albedo=albedo, material_id=material_id,
                       mask=depth > 0, token=view.token)

    # ------------------------------------------------------------------ the AR image
    def render(
        self,
        camera_color: np.ndarray,
        gbuffer: GBuffer,
        transfer,
        light,
        real_maps,
    ) -> np.ndarray:
        """The AR image (H, W, 3) uint8 sRGB.

        camera_color : (H, W, 3) uint8 sRGB camera image
        gbuffer : the GBuffer returned by this renderer's latest gbuffer() call
        transfer : None (no samples yet: real pixels unchanged, virtual ones unoccluded) or a
            TransferResult (spacing, grid_T_real/grid_T_full (Hg, Wg, 16), grid_valid,
            dense_pixels (D, 2) (x, y), dense_T_real/dense_T_full (D, 16))
        light : LightEstimate (sh (16, 3) linear RGB world, dominant_direction (3,),
            dominant_color (3,), optional gain: the camera gain of this frame, by which the
            virtual radiance is multiplied to match the image; 1 when absent)
        real_maps : RaycastMaps (normals (H, W, 3) world; depth was given to gbuffer())
        """
        view = self._view
        if view is None or gbuffer.token != view.token:
            raise ValueError("render(): gbuffer is not from this renderer's latest gbuffer() call")
        normals = self._check_render_inputs(camera_color, real_maps, light)
        # the estimate is in gain-corrected units (core.light.estimator); the camera image is at this
        # frame's gain, so the virtual radiance is too (real pixels use a ratio: unaffected)
        light = at_camera_gain(light)
        t0 = time.perf_counter()
        samples = self._upload(camera_color, normals, transfer)
        t0 = self._tick("upload", t0)
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
        light_bytes = np.ascontiguousarray(light.sh).tobytes()
        if samples is None:  # no samples yet: shading unknown everywhere (ratio 1, unoccluded)
            self._clear_shading()
            t0 = self._tick("upsampling", t0)
        else:
            self._shade(view, samples, light_bytes)
            t0 = self._tick("shading", t0)
            self._upsample(view, samples, transfer)
            t0 = self._tick("upsampling", t0)
        # multisampling only where there are virtual edges to smooth: a frame without visible
        # virtual content composites straight into the resolved image, and one with it
        # multisamples only the box around its virtual pixels (both bitwise the same, tested)
        box = self._msaa_box(view) if self.samples and view.objects else None
        self._composite_real(box)
        self._composite_virtual(view, light, light_bytes)
        t0 = self._tick("compositing", t0)
        self._encode(box)
        t0 = self._tick("encode", t0)
        out = self._read_back()
        self._tick("readback", t0)
        return out

    def _check_render_inputs(self, camera_color: np.ndarray, real_maps, light) -> np.ndarray:
        """Shape checks of render()'s arrays; returns the real normals (H, W, 3) float32."""
        W, H = self.width, self.height
        check_shape("camera_color", camera_color, (H, W, 3), np.uint8)
        normals = np.asarray(real_maps.normals, dtype=np.float32)
        check_shape("real_maps.normals", normals, (H, W, 3))
        check_shape("light.sh", np.asarray(light.sh), (16, 3))
        return normals

    def _upload(self, camera_color: np.ndarray, normals: np.ndarray, transfer) -> _Samples | None:
        """The camera image, the real normals and (when there is a transfer) its samples."""
        self.images.camera.write(np.ascontiguousarray(camera_color).tobytes())
        self.images.real_normal.write(np.ascontiguousarray(normals).tobytes())
        if transfer is None:
            return None
        n, grid = self._upload_grid(transfer)
        return _Samples(n, grid, self._upload_dense(transfer))

    def _upload_grid(self, transfer) -> tuple[int, GridTargets]:
        """Check and upload the grid samples' transfer; returns the spacing and the grid textures."""
        T_real = np.asarray(transfer.grid_T_real, dtype=np.float32)
        T_full = np.asarray(transfer.grid_T_full, dtype=np.float32)
        if T_real.ndim != 3 or T_real.shape[2] != 16:
            raise ValueError(f"transfer.grid_T_real: expected shape (Hg, Wg, 16), got {T_real.shape}")
        Hg, Wg = T_real.shape[:2]
        check_shape("transfer.grid_T_full", T_full, (Hg, Wg, 16))
        valid = getattr(transfer, "grid_valid", None)
        valid = np.ones((Hg, Wg), bool) if valid is None else np.asarray(valid, bool)
        check_shape("transfer.grid_valid", valid, (Hg, Wg))
        n = int(transfer.spacing)
        if n < 1:
            raise ValueError(f"transfer.spacing must be >= 1, got {n}")
        want = (-(-self.height // n), -(-self.width // n))
        if (Hg, Wg) != want:
            raise ValueError(
                f"transfer grid {Hg}x{Wg} does not match spacing {n} at "
                f"{self.width}x{self.height} (expected {want[0]}x{want[1]})"
            )
        if self._grid is None or self._grid.shape != (Hg, Wg):
            if self._grid is not None:
                self._grid.release()
            self._grid = GridTargets(self.ctx, (Hg, Wg))
        self._grid.write(T_real, T_full, valid)
        return n, self._grid

    def _upload_dense(self, transfer) -> int:
        """Check and upload the dense samples; returns their number D (0: none)."""
        px = getattr(transfer, "dense_pixels", None)
        if px is None or len(px) == 0:
            return 0
        px = np.asarray(px)
        D = len(px)
        check_shape("transfer.dense_pixels", px, (D, 2))
        tr = np.asarray(transfer.dense_T_real, dtype=np.float32)
        tf = np.asarray(transfer.dense_T_full, dtype=np.float32)
        check_shape("transfer.dense_T_real", tr, (D, 16))
        check_shape("transfer.dense_T_full", tf, (D, 16))
        if px.min() < 0 or px[:, 0].max() >= self.width or px[:, 1].max() >= self.height:
            raise ValueError("transfer.dense_pixels: pixel outside the image")
        data = np.ascontiguousarray(np.concatenate([px.astype(np.float32), tr, tf], axis=1))
        self._dense.write(data)
        return D

    def _clear_shading(self) -> None:
        """Upsampled shading maps "unknown" everywhere (no samples)."""
        self.images.fbo_up.use()
        self.images.fbo_up.clear(0.0, 0.0, 0.0, 0.0)

    def _shade(self, view: _View, samples: _Samples, light_bytes: bytes) -> None:
        """Shading maps at the grid (shade_grid), and the dense samples at full resolution."""
        pg, im, grid = self.programs.shade_grid, self.images, samples.grid
        pg.uniforms["u_light"].write(light_bytes)
        pg["u_spacing"] = samples.spacing
        pg["u_camera_from_world"] = view.camera_from_world[:3, :3]
        grid.fbo.use()
        grid.T_real.use(0)
        grid.T_full.use(1)
        grid.valid.use(2)
        im.geometry.use(3)
        im.real_depth.use(4)
        im.real_normal.use(5)
        self.programs.draw_fullscreen(pg)
        im.fbo_dense.use()
        im.fbo_dense.clear(0.0, 0.0, 0.0, 0.0)
        if samples.dense:
            self.programs.shade_dense.uniforms["u_light"].write(light_bytes)
            self._dense.vao.render(moderngl.POINTS, vertices=samples.dense)

    def _upsample(self, view: _View, samples: _Samples, transfer) -> None:
        """Joint bilateral upsampling into fbo_up, only in the affected region when
        `upsample_region` (see there); sets `last_region`."""
        W, H = self.width, self.height
        ctx, pu, im = self.ctx, self.programs.upsample, self.images
        region = (0, 0, W, H)
        if self.upsample_region:
            region = affected_region(transfer, view.virtual_box, W, H)
        self.last_region = region
        intr = view.intrinsics
        Hg, Wg = samples.grid.shape
        pu["u_spacing"] = samples.spacing
        pu["u_grid_size"] = (Wg, Hg)
        pu["u_intrinsics"] = (intr.fx, intr.fy, intr.cx, intr.cy)
        pu["u_camera_from_world"] = view.camera_from_world[:3, :3]
        im.fbo_up.use()
        for unit, t in enumerate(samples.grid.maps):
            t.use(unit)
        im.dense_real.use(3)
        im.dense_full.use(4)
        im.geometry.use(5)
        im.real_depth.use(6)
        im.real_normal.use(7)
        if region != (0, 0, W, H):
            im.fbo_up.clear(0.0, 0.0, 0.0, 0.0)  # "unknown" outside the region
            ctx.scissor = region
        if region[2] > 0 and region[3] > 0:
            self.programs.draw_fullscreen(pu)
        ctx.scissor = None

    def _msaa_box(self, view: _View) -> tuple[int, int, int, int]:
        """(x, y, w, h) scissor box of the multisampled pass: the virtual pixels' box grown by
        MSAA_BOX_MARGIN (a sample of a virtual edge can cover a pixel whose centre the G-buffer
        did not), the whole frame when no virtual pixel is visible (edge samples may still be)."""
        W, H = self.width, self.height
        b = view.virtual_box
        if b is None:
            return (0, 0, W, H)
        m = MSAA_BOX_MARGIN
        x0, y0 = max(b[0] - m, 0), max(b[1] - m, 0)
        x1, y1 = min(b[2] + m, W - 1), min(b[3] + m, H - 1)
        return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)

    def _composite_real(self, box: tuple[int, int, int, int] | None) -> None:
        """Every pixel drawn as a real one (camera x ratio): into the resolved image, and with a
        multisampled `box` also into the multisampled target, inside the box only (the scissor
        stays set there for the virtual pass and the resolve, _encode clears it). Outside the box
        the resolved image keeps the single-sample composite, which is what resolving four equal
        samples gives."""
        im, W, H = self.images, self.width, self.height
        if box != (0, 0, W, H):
            im.fbo_resolved.use()
            im.fbo_resolved.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            self._draw_real()
        if box is not None:
            im.fbo_composite.use()
            self.ctx.scissor = box
            im.fbo_composite.clear(0.0, 0.0, 0.0, 1.0, depth=1.0, viewport=box)
            self._draw_real()

    def _draw_real(self) -> None:
        im = self.images
        im.camera.use(0)
        im.up_real.use(1)
        im.up_full.use(2)
        self.programs.draw_fullscreen(self.programs.composite_real)

    def _composite_virtual(self, view: _View, light, light_bytes: bytes) -> None:
        """The visible meshes over the real composite (multisampled when MSAA is on)."""
        if not view.objects:
            return
        ctx, pv, im = self.ctx, self.programs.composite_virtual, self.images
        pv.uniforms["u_light"].write(light_bytes)
        d = np.asarray(light.dominant_direction, dtype=np.float64)
        pv["u_light_direction"] = tuple(float(x) for x in d)
        pv["u_light_color"] = tuple(float(x) for x in light.dominant_color)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        im.real_depth.use(0)
        im.up_full.use(2)

        def per_mesh(p, mat_id, mesh):
            p["u_specular"] = tuple(float(x) for x in mesh.material.specular)
            p["u_shininess"] = float(mesh.material.shininess)

        self._meshes.draw(pv, view.objects, view.clip_from_world, view.camera_centre, per_mesh)
        ctx.disable(moderngl.DEPTH_TEST)

    def _encode(self, box: tuple[int, int, int, int] | None) -> None:
        """MSAA resolve of `box` (a shader pass under the scissor: a blit resolves the whole
        frame whatever the box), then exposure and sRGB into fbo_output."""
        im = self.images
        if box is not None:
            im.fbo_composite.use()
            self.ctx.scissor = None  # the box was the composite's scissor; the resolve's now
            im.fbo_resolved.use()
            self.ctx.scissor = box
            im.composite.use(0)
            self.programs.draw_fullscreen(self.programs.resolve)
            self.ctx.scissor = None
        im.fbo_output.use()
        im.linear.use(0)
        self.programs.draw_fullscreen(self.programs.encode)

    def _read_back(self) -> np.ndarray:
        """fbo_output as (H, W, 3) uint8 sRGB."""
        out = np.frombuffer(self.images.fbo_output.read(components=3, alignment=1), np.uint8)
        return out.reshape(self.height, self.width, 3).copy()

    # ------------------------------------------------------------------ debug / display
    def shading_maps(self) -> dict[str, np.ndarray]:
        """Last frame's upsampled shading maps (linear RGB, (H, W, 3) float32) and where they are
        known ((H, W) bool): keys real, full, known."""
        H, W = self.height, self.width
        r = np.frombuffer(self.images.up_real.read(), np.float32).reshape(H, W, 4)
        f = np.frombuffer(self.images.up_full.read(), np.float32).reshape(H, W, 4)
        return {"real": r[..., :3].copy(), "full": f[..., :3].copy(), "known": r[..., 3] > 0.5}

    def present(self, target: moderngl.Framebuffer | None = None, viewport=None) -> None:
        """Draw the last AR image into `target` (default: the context's screen, e.g. a glfw
        window), flipped so that image row 0 is at the top, scaled to `viewport` (x, y, w, h)."""
        fb = target if target is not None else self.ctx.screen
        if fb is None:
            raise ValueError("present(): this context has no default framebuffer; pass target=")
        fb.use()
        if viewport is not None:
            self.ctx.viewport = tuple(int(v) for v in viewport)
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        self.images.output.use(0)
        self.programs.draw_fullscreen(self.programs.present)

    def release(self) -> None:
        """Free the GL resources of the meshes."""
        self._meshes.release()
