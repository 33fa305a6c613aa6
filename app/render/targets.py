"""The renderer's offscreen GL resources, one class per resolution.

- `ImageTargets`: full-resolution (W, H) textures and framebuffers: the inputs of a frame (real
  depth and normals, camera image), the G-buffer, the dense samples' and the upsampled shading
  maps, the linear composite (multisampled when MSAA is on) and the sRGB output.
- `GridTargets`: the sampling grid's (Wg, Hg) transfer arrays, valid flags and shading maps.
- `DenseSamples`: the vertex buffer of the dense samples, grown as needed.
All textures are sampled with texelFetch (nearest filtering) except the output, which `present()`
scales into a window (linear).
"""

from __future__ import annotations

import moderngl
import numpy as np

from app.render.programs import Program


def _nearest_texture(ctx: moderngl.Context, size: tuple[int, int], components: int, dtype: str):
    t = ctx.texture(size, components, dtype=dtype, alignment=1)
    t.filter = (moderngl.NEAREST, moderngl.NEAREST)
    return t


class ImageTargets:
    """Full-resolution textures and framebuffers.

    real_depth (1 x f4, metres), real_normal (3 x f4, world), camera (3 x f1, sRGB): the inputs
        of a frame
    geometry (world normal, camera z), albedo (linear albedo, material id): fbo_gbuffer's targets
    dense_real, dense_full (rgb = L.T, a = 1 at a dense sample): fbo_dense's targets
    up_real, up_full (rgb = L.T, a = known): fbo_up's targets, the upsampled shading maps
    linear (4 x f2): the resolved linear composite; fbo_composite is where the compositing draws
        (the multisampled texture `composite` with `samples`, else `linear` itself), fbo_resolved
        its single-sample copy
    output (4 x f1, sRGB): fbo_output's target, the AR image
    """

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], samples: int):
        def tex(components, dtype):
            return _nearest_texture(ctx, size, components, dtype)

        self.real_depth = tex(1, "f4")
        self.real_normal = tex(3, "f4")
        self.camera = tex(3, "f1")
        self.geometry = tex(4, "f4")
        self.albedo = tex(4, "f4")
        self.fbo_gbuffer = ctx.framebuffer(
            [self.geometry, self.albedo], ctx.depth_renderbuffer(size)
        )
        self.dense_real, self.dense_full = tex(4, "f4"), tex(4, "f4")
        self.fbo_dense = ctx.framebuffer([self.dense_real, self.dense_full])
        self.up_real, self.up_full = tex(4, "f4"), tex(4, "f4")
        self.fbo_up = ctx.framebuffer([self.up_real, self.up_full])
        self.linear = tex(4, "f2")
        if samples:
            self.composite = ctx.texture(size, 4, samples=samples, dtype="f2")
            self.fbo_composite = ctx.framebuffer(
                [self.composite], ctx.depth_renderbuffer(size, samples=samples)
            )
            self.fbo_resolved = ctx.framebuffer([self.linear])
        else:
            self.fbo_composite = ctx.framebuffer([self.linear], ctx.depth_renderbuffer(size))
            self.fbo_resolved = self.fbo_composite
        self.output = ctx.texture(size, 4, dtype="f1")
        self.output.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.fbo_output = ctx.framebuffer([self.output])


class GridTargets:
    """The sampling grid's textures, (Wg, Hg) texels, and the framebuffer of its shading pass.

    T_real, T_full : texture arrays of 4 RGBA32F layers, layer k = coefficients 4k..4k+3
    valid : 1 x f1, 255 = sample traced
    real (rgb = L.T_real, a = the sample's camera z, 0 = unusable), full (rgb = L.T_full),
    normal (camera-frame normal): the shading pass's outputs (fbo), the upsampling's inputs
    """

    def __init__(self, ctx: moderngl.Context, shape: tuple[int, int]):
        self.shape = shape
        Hg, Wg = shape
        self.T_real = ctx.texture_array((Wg, Hg, 4), 4, dtype="f4")
        self.T_full = ctx.texture_array((Wg, Hg, 4), 4, dtype="f4")
        self.valid = ctx.texture((Wg, Hg), 1, dtype="f1", alignment=1)
        self.real, self.full, self.normal = (ctx.texture((Wg, Hg), 4, dtype="f4") for _ in range(3))
        for t in (self.T_real, self.T_full, self.valid, self.real, self.full, self.normal):
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.fbo = ctx.framebuffer([self.real, self.full, self.normal])

    @property
    def maps(self) -> tuple:
        """The shading pass's outputs in the upsampling pass's unit order (0, 1, 2)."""
        return self.real, self.full, self.normal

    def write(self, T_real: np.ndarray, T_full: np.ndarray, valid: np.ndarray) -> None:
        """T_real, T_full : (Hg, Wg, 16) float32; valid : (Hg, Wg) bool."""
        Hg, Wg = self.shape
        # layer k holds coefficients 4k..4k+3: (Hg, Wg, 16) -> (4, Hg, Wg, 4)
        self.T_real.write(np.ascontiguousarray(T_real.reshape(Hg, Wg, 4, 4).transpose(2, 0, 1, 3)).tobytes())
        self.T_full.write(np.ascontiguousarray(T_full.reshape(Hg, Wg, 4, 4).transpose(2, 0, 1, 3)).tobytes())
        self.valid.write(np.ascontiguousarray(valid.astype(np.uint8) * 255).tobytes())

    def release(self) -> None:
        for r in (self.T_real, self.T_full, self.valid, self.real, self.full, self.normal, self.fbo):
            r.release()


class DenseSamples:
    """Vertex buffer (and array, for `program`) of the dense samples: per sample the pixel (x, y)
    then T_real and T_full, 2 + 32 float32. Grows to the largest frame seen (64 KiB at least)."""

    def __init__(self, ctx: moderngl.Context, program: Program):
        self.ctx = ctx
        self.program = program
        self.vbo = None
        self.vao = None

    def write(self, data: np.ndarray) -> None:
        """data : (D, 34) float32, C-contiguous."""
        nbytes = data.nbytes
        if self.vbo is None or self.vbo.size < nbytes:
            if self.vbo is not None:
                self.vao.release()
                self.vbo.release()
            self.vbo = self.ctx.buffer(reserve=max(nbytes, 1 << 16), dynamic=True)
            names = ["in_pixel"] + [f"in_tr{k}" for k in range(4)] + [f"in_tf{k}" for k in range(4)]
            self.vao = self.ctx.vertex_array(
                self.program.prog, [(self.vbo, "2f " + " ".join(["4f"] * 8), *names)]
            )
        self.vbo.write(data.tobytes())
