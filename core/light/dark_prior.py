"""The dark prior: light is held dark from the directions no observed surface can receive it from.

Radiance from there is unobservable, and without a prior the smallest SH coefficients fill it with
ringing that tilts the dominant direction (a compact light near the zenith over a room whose lower
hemisphere nobody faces). `dark_gram` gives the (nb, nb) float64 Gram matrix of those directions,
which the light fit adds to its regulariser (`light.dark_prior` times it).
"""

from __future__ import annotations

import functools

import numpy as np

from core.directions import fibonacci_sphere
from core.light import sh as shm

#: directions on which `dark_gram` measures observability (equal weights 4 pi / N).
DARK_DIRS = 512


@functools.lru_cache(maxsize=1)
def dark_basis() -> np.ndarray:
    """(DARK_DIRS, 16) float64 SH basis on the spherical-Fibonacci directions (cached)."""
    return shm.basis(fibonacci_sphere(DARK_DIRS).astype(np.float64))  # (N, 16)


def dark_gram(H: np.ndarray, coverage: float) -> tuple[np.ndarray, float]:
    """Gram matrix of the directions the data cannot see, for the prior that the light is dark
    there. H (nb, nb): the light step's data matrix (Σ albedo² Σ w T Tᵀ). The observability of light
    from direction ω is o(ω) = Y(ω)ᵀ H Y(ω), the summed squared response of the samples to a unit
    light from ω; u(ω) = clip(1 - o(ω) / (coverage · max o), 0, 1) weighs the unseen ones, and
    G = (4π/N) Σ u(ω) Y(ω) Y(ω)ᵀ (nb, nb; G = I when nothing is seen, since the basis is
    orthonormal), so that `dark_prior` · lᵀ G l (times the data term's trace / nb) penalises the
    light's energy over the unseen directions. Returns (G, unseen fraction of the sphere)."""
    nb = H.shape[0]
    Y = dark_basis()[:, :nb]
    o = np.einsum("ni,ij,nj->n", Y, H, Y)
    top = float(o.max()) if o.size else 0.0
    if not top > 0 or not np.isfinite(top):
        return np.eye(nb), 1.0
    u = np.clip(1.0 - o / (coverage * top), 0.0, 1.0)
    G = (Y * u[:, None]).T @ Y * (4.0 * np.pi / len(Y))
    return 0.5 * (G + G.T), float(u.mean())
