"""Light estimation (paper section 3.1 / Gruber et al. 2012): the room's light as 16 real SH
coefficients per colour channel, fitted by robust least squares to how the real surfaces look,
and what users take away from it.

- `sh`: the SH basis and its constants (docs/DESIGN.md), dominant direction, rotation.
- `estimator`: `LightEstimator` (one `.update(...)` per frame -> `LightEstimate`), with
  `fit` (robust least squares over SH with per-cluster albedo), `dark_prior` (light held dark
  where nothing observed can receive it), `albedo` (albedo clusters) and `smoothing` (output
  smoothing that steps aside on change), and `emitters` (lamps and windows seen directly, kept
  out of the fit and added to the light as compact sources).
- `envmap`: equirectangular and cube environment maps, EXR / PNG, sRGB previews.
- `export`: the first three bands for Unity and three.js.
"""

from core.light.estimator import LightEstimate, LightEstimator, at_camera_gain

__all__ = ["LightEstimate", "LightEstimator", "at_camera_gain"]
