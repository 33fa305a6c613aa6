"""Visible emitters: lamps, windows and screens the camera sees directly (issue 31).

A diffuse surface of albedo a under the light l shows at most a · (T_unoccluded(n) · l) per channel.
A sample far brighter than that for every albedo the scene has (or clipped where the light
predicts far less) is not a diffuse surface: it is kept out of the diffuse fit and grouped with its
neighbours in the world into emitters. Each emitter joins the light as a distant cap at its
reconstructed direction (seen from the centre of the diffuse samples), with a radiance bounded by
what the lit surfaces show: its power is at most the band-1 light the fit finds arriving from its
direction. Diffuse surfaces see bands 0..2 only (Â_3 = 0), and the fit already holds the emitter's
light there, so the emitter adds its band 3 alone: the diffuse shading stays the fit's, the radiance
map and the shadows it casts gain the compact source.

Functions on float64 rows: colour (m, 3) linear RGB, points and normals (m, 3) world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from core.light import sh as shm

_LUM = shm.LUMINANCE
#: Σ_m Y_1m(ω)² = 3 / 4π for any unit ω (the addition theorem).
_BAND1_SUM = 3.0 / (4.0 * np.pi)


@dataclass
class Emitter:
    """One visible emitter, world frame.

    direction : (3,) float64 unit, from the diffuse samples' centre towards the emitter.
    solid_angle : sr it subtends from there (its samples' spread as a disc).
    colour : (3,) float64 linear radiance (gain-corrected, the light's units), bounded by the
        band-1 light the fit finds from its direction.
    position : (3,) float64 world point (mean of its samples), metres.
    samples : number of samples it was found from.
    """

    direction: np.ndarray
    solid_angle: float
    colour: np.ndarray
    position: np.ndarray
    samples: int

    def as_dict(self) -> dict:
        return {
            "direction": np.round(self.direction, 6).tolist(),
            "solid_angle": round(float(self.solid_angle), 6),
            "colour": np.round(self.colour, 6).tolist(),
            "position": np.round(self.position, 6).tolist(),
            "samples": int(self.samples),
        }


def brighter_than_diffuse(
    colour: np.ndarray,
    normals: np.ndarray,
    light: np.ndarray,
    albedo_max: np.ndarray,
    ratio: float,
) -> np.ndarray:
    """(m,) bool: rows whose luminance exceeds `ratio` times the brightest a diffuse surface with
    their normal could show under `light` (16, 3), with albedo at most `albedo_max` (3,) per
    channel and no occlusion, and `ratio` times half the brightest any of these rows' surfaces
    could show. A clipped row needs no case of its own: its true luminance is at least the observed.
    colour, normals (m, 3); normals unit."""
    c = np.asarray(colour, np.float64)
    n = np.asarray(normals, np.float64)
    if len(c) == 0:
        return np.zeros(0, dtype=bool)
    pred = (shm.unoccluded_transfer(n) @ np.asarray(light, np.float64)) * albedo_max[None, :]
    pl = np.maximum(pred @ _LUM, 0.0)
    obs = c @ _LUM
    # and at least half as bright as the brightest surface the light can make: where a surface
    # faces away from the light the band-limited prediction is near 0 (or rings below it), and a
    # dim surface lit by what the fit misses would pass
    floor = 0.5 * max(float(np.max(pl)), 1e-300)
    return obs > ratio * np.maximum(pl, floor)


def near(points: np.ndarray, others: np.ndarray, radius: float) -> np.ndarray:
    """(m,) bool: rows of `points` (m, 3) within `radius` metres of any row of `others` (k, 3)."""
    if len(points) == 0 or len(others) == 0:
        return np.zeros(len(points), dtype=bool)
    d, _ = cKDTree(np.asarray(others, np.float64)).query(np.asarray(points, np.float64), k=1,
                                                         distance_upper_bound=radius)
    return np.isfinite(d)


def group(points: np.ndarray, radius: float, min_samples: int) -> list[np.ndarray]:
    """The rows of `points` (m, 3) in world-connected groups (neighbours within `radius` metres)
    of at least `min_samples`, largest first: a list of (k,) int64 row indices."""
    m = len(points)
    if m < max(min_samples, 1):
        return []
    pairs = cKDTree(np.asarray(points, np.float64)).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, lab = connected_components(g, directed=False)
    out = [np.flatnonzero(lab == k) for k in np.unique(lab)]
    out = [ix for ix in out if len(ix) >= min_samples]
    return sorted(out, key=len, reverse=True)


def emitter_from_samples(points: np.ndarray, centre: np.ndarray, light: np.ndarray) -> Emitter | None:
    """The emitter of one group of sample points (k, 3), seen from `centre` (3,), its radiance
    bounded by the band 1 of `light` (16, 3) from its direction; None when it is at the centre."""
    P = np.asarray(points, np.float64)
    pos = P.mean(axis=0)
    v = pos - np.asarray(centre, np.float64)
    dist = float(np.linalg.norm(v))
    if not dist > 0:
        return None
    d = v / dist
    # the spread across the line of sight as a disc: var = R² / 4 per axis, area = 4π σ1 σ2
    Q = P - pos
    Q = Q - np.outer(Q @ d, d)
    ev = np.sort(np.linalg.eigvalsh(Q.T @ Q / len(Q)))[::-1]
    sig = np.sqrt(np.maximum(ev[:2], 0.0))
    area = max(4.0 * np.pi * float(sig[0] * sig[1]), 1e-8)
    omega = min(area / dist**2, 2.0 * np.pi)
    y1 = shm.basis(d[None])[0, 1:4]  # (3,) band-1 basis at d
    shown = np.maximum(y1 @ np.asarray(light, np.float64)[1:4], 0.0)  # (3,) band 1 towards d
    colour = shown / (omega * _BAND1_SUM)
    return Emitter(d, omega, colour, pos, len(P))


def emitter_sh(e: Emitter) -> np.ndarray:
    """(16, 3) SH of emitter `e` as a small cap of its radiance and solid angle (Ω · Y(d) ·
    colour), band 3 only (the fit's bands 0-2 already hold its light on the lit surfaces)."""
    y = shm.basis(np.asarray(e.direction, np.float64)[None])[0] * e.solid_angle
    keep = shm.BAND_OF == 3
    return np.where(keep[:, None], y[:, None] * np.asarray(e.colour)[None, :], 0.0)
