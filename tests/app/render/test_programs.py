"""Programs and contexts: strict uniforms, sampler units fixed at build, compile errors mapped to
file:line, a clear error when EGL is missing."""

from __future__ import annotations

import moderngl
import pytest

from app.render import context as context_mod
from app.render.context import RenderContextError, context_info, create_context
from app.render.programs import Program, ShaderCompileError, UniformError
from app.render.renderer import Renderer
from tests.conftest import ROOT


def test_unknown_uniform_raises(gl_ctx):
    p = Program(gl_ctx, "encode", {"u_linear": 0})
    p["u_exposure"] = 2.0
    assert p["u_exposure"] == pytest.approx(2.0)
    with pytest.raises(UniformError, match="no active uniform 'u_exposur'.*active: u_exposure, u_linear"):
        p["u_exposur"] = 1.0
    with pytest.raises(UniformError):
        _ = p["nope"]
    with pytest.raises(UniformError, match="fixed at build time"):
        p["u_linear"] = 3
    p.release()


def test_unknown_sampler_at_build_raises(gl_ctx):
    with pytest.raises(UniformError, match="u_missing"):
        Program(gl_ctx, "encode", {"u_linear": 0, "u_missing": 1})


def test_sampler_units_set_once_at_build(gl_ctx):
    r = Renderer(gl_ctx, 32, 24)
    P = r.programs
    units = {
        P.upsample: {"u_grid_real": 0, "u_grid_full": 1, "u_grid_normal": 2,
                     "u_dense_real": 3, "u_dense_full": 4, "u_virtual_geometry": 5,
                     "u_real_depth": 6, "u_real_normal": 7},
        P.composite_virtual: {"u_real_depth": 0, "u_albedo_texture": 1, "u_shade_full": 2},
        P.shade_grid: {"u_T_real": 0, "u_T_full": 1, "u_grid_valid": 2, "u_virtual_geometry": 3,
                       "u_real_depth": 4, "u_real_normal": 5},
    }
    for p, want in units.items():
        for name, unit in want.items():
            assert p.prog[name].value == unit, (p.name, name)
    r.release()


def test_compile_error_names_file_and_line(gl_ctx, tmp_path):
    inc = tmp_path / "inc.glsl"
    inc.write_text("float f() { return undefined_symbol; }\n")
    src = tmp_path / "broken.glsl"
    src.write_text(
        '#version 330\n#include "inc.glsl"\n#if defined VERTEX_SHADER\nvoid main() { gl_Position = vec4(f()); }\n'
        "#endif\n#if defined FRAGMENT_SHADER\nout vec4 c;\nvoid main() { c = vec4(1.0); }\n#endif\n"
    )
    with pytest.raises(ShaderCompileError) as ei:
        Program(gl_ctx, "broken", path=src)
    assert "inc.glsl:1" in str(ei.value)
    gl_ctx.error  # noqa: B018 - a failed compile may leave an error flag; read to clear it


def test_missing_egl_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(context_mod, "egl_library", lambda: None)
    with pytest.raises(RenderContextError, match="libegl1.*libgl1-mesa-dri"):
        create_context(headless=True)


def test_egl_failure_is_a_clear_error(monkeypatch):
    def boom(**kw):
        raise moderngl.Error("eglInitialize failed")

    monkeypatch.setattr(context_mod, "egl_library", lambda: "libEGL.so.1")
    monkeypatch.setattr(context_mod.moderngl, "create_standalone_context", boom)
    with pytest.raises(RenderContextError, match="eglInitialize failed.*libegl1"):
        create_context(headless=True)


def test_window_path_without_current_context(monkeypatch):
    def boom(**kw):
        raise moderngl.Error("no context")

    monkeypatch.setattr(context_mod.moderngl, "create_context", boom)
    with pytest.raises(RenderContextError, match="glfw"):
        create_context(headless=False)


def test_context_info(gl_ctx):
    info = context_info(gl_ctx)
    assert info["max_samples"] >= 1 and info["renderer"]


_WINDOW_SCRIPT = r"""
import sys, numpy as np, glfw
if not glfw.init():
    sys.exit(77)
glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
glfw.window_hint(glfw.VISIBLE, False)
win = glfw.create_window(64, 48, "probeless test", None, None)
if not win:
    sys.exit(77)
glfw.make_context_current(win)
from types import SimpleNamespace as NS
from app.render import Renderer, create_context
from core.light import sh
from core.frames import Intrinsics
ctx = create_context(headless=False)
r = Renderer(ctx, 64, 48)
intr = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
depth = np.full((48, 64), 2.0, np.float32)
gb = r.gbuffer(None, intr, np.eye(4), depth)
T = np.broadcast_to(sh.unoccluded_transfer(np.array([0, 0, -1.0])).astype(np.float32), (12, 16, 16)).copy()
tr = NS(spacing=4, grid_T_real=T, grid_T_full=T, grid_valid=np.ones((12, 16), bool), dense_pixels=None)
L = sh.directional_light([0, 0, -1], 2.0)
light = NS(sh=L, dominant_direction=sh.dominant_direction(L), dominant_color=sh.dominant_radiance(L))
cam = np.zeros((48, 64, 3), np.uint8)
cam[:24] = (200, 10, 10)   # top half red
cam[24:] = (10, 10, 200)   # bottom half blue
out = r.render(cam, gb, tr, light, NS(depth=depth, normals=np.broadcast_to(np.float32([0, 0, -1]), (48, 64, 3)).copy()))
assert np.abs(out.astype(int) - cam).max() <= 1
r.present()
assert ctx.error == "GL_NO_ERROR", ctx.error
# read the window back through a blit (reading ctx.screen directly selects GL_COLOR_ATTACHMENT0,
# which the default framebuffer does not have)
grab = ctx.framebuffer([ctx.texture((64, 48), 4)])
ctx.copy_framebuffer(grab, ctx.screen)
px = np.frombuffer(grab.read(components=3, alignment=1), np.uint8).reshape(48, 64, 3)
# screen row 0 is the bottom of the window: the top of the image (red) must be at the top
assert px[-1, 0, 0] > 150 and px[0, 0, 2] > 150, (px[-1, 0], px[0, 0])
assert ctx.error == "GL_NO_ERROR", ctx.error
print("window ok")
"""


@pytest.mark.slow
def test_window_context_path(tmp_path):
    """The same renderer in a glfw window's context (under Xvfb when there is no display);
    present() puts the image upright in the window."""
    import os
    import shutil
    import subprocess
    import sys

    root = ROOT
    script = tmp_path / "win.py"
    script.write_text(_WINDOW_SCRIPT)
    cmd = [sys.executable, str(script)]
    if not os.environ.get("DISPLAY"):
        if shutil.which("xvfb-run") is None:
            pytest.skip("no DISPLAY and no xvfb-run")
        cmd = ["xvfb-run", "-a", *cmd]
    env = {**os.environ, "PYTHONPATH": str(root)}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=root)
    if res.returncode == 77:
        pytest.skip("glfw could not open a window")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "window ok" in res.stdout
