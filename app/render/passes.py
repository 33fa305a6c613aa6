"""The renderer's programs, one per pass (shaders/<name>.glsl): their sampler units, the vertex
arrays of the full-screen passes, and the uniforms that stay fixed for a renderer's life.
"""

from __future__ import annotations

import moderngl

from app.render.programs import Program
from app.render.region import UPSAMPLE_RADIUS
from core.config import RenderConfig
from core.tolerances import TOL


class RendererPrograms:
    """The nine passes, attributes named by their shader file, in the order a frame runs them:
    gbuffer, shade_grid, shade_dense, upsample, composite_real, composite_virtual, resolve (with
    multisampling), encode, and present (into a window, on request).
    `fullscreen` : {program name: vertex array} of the full-screen passes (`build_fullscreen`).
    """

    def __init__(self, ctx: moderngl.Context):
        P = Program
        self.gbuffer = P(ctx, "gbuffer", {"u_real_depth": 0, "u_albedo_texture": 1})
        self.shade_grid = P(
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
        self.shade_dense = P(ctx, "shade_dense")
        self.upsample = P(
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
        self.composite_real = P(
            ctx, "composite_real", {"u_camera": 0, "u_shade_real": 1, "u_shade_full": 2}
        )
        self.composite_virtual = P(
            ctx,
            "composite_virtual",
            {"u_real_depth": 0, "u_albedo_texture": 1, "u_shade_full": 2},
        )
        self.resolve = P(ctx, "resolve", {"u_composite": 0})
        self.encode = P(ctx, "encode", {"u_linear": 0})
        self.present = P(ctx, "present", {"u_image": 0})
        self.fullscreen: dict[str, moderngl.VertexArray] = {}

    @property
    def meshes(self) -> list[Program]:
        """The passes that draw the virtual meshes."""
        return [self.gbuffer, self.composite_virtual]

    def build_fullscreen(self, ctx: moderngl.Context) -> None:
        """One buffer-less vertex array per full-screen pass (a triangle from gl_VertexID)."""
        self.fullscreen = {
            p.name: ctx.vertex_array(p.prog, [])
            for p in (
                self.shade_grid, self.upsample, self.composite_real, self.resolve, self.encode,
                self.present
            )
        }

    def draw_fullscreen(self, prog: Program) -> None:
        self.fullscreen[prog.name].render(moderngl.TRIANGLES, vertices=3)

    def set_constants(self, cfg: RenderConfig, width: int, height: int) -> None:
        """The uniforms fixed by the configuration, the tolerances and the image size."""
        for p in (self.gbuffer, self.composite_virtual):
            p["u_occlusion_margin"] = float(TOL.render_occlusion_margin)
        self.upsample["u_inv_sigma_z"] = 1.0 / cfg.upsample_depth_sigma
        self.upsample["u_inv_sigma_n"] = 1.0 / cfg.upsample_normal_sigma
        self.upsample["u_radius"] = float(UPSAMPLE_RADIUS)
        self.upsample["u_weight_min"] = float(TOL.render_upsample_weight_min)
        self.composite_real["u_ratio_min"] = float(TOL.ratio_denominator_min)
        self.composite_virtual["u_ratio_min"] = float(TOL.ratio_denominator_min)
        self.composite_virtual["u_specular_scale"] = float(cfg.specular_scale)
        self.encode["u_exposure"] = float(cfg.exposure)
        self.shade_dense["u_size"] = (float(width), float(height))
        self.upsample["u_size"] = (width, height)
        self.shade_grid["u_size"] = (width, height)
