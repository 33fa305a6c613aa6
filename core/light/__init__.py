"""Light estimation (paper section 3.1 / Gruber et al. 2012): the room's light as 16 real SH
coefficients per colour channel, fitted by robust least squares to how the real surfaces look,
and what users take away from it.

- `sh`: the SH basis and its constants (docs/DESIGN.md), dominant direction, rotation.
- `estimator`: `LightEstimator` (one `.update(...)` per frame -> `LightEstimate`), with
  `albedo` (per-cluster albedos) and `smoothing` (output smoothing that steps aside on change).
- `envmap`: equirectangular and cube environment maps, EXR / PNG.
- `export`: the first three bands for Unity and three.js.
"""

from core.light.estimator import LightEstimate, LightEstimator, at_camera_gain

__all__ = ["LightEstimate", "LightEstimator", "at_camera_gain"]
