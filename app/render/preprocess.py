"""A tiny GLSL preprocessor: `#include "file"` and per-stage defines. No GL needed.

Shader files (shaders/*.glsl) hold every stage of one pass: `#version` on line 1, then code split by
`#if defined VERTEX_SHADER` / `#if defined FRAGMENT_SHADER`. `stage_sources(path)` returns the text
of each stage present, with `#define <STAGE>` inserted right after `#version` and every
`#include "name.glsl"` replaced, recursively, by the file it names (looked up beside the including
file, then in the include directories). `#pragma once` in an included file skips repeats. A circular
include or a missing file is a `ShaderSourceError` naming the chain of files and the line.

Each returned `ShaderSource` keeps a line map so that a compiler message "0:LINE(...)" can be turned
back into "file:line" (`ShaderSource.locate`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
SHADER_DIR = ROOT / "shaders"
INCLUDE_DIR = SHADER_DIR / "include"

STAGES = ("VERTEX_SHADER", "GEOMETRY_SHADER", "FRAGMENT_SHADER")
_STAGE_KEYS = {
    "VERTEX_SHADER": "vertex_shader",
    "GEOMETRY_SHADER": "geometry_shader",
    "FRAGMENT_SHADER": "fragment_shader",
}
_INCLUDE_RE = re.compile(r'^\s*#\s*include\s+(?:"([^"]+)"|<([^>]+)>)\s*(//.*)?$')
_VERSION_RE = re.compile(r"^\s*#\s*version\s+\d+")
_PRAGMA_ONCE_RE = re.compile(r"^\s*#\s*pragma\s+once\s*$")


class ShaderSourceError(ValueError):
    """Bad shader source: missing file, circular include, missing #version (file and line named)."""


@dataclass
class ShaderSource:
    """Preprocessed source of one stage.

    text : the GLSL handed to the compiler
    lines : for each output line (0-based), the (file, 1-based line) it came from; ("<generated>", 0)
        for inserted lines
    """

    text: str
    lines: list[tuple[str, int]] = field(default_factory=list)

    def locate(self, line: int) -> tuple[str, int]:
        """Output line number (1-based, as compilers print it) -> (file, line)."""
        if 1 <= line <= len(self.lines):
            return self.lines[line - 1]
        return ("<unknown>", line)

    def annotate_log(self, log: str) -> str:
        """Rewrite "0:LINE(COL)" / "0(LINE)" / "ERROR: 0:LINE" references in a compiler log into
        "file:line" so a person can find the line."""

        def sub(m: re.Match) -> str:
            f, ln = self.locate(int(m.group(2)))
            return f"{Path(f).name}:{ln}{m.group(3) or ''}"

        return re.sub(r"\b(\d+)[:(](\d+)(\(\d+\)|\))?", sub, log)


def _resolve(name: str, current: Path | None, include_dirs: list[Path]) -> Path | None:
    candidates = []
    if current is not None:
        candidates.append(current.parent / name)
    candidates += [d / name for d in include_dirs]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    return None


def _expand(
    path: Path,
    include_dirs: list[Path],
    chain: list[Path],
    once: set[Path],
    out: list[str],
    lines: list[tuple[str, int]],
    top: bool,
) -> None:
    try:
        text = path.read_text()
    except OSError as e:
        raise ShaderSourceError(f"{path}: cannot read shader source ({e})") from None
    src_lines = text.splitlines()
    if not top and src_lines and any(_PRAGMA_ONCE_RE.match(s) for s in src_lines):
        if path in once:
            return
        once.add(path)
    for i, line in enumerate(src_lines, start=1):
        if _PRAGMA_ONCE_RE.match(line):
            continue
        if not top and _VERSION_RE.match(line):
            raise ShaderSourceError(f"{path}:{i}: an included file must not contain #version")
        m = _INCLUDE_RE.match(line)
        if m is None:
            if re.match(r"^\s*#\s*include\b", line):
                raise ShaderSourceError(f'{path}:{i}: malformed #include (use #include "name.glsl")')
            out.append(line)
            lines.append((str(path), i))
            continue
        name = m.group(1) or m.group(2)
        inc = _resolve(name, path, include_dirs)
        if inc is None:
            where = ", ".join(str(d) for d in [path.parent, *include_dirs])
            raise ShaderSourceError(f'{path}:{i}: #include "{name}" not found (searched {where})')
        if inc in chain:
            loop = " -> ".join(p.name for p in [*chain, inc])
            raise ShaderSourceError(f"{path}:{i}: circular #include: {loop}")
        _expand(inc, include_dirs, [*chain, inc], once, out, lines, top=False)


def preprocess(
    path: str | Path,
    defines: dict[str, str | int | float | None] | None = None,
    include_dirs: list[str | Path] | None = None,
) -> ShaderSource:
    """Expand includes of the shader file `path` and insert `#define NAME VALUE` lines right after
    its `#version` line (which must be the first line). Returns the `ShaderSource`."""
    path = Path(path).resolve()
    if not path.is_file():
        raise ShaderSourceError(f"{path}: shader file not found")
    dirs = [Path(d).resolve() for d in (include_dirs if include_dirs is not None else [INCLUDE_DIR])]
    out: list[str] = []
    lines: list[tuple[str, int]] = []
    _expand(path, dirs, [path], set(), out, lines, top=True)
    if not out or not _VERSION_RE.match(out[0]):
        raise ShaderSourceError(f"{path}:1: the first line must be #version (got {out[:1]!r})")
    extra = []
    for k, v in (defines or {}).items():
        if not re.fullmatch(r"[A-Za-z_]\w*", k):
            raise ShaderSourceError(f"{path}: bad define name {k!r}")
        extra.append(f"#define {k}" if v is None else f"#define {k} {v}")
    out[1:1] = extra
    lines[1:1] = [("<generated>", 0)] * len(extra)
    return ShaderSource("\n".join(out) + "\n", lines)


def stage_sources(
    path: str | Path,
    defines: dict[str, str | int | float | None] | None = None,
    include_dirs: list[str | Path] | None = None,
) -> dict[str, ShaderSource]:
    """The stages a shader file defines (those whose `<STAGE>` macro it tests), keyed by moderngl's
    program() argument names (vertex_shader, fragment_shader, geometry_shader)."""
    raw = Path(path).read_text() if Path(path).is_file() else ""
    full = preprocess(path, defines, include_dirs)  # raises for missing files / bad includes
    present = [s for s in STAGES if re.search(rf"\b{s}\b", full.text) or s in raw]
    if "VERTEX_SHADER" not in present:
        raise ShaderSourceError(f"{path}: no '#if defined VERTEX_SHADER' section")
    out = {}
    for s in present:
        out[_STAGE_KEYS[s]] = preprocess(path, {s: None, **(defines or {})}, include_dirs)
    return out


def shader_path(name: str) -> Path:
    """shaders/<name>.glsl (name without extension)."""
    return SHADER_DIR / f"{name}.glsl"
