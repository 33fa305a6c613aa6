"""Environment maps from SH light (docs/DESIGN.md section 2): equirectangular and cube maps, OpenEXR
(float32 linear) and PNG (tone-mapped sRGB) output, the two sRGB previews of a map (`tonemap`, a
Reinhard curve; `percentile_preview`, a linear scale to a percentile) and the env-map error metric.

All maps are (H, W, 3) float32 linear radiance, the value of L(ω) = Σ_i l_i Y_i(ω) at each pixel's
direction. `equirect` and `cube_map` evaluate the SH they are given as it is (the error metric
compares those). Maps for people and tools (`radiance_sh`, `save_envmaps`, app.lightfile, the HUD)
first smooth the SH with the heat kernel (`core.light.sh.windowed`): at least
`sh.RINGING_FREE_T`, so a single directional light gives no ringing, and more where the estimate
itself would still go negative. Band 0 is untouched, so the map's mean radiance (its total power)
stays the estimate's exactly; the shape is blurred.

Frame of a map ("env frame", `env_frame`): the engines' y-up frame of core.light.export
(`engine_from_world(up, "right")`): `up` (default -y of the world, or the floor normal when known),
`right` = world +x made orthogonal to up (three.js and Unity +x), `forward` = up × right (three.js
-z, Unity +z: where a default engine camera looks; world +z for the default up).

Equirectangular layout, the one three.js (`equirectUv`: u = atan(z, x) / 2π + 0.5,
v = asin(y) / π + 0.5, EXRLoader putting the file's first row at v = 1) and Unity (Skybox/Panoramic
`ToRadialCoords`: u = 0.5 - atan2(z, x) / 2π, v = 1 - acos(y) / π, the file's first row at v = 1)
both sample: row 0 looks at the zenith (up), the last row at the nadir; the centre column looks
`right` (engine +x), the column at W/4 `forward`, the column at 3W/4 back; pixel (row i, col j) has
polar angle θ = π (i + 0.5) / H from up and azimuth φ = 2π (j + 0.5) / W - π, the direction
sin θ cos φ right + cos θ up - sin θ sin φ forward. One file serves both engines (Unity's z is
three.js's -z, and its formula's u runs the other way).

Cube map: six (N, N, 3) faces in the order +X, -X, +Y, -Y, +Z, -Z of OpenGL's cube-map texel
convention (row 0 = t = 0), for a three.js `CubeTexture` (flipY false): three.js samples a
non-render-target cube texture at (-x, y, z) of its direction (WebGLMaterials' envMapRotation
premultiplied by diag(-1, 1, 1)), so the face texel with GL direction (X, Y, Z) holds the radiance
from -X right + Y up - Z forward. Split the strip into its faces as images, top row first (as
CubeTextureLoader gives them; three.js's EXRLoader hands the rows over bottom first, so turn them
back), and make each a DataTexture of the CubeTexture. (Unity's cubemaps are not mirrored and would need the faces of
-right; import the equirectangular map there, Texture Shape Cube, Mapping Latitude-Longitude.)

The EXR files carry the frame in their header (`frame_attributes`): `probeless:world` (what the
world is), `probeless:up`, `probeless:right`, `probeless:forward` (v3f, world coordinates) and
`probeless:layout` (the layout in words).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import OpenEXR

from core import images
from core.directions import fibonacci_sphere
from core.frames import linear_to_srgb8
from core.light import sh as shm
from core.light.export import engine_from_world
from core.tolerances import TOL

DEFAULT_UP = np.array([0.0, -1.0, 0.0])
CUBE_FACES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def env_frame(up: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) float64 rows (right, up, forward) in world coordinates for the given up vector
    (default -y of the world): the engines' frame (core.light.export.engine_from_world, right-handed:
    forward = -z). Raises ValueError for a zero or non-finite up."""
    if up is not None:
        n = np.linalg.norm(np.asarray(up, dtype=np.float64))
        if not np.isfinite(n) or n < TOL.unit_norm_min:
            raise ValueError(f"env_frame: up must be a finite non-zero vector, got {up!r}")
    M = engine_from_world(up, "right")
    return np.stack([M[0], M[1], -M[2]])


def equirect_directions(width: int, height: int, up: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) float32 world unit directions of the equirectangular pixel centres."""
    if width < 1 or height < 1:
        raise ValueError(f"equirect: width and height must be >= 1, got {width}x{height}")
    r, u, f = env_frame(up)
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = 2.0 * np.pi * (np.arange(width) + 0.5) / width - np.pi
    st, ct = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    sp, cp = np.sin(phi)[None, :, None], np.cos(phi)[None, :, None]
    d = st * (cp * r - sp * f) + ct * u
    return d.astype(np.float32)


def equirect_uv(dirs: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """(..., 3) world directions -> (..., 2) float64 (column, row) in [0, 1) x [0, 1] of the
    equirectangular layout (multiply by (W, H) for pixels): the inverse of `equirect_directions`."""
    r, u, f = env_frame(up)
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    phi = np.arctan2(-(d @ f), d @ r)
    theta = np.arccos(np.clip(d @ u, -1.0, 1.0))
    return np.stack([(phi + np.pi) / (2 * np.pi) % 1.0, theta / np.pi], axis=-1)


def equirect(sh: np.ndarray, width: int, height: int, up: np.ndarray | None = None) -> np.ndarray:
    """sh : (16, 3) world SH light -> (H, W, 3) float32 linear radiance, equirectangular."""
    sh = _check_sh(sh)
    return shm.evaluate(sh, equirect_directions(width, height, up).astype(np.float64)).astype(
        np.float32
    )


#: directions on which `radiance_sh` checks non-negativity (spherical Fibonacci, about 3.2 degrees
#: apart: the windowed SH varies far more slowly; tests/core/light/test_envmap.py checks 40000).
_CHECK_DIRS = 4096


def radiance_sh(sh: np.ndarray, bands: int = shm.N_BANDS) -> tuple[np.ndarray, float]:
    """sh : (16, 3) estimate -> (windowed (16, 3), t): the SH for radiance maps, smoothed by the
    smallest heat-kernel strength t >= sh.RINGING_FREE_T (bisection to 1e-4) at which every
    channel is non-negative on _CHECK_DIRS directions (core.light.sh.nonnegative_window). A channel
    whose mean (band 0) is negative cannot be made non-negative: t stops at sh.MAX_WINDOW_T (band 0
    alone) and the writers clip it to 0."""
    return shm.nonnegative_window(_check_sh(sh), _check_basis(), bands, shm.RINGING_FREE_T)


@functools.cache
def _check_basis() -> np.ndarray:
    return shm.basis(fibonacci_sphere(_CHECK_DIRS).astype(np.float64))


def radiance_equirect(sh: np.ndarray, width: int, height: int, up: np.ndarray | None = None,
                      ) -> np.ndarray:
    """The map for people and tools: `equirect` of `radiance_sh(sh)`, clipped at 0 (only a negative
    band 0, or float rounding between check directions, has anything to clip)."""
    return np.maximum(equirect(radiance_sh(sh)[0], width, height, up), 0.0)


def radiance_cube_map(sh: np.ndarray, size: int, up: np.ndarray | None = None) -> np.ndarray:
    """`cube_map` of `radiance_sh(sh)`, clipped at 0 (as `radiance_equirect`)."""
    return np.maximum(cube_map(radiance_sh(sh)[0], size, up), 0.0)


def negative_fraction(img: np.ndarray) -> float:
    """Fraction of the pixels of an (..., 3) map with any channel below 0."""
    a = np.asarray(img)
    return float((a < 0).any(axis=-1).mean())


def cube_directions(size: int, up: np.ndarray | None = None) -> np.ndarray:
    """(6, N, N, 3) float32 world unit directions of the cube-map texel centres (faces in
    CUBE_FACES order, OpenGL texel convention, three.js's x mirror: X = -right, Y = up,
    Z = -forward)."""
    if size < 1:
        raise ValueError(f"cube map: size must be >= 1, got {size}")
    r, u, f = env_frame(up)
    X, Y, Z = -r, u, -f
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    tc, sc = np.meshgrid(c, c, indexing="ij")  # row -> t, column -> s
    sc, tc = sc[..., None], tc[..., None]
    # (major axis, s axis, t axis) per face, OpenGL spec table 8.19.
    faces = [
        X - sc * Z - tc * Y,
        -X + sc * Z - tc * Y,
        Y + sc * X + tc * Z,
        -Y + sc * X - tc * Z,
        Z + sc * X - tc * Y,
        -Z - sc * X - tc * Y,
    ]
    d = np.stack(faces)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.astype(np.float32)


def cube_map(sh: np.ndarray, size: int, up: np.ndarray | None = None) -> np.ndarray:
    """sh : (16, 3) -> (6, N, N, 3) float32 linear radiance faces (+X, -X, +Y, -Y, +Z, -Z)."""
    sh = _check_sh(sh)
    return shm.evaluate(sh, cube_directions(size, up).astype(np.float64)).astype(np.float32)


def cube_strip(faces: np.ndarray) -> np.ndarray:
    """(6, N, N, 3) faces -> (N, 6N, 3) horizontal strip in CUBE_FACES order (file layout)."""
    return np.concatenate(list(faces), axis=1)


def env_error(est: np.ndarray, ref: np.ndarray) -> float:
    """docs/DESIGN.md section 2: both maps scaled to unit mean (over all pixels and channels), then the
    mean absolute pixel difference. est, ref : same-shape float arrays. Returns nan when a map's
    mean is not positive (no meaningful normalisation) unless both are identically zero (0.0)."""
    a = np.asarray(est, dtype=np.float64)
    b = np.asarray(ref, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"env_error: shapes differ {a.shape} vs {b.shape}")
    ma, mb = a.mean(), b.mean()
    if not (np.isfinite(ma) and np.isfinite(mb)):
        return float("nan")
    if ma <= 0 or mb <= 0:
        return 0.0 if (not a.any() and not b.any()) else float("nan")
    return float(np.mean(np.abs(a / ma - b / mb)))


def tonemap(img: np.ndarray, key: float = 0.5) -> np.ndarray:
    """Linear radiance (..., 3) -> uint8 sRGB preview with a Reinhard curve: non-finite values 0,
    negatives clipped, scaled so the mean maps to `key`, x / (1 + x) per channel, sRGB encoding.
    Every highlight keeps some contrast (the PNG files and the evaluation's plots)."""
    x = np.nan_to_num(np.asarray(img, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    x = np.maximum(x, 0.0)
    m = x.mean()
    if m > 0:
        x = x * (key / m)
    return linear_to_srgb8(x / (1.0 + x))


def percentile_preview(img: np.ndarray, q: float = 99.0) -> np.ndarray:
    """Linear radiance (..., 3) -> uint8 sRGB preview scaled linearly so the q-th percentile (over
    all pixels and channels; q = 100: the maximum) is white: brighter values clip, negatives are
    black, and a percentile that is not positive leaves the scale at 1. Linear, so a small inset
    shows where the light is brightest (the HUD's and the AR video's insets)."""
    e = np.asarray(img)
    m = float(np.percentile(e, q)) if e.size else 1.0
    return linear_to_srgb8(np.clip(e / (m if m > 0 else 1.0), 0, 1))


#: the world of the maps' SH (docs/DESIGN.md), written into the EXR header.
WORLD = "first camera frame: OpenCV axes (x right, y down, z forward), metres"
EQUIRECT_LAYOUT = ("equirectangular for three.js equirectUv and Unity Skybox/Panoramic: row 0 = up, "
                   "centre column = right, column W/4 = forward, 3W/4 = back")
CUBE_LAYOUT = ("cube strip +X -X +Y -Y +Z -Z, OpenGL texel convention, for a three.js CubeTexture: "
               "X = -right, Y = up, Z = -forward (three.js samples cube textures at (-x, y, z))")


def frame_attributes(layout: str, up: np.ndarray | None = None) -> dict:
    """The EXR header attributes naming a map's frame: probeless:world, :up, :right, :forward
    (float32 (3,) -> v3f, world coordinates) and :layout (str)."""
    r, u, f = env_frame(up)
    return {"probeless:world": WORLD, "probeless:layout": layout,
            "probeless:up": u.astype(np.float32), "probeless:right": r.astype(np.float32),
            "probeless:forward": f.astype(np.float32)}


def read_exr_header(path: str | Path) -> dict:
    """The header attributes of an EXR file (OpenEXR's dict; v3f as float32 (3,))."""
    with OpenEXR.File(str(path)) as f:
        return dict(f.header())


def write_exr(path: str | Path, img: np.ndarray, attributes: dict | None = None) -> Path:
    """Write (H, W, 3) linear float32 RGB to OpenEXR (OpenEXR 3.x `OpenEXR.File` API, ZIP), with
    extra header attributes (str, float, float32 (3,) -> v3f)."""
    img = np.ascontiguousarray(np.asarray(img, dtype=np.float32))
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_exr: expected (H, W, 3), got {img.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              **(attributes or {})}
    with OpenEXR.File(header, {"RGB": img}) as f:
        f.write(str(path))
    return path


def read_exr(path: str | Path) -> np.ndarray:
    """Read an RGB OpenEXR written by `write_exr` -> (H, W, 3) float32."""
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            return np.asarray(ch["RGB"].pixels, dtype=np.float32)
        return np.stack([np.asarray(ch[c].pixels, dtype=np.float32) for c in "RGB"], axis=-1)


def write_png(path: str | Path, img: np.ndarray) -> Path:
    """PNG preview (`tonemap`) of a linear (H, W, 3) map (parent folders created)."""
    return images.write_png(path, tonemap(img))


def save_envmaps(
    sh: np.ndarray,
    out_dir: str | Path,
    stem: str = "env",
    width: int = 256,
    cube_size: int = 64,
    up: np.ndarray | None = None,
) -> dict[str, Path]:
    """Write `{stem}_equirect.exr/.png` (width x width/2) and `{stem}_cube.exr/.png` (a 6-face
    strip, CUBE_FACES order) of the non-negative radiance (`radiance_sh`) to out_dir; returns the
    paths by key."""
    out = Path(out_dir)
    eq = radiance_equirect(sh, width, max(1, width // 2), up)
    cb = cube_strip(radiance_cube_map(sh, cube_size, up))
    return {
        "equirect_exr": write_exr(out / f"{stem}_equirect.exr", eq,
                                  frame_attributes(EQUIRECT_LAYOUT, up)),
        "equirect_png": write_png(out / f"{stem}_equirect.png", eq),
        "cube_exr": write_exr(out / f"{stem}_cube.exr", cb, frame_attributes(CUBE_LAYOUT, up)),
        "cube_png": write_png(out / f"{stem}_cube.png", cb),
    }


def _check_sh(sh: np.ndarray) -> np.ndarray:
    a = np.asarray(sh, dtype=np.float64)
    if a.shape != (16, 3):
        raise ValueError(f"sh: expected shape (16, 3), got {a.shape}")
    return a
