"""Ground-truth light of the synthetic sequences: a circular area light whose radiance falls off
from its centre to its border plus a dim sky, projected into 16 SH coefficients by quadrature
(the paper's section 5.3 set-up). Functions on (N, 3) unit directions; light (16, 3) float64 linear
RGB in the convention of docs/DESIGN.md section 2 (radiance arriving from direction w).

The light is defined in the room frame (z up, core.synth.room) and projected directly in the world
frame: L_world(w) = L_room(room_from_world w), evaluated on world-frame quadrature directions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from core.directions import fibonacci_sphere
from core.light import sh

#: quadrature directions for the SH projection (equal weights 4 pi / N). The area light's 20 deg
#: cap then holds about 500 of them; the projection error is far below the colour noise.
N_QUADRATURE = 16384


@dataclass(frozen=True)
class AreaSky:
    """Area light + sky, room frame. Angles in radians, colours linear RGB (relative units)."""

    #: elevation of the area light's centre above the horizon.
    elevation: float = np.radians(60.0)
    #: azimuth of the centre (from room +x towards +y).
    azimuth: float = np.radians(-50.0)
    #: angular radius of the disc; radiance cos^2(pi/2 * theta / radius) inside, 0 outside.
    radius: float = np.radians(20.0)
    #: peak radiance colour of the area light (slightly warm).
    area_rgb: tuple[float, float, float] = (1.0, 0.86, 0.70)
    #: area light on/off factor (light-switch sequence: 0 while off).
    area_on: float = 1.0
    #: sky irradiance on an upward surface relative to the area light's irradiance facing it.
    sky_ratio: float = 0.2
    #: sky colour (cool), radiance shape (0.3 + 0.7 cos(zenith)) above the horizon, 0 below.
    sky_rgb: tuple[float, float, float] = (0.70, 0.82, 1.0)

    def centre(self) -> np.ndarray:
        ce = np.cos(self.elevation)
        return np.array(
            [ce * np.cos(self.azimuth), ce * np.sin(self.azimuth), np.sin(self.elevation)]
        )


def _area_profile(dirs_room: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """(N,) area light radiance profile in [0, 1] at room-frame directions (N, 3)."""
    th = np.arccos(np.clip(dirs_room @ centre, -1.0, 1.0))
    return np.where(th < radius, np.cos(0.5 * np.pi * th / radius) ** 2, 0.0)


def _sky_profile(dirs_room: np.ndarray) -> np.ndarray:
    """(N,) sky radiance profile, 0 below the horizon."""
    z = dirs_room[:, 2]
    return np.where(z > 0, 0.3 + 0.7 * z, 0.0)


def _sky_scale(spec: AreaSky) -> float:
    """Sky radiance factor giving `sky_ratio` x the area light's irradiance (numerically)."""
    return _sky_scale_cached(spec.radius, spec.sky_ratio)


@functools.lru_cache(maxsize=16)
def _sky_scale_cached(radius: float, sky_ratio: float) -> float:
    d = fibonacci_sphere(N_QUADRATURE).astype(np.float64)
    w = 4 * np.pi / len(d)
    c = np.array([0.0, 0.0, 1.0])  # the area light's irradiance facing it does not depend on
    e_area = (_area_profile(d, c, radius) * np.maximum(d @ c, 0)).sum() * w  # its direction
    e_sky = (_sky_profile(d) * np.maximum(d[:, 2], 0)).sum() * w
    return sky_ratio * e_area / e_sky


def radiance_room(spec: AreaSky, dirs_room: np.ndarray) -> np.ndarray:
    """(N, 3) radiance of the (unprojected) light at room-frame unit directions (N, 3)."""
    d = np.asarray(dirs_room, dtype=np.float64)
    area = _area_profile(d, spec.centre(), spec.radius)[:, None] * np.array(spec.area_rgb)
    sky = _sky_profile(d)[:, None] * np.array(spec.sky_rgb) * _sky_scale(spec)
    return spec.area_on * area + sky


def project_world(spec: AreaSky, world_from_room: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(16, 3) float64 SH coefficients of the light in the world frame, times `scale`."""
    d_w = fibonacci_sphere(N_QUADRATURE).astype(np.float64)
    R = np.asarray(world_from_room, dtype=np.float64)[:3, :3]
    d_room = d_w @ R  # rows: (R^T d_w)^T
    vals = radiance_room(spec, d_room)
    return sh.project(vals, d_w, 4 * np.pi / len(d_w)) * scale


def peak_unoccluded(l: np.ndarray, n_normals: int = 4000) -> float:
    """Largest channel of the unoccluded diffuse radiance (albedo 1) over all normals, for (16, 3)
    light l: max_n max_c (T_unocc(n) . l)_c."""
    n = fibonacci_sphere(n_normals).astype(np.float64)
    return float((sh.unoccluded_transfer(n) @ l).max())
