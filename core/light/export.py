"""Export the first three SH bands (9 coefficients) to game-engine conventions.

Our light (docs/DESIGN.md section 2): `l` (16, 3), real orthonormal SH, no Condon-Shortley phase,
index i = l(l+1)+m, L(ω) = Σ_i l_i Y_i(ω) is the *radiance* arriving from ω, world axes = the first
camera's OpenCV frame (x right, y down, z forward; right-handed). Basis constants
c = (0.282095, 0.488603 (y), 0.488603 (z), 0.488603 (x), 1.092548 (xy), 1.092548 (yz),
0.315392 (3z²-1), 1.092548 (xz), 0.546274 (x²-y²)). Irradiance E(n) = Σ_i Â_l l_i Y_i(n) with
Â = (π, 2π/3, π/4); a Lambertian surface of albedo a reflects a·E(n)/π.

Axes. Engines are y-up. `engine_from_world(up, handed)` gives the (3, 3) matrix M (rows: engine x,
y, z axes in world coordinates) with engine +y = `up` (default -y of the world, or the floor normal
when known), engine +x = world +x made orthogonal to up, and
- three.js, right-handed y-up (camera looks down -z): z = x × y. Default: (x, -y, -z) of the world.
- Unity, left-handed y-up (camera looks down +z): z = -(x × y). Default: (x, -y, z) of the world,
  a reflection (det -1), as the change of handedness requires.
Coefficients are re-expressed so that L_engine(ω_e) = L(Mᵀ ω_e) (`core.light.sh.rotate(l, M)`, exact
for bands <= 2 under any orthogonal M, reflections included).

three.js `SphericalHarmonics3` (src/math/SphericalHarmonics3.js): `coefficients[i]` is a Vector3
(r, g, b) for i = 0..8 in the same (l, m) order and the same basis constants as ours (getBasisAt);
`getAt(n)` = Σ c_i Y_i(n) is the radiance and `getIrradianceAt(n)` multiplies by
(0.886227, 2·0.511664, 2·0.429043, 0.743125 / 0.247708, 0.429043) = Â_l·Y constants, i.e. E(n).
`LightProbe.sh` holds radiance coefficients, and three's shaders apply BRDF_Lambert = albedo/π to
getIrradianceAt. So three.js coefficients are exactly our radiance coefficients in three's axes
(no scale factor): `to_threejs(l)` -> (9, 3).

Unity `SphericalHarmonicsL2` (docs: Manual "Light Probes: technical information", order
L00, L1-1 (y), L10 (z), L11 (x), L2-2 (xy), L2-1 (yz), L20 (zz), L21 (xz), L22 (xx-yy) per
channel, index sh[channel, i]): Unity stores the coefficients pre-multiplied by the basis
constant, convolved with the clamped cosine and divided by π, so the built-in shaders'
ShadeSH9 polynomial (Sloan, "Stupid SH tricks", appendix A10):
    unity_SHA{r,g,b} = (u3, u1, u2, u0 - u6),   unity_SHB{r,g,b} = (u4, u5, 3·u6, u7),
    unity_SHC = (u8_r, u8_g, u8_b),
    ShadeSH9(n) = dot(SHA, (n, 1)) + dot(SHB, (xy, yz, zz, zx)) + SHC·(x² - y²)
                = Σ_i u_i P_i(n)  with P = (1, y, z, x, xy, yz, 3z²-1, xz, x²-y²)
returns E(n)/π, the diffuse light that Unity multiplies with the albedo. Hence
    u_i = (Â_l / π) · c_i · l_i   (l in Unity axes).
Check: uniform radiance C gives l_0 = C / 0.282095 and u_0 = C, what `AddAmbientLight(C)` adds.
`to_unity(l)` -> (3, 9) laid out as sh[channel, i]; `unity_shader_constants(u)` gives the seven
float4 shader constants.
"""

from __future__ import annotations

import numpy as np

from core.directions import fibonacci_sphere
from core.light import sh as shm

BASIS_CONST = np.array(
    [0.282095, 0.488603, 0.488603, 0.488603, 1.092548, 1.092548, 0.315392, 1.092548, 0.546274]
)
A_HAT9 = shm.A_HAT[shm.BAND_OF[:9]]


def engine_from_world(up: np.ndarray | None = None, handed: str = "right") -> np.ndarray:
    """(3, 3) float64 matrix M, rows = engine x, y, z axes in world coordinates (v_e = M v_w);
    handed = "right" (three.js) or "left" (Unity); up defaults to -y of the world."""
    if handed not in ("right", "left"):
        raise ValueError(f"handed must be 'right' or 'left', got {handed!r}")
    u = np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64).reshape(3)
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"up must be a finite non-zero vector, got {up!r}")
    u = u / n
    x = np.array([1.0, 0.0, 0.0]) - u * u[0]
    if np.linalg.norm(x) < 1e-3:
        x = np.array([0.0, 0.0, 1.0]) - u * u[2]
    x /= np.linalg.norm(x)
    z = np.cross(x, u)
    if handed == "left":
        z = -z
    return np.stack([x, u, z])


def _in_engine_axes(l: np.ndarray, M: np.ndarray) -> np.ndarray:
    l = np.asarray(l, dtype=np.float64)
    if l.shape != (16, 3):
        raise ValueError(f"light: expected (16, 3), got {l.shape}")
    return shm.rotate(l, M)


def to_threejs(l: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """(16, 3) world radiance SH -> (9, 3) three.js SphericalHarmonics3 coefficients (radiance,
    three.js right-handed y-up axes); row i is `coefficients[i]` = (r, g, b)."""
    return _in_engine_axes(l, engine_from_world(up, "right"))[:9]


def to_unity(l: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """(16, 3) world radiance SH -> (3, 9) Unity SphericalHarmonicsL2 values sh[channel, i]
    (irradiance/π, basis constants folded in, Unity left-handed y-up axes)."""
    le = _in_engine_axes(l, engine_from_world(up, "left"))[:9]
    u = le * (A_HAT9 / np.pi * BASIS_CONST)[:, None]
    return u.T.copy()


def unity_shader_constants(u: np.ndarray) -> dict[str, np.ndarray]:
    """Unity (3, 9) sh[channel, i] -> the built-in shader constants unity_SHAr/g/b, unity_SHBr/g/b,
    unity_SHC, each (4,) float64."""
    u = np.asarray(u, dtype=np.float64)
    out = {}
    for c, name in enumerate("rgb"):
        out[f"unity_SHA{name}"] = np.array([u[c, 3], u[c, 1], u[c, 2], u[c, 0] - u[c, 6]])
        out[f"unity_SHB{name}"] = np.array([u[c, 4], u[c, 5], 3.0 * u[c, 6], u[c, 7]])
    out["unity_SHC"] = np.array([u[0, 8], u[1, 8], u[2, 8], 1.0])
    return out


def unity_shade_sh9(consts: dict[str, np.ndarray], normals: np.ndarray) -> np.ndarray:
    """Unity's ShadeSH9 formula on the shader constants. normals : (N, 3) unit, Unity axes ->
    (N, 3) diffuse light (E/π) per channel."""
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    n1 = np.stack([x, y, z, np.ones_like(x)], axis=1)
    vb = np.stack([x * y, y * z, z * z, z * x], axis=1)
    vc = x * x - y * y
    out = np.zeros((len(n), 3))
    for c, name in enumerate("rgb"):
        out[:, c] = n1 @ consts[f"unity_SHA{name}"] + vb @ consts[f"unity_SHB{name}"]
    out += vc[:, None] * consts["unity_SHC"][None, :3]
    return out


def threejs_basis(normals: np.ndarray) -> np.ndarray:
    """three.js SphericalHarmonics3.getBasisAt for (N, 3) unit normals -> (N, 9)."""
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack(
        [
            np.full_like(x, 0.282095),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=1,
    )


def threejs_get_at(coeffs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """three.js SphericalHarmonics3.getAt: (9, 3) coefficients, (N, 3) normals -> (N, 3) radiance."""
    return threejs_basis(normals) @ np.asarray(coeffs, dtype=np.float64)


def threejs_get_irradiance_at(coeffs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """three.js SphericalHarmonics3.getIrradianceAt (its literal constants) -> (N, 3) irradiance."""
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    c = np.asarray(coeffs, dtype=np.float64)
    r = c[0] * 0.886227 + np.zeros((len(n), 1))
    r = r + c[1] * (2.0 * 0.511664 * y)[:, None]
    r = r + c[2] * (2.0 * 0.511664 * z)[:, None]
    r = r + c[3] * (2.0 * 0.511664 * x)[:, None]
    r = r + c[4] * (2.0 * 0.429043 * x * y)[:, None]
    r = r + c[5] * (2.0 * 0.429043 * y * z)[:, None]
    r = r + c[6] * (0.743125 * z * z - 0.247708)[:, None]
    r = r + c[7] * (2.0 * 0.429043 * x * z)[:, None]
    r = r + c[8] * (0.429043 * (x * x - y * y))[:, None]
    return r


def engine_sh(l: np.ndarray) -> tuple[np.ndarray, float]:
    """(16, 3) estimate -> (SH for the engines, t): the estimate itself (t = 0) when the irradiance
    its first three bands give, E(n) = Σ Â_l l_i Y_i(n), is non-negative for every normal (what
    three.js's getIrradianceAt and Unity's ShadeSH9 return), else the estimate smoothed by the
    smallest heat-kernel strength t (`core.light.sh.windowed`, bisection to 1e-4) that makes it so.
    The maps (core.light.envmap.radiance_sh) are smoothed more: radiance rings where irradiance,
    a clamped-cosine average, does not."""
    l = np.asarray(l, dtype=np.float64)
    if l.shape != (16, 3):
        raise ValueError(f"light: expected (16, 3), got {l.shape}")
    P = shm.unoccluded_transfer(fibonacci_sphere(4096).astype(np.float64))
    if (P @ shm.windowed(l, 0.0, 3)).min() >= 0.0:
        return l, 0.0
    return shm.nonnegative_window(l, P, 3)


def export_json(l: np.ndarray, up: np.ndarray | None = None) -> dict:
    """Both exports as plain lists (for light.json / AR apps), of `engine_sh(l)`; "sh_window_t" is
    its t (0: the estimate unchanged)."""
    l, t = engine_sh(l)
    u = to_unity(l, up)
    return {
        "sh_window_t": t,
        "threejs_SphericalHarmonics3": to_threejs(l, up).tolist(),
        "unity_SphericalHarmonicsL2": u.tolist(),
        "unity_shader_constants": {k: v.tolist() for k, v in unity_shader_constants(u).items()},
    }
