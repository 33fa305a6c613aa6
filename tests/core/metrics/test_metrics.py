"""Properties of core.metrics.light: identities, symmetry, scale invariance, known values, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core import metrics as M
from core.directions import fibonacci_sphere
from core.light import sh as shm
from core.masks import dilate


@pytest.fixture
def img(rng) -> np.ndarray:
    """A smooth random 120x160 sRGB image (a photo-like texture, not white noise)."""
    a = rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)
    return cv2.GaussianBlur(a, (0, 0), 3)


def _noisy(img, rng, levels):
    return np.clip(img.astype(int) + rng.integers(-levels, levels + 1, img.shape), 0, 255).astype(
        np.uint8
    )


# ---- image differences


def test_sad_identity_symmetry_and_known_value(img, rng):
    other = _noisy(img, rng, 5)
    assert M.sad(img, img) == 0
    assert M.sad(img, other) == M.sad(other, img)
    b = img.copy()
    b[0, 0, 0] = 255 - b[0, 0, 0] if b[0, 0, 0] < 128 else 0
    assert M.sad(img, b) == abs(int(img[0, 0, 0]) - int(b[0, 0, 0]))


def test_sad_triangle_inequality(img, rng):
    b, c = _noisy(img, rng, 9), _noisy(img, rng, 9)
    assert M.sad(img, c) <= M.sad(img, b) + M.sad(b, c)


def test_msad_is_median():
    assert M.msad(np.array([5, 1, 100])) == 5.0
    with pytest.raises(ValueError):
        M.msad(np.array([]))


def test_quality_range_and_known_values(img):
    assert M.quality(img, img) == 100.0
    black = np.zeros_like(img)
    white = np.full_like(img, 255)
    assert M.quality(black, white) == pytest.approx(0.0)
    off = np.clip(img.astype(int) + 51, 0, 255).astype(np.uint8)
    mask = (img <= 204).all(axis=2)  # no clipping there: exactly 51 levels = 20 %
    assert M.quality(img, off, mask) == pytest.approx(80.0)
    assert M.quality(img, off, np.zeros(img.shape[:2], bool)) == 100.0


def test_quality_region_is_stricter_than_whole_image(img):
    """A local change scores lower over its region than over the whole image."""
    b = img.copy()
    b[40:60, 40:60] = 0
    region = np.zeros(img.shape[:2], bool)
    region[30:70, 30:70] = True
    assert M.quality(img, b, region) < M.quality(img, b) < 100.0


def test_region_mask_contains_dilated_virtual_and_changed_pixels(img):
    vm = np.zeros(img.shape[:2], bool)
    vm[50, 50] = True
    ar1 = img.copy()
    ar1[10, 10] = img[10, 10] // 2  # a shadow pixel in method 1 only
    ar2 = img.copy()
    ar2[100, 150] = 255 - img[100, 150]  # something else in method 2
    m = M.region_mask(vm, img, (ar1, ar2), radius=3)
    assert m[47:54, 47:54].all() and not m[46, 50] and not m[50, 54]
    assert m[10, 10] and m[100, 150]
    assert m.sum() == 49 + 2
    # a 1-level rounding difference is not "affected"
    ar3 = np.clip(img.astype(int) + 1, 0, 255).astype(np.uint8)
    assert M.region_mask(np.zeros_like(vm), img, (ar3,), radius=0).sum() == 0


def test_image_bad_input(img):
    with pytest.raises(ValueError):
        M.sad(img, img[:, :-1])
    with pytest.raises(ValueError):
        M.sad(img.astype(np.float32), img)
    with pytest.raises(ValueError):
        M.quality(img, img, np.ones((3, 3), bool))
    with pytest.raises(ValueError):
        dilate(np.ones((4, 4), bool), -1)


# ---- FLIP


def test_flip_identity_and_noise_below_threshold(img, rng):
    mean, frac = M.flip_stats(img, img)
    assert mean == 0.0 and frac == 0.0
    mean, frac = M.flip_stats(img, _noisy(img, rng, 2))
    assert frac == 0.0, "+-2 levels of noise must stay below the visibility threshold"
    assert 0 < mean < M.FLIP_THRESHOLD


def test_flip_sees_a_shadow_and_masks(img):
    b = img.copy()
    b[40:80, 40:80] = (b[40:80, 40:80] * 0.7).astype(np.uint8)
    region = np.zeros(img.shape[:2], bool)
    region[40:80, 40:80] = True
    mean_r, frac_r = M.flip_stats(img, b, region)
    mean_a, frac_a = M.flip_stats(img, b)
    assert frac_r > 0.9 and mean_r > M.FLIP_THRESHOLD
    assert mean_a < mean_r and frac_a < frac_r
    assert M.flip_stats(img, b, np.zeros_like(region)) == (0.0, 0.0)
    e = M.flip_map(img, b)
    assert e.shape == img.shape[:2] and e.dtype == np.float32 and 0 <= e.min() and e.max() <= 1


# ---- light


def _random_light(rng, n=1):
    """Plausible lights: ambient + a directional light, projected to SH."""
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        amb = np.zeros((16, 3))
        amb[0] = 0.5 / 0.282095
        out.append(amb + shm.directional_light(d, rng.uniform(1, 3, 3)))
    return np.array(out)


def test_dominant_directions_match_core_sh(rng):
    L = _random_light(rng, 5)
    d = M.dominant_directions(L)
    for i in range(5):
        np.testing.assert_allclose(d[i], shm.dominant_direction(L[i]), atol=1e-12)
    assert np.allclose(M.dominant_directions(np.zeros((1, 16, 3))), 0)


def test_dot_stats(rng):
    d = rng.normal(size=(10, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert M.dot_stats(d, d) == pytest.approx((1.0, 0.0))
    assert M.dot_stats(d, -d) == pytest.approx((-1.0, 0.0))
    mean, std = M.dot_stats(d, np.roll(d, 1, axis=0))
    dots = np.sum(d * np.roll(d, 1, axis=0), axis=1)
    assert (mean, std) == pytest.approx((dots.mean(), dots.std()))
    with pytest.raises(ValueError):
        M.dot_stats(d, d[:5])


def test_envmap_matches_sh_evaluation(rng):
    from core.light.envmap import equirect_directions

    L = _random_light(rng)[0]
    d = equirect_directions(32, 16).astype(np.float64)
    np.testing.assert_allclose(M.envmap(L, 32, 16), shm.evaluate(L, d), rtol=1e-5, atol=1e-5)


def test_envmap_error_properties(rng):
    L1, L2 = _random_light(rng, 2)
    assert M.envmap_error(L1, L1) == 0.0
    assert M.envmap_error(L1, 3.7 * L1) == pytest.approx(0.0, abs=1e-6)  # scale-free (float32 maps)
    assert M.envmap_error(L1, L2) == pytest.approx(M.envmap_error(L2, L1))
    assert M.envmap_error(L1, L2) > 0.05
    assert np.isnan(M.envmap_error(np.zeros((16, 3)), L1))  # no light: no normalisation

    # a bigger rotation about "up" gives a bigger error
    def R(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    e_small = M.envmap_error(L1, shm.rotate(L1, R(0.2)))
    e_big = M.envmap_error(L1, shm.rotate(L1, R(1.5)))
    assert 0 < e_small < e_big
    errs = M.envmap_errors(np.array([L1, L2]), np.array([L1, L1]))
    assert errs.shape == (2,) and errs[0] == 0 and errs[1] > 0


def test_irradiance_map_matches_brute_force_cosine_integral(rng):
    """Fast path (each band times Â_l / π) against the integral it stands for: E(n) / π =
    (1 / π) ∫ L(ω) max(0, n·ω) dω over 20,000 Fibonacci directions, at every map pixel's normal.
    Â_3 = 0 exactly, so band 3 must vanish from the irradiance and not from the radiance."""
    from core.light.envmap import equirect_directions

    L = _random_light(rng)[0]
    normals = equirect_directions(16, 8).astype(np.float64).reshape(-1, 3)
    w = fibonacci_sphere(20000).astype(np.float64)
    radiance = shm.evaluate(L, w)  # (K, 3)
    ref = np.maximum(normals @ w.T, 0.0) @ radiance * (4.0 / len(w))  # (4π/K) / π
    fast = M.envmap(M.irradiance_sh(L), 16, 8).reshape(-1, 3)
    np.testing.assert_allclose(fast, ref, atol=2e-3 * np.abs(ref).max())
    only3 = M.irradiance_sh(L - M.band_limited(L, 3))
    assert np.abs(only3).max() == 0.0
    assert np.abs(M.envmap(L - M.band_limited(L, 3), 16, 8)).max() > 0.1


def test_irradiance_error_ignores_band_3_and_envmap_error_floor():
    """The synthetic area light carries most of its radiance map in band 3, which diffuse
    surfaces cannot show (Â_3 = 0): its own first three bands score 1.46 on docs/DESIGN.md's map
    error (what a perfect 3-band estimate scores) and exactly 0 on the irradiance
    error; the irradiance error still tells a good estimate from a turned one."""
    from core.synth import light_sh

    L = light_sh("static", 0, 30)
    L3 = M.band_limited(L, 3)
    floor = M.envmap_error_floor(L)
    assert floor == pytest.approx(M.envmap_error(L3, L))
    assert 1.3 < floor < 1.6
    assert M.envmap_error_floor(L, bands=4) == 0.0
    assert M.envmap_error_floor(L3, bands=3) == 0.0
    assert M.irradiance_error(L3, L) == pytest.approx(0.0, abs=1e-6)
    assert M.irradiance_error(2.5 * L3, L) == pytest.approx(0.0, abs=1e-6)  # scale-free
    R = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # 90 degrees about world y
    turned = shm.rotate(L3, R)
    e_turned, e_dc = M.irradiance_error(turned, L), M.irradiance_error(M.band_limited(L, 1), L)
    assert e_turned > 0.2 and e_dc > 0.2
    assert M.irradiance_error(turned, L) == pytest.approx(M.irradiance_error(L, turned))
    errs = M.irradiance_errors(np.array([L3, turned]), np.array([L, L]))
    assert errs.shape == (2,) and errs[0] < 1e-6 and errs[1] == pytest.approx(e_turned)
    with pytest.raises(ValueError, match="bands"):
        M.band_limited(L, 5)
    # upward: the upper half of the irradiance maps only, each half at unit mean
    from core.light.envmap import env_error

    a = M.envmap(M.irradiance_sh(turned))[:16]
    b = M.envmap(M.irradiance_sh(L))[:16]
    assert M.irradiance_error(turned, L, upward=True) == pytest.approx(env_error(a, b))
    assert M.irradiance_error(3 * L3, L, upward=True) == pytest.approx(0.0, abs=1e-6)
    assert M.irradiance_error(turned, L, upward=True) != pytest.approx(e_turned, rel=0.01)
    assert [M.bands_used(M.band_limited(L, b)) for b in range(5)] == [0, 1, 2, 3, 4]
    assert M.bands_used(np.zeros((16, 3))) == 0


def test_envmap_error_matches_quadrature_reference(rng):
    """Fast path (equirect pixels) against an obviously correct reference: unit-mean maps compared
    on Fibonacci directions with sin-theta-free equal weights differ only by the equirect's area
    distortion, so both must rank a near and a far light the same way and agree within 50 %."""
    L1, L2 = _random_light(rng, 2)
    dirs = fibonacci_sphere(4000).astype(np.float64)

    def ref(a, b):
        ea, eb = shm.evaluate(a, dirs), shm.evaluate(b, dirs)
        return np.abs(ea / ea.mean() - eb / eb.mean()).mean()

    near = shm.rotate(
        L1, np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    )
    assert (M.envmap_error(L1, near) < M.envmap_error(L1, L2)) == (ref(L1, near) < ref(L1, L2))
    assert M.envmap_error(L1, L2) == pytest.approx(ref(L1, L2), rel=0.5)


# ---- temporal


def test_sh_relative_change(rng):
    L = _random_light(rng)[0]
    seq = np.array([L, L, 1.1 * L, 1.1 * L])
    np.testing.assert_allclose(M.sh_relative_change(seq), [0.0, 0.1, 0.0], atol=1e-12)
    assert M.sh_relative_change(seq[:1]).shape == (0,)
    with pytest.raises(ValueError):
        M.sh_relative_change(np.zeros((3, 9, 3)))


def test_settled_flicker_counts_the_steps_from_its_start_frame():
    """Steps into frames start..F-1 only: a drift over the first frames is left out."""
    base = np.ones((16, 3))
    seq = np.stack([base * (2.0 if f < 3 else 1.0) + (0.01 * base if f % 2 and f >= 3 else 0)
                    for f in range(8)])
    ch = M.sh_relative_change(seq)
    assert M.settled_flicker(seq, start=3) == pytest.approx(np.mean(ch[2:]))
    assert M.settled_flicker(seq, start=4) == pytest.approx(np.mean(ch[3:]))
    assert M.settled_flicker(seq, start=4) < 0.011 < M.settled_flicker(seq, start=3)
    assert np.isnan(M.settled_flicker(seq, start=7)) and np.isnan(M.settled_flicker(seq[:1]))
    assert np.isfinite(M.settled_flicker(seq, start=6))
    assert M.FLICKER_SETTLED == 40


def test_image_change(img):
    assert M.image_change(img, img) == 0.0
    b = np.clip(img.astype(int) + 3, 0, 255).astype(np.uint8)
    mask = (img <= 252).all(axis=2)
    assert M.image_change(img, b, mask) == pytest.approx(3.0)


def _switch_sequence(rng, lag):
    """30 frames: light on, off at 10, on again at 20; the estimate (scaled by 0.7, the
    unobservable scale) follows each switch `lag` frames late."""
    on = _random_light(rng)[0]
    off = np.zeros((16, 3))
    off[0] = 0.05 / 0.282095  # a dim ambient remains
    true = np.array([on] * 10 + [off] * 10 + [on] * 10)
    est = true.copy()
    for s in (10, 20):
        est[s : s + lag] = true[s - 1]
    return 0.7 * est, true


@pytest.mark.parametrize("lag", [0, 1, 4])
def test_frames_to_follow_counts_the_lag(rng, lag):
    est, true = _switch_sequence(rng, lag)
    assert M.light_switches(true).tolist() == [10, 20]
    assert M.frames_to_follow(est, true) == [lag, lag]


def test_follow_terms_per_frame(rng):
    est, true = _switch_sequence(rng, 4)
    t = M.follow_terms(est, true)
    assert t["switches"].tolist() == [10, 20]
    # the scale (0.7) is removed: ratio 1 and no error wherever the estimate has caught up
    caught = np.r_[0:10, 14:20, 24:30]
    assert np.allclose(t["ratio"][caught], 1.0, rtol=1e-9)
    assert np.allclose(t["err_i"][caught], 0.0, atol=1e-9)
    assert t["good"][caught].all() and not t["good"][[10, 13, 20, 23]].any()
    # the lagging frames after the switch off hold the lit level: far too bright
    assert (t["ratio"][10:14] > 2).all()
    assert np.allclose(t["dot"][caught][t["directional"][caught]], 1.0)
    assert M.follow_terms(true[:10], true[:10])["switches"].tolist() == []
    # frames_to_follow counts from these terms
    assert M.frames_to_follow(est, true) == [4, 4]


def test_frames_to_follow_never_and_none(rng):
    est, true = _switch_sequence(rng, 0)
    est[10:20] = est[9]  # never switches off
    assert M.frames_to_follow(est, true) == [None, 0]
    assert M.frames_to_follow(true[:10], true[:10]) == []
    with pytest.raises(ValueError):
        M.frames_to_follow(est, true, switches=np.array([0]))


def test_frames_to_follow_checks_direction(rng):
    est, true = _switch_sequence(rng, 0)
    # after switching on again the estimate has the light from the opposite side
    flipped = est[20:].copy()
    flipped[:, 1:4] *= -1
    est[20:] = flipped
    assert M.frames_to_follow(est, true)[1] is None


@pytest.mark.parametrize("lag", [0, 1, 4])
def test_frames_to_settle_counts_the_lag_even_when_the_level_is_wrong(rng, lag):
    est, true = _switch_sequence(rng, lag)
    assert M.frames_to_settle(est, np.array([10, 20])) == [lag, lag]
    # the estimate settles on a wrong direction after the second switch: still settled in `lag`
    flipped = est.copy()
    flipped[20 + lag :, 1:4] *= -1
    assert M.frames_to_settle(flipped, np.array([10, 20]))[1] == lag
    assert M.frames_to_follow(flipped, true)[1] is None  # the truth-based measure says never


def test_frames_to_settle_late_wobble_and_short_phase(rng):
    est, _ = _switch_sequence(rng, 0)
    est[16] *= 2.0  # a late excursion in the off phase: settled only after it
    assert M.frames_to_settle(est, np.array([10, 20]))[0] == 7
    # switches given at 10 and 26: the first phase holds the real switch at 20, so it settles
    # only 10 frames in; a 4-frame phase is judged on its last 2; a 1-frame phase cannot be
    assert M.frames_to_settle(est, np.array([10, 26]), tail=5) == [10, 0]
    assert M.frames_to_settle(est, np.array([10, 29]))[1] is None
    with pytest.raises(ValueError):
        M.frames_to_settle(est, np.array([20, 10]))


# ---- Pareto front


def test_pareto_front():
    t = np.array([10, 20, 15, 30, 25, 5])
    q = np.array([80, 90, 70, 99, 95, 60])
    f = M.pareto_front(t, q)
    assert f.tolist() == [5, 0, 1, 4, 3]
    assert np.all(np.diff(q[f]) > 0) and np.all(np.diff(t[f]) >= 0)
    # a dominated point never appears
    assert 2 not in f


def test_frames_to_follow_up_irradiance_ignores_the_unobserved_lower_hemisphere(rng):
    """An estimate whose DC is off by a component no upward surface sees (DC traded against a
    band-2 coefficient, irradiance on `up` unchanged): DC intensity says never, the upward
    irradiance says followed at once."""
    est, true = _switch_sequence(rng, 0)
    up = np.array([0.0, -1.0, 0.0])
    t_up = shm.unoccluded_transfer(up[None])[0]
    k = 4 + int(np.argmax(np.abs(t_up[4:9])))
    add = np.zeros((16, 3))
    add[0] = 0.6 * est[9, 0]
    add[k] = -add[0] * t_up[0] / t_up[k]
    assert np.allclose(t_up @ add, 0.0, atol=1e-12)
    est[10:20] += add  # the off phase
    assert M.frames_to_follow(est, true) == [None, 0]
    assert M.frames_to_follow(est, true, up=up) == [0, 0]
    with pytest.raises(ValueError, match="up"):
        M.frames_to_follow(est, true, up=np.zeros(3))
