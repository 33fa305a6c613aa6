"""Real spherical harmonics, 4 bands (16 coefficients), docs/DESIGN.md section 2.

Real, orthonormal over the sphere, no Condon-Shortley phase, index i = l(l+1)+m.
Functions on (..., 3) unit directions; light `l` is (16, 3) linear RGB radiance coefficients.
"""

from __future__ import annotations

import numpy as np

from core.directions import fibonacci_sphere

N_COEFFS = 16
N_BANDS = 4
#: Â_l, the clamped-cosine convolution weights for bands l = 0..3 (Â_3 = 0).
A_HAT = np.array([np.pi, 2.0 * np.pi / 3.0, np.pi / 4.0, 0.0])
#: band index l of each coefficient i.
BAND_OF = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3])
#: Rec. 709 luminance weights used for the dominant direction.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
Y1 = 0.488603


def n_coeffs(bands: int) -> int:
    """Coefficients used by the first `bands` bands (1 -> 1, 2 -> 4, 3 -> 9, 4 -> 16)."""
    return bands * bands


def basis(dirs: np.ndarray) -> np.ndarray:
    """dirs : (..., 3) unit vectors -> (..., 16) basis values Y_i, same float dtype (float32 kept)."""
    d = np.asarray(dirs)
    dt = d.dtype if d.dtype in (np.float32, np.float64) else np.float64
    d = d.astype(dt, copy=False)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = np.empty(d.shape[:-1] + (16,), dtype=dt)
    out[..., 0] = 0.282095
    out[..., 1] = Y1 * y
    out[..., 2] = Y1 * z
    out[..., 3] = Y1 * x
    out[..., 4] = 1.092548 * x * y
    out[..., 5] = 1.092548 * y * z
    out[..., 6] = 0.315392 * (3 * z * z - 1)
    out[..., 7] = 1.092548 * x * z
    out[..., 8] = 0.546274 * (x * x - y * y)
    out[..., 9] = 0.590044 * y * (3 * x * x - y * y)
    out[..., 10] = 2.890611 * x * y * z
    out[..., 11] = 0.457046 * y * (5 * z * z - 1)
    out[..., 12] = 0.373176 * z * (5 * z * z - 3)
    out[..., 13] = 0.457046 * x * (5 * z * z - 1)
    out[..., 14] = 1.445306 * z * (x * x - y * y)
    out[..., 15] = 0.590044 * x * (x * x - 3 * y * y)
    return out


def evaluate(coeffs: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """coeffs : (16,) or (16, C); dirs : (..., 3) -> (...,) or (..., C) function values."""
    return basis(dirs) @ coeffs


def project(values: np.ndarray, dirs: np.ndarray, weights: np.ndarray | float) -> np.ndarray:
    """Quadrature projection. values : (N,) or (N, C) at dirs : (N, 3) with solid-angle weights
    (N,) or scalar (sr) -> (16,) or (16, C) coefficients."""
    Y = basis(dirs).astype(np.float64)
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (len(Y),))
    return (Y * w[:, None]).T @ np.asarray(values, dtype=np.float64)


def unoccluded_transfer(normals: np.ndarray) -> np.ndarray:
    """Closed-form transfer of an unoccluded point: T_lm = (Â_l / π) Y_lm(n).
    normals : (..., 3) unit -> (..., 16) same float dtype."""
    Y = basis(normals)
    return Y * (A_HAT[BAND_OF] / np.pi).astype(Y.dtype)


def irradiance_weights() -> np.ndarray:
    """(16,) per-coefficient Â_l / π."""
    return A_HAT[BAND_OF] / np.pi


def luminance(l: np.ndarray) -> np.ndarray:
    """(16, 3) light -> (16,) luminance coefficients."""
    return np.asarray(l, dtype=np.float64) @ LUMINANCE


def dominant_direction(l: np.ndarray) -> np.ndarray:
    """(16, 3) light -> (3,) unit dominant direction d = normalize(l̄_3, l̄_1, l̄_2) (towards the
    light). Returns (0, 0, 0) when band 1 is zero."""
    lb = luminance(l)
    v = np.array([lb[3], lb[1], lb[2]])
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.zeros(3)


def dominant_radiance(l: np.ndarray) -> np.ndarray:
    """(16, 3) light -> (3,) per-channel radiance of the directional light whose band 1 matches:
    |(l_3, l_1, l_2)| / 0.488603."""
    l = np.asarray(l, dtype=np.float64)
    return np.linalg.norm(l[[3, 1, 2], :], axis=0) / Y1


def directional_light(direction: np.ndarray, radiance: np.ndarray | float = 1.0) -> np.ndarray:
    """SH projection (16, 3) of a delta light of given per-channel radiance integral from
    `direction` (unit): l_i = Y_i(d) * radiance."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    rad = np.broadcast_to(np.asarray(radiance, dtype=np.float64), (3,))
    return basis(d)[:, None] * rad[None, :]


def rotation_matrix_band1(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of directions -> (3, 3) matrix acting on band-1 coefficients (y, z, x order)."""
    P = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=np.float64)  # (x,y,z) -> (y,z,x)
    return P @ R @ P.T


def rotate(l: np.ndarray, R: np.ndarray, n_dirs: int = 2000) -> np.ndarray:
    """Rotate SH light (16, C) by the direction rotation R (3, 3): returns l' with
    L'(ω) = L(Rᵀ ω). Exact for bands <= 3 by least-squares refit on Fibonacci directions."""
    d = fibonacci_sphere(n_dirs).astype(np.float64)
    vals = evaluate(l, d @ R)  # L(R^T ω) with ω rows: (R^T ω)^T = ω^T R
    Y = basis(d)
    sol, *_ = np.linalg.lstsq(Y, vals, rcond=None)
    return sol


#: smallest heat-kernel strength t (`heat_window`) at which the 4-band SH of a single directional
#: light is non-negative and falls monotonically with the angle from the light: every light that is
#: the projection of a non-negative radiance then gives a non-negative, ringing-free map
#: (tests/core/light/test_sh.py derives it again by bisection on the Legendre series).
RINGING_FREE_T = 0.3188


def heat_window(t: float, bands: int = N_BANDS) -> np.ndarray:
    """(16,) float64 per-coefficient weights exp(-t l (l + 1)) of the heat kernel (a Gaussian on
    the sphere) of strength t >= 0 (steradians, the diffusion time); coefficients of bands >= `bands`
    get 0. Band 0 always keeps weight 1, so the mean radiance is unchanged."""
    if not np.isfinite(t) or t < 0:
        raise ValueError(f"heat_window: t must be finite and >= 0, got {t!r}")
    band = BAND_OF
    return np.where(band < bands, np.exp(-t * band * (band + 1)), 0.0)


def windowed(l: np.ndarray, t: float, bands: int = N_BANDS) -> np.ndarray:
    """(16, C) light -> (16, C) light smoothed by `heat_window(t, bands)`."""
    l = np.asarray(l, dtype=np.float64)
    return l * heat_window(t, bands)[:, None] if l.ndim == 2 else l * heat_window(t, bands)


#: the strongest smoothing `nonnegative_window` tries: band 0 alone, to float precision.
MAX_WINDOW_T = 20.0


def nonnegative_window(l: np.ndarray, P: np.ndarray, bands: int, t_min: float = 0.0
                       ) -> tuple[np.ndarray, float]:
    """(windowed(l, t, bands), t) for the smallest t >= t_min (bisection to 1e-4) at which
    P @ windowed(l, t, bands) is non-negative in every entry; P (K, 16) maps SH to the values that
    must not be negative (the basis at check directions for radiance, the unoccluded transfer
    for irradiance). When even MAX_WINDOW_T does not make it so (a negative band 0), t is
    MAX_WINDOW_T."""
    def ok(t):
        return (P @ windowed(l, t, bands)).min() >= 0.0

    lo = float(t_min)
    if ok(lo):
        return windowed(l, lo, bands), lo
    hi = MAX_WINDOW_T
    if not ok(hi):
        return windowed(l, hi, bands), hi
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return windowed(l, hi, bands), hi
