"""GLSL programs built from shaders/*.glsl with strict uniform access.

`Program` wraps a moderngl.Program: sampler units are assigned once when it is built (per frame
only what changes is written), and writing an unknown (or optimised-out) uniform raises
`UniformError` listing the known names instead of passing silently. Compile errors are re-raised as
`ShaderCompileError` with the compiler's line numbers mapped back to file:line.
"""

from __future__ import annotations

from pathlib import Path

import moderngl
import numpy as np

from app.render.preprocess import ShaderSource, shader_path, stage_sources


class UniformError(KeyError):
    """A uniform name the program does not have (or the compiler removed as unused)."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message readable
        return str(self.args[0])


class ShaderCompileError(RuntimeError):
    """A GLSL compile / link error, with lines mapped to the source files."""


class Program:
    """A compiled pass.

    name : shader file stem (shaders/<name>.glsl)
    samplers : {uniform name: texture unit}, set once here
    defines : extra #define NAME VALUE lines
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        name: str,
        samplers: dict[str, int] | None = None,
        defines: dict | None = None,
        path: str | Path | None = None,
    ):
        self.ctx = ctx
        self.name = name
        path = Path(path) if path is not None else shader_path(name)
        self.sources: dict[str, ShaderSource] = stage_sources(path, defines)
        try:
            self.prog = ctx.program(**{k: s.text for k, s in self.sources.items()})
        except moderngl.Error as e:
            msg = str(e)
            for stage, src in self.sources.items():
                if stage.split("_")[0] in msg.lower():
                    msg = src.annotate_log(msg)
                    break
            raise ShaderCompileError(f"{path.name}: {msg}") from None
        self.uniforms = {
            k: self.prog[k] for k in self.prog if isinstance(self.prog[k], moderngl.Uniform)
        }
        self.samplers = dict(samplers or {})
        for k, unit in self.samplers.items():
            self._uniform(k).value = int(unit)

    def _uniform(self, name: str) -> moderngl.Uniform:
        u = self.uniforms.get(name)
        if u is None:
            known = ", ".join(sorted(self.uniforms)) or "none"
            raise UniformError(
                f"{self.name}: no active uniform {name!r} (unknown, or unused and removed by the "
                f"compiler); active: {known}"
            )
        return u

    def __contains__(self, name: str) -> bool:
        return name in self.uniforms

    def __setitem__(self, name: str, value) -> None:
        """Write a uniform: scalars/tuples via .value, numpy arrays (matrices column-major as GLSL
        wants: pass the row-major numpy matrix, it is transposed here) via .write()."""
        u = self._uniform(name)
        if name in self.samplers:
            raise UniformError(f"{self.name}: sampler {name!r} has its unit fixed at build time")
        if isinstance(value, np.ndarray):
            a = value.astype(np.float32) if value.dtype.kind == "f" else value.astype(np.int32)
            if a.ndim == 2 and a.shape[0] == a.shape[1] and a.shape[0] in (3, 4) and u.dimension in (9, 16):
                a = a.T
            u.write(np.ascontiguousarray(a).tobytes())
        else:
            u.value = value

    def __getitem__(self, name: str):
        return self._uniform(name).value

    def release(self) -> None:
        self.prog.release()
