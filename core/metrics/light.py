"""Light metrics for the evaluation (the paper's section 5), pure numpy: how the estimated light
differs from the truth.

SH light is (16, 3) linear RGB (docs/DESIGN.md section 2); sequences of them stack a leading frame
axis F. Loops run over frames at most.

- `dot_stats`: dominant-direction dot product against ground truth, mean and std.
- `envmap`, `envmap_error`: docs/DESIGN.md section 2's environment-map error (core.light.envmap's).
- `sh_relative_change`, `settled_flicker`: frame-to-frame flicker of the light (all frames;
  from `FLICKER_SETTLED` on).
- `light_switches`, `frames_to_follow`: how many frames the estimate needs after a switch to
  agree with the truth again; `frames_to_settle`: to reach its new level and stay there.
"""

from __future__ import annotations

import numpy as np

from core.frames import check_same_shape, check_shape
from core.light import sh as shm
from core.light.envmap import env_error, equirect
from core.tolerances import TOL

#: default environment-map size for the error (equirectangular, width = 2 x height), pixels.
ENVMAP_SIZE = (64, 32)


def dominant_directions(sh_seq: np.ndarray) -> np.ndarray:
    """(F, 16, 3) SH lights -> (F, 3) unit dominant directions (zero where band 1 is zero)."""
    sh_seq = np.asarray(sh_seq, dtype=np.float64)
    check_shape("sh_seq", sh_seq, (None, 16, 3))
    lb = sh_seq @ shm.LUMINANCE  # (F, 16)
    v = lb[:, [3, 1, 2]]
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(n > TOL.unit_norm_min, v / np.maximum(n, TOL.unit_norm_min), 0.0)


def dot_stats(est_dirs: np.ndarray, true_dirs: np.ndarray) -> tuple[float, float]:
    """Dominant-direction agreement: (mean, std) over frames of est · true, both (F, 3) unit
    (the paper's Table 1). Frames where either is zero count as 0 (no direction = no agreement)."""
    e = np.asarray(est_dirs, dtype=np.float64)
    t = np.asarray(true_dirs, dtype=np.float64)
    check_shape("est_dirs", e, (None, 3))
    check_same_shape(e, t, "direction arrays")
    if len(e) == 0:
        raise ValueError("dot_stats needs at least one frame")
    d = np.einsum("fi,fi->f", e, t)
    return float(d.mean()), float(d.std())


def envmap(sh: np.ndarray, width: int = ENVMAP_SIZE[0], height: int = ENVMAP_SIZE[1], up=None):
    """Equirectangular radiance map (height, width, 3) float32 of SH light (16, 3): the project's
    one environment map, `core.light.envmap.equirect` (row 0 looks at `up`, default world -y)."""
    sh = np.asarray(sh, dtype=np.float64)
    check_shape("sh", sh, (16, 3))
    return equirect(sh, width, height, up)


def envmap_error(
    est_sh: np.ndarray,
    true_sh: np.ndarray,
    width: int = ENVMAP_SIZE[0],
    height: int = ENVMAP_SIZE[1],
    up: np.ndarray | None = None,
) -> float:
    """docs/DESIGN.md section 2: both environment maps normalised to unit mean (over pixels and
    channels), then the mean absolute pixel difference (`core.light.envmap.env_error` on
    `core.light.envmap.equirect` maps). Scale-free (the global albedo x light scale is unobservable);
    nan when a map's mean is not positive (an estimate of no light has no normalisation)."""
    return env_error(envmap(est_sh, width, height, up), envmap(true_sh, width, height, up))


def _per_frame(error, est_seq: np.ndarray, true_seq: np.ndarray, **kw) -> np.ndarray:
    """(F, 16, 3) estimated and true lights -> (F,) `error(est, true, **kw)` of each frame."""
    est_seq, true_seq = np.asarray(est_seq), np.asarray(true_seq)
    check_shape("est_seq", est_seq, (None, 16, 3))
    check_same_shape(est_seq, true_seq, "SH sequences")
    return np.array([error(e, t, **kw) for e, t in zip(est_seq, true_seq, strict=True)])


def envmap_errors(est_seq: np.ndarray, true_seq: np.ndarray, **kw) -> np.ndarray:
    """(F, 16, 3) estimated and true lights -> (F,) environment-map errors."""
    return _per_frame(envmap_error, est_seq, true_seq, **kw)


#: bands a light estimated from diffuse surfaces carries: band 3's Â is 0 (docs/DESIGN.md section 2),
#: so it is seen only through occlusion and the estimator uses 3 bands unless told otherwise.
DIFFUSE_BANDS = 3


def band_limited(sh: np.ndarray, bands: int) -> np.ndarray:
    """(..., 16, C) SH light -> a copy with the coefficients of bands >= `bands` set to 0."""
    out = np.array(sh, dtype=np.float64)
    if not 0 <= bands <= shm.N_BANDS:
        raise ValueError(f"bands must be 0..{shm.N_BANDS}, got {bands}")
    out[..., shm.n_coeffs(bands):, :] = 0.0
    return out


def bands_used(sh: np.ndarray) -> int:
    """(16, C) SH light -> how many bands it uses: 1 + the highest band with a non-zero
    coefficient (0 for no light). The estimator's output has exact zeros above its band count."""
    s = np.asarray(sh, dtype=np.float64)
    check_shape("sh", s, (16, None))
    nz = np.nonzero(np.any(s != 0, axis=1))[0]
    return int(shm.BAND_OF[nz[-1]]) + 1 if len(nz) else 0


def envmap_error_floor(true_sh: np.ndarray, bands: int = DIFFUSE_BANDS, **kw) -> float:
    """`envmap_error` of the truth's own first `bands` bands against the whole truth: what an
    estimate with `bands` bands scores when those bands are exact (0 at 4 bands). For a compact
    light most of its map lies in band 3 (the synthetic area light: luminance band norms 1.16 /
    1.77 / 1.96 / 2.15 for l = 0..3, 1.46 at 3 bands), which diffuse surfaces show only through
    occlusion: the metric then measures that band, not the estimate."""
    return envmap_error(band_limited(true_sh, bands), true_sh, **kw)


def irradiance_sh(sh: np.ndarray) -> np.ndarray:
    """(..., 16, C) radiance SH -> the SH of E(n) / π, the irradiance a surface of normal n
    receives over π (the radiance of a white unoccluded Lambertian surface): each band times
    Â_l / π (`core.light.sh.irradiance_weights`; band 3 drops out)."""
    s = np.asarray(sh, dtype=np.float64)
    return s * shm.irradiance_weights()[:, None]


def irradiance_error(
    est_sh: np.ndarray,
    true_sh: np.ndarray,
    width: int = ENVMAP_SIZE[0],
    height: int = ENVMAP_SIZE[1],
    up: np.ndarray | None = None,
    upward: bool = False,
) -> float:
    """docs/DESIGN.md section 2's map error (unit mean, mean absolute difference) on irradiance maps
    (`irradiance_sh`, indexed by the surface normal) instead of radiance maps: how differently
    the two lights shade an unoccluded diffuse object, which is what a virtual object's shading
    takes from the light. Unlike `envmap_error` it has no floor from band 3 (0 for an estimate
    equal to the truth's first three bands) and separates estimates whose radiance maps are
    all dominated by the band they cannot carry. It still counts normals that no surface in view
    has (in a room seen from above, those facing down: light from below is unobservable and the
    estimator holds it dark); `upward=True` compares only the map's upper half, the normals
    facing `up` (each half scaled to its own mean)."""
    a = envmap(irradiance_sh(est_sh), width, height, up)
    b = envmap(irradiance_sh(true_sh), width, height, up)
    if upward:
        a, b = a[: height // 2], b[: height // 2]
    return env_error(a, b)


def irradiance_errors(est_seq: np.ndarray, true_seq: np.ndarray, **kw) -> np.ndarray:
    """(F, 16, 3) estimated and true lights -> (F,) `irradiance_error`s."""
    return _per_frame(irradiance_error, est_seq, true_seq, **kw)


# --------------------------------------------------------------------------------------------
# temporal stability


def sh_relative_change(sh_seq: np.ndarray) -> np.ndarray:
    """(F, 16, 3) lights -> (F-1,) relative change ||l_f - l_{f-1}|| / ||l_{f-1}|| (Frobenius)."""
    s = np.asarray(sh_seq, dtype=np.float64)
    check_shape("sh_seq", s, (None, 16, 3))
    if len(s) < 2:
        return np.zeros(0)
    num = np.linalg.norm((s[1:] - s[:-1]).reshape(len(s) - 1, -1), axis=1)
    den = np.linalg.norm(s[:-1].reshape(len(s) - 1, -1), axis=1)
    return num / np.maximum(den, TOL.eval_sh_norm_floor)


#: frames the reconstruction needs to settle on a still camera: before, the light estimate
#: drifts with the model as it fills in, which `sh_relative_change` counts as flicker too.
FLICKER_SETTLED = 40


def settled_flicker(sh_seq: np.ndarray, start: int = FLICKER_SETTLED) -> float:
    """Mean `sh_relative_change` from frame `start` on (the steps into frames start..F-1): the
    wander of a settled estimate. NaN when the sequence has fewer than start + 2 frames."""
    ch = sh_relative_change(sh_seq)
    return float(np.mean(ch[start - 1:])) if len(ch) > start else float("nan")


def sh_irradiance(sh_seq: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(F, 16, 3) SH lights -> (F,) luminance of the irradiance (albedo 1, / pi: docs/DESIGN.md's
    transfer) on an unoccluded surface facing `normal` (3,), normalised here; raises ValueError
    for a non-finite or zero normal."""
    u = np.asarray(normal, dtype=np.float64).reshape(3)
    if not np.isfinite(u).all() or np.linalg.norm(u) == 0:
        raise ValueError(f"normal must be a finite non-zero 3-vector, got {u.tolist()}")
    t = shm.unoccluded_transfer((u / np.linalg.norm(u))[None])[0]
    return (t @ np.asarray(sh_seq, dtype=np.float64)) @ shm.LUMINANCE


def sh_intensity(sh_seq: np.ndarray) -> np.ndarray:
    """(F, 16, 3) -> (F,) luminance of the DC coefficient (proportional to the mean radiance)."""
    s = np.asarray(sh_seq, dtype=np.float64)
    check_shape("sh_seq", s, (None, 16, 3))
    return s[:, 0, :] @ shm.LUMINANCE


def light_switches(true_sh: np.ndarray, rel: float = 0.2) -> np.ndarray:
    """Frame indices f where the true light jumps: relative SH change from f-1 to f above `rel`.
    (F, 16, 3) -> (S,) int64."""
    return np.nonzero(sh_relative_change(true_sh) > rel)[0].astype(np.int64) + 1


def _switch_phases(sw: np.ndarray, F: int) -> list[tuple[int, int]]:
    """Switch frames (S,) -> [(start, end)] of each phase (end = the next switch or F); raises
    ValueError unless the switches increase within 1..F-1."""
    if np.any((sw < 1) | (sw >= F)) or np.any(np.diff(sw) <= 0):
        raise ValueError(f"switch frames must be increasing within 1..{F - 1}, got {sw.tolist()}")
    return list(zip(sw.tolist(), sw[1:].tolist() + [F], strict=True))


def follow_terms(
    est_sh: np.ndarray,
    true_sh: np.ndarray,
    switches: np.ndarray | None = None,
    dot_tol: float = 0.9,
    rel_tol: float = 0.2,
    directional_min: float = 0.1,
    up: np.ndarray | None = None,
) -> dict:
    """Per frame, what `frames_to_follow` tests (arguments as there):

    - `switches` (S,) int64: the switch frames used;
    - `ratio` (F,): the estimate's intensity over the truth's, after removing the global scale;
    - `err_i` (F,): the intensity error, |est / scale - true| / max(true, 0.25 x pre-switch true);
    - `dot` (F,): the dominant-direction dot product;
    - `directional` (F,) bool: the true light is directional (its direction is tested);
    - `good` (F,) bool: within tolerance (intensity, and direction where directional).

    With no switches only `switches` (empty) is returned: the scale is calibrated on the frames
    before the first one.
    """
    est_sh = np.asarray(est_sh, dtype=np.float64)
    true_sh = np.asarray(true_sh, dtype=np.float64)
    check_shape("est_sh", est_sh, (None, 16, 3))
    check_same_shape(est_sh, true_sh, "SH sequences")
    if up is None:
        ie, it = sh_intensity(est_sh), sh_intensity(true_sh)
    else:
        try:
            ie, it = sh_irradiance(est_sh, up), sh_irradiance(true_sh, up)
        except ValueError as e:
            raise ValueError(f"up: {e}") from None
    sw = light_switches(true_sh) if switches is None else np.asarray(switches, dtype=np.int64)
    if len(sw) == 0:
        return {"switches": sw}
    _switch_phases(sw, len(est_sh))  # validates
    pre = np.arange(min(5, sw[0] // 2), sw[0])
    ok = it[pre] > TOL.eval_sh_norm_floor
    if not ok.any():
        raise ValueError("no lit frames before the first switch to calibrate the scale")
    scale = max(float(np.median(ie[pre][ok] / it[pre][ok])), TOL.eval_sh_norm_floor)
    i_ref = float(np.median(it[pre][ok]))
    de, dt = dominant_directions(est_sh), dominant_directions(true_sh)
    lt = true_sh @ shm.LUMINANCE
    band1 = np.linalg.norm(lt[:, 1:4], axis=1)
    directional = band1 >= directional_min * np.abs(lt[:, 0])
    err_i = np.abs(ie / scale - it) / np.maximum(it, 0.25 * i_ref)
    dot = np.einsum("fi,fi->f", de, dt)
    good = (err_i <= rel_tol) & (~directional | (dot >= dot_tol))
    ratio = (ie / scale) / np.maximum(it, TOL.eval_sh_norm_floor)
    return {"switches": sw, "ratio": ratio, "err_i": err_i, "dot": dot,
            "directional": directional, "good": good}


def frames_to_follow(
    est_sh: np.ndarray,
    true_sh: np.ndarray,
    switches: np.ndarray | None = None,
    dot_tol: float = 0.9,
    rel_tol: float = 0.2,
    directional_min: float = 0.1,
    up: np.ndarray | None = None,
) -> list[int | None]:
    """For each light switch at frame s: the number of frames after s until the estimate is back
    within tolerance of the truth (0 = already right at frame s); None when it never gets there
    before the next switch / the end. The per-frame terms: `follow_terms`.

    "Within tolerance": intensity (DC luminance; with `up` (3,), the irradiance on an unoccluded
    surface facing `up`, luminance) after removing the unobservable global scale
    (the median est/true ratio over the frames before the first switch, skipping the first 5 as
    warm-up when there are enough) within `rel_tol` relative to max(true, 0.25 x pre-switch true),
    and, where the true light is directional (band-1 magnitude >= `directional_min` x DC), the
    dominant-direction dot product >= `dot_tol`.

    est_sh, true_sh : (F, 16, 3); switches : (S,) frame indices (default `light_switches`).

    Why `up`: the DC coefficient is the mean radiance over the whole sphere, its lower half
    included, which no surface of a room without a ceiling in view ever faces; a fit is free there
    (even one with the exact transfer puts the DC anywhere), so DC intensity can fail a fit that
    lights every visible surface right. The irradiance on the floor's normal is what the floor and
    anything standing on it receive, and is observed.
    """
    t = follow_terms(est_sh, true_sh, switches, dot_tol, rel_tol, directional_min, up)
    sw = t["switches"]
    if len(sw) == 0:
        return []
    out: list[int | None] = []
    for s, e in _switch_phases(sw, len(t["good"])):
        hit = np.nonzero(t["good"][s:e])[0]
        out.append(int(hit[0]) if len(hit) else None)
    return out


def frames_to_settle(
    est_sh: np.ndarray,
    switches: np.ndarray,
    rel_tol: float = 0.2,
    tail: int = 5,
) -> list[int | None]:
    """For each light switch at frame s: the number of frames after s until the estimate settles
    at its new level and stays there (the settling time of a step response), whatever that level's
    accuracy: from frame s + k to the end of the phase (the next switch or the end), every
    estimate is within `rel_tol` (relative L2 over all 48 coefficients) of the phase's final
    estimate (the coefficient-wise median of its last min(`tail`, phase length // 2) frames).
    `frames_to_follow` asks for agreement with the truth as well; this measures how fast the
    estimator responds, which is what a light switch tests. None when the phase has fewer than 2
    frames.

    est_sh : (F, 16, 3); switches : (S,) increasing frame indices in 1..F-1.
    """
    est_sh = np.asarray(est_sh, dtype=np.float64)
    check_shape("est_sh", est_sh, (None, 16, 3))
    out: list[int | None] = []
    for s, e in _switch_phases(np.asarray(switches, dtype=np.int64), len(est_sh)):
        if e - s < 2:
            out.append(None)
            continue
        t = min(tail, (e - s) // 2)
        ref = np.median(est_sh[e - t : e], axis=0)
        nref = max(float(np.linalg.norm(ref)), TOL.eval_sh_norm_floor)
        err = np.linalg.norm((est_sh[s:e] - ref).reshape(e - s, -1), axis=1) / nref
        bad = np.nonzero(err > rel_tol)[0]
        out.append(0 if len(bad) == 0 else int(bad[-1]) + 1)
    return out


