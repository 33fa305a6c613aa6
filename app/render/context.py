"""OpenGL contexts: headless EGL by default, or the current context of a window (glfw).

The renderer takes any `moderngl.Context` and draws into its own offscreen framebuffers, so the
headless path (tests, `probeless play --headless`, Mesa llvmpipe here, NVIDIA EGL on GPU machines)
and the live window share one code path; only the final `Renderer.present()` differs.
"""

from __future__ import annotations

import ctypes.util

import moderngl

#: OpenGL version the shaders need (GLSL 330 core).
GL_REQUIRE = 330


class RenderContextError(RuntimeError):
    """No usable OpenGL context; the message says what to install."""


_EGL_HINT = (
    "install the EGL and Mesa drivers: `apt-get install libegl1 libgl1-mesa-dri` "
    "(headless Mesa llvmpipe), or the NVIDIA driver's libEGL_nvidia on GPU machines"
)


def egl_library() -> str | None:
    """Path/name of libEGL as the dynamic loader finds it, or None."""
    return ctypes.util.find_library("EGL")


def create_context(headless: bool = True, require: int = GL_REQUIRE) -> moderngl.Context:
    """A moderngl context.

    headless=True: a standalone EGL context (no display needed). headless=False: attach to the
    context current in this thread (make a glfw window's context current first); the renderer still
    renders offscreen and `Renderer.present()` draws into the window.
    Raises RenderContextError naming the library to install when EGL is missing.
    """
    if not headless:
        try:
            return moderngl.create_context(require=require)
        except Exception as e:  # noqa: BLE001 - re-raised with a hint
            raise RenderContextError(
                f"no current OpenGL {require // 100}.{require % 100 // 10} context to attach to "
                f"({e}); create a window (glfw) and make its context current first"
            ) from e
    if egl_library() is None:
        raise RenderContextError(f"libEGL not found: {_EGL_HINT}")
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=require)
    except Exception as e:  # noqa: BLE001 - re-raised with a hint
        raise RenderContextError(
            f"could not create a headless EGL OpenGL {require / 100:.1f} context ({e}); {_EGL_HINT}"
        ) from e
    return ctx


def context_info(ctx: moderngl.Context) -> dict:
    """Renderer / version strings and the limits the renderer uses."""
    return {
        "renderer": ctx.info.get("GL_RENDERER", "?"),
        "version": ctx.info.get("GL_VERSION", "?"),
        "vendor": ctx.info.get("GL_VENDOR", "?"),
        "max_samples": int(ctx.max_samples),
        "max_texture_units": int(ctx.max_texture_units),
    }
