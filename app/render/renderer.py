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
`present()` flips when drawing into a window. app/render/reference.py is the numpy twin of the
shading and compositing maths.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import moderngl
import numpy as np

from app.render.programs import Program
from core.config import RenderConfig
from core.frames import Intrinsics, check_shape
from core.light.estimator import at_camera_gain
from core.scene.mesh import VirtualMesh, VirtualScene
from core.tolerances import TOL
from core.transfer.sampler import VirtualBuffers

#: near / far clip planes of the virtual camera, metres.
NEAR, FAR = 0.01, 100.0
#: tent radius of the upsampling filter, grid cells (the 3x3 tap window covers it).
UPSAMPLE_RADIUS = 1.5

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


class _MeshGPU:
    """Vertex/index buffers, VAOs and albedo texture of one VirtualMesh."""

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
        self.key = _mesh_key(mesh)

    def release(self) -> None:
        for vao in self.vaos.values():
            vao.release()
        self.vbo.release()
        self.ibo.release()
        if self.texture is not None:
            self.texture.release()


def _mesh_key(mesh: VirtualMesh) -> tuple:
    return (
        id(mesh.vertices),
        id(mesh.triangles),
        id(mesh.normals),
        id(mesh.uvs),
        id(mesh.material.texture),
        mesh.vertices.shape,
        mesh.triangles.shape,
    )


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
        samples = self.cfg.msaa if self.cfg.msaa > 1 else 0
        if samples > ctx.max_samples:
            raise ValueError(
                f"render.msaa = {self.cfg.msaa} exceeds this GL's max samples ({ctx.max_samples})"
            )
        self.samples = samples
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
        P = Program
        self.p_gbuffer = P(ctx, "gbuffer", {"u_real_depth": 0, "u_albedo_texture": 1})
        self.p_grid = P(
            ctx,
            "shade_grid",
            {
                "u_T_real": 0,
                "u_T_full": 1,
                "u_grid_valid": 2,
                "u_virtual_geometry": 3,
                "u_real_depth": 4,
                "u_real_normal": 5,
            },
        )
        self.p_dense = P(ctx, "shade_dense")
        self.p_upsample = P(
            ctx,
            "upsample",
            {
                "u_grid_real": 0,
                "u_grid_full": 1,
                "u_grid_normal": 2,
                "u_dense_real": 3,
                "u_dense_full": 4,
                "u_virtual_geometry": 5,
                "u_real_depth": 6,
                "u_real_normal": 7,
            },
        )
        self.p_real = P(ctx, "composite_real", {"u_camera": 0, "u_shade_real": 1, "u_shade_full": 2})
        self.p_virtual = P(
            ctx,
            "composite_virtual",
            {"u_real_depth": 0, "u_albedo_texture": 1, "u_shade_full": 2},
        )
        self.p_encode = P(ctx, "encode", {"u_linear": 0})
        self.p_present = P(ctx, "present", {"u_image": 0})
        self.compile_ms = (time.perf_counter() - t0) * 1e3
        self._fullscreen = {
            p.name: ctx.vertex_array(p.prog, [])
            for p in (self.p_grid, self.p_upsample, self.p_real, self.p_encode, self.p_present)
        }
        self._constant_uniforms()

        W, H = self.width, self.height
        size = (W, H)

        def tex(components, dtype, nearest=True):
            t = ctx.texture(size, components, dtype=dtype, alignment=1)
            if nearest:
                t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            return t

        self.t_real_depth = tex(1, "f4")
        self.t_real_normal = tex(3, "f4")
        self.t_camera = tex(3, "f1")
        self.t_geometry = tex(4, "f4")
        self.t_albedo = tex(4, "f4")
        self.fbo_gbuffer = ctx.framebuffer(
            [self.t_geometry, self.t_albedo], ctx.depth_renderbuffer(size)
        )
        self.t_dense_real, self.t_dense_full = tex(4, "f4"), tex(4, "f4")
        self.fbo_dense = ctx.framebuffer([self.t_dense_real, self.t_dense_full])
        self.t_up_real, self.t_up_full = tex(4, "f4"), tex(4, "f4")
        self.fbo_up = ctx.framebuffer([self.t_up_real, self.t_up_full])
        self.t_linear = tex(4, "f2")
        if samples:
            self.fbo_composite = ctx.framebuffer(
                [ctx.renderbuffer(size, 4, samples=samples, dtype="f2")],
                ctx.depth_renderbuffer(size, samples=samples),
            )
            self.fbo_resolved = ctx.framebuffer([self.t_linear])
        else:
            self.fbo_composite = ctx.framebuffer([self.t_linear], ctx.depth_renderbuffer(size))
            self.fbo_resolved = self.fbo_composite
        self.t_output = ctx.texture(size, 4, dtype="f1")
        self.t_output.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.fbo_output = ctx.framebuffer([self.t_output])
        self._grid = None  # (shape, T_real, T_full, valid, S_real + z, S_full, normal, fbo)
        self._dense_vbo = None
        self._dense_vao = None
        self._meshes: dict[int, _MeshGPU] = {}
        self._frame: dict | None = None  # state of the last gbuffer() call

    # ------------------------------------------------------------------ set-up helpers
    def _constant_uniforms(self) -> None:
        c = self.cfg
        for p in (self.p_gbuffer, self.p_virtual):
            p["u_occlusion_margin"] = float(TOL.render_occlusion_margin)
        self.p_upsample["u_inv_sigma_z"] = 1.0 / c.upsample_depth_sigma
        self.p_upsample["u_inv_sigma_n"] = 1.0 / c.upsample_normal_sigma
        self.p_upsample["u_radius"] = float(UPSAMPLE_RADIUS)
        self.p_upsample["u_weight_min"] = float(TOL.render_upsample_weight_min)
        self.p_real["u_ratio_min"] = float(TOL.ratio_denominator_min)
        self.p_virtual["u_ratio_min"] = float(TOL.ratio_denominator_min)
        self.p_virtual["u_specular_scale"] = float(c.specular_scale)
        self.p_encode["u_exposure"] = float(c.exposure)
        self.p_dense["u_size"] = (float(self.width), float(self.height))
        self.p_upsample["u_size"] = (self.width, self.height)
        self.p_grid["u_size"] = (self.width, self.height)

    def _tick(self, name: str, t0: float) -> float:
        if self.timing:
            self.ctx.finish()
            t1 = time.perf_counter()
            self.ms[name] = (t1 - t0) * 1e3
            return t1
        return t0

    def _mesh_gpu(self, mesh: VirtualMesh) -> _MeshGPU:
        g = self._meshes.get(id(mesh))
        if g is not None and g.key != _mesh_key(mesh):
            g.release()
            g = None
        if g is None:
            g = _MeshGPU(self.ctx, mesh, [self.p_gbuffer, self.p_virtual])
            self._meshes[id(mesh)] = g
        return g

    def _draw_meshes(self, prog: Program, frame: dict, per_mesh) -> None:
        for mat_id, mesh in frame["objects"]:
            g = self._mesh_gpu(mesh)
            w_o = mesh.world_from_object
            prog["u_clip_from_object"] = frame["clip_from_world"] @ w_o
            prog["u_world_from_object"] = w_o
            prog["u_normal_from_object"] = np.linalg.inv(w_o[:3, :3]).T
            prog["u_camera_centre"] = tuple(float(x) for x in frame["camera_centre"])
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

    # ------------------------------------------------------------------ passes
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
        camera_from_world = np.linalg.inv(world_from_camera)
        objects = []
        if scene is not None:
            objects = [(i + 1, o) for i, o in enumerate(scene.objects) if o.visible]
        frame = {
            "token": next(_token),
            "intrinsics": intrinsics,
            "world_from_camera": world_from_camera,
            "camera_from_world": camera_from_world,
            "clip_from_world": projection_matrix(intrinsics) @ camera_from_world,
            "camera_centre": world_from_camera[:3, 3],
            "objects": objects,
        }
        self.t_real_depth.write(np.ascontiguousarray(real_depth, dtype=np.float32).tobytes())
        ctx = self.ctx
        self.fbo_gbuffer.use()
        self.fbo_gbuffer.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if objects:
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
            ctx.depth_func = "<"
            self.t_real_depth.use(0)
            self._draw_meshes(
                self.p_gbuffer,
                frame,
                lambda p, mat_id, mesh: p.__setitem__("u_material_id", float(mat_id)),
            )
            ctx.disable(moderngl.DEPTH_TEST)
        t0 = self._tick("gbuffer", t0)
        geo = np.frombuffer(self.fbo_gbuffer.read(components=4, attachment=0, dtype="f4"), np.float32)
        alb = np.frombuffer(self.fbo_gbuffer.read(components=4, attachment=1, dtype="f4"), np.float32)
        geo = geo.reshape(H, W, 4)
        alb = alb.reshape(H, W, 4)
        depth = np.ascontiguousarray(geo[..., 3])
        mask = depth > 0
        frame["virtual_box"] = _mask_box(mask)
        gb = GBuffer(
            depth=depth,
            normals=np.ascontiguousarray(geo[..., :3]),
            albedo=np.ascontiguousarray(alb[..., :3]),
            material_id=np.where(mask, np.rint(alb[..., 3]), 0).astype(np.int32),
            mask=mask,
            token=frame["token"],
        )
        self._tick("gbuffer_readback", t0)
        self._frame = frame
        return gb

    def _upload_grid(self, transfer) -> tuple:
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
        if self._grid is None or self._grid[0] != (Hg, Wg):
            if self._grid is not None:
                for r in self._grid[1:]:
                    r.release()
            ctx = self.ctx
            tr = ctx.texture_array((Wg, Hg, 4), 4, dtype="f4")
            tf = ctx.texture_array((Wg, Hg, 4), 4, dtype="f4")
            tv = ctx.texture((Wg, Hg), 1, dtype="f1", alignment=1)
            outs = [ctx.texture((Wg, Hg), 4, dtype="f4") for _ in range(3)]
            for t in (tr, tf, tv, *outs):
                t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            fbo = ctx.framebuffer(outs)
            self._grid = ((Hg, Wg), tr, tf, tv, *outs, fbo)
        _, tr, tf, tv, gr, gf, gn, fbo = self._grid
        # layer k holds coefficients 4k..4k+3: (Hg, Wg, 16) -> (4, Hg, Wg, 4)
        tr.write(np.ascontiguousarray(T_real.reshape(Hg, Wg, 4, 4).transpose(2, 0, 1, 3)).tobytes())
        tf.write(np.ascontiguousarray(T_full.reshape(Hg, Wg, 4, 4).transpose(2, 0, 1, 3)).tobytes())
        tv.write(np.ascontiguousarray(valid.astype(np.uint8) * 255).tobytes())
        return n, (Hg, Wg), tr, tf, tv, (gr, gf, gn), fbo

    def _upload_dense(self, transfer) -> int:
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
        nbytes = data.nbytes
        if self._dense_vbo is None or self._dense_vbo.size < nbytes:
            if self._dense_vbo is not None:
                self._dense_vao.release()
                self._dense_vbo.release()
            self._dense_vbo = self.ctx.buffer(reserve=max(nbytes, 1 << 16), dynamic=True)
            names = ["in_pixel"] + [f"in_tr{k}" for k in range(4)] + [f"in_tf{k}" for k in range(4)]
            self._dense_vao = self.ctx.vertex_array(
                self.p_dense.prog, [(self._dense_vbo, "2f " + " ".join(["4f"] * 8), *names)]
            )
        self._dense_vbo.write(data.tobytes())
        return D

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
        W, H = self.width, self.height
        frame = self._frame
        if frame is None or gbuffer.token != frame["token"]:
            raise ValueError("render(): gbuffer is not from this renderer's latest gbuffer() call")
        check_shape("camera_color", camera_color, (H, W, 3), np.uint8)
        normals = np.asarray(real_maps.normals, dtype=np.float32)
        check_shape("real_maps.normals", normals, (H, W, 3))
        check_shape("light.sh", np.asarray(light.sh), (16, 3))
        # the estimate is in gain-corrected units (core.light.estimator); the camera image is at this
        # frame's gain, so the virtual radiance is too (real pixels use a ratio: unaffected)
        light = at_camera_gain(light)
        sh = light.sh
        ctx = self.ctx
        t0 = time.perf_counter()
        self.t_camera.write(np.ascontiguousarray(camera_color).tobytes())
        self.t_real_normal.write(np.ascontiguousarray(normals).tobytes())
        if transfer is not None:
            n, (Hg, Wg), tr, tf, tv, grid_maps, fbo_grid = self._upload_grid(transfer)
            D = self._upload_dense(transfer)
        t0 = self._tick("upload", t0)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)

        light_bytes = np.ascontiguousarray(sh).tobytes()
        if transfer is None:  # no samples yet: shading unknown everywhere (ratio 1, unoccluded)
            self.fbo_up.use()
            self.fbo_up.clear(0.0, 0.0, 0.0, 0.0)
            t0 = self._tick("upsampling", t0)
        else:
            # shading maps at the grid, and the dense samples at full resolution
            intr = frame["intrinsics"]
            camera_from_world3 = frame["camera_from_world"][:3, :3]
            pg = self.p_grid
            pg.uniforms["u_light"].write(light_bytes)
            pg["u_spacing"] = n
            pg["u_camera_from_world"] = camera_from_world3
            fbo_grid.use()
            tr.use(0)
            tf.use(1)
            tv.use(2)
            self.t_geometry.use(3)
            self.t_real_depth.use(4)
            self.t_real_normal.use(5)
            self._fullscreen["shade_grid"].render(moderngl.TRIANGLES, vertices=3)
            self.fbo_dense.use()
            self.fbo_dense.clear(0.0, 0.0, 0.0, 0.0)
            if D:
                self.p_dense.uniforms["u_light"].write(light_bytes)
                self._dense_vao.render(moderngl.POINTS, vertices=D)
            t0 = self._tick("shading", t0)

            # joint bilateral upsampling (only in the affected region: see upsample_region)
            region = (0, 0, W, H)
            if self.upsample_region:
                region = affected_region(transfer, frame.get("virtual_box"), W, H)
            self.last_region = region
            pu = self.p_upsample
            pu["u_spacing"] = n
            pu["u_grid_size"] = (Wg, Hg)
            pu["u_intrinsics"] = (intr.fx, intr.fy, intr.cx, intr.cy)
            pu["u_camera_from_world"] = camera_from_world3
            self.fbo_up.use()
            for unit, t in enumerate(grid_maps):
                t.use(unit)
            self.t_dense_real.use(3)
            self.t_dense_full.use(4)
            self.t_geometry.use(5)
            self.t_real_depth.use(6)
            self.t_real_normal.use(7)
            if region != (0, 0, W, H):
                self.fbo_up.clear(0.0, 0.0, 0.0, 0.0)  # "unknown" outside the region
                ctx.scissor = region
            if region[2] > 0 and region[3] > 0:
                self._fullscreen["upsample"].render(moderngl.TRIANGLES, vertices=3)
            ctx.scissor = None
            t0 = self._tick("upsampling", t0)

        # compositing: real pixels, then virtual meshes (multisampled)
        self.fbo_composite.use()
        self.fbo_composite.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self.t_camera.use(0)
        self.t_up_real.use(1)
        self.t_up_full.use(2)
        self._fullscreen["composite_real"].render(moderngl.TRIANGLES, vertices=3)
        if frame["objects"]:
            pv = self.p_virtual
            pv.uniforms["u_light"].write(light_bytes)
            d = np.asarray(light.dominant_direction, dtype=np.float64)
            pv["u_light_direction"] = tuple(float(x) for x in d)
            pv["u_light_color"] = tuple(float(x) for x in light.dominant_color)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
            self.t_real_depth.use(0)
            self.t_up_full.use(2)

            def per_mesh(p, mat_id, mesh):
                p["u_specular"] = tuple(float(x) for x in mesh.material.specular)
                p["u_shininess"] = float(mesh.material.shininess)

            self._draw_meshes(pv, frame, per_mesh)
            ctx.disable(moderngl.DEPTH_TEST)
        t0 = self._tick("compositing", t0)

        # resolve, exposure + sRGB, readback
        if self.samples:
            ctx.copy_framebuffer(self.fbo_resolved, self.fbo_composite)
        self.fbo_output.use()
        self.t_linear.use(0)
        self._fullscreen["encode"].render(moderngl.TRIANGLES, vertices=3)
        t0 = self._tick("encode", t0)
        out = np.frombuffer(self.fbo_output.read(components=3, alignment=1), np.uint8)
        self._tick("readback", t0)
        return out.reshape(H, W, 3).copy()

    # ------------------------------------------------------------------ debug / display
    def shading_maps(self) -> dict[str, np.ndarray]:
        """Last frame's upsampled shading maps (linear RGB, (H, W, 3) float32) and where they are
        known ((H, W) bool): keys real, full, known."""
        H, W = self.height, self.width
        r = np.frombuffer(self.t_up_real.read(), np.float32).reshape(H, W, 4)
        f = np.frombuffer(self.t_up_full.read(), np.float32).reshape(H, W, 4)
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
        self.t_output.use(0)
        self._fullscreen["present"].render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        """Free the GL resources."""
        for g in self._meshes.values():
            g.release()
        self._meshes.clear()


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Inclusive pixel box (x0, y0, x1, y1) of a (H, W) bool mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def affected_region(transfer, virtual_box, width: int, height: int) -> tuple[int, int, int, int]:
    """(x, y, w, h) pixel box (GL scissor order; rows are image rows here) outside which no
    virtual object changes the shading: the union of the virtual pixels' box, the dense samples
    and the reach (the upsampling tent, UPSAMPLE_RADIUS grid cells) of every grid sample whose
    T_full differs from its T_real. (0, 0, 0, 0) when nothing is affected."""
    n = int(transfer.spacing)
    boxes = [virtual_box] if virtual_box is not None else []
    diff = np.any(np.asarray(transfer.grid_T_real) != np.asarray(transfer.grid_T_full), axis=-1)
    valid = getattr(transfer, "grid_valid", None)
    if valid is not None:
        diff &= np.asarray(valid, bool)
    box = _mask_box(diff)
    if box is not None:
        reach = int(np.ceil(n * UPSAMPLE_RADIUS)) + 1
        half = n // 2
        boxes.append((box[0] * n + half - reach, box[1] * n + half - reach,
                      box[2] * n + half + reach, box[3] * n + half + reach))
    px = getattr(transfer, "dense_pixels", None)
    if px is not None and len(px):
        px = np.asarray(px)
        boxes.append((int(px[:, 0].min()), int(px[:, 1].min()), int(px[:, 0].max()), int(px[:, 1].max())))
    if not boxes:
        return (0, 0, 0, 0)
    b = np.array(boxes)
    x0, y0 = max(0, int(b[:, 0].min())), max(0, int(b[:, 1].min()))
    x1, y1 = min(width - 1, int(b[:, 2].max())), min(height - 1, int(b[:, 3].max()))
    if x1 < x0 or y1 < y0:
        return (0, 0, 0, 0)
    return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
