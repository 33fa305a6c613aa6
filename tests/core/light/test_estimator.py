"""LightEstimator: API, filters, accuracy on synthetic rooms (one and several albedos), clustering
cost, camera gain, light switch, static stability."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core import metrics as metrics
from core.config import ConfigError, LightConfig
from core.light import sh as shm
from core.light.albedo import AlbedoClusters, chromaticity
from core.light.dark_prior import dark_gram
from core.light.estimator import LightEstimate, LightEstimator
from core.light.fit import cluster_balance, robust_weights
from tests.support.observations import room_light, room_observations

# a ceiling light up-right-front of the room plus ambient (up is -y)
LIGHT_DIR = (0.6, -0.7, -0.4)
#: dominant-direction targets (brief): one albedo, several albedos (joint solve).
DOT_SINGLE = 0.95
DOT_VARIED = 0.90
#: clustering may cost at most this much dot product on one-albedo data (brief).
CLUSTER_COST = 0.01


def _light(coloured: bool = False) -> np.ndarray:
    if coloured:
        # warm key light, slightly cooler ambient (lit and shadowed sides differ by ~0.03 in
        # chromaticity; a strongly coloured mix splits one albedo: see the module docstring)
        l = shm.directional_light(np.array(LIGHT_DIR), np.array([1.65, 1.5, 1.35]))
        l[0] += np.array([0.19, 0.2, 0.22]) / 0.282095
        return l
    return room_light(direction=LIGHT_DIR, radiance=(1.6, 1.5, 1.4), ambient=0.2)


def _run(light, albedo, cfg=None, frames=5, n=3000, seed=1, **kw) -> LightEstimate:
    est = LightEstimator(cfg or LightConfig())
    rng = np.random.default_rng(seed)
    e = None
    for f in range(frames):
        o = room_observations(n, light, albedo, rng, **kw)
        e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
    return e


def _dot(e: LightEstimate, light) -> float:
    return float(e.dominant_direction @ shm.dominant_direction(light))


def test_smoke_and_contract():
    l = _light()
    e = _run(l, "uniform", frames=2)
    assert isinstance(e, LightEstimate)
    assert e.sh.shape == (16, 3) and e.sh.dtype == np.float64
    assert e.dominant_direction.shape == (3,) and e.dominant_color.shape == (3,)
    assert abs(np.linalg.norm(e.dominant_direction) - 1) < 1e-9
    assert 1 <= e.bands <= 4 and not e.fallback
    for k in ("samples_used", "residual", "condition_number", "bands", "gain", "clusters", "ms"):
        assert k in e.diagnostics
    assert np.allclose(e.dominant_color, shm.dominant_radiance(e.sh))


def test_bad_input_raises():
    est = LightEstimator()
    c = np.zeros((5, 3), np.float32)
    T = np.zeros((5, 16), np.float32)
    P = np.zeros((5, 3), np.float32)
    with pytest.raises(ValueError):
        est.update(0, c, T[:, :9], P, P, np.zeros(3))
    with pytest.raises(ValueError):
        est.update(0, c, T[:4], P, P, np.zeros(3))
    with pytest.raises(ValueError):
        est.update(0, c, T, P, P, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        est.update(0, c.astype(str), T, P, P, np.zeros(3))
    with pytest.raises(ConfigError):
        LightEstimator(LightConfig(gain_mode="magic"))


def test_single_albedo_accuracy():
    l = _light()
    e = _run(l, "uniform")
    assert _dot(e, l) >= DOT_SINGLE
    assert e.diagnostics["clusters"] == 1


def test_several_albedos_joint_solve_beats_one_albedo():
    l = _light()
    joint = _run(l, "varied")
    one = _run(l, "varied", LightConfig(albedo_clusters=1))
    assert joint.diagnostics["clusters"] == 4
    assert _dot(joint, l) >= DOT_VARIED
    assert _dot(one, l) < DOT_VARIED  # assuming one albedo fails on this room
    # recovered albedo ratios: table darker than floor, per channel
    alb = np.array(joint.diagnostics["albedo"])
    assert alb.shape == (4, 3) and np.all(alb > 0)
    w = np.array(joint.diagnostics["albedo_weights"])
    # global scale: the (seen-weighted) mean albedo is cfg.mean_albedo per channel (grey world)
    assert np.abs(w @ alb / w.sum() - 0.5).max() < 1e-6


@pytest.mark.parametrize("dark", [1.0, 0.4])
def test_floor_cluster_absorbs_unmodelled_floor_darkening(dark):
    """The floor darkened by what the transfer does not model (walls beyond the rays cutting its
    sky, here a factor on the floor's colour): with one albedo shared, the light tilts; with the
    floor as its own cluster (set_floor), its albedo absorbs the factor. Undarkened it costs at
    most the clustering cost."""
    l = _light()

    def run(floor):
        est = LightEstimator(LightConfig(floor_cluster=floor))
        est.set_floor((0.0, -1.0, 0.0), 0.0)  # the synthetic room's floor: y = 0, up is -y
        rng = np.random.default_rng(1)
        for f in range(5):
            o = room_observations(3000, l, "uniform", rng)
            c = o.colour.copy()
            c[o.surface == 0] *= dark
            e = est.update(f, c, o.T, o.points, o.normals, o.camera_centre)
        return est, e

    est_on, on = run(True)
    est_off, off = run(False)
    assert est_on.has_floor and not est_off.has_floor
    assert on.diagnostics["floor_albedo"] is not None and off.diagnostics["floor_albedo"] is None
    if dark == 1.0:
        assert abs(_dot(on, l) - _dot(off, l)) <= CLUSTER_COST
    else:
        assert _dot(off, l) < 0.9  # measured 0.697 (0.140 with the 0.05 Huber threshold)
        assert _dot(on, l) >= DOT_SINGLE  # measured 0.976
        fa = np.array(on.diagnostics["floor_albedo"])
        other = np.array(on.diagnostics["albedo"][0])
        assert np.allclose(fa / other, dark, rtol=0.05)  # the factor went to the floor's albedo


def test_floor_cluster_labels():
    from core.light.albedo import FloorCluster

    fc = FloorCluster(label=8)
    P = np.array([[0, 0.01, 1], [1, -0.02, 2], [0, 0.01, 3], [0, 0.5, 1], [0, 0, 4]], float)
    N = np.array([[0, -1, 0]] * 3 + [[0, -1, 0], [1, 0, 0]], float)
    colour = np.array([2, 2, 5, 2, 2])
    assert (fc.labels(P, N, colour) == colour).all()  # no floor yet
    with pytest.raises(ValueError):
        fc.set((0, 0, 0), 0.0)
    fc.set((0, -2.0, 0), 0.0)  # not unit: normalised
    assert np.allclose(fc.normal, (0, -1, 0))
    # on the plane (within 3 cm, normal within 10 degrees) and of the floor's colour (the most
    # common on it: 2): label 8; a rug of another colour, a point above, a wall normal keep theirs
    assert fc.labels(P, N, colour).tolist() == [8, 8, 5, 2, 2]
    assert fc.colour == 2


@pytest.mark.parametrize("coloured", [False, True])
def test_clustering_costs_little_on_one_albedo(coloured):
    l = _light(coloured)
    a = _run(l, "uniform", LightConfig(albedo_clusters=8))
    b = _run(l, "uniform", LightConfig(albedo_clusters=1))
    assert abs(_dot(a, l) - _dot(b, l)) <= CLUSTER_COST


def test_occluded_transfer_accuracy():
    l = _light()
    e = _run(l, "uniform", occlusion=True, frames=3)
    assert _dot(e, l) >= DOT_SINGLE


def test_huber_rejects_speculars(rng):
    l = _light()
    est = LightEstimator()
    for f in range(4):
        o = room_observations(3000, l, "uniform", rng)
        bad = rng.random(len(o.colour)) < 0.05  # 5 % highlights / misregistration
        col = o.colour.copy()
        col[bad] = np.minimum(col[bad] * 2.5 + 0.1, 0.9)
        e = est.update(f, col, o.T, o.points, o.normals, o.camera_centre)
    assert _dot(e, l) >= DOT_SINGLE


def test_filters_counted(rng):
    l = _light()
    o = room_observations(2000, l, "uniform", rng)
    col = o.colour.copy()
    col[:10] = 0.99  # saturated
    col[10:20] = 0.0  # black
    N = o.normals.copy()
    N[20:30] = -N[20:30]  # facing away from the camera -> view cosine < 0
    e = LightEstimator().update(0, col, o.T, o.points, N, o.camera_centre)
    r = e.diagnostics["rejected"]
    assert r["saturated"] >= 10 and r["black"] >= 10 and r["grazing"] >= 10
    assert e.diagnostics["samples_used"] <= 2000 - 30


def test_lost_frame_not_used(rng):
    l = _light()
    est = LightEstimator()
    o = room_observations(2000, l, "uniform", rng)
    e1 = est.update(0, o.colour, o.T, o.points, o.normals, o.camera_centre)
    o2 = room_observations(2000, l * 3.0, "uniform", rng)
    e2 = est.update(1, o2.colour, o2.T, o2.points, o2.normals, o2.camera_centre, lost=True)
    assert e2.diagnostics["lost"] and e2.diagnostics["samples_used"] == 0
    assert e2.fallback  # flagged: no new evidence used ...
    assert np.all(np.isfinite(e2.sh))
    e3 = est.update(2, o.colour, o.T, o.points, o.normals, o.camera_centre)
    assert np.allclose(e3.sh[[1, 2, 3]], e1.sh[[1, 2, 3]], rtol=0.05, atol=1e-3)


def test_fallback_before_evidence():
    l = _light()
    o = room_observations(40, l, "uniform", np.random.default_rng(0))
    e = LightEstimator().update(0, o.colour, o.T, o.points, o.normals, o.camera_centre)
    assert e.fallback and e.diagnostics["fallback_reason"]
    assert np.allclose(e.sh[1:], 0) and e.sh[0].min() > 0  # neutral uniform ambient
    # ambient matches the mean brightness: a 0.5 albedo under it gives the mean colour
    pred = 0.5 * shm.unoccluded_transfer(o.normals.astype(float)) @ e.sh
    assert np.allclose(pred.mean(0), o.colour.mean(0), rtol=0.05)


def test_exposure_ramp_reads_as_gain_not_light():
    """Synthetic auto-exposure ramp: x1 -> x1.6 over 20 frames; the light stays put, the gain
    follows the ramp."""
    l = _light()
    est = LightEstimator()
    rng = np.random.default_rng(2)
    sh_ref = None
    for f in range(32):
        gain = 1.0 if f < 8 else min(1.6, 1.0 + 0.03 * (f - 8))
        o = room_observations(2500, l, "varied", rng)
        e = est.update(f, np.clip(o.colour * gain, 0, 1), o.T, o.points, o.normals, o.camera_centre)
        if f == 7:
            sh_ref = e.sh.copy()
        if f >= 8:
            assert abs(e.gain / gain - 1) < 0.03, (f, e.gain, gain)
            assert np.abs(e.sh - sh_ref).max() < 0.03 * np.abs(sh_ref).max()
            assert not e.diagnostics["reset"]


def test_recorded_exposure_is_used():
    l = _light()
    est = LightEstimator()
    rng = np.random.default_rng(3)
    for f in range(6):
        g = 1.0 + 0.2 * f
        o = room_observations(2000, l, "uniform", rng)
        e = est.update(f, np.clip(o.colour * g, 0, 1), o.T, o.points, o.normals,
                       o.camera_centre, exposure=10.0 * g)
        assert e.diagnostics["gain_source"] == "exposure" and abs(e.gain - g) < 1e-9


def test_light_switch_followed_within_frames():
    l_on = _light()
    l_off = room_light(direction=LIGHT_DIR, radiance=(0, 0, 0), ambient=0.2)
    l_off = l_off + shm.directional_light(np.array([-0.5, -0.6, 0.6]), np.array([0.8, 0.8, 0.8]))
    est = LightEstimator()
    rng = np.random.default_rng(4)
    follow, resets = None, 0
    for f in range(30):
        L = l_on if f < 15 else l_off
        o = room_observations(2000, L, "varied", rng)
        e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
        if e.diagnostics["reset"]:
            resets += 1
            assert e.diagnostics["smoothing_weight"] == 1.0  # a detected switch is not smoothed
        if f >= 15 and follow is None and _dot(e, l_off) > 0.9:
            follow = f - 15
    assert follow is not None and follow <= 10 and resets == 1


def test_static_scene_no_flicker():
    l = _light()
    est = LightEstimator()
    rng = np.random.default_rng(5)
    dirs = []
    for f in range(25):
        o = room_observations(2000, l, "varied", rng)
        e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
        assert not e.diagnostics["reset"]
        dirs.append(e.dominant_direction)
    d = np.array(dirs[5:])
    assert np.min(d @ d.mean(0) / np.linalg.norm(d.mean(0))) > 0.995


@pytest.mark.slow
def test_circling_light_lags_by_the_memory():
    """A light circling the up axis at 3 degrees per frame: the history holds the light of about
    f / (1 - f) frames back, so the estimate's azimuth trails the truth by about 3 f / (1 - f)
    degrees (12 with the default 0.8, 27 with 0.9). Measured over one whole circle after a
    30-frame warm-up, so that the direction-dependent bias of this unit room (16 degrees with a
    still light at 50 degrees elevation) averages out of the signed azimuth difference. Measured
    without the output smoothing (the memory alone): 13.2 degrees (0.8), 33.0 (0.9); the default
    smoothing adds 1.4 (14.6), passing most frames (mean weight 0.66)."""
    step, elev = 3.0, np.radians(50.0)

    def lag(cfg):
        est = LightEstimator(cfg)
        rng = np.random.default_rng(3)
        out, weights = [], []
        for f in range(30 + int(360 / step)):
            a = np.radians(step * f)
            d = (np.cos(elev) * np.cos(a), -np.sin(elev), np.cos(elev) * np.sin(a))
            L = room_light(direction=d, radiance=(1.6, 1.5, 1.4), ambient=0.2)
            o = room_observations(1000, L, "uniform", rng)
            e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
            assert not e.diagnostics["reset"]  # a gradual move is not a switch
            if f >= 30:
                t, g = shm.dominant_direction(L), e.dominant_direction
                out.append((np.degrees(np.arctan2(t[2], t[0]) - np.arctan2(g[2], g[0])) + 180) % 360 - 180)
                weights.append(e.diagnostics["smoothing_weight"])
        return float(np.mean(out)), float(np.mean(weights))

    cfg = LightConfig(smoothing=1.0)
    expected = step * cfg.forgetting / (1 - cfg.forgetting)
    got, w = lag(cfg)
    assert 0.7 * expected < got < 1.4 * expected, (got, expected)
    assert w == 1.0
    assert lag(LightConfig(forgetting=0.9, smoothing=1.0))[0] > 2 * got
    smoothed, w = lag(LightConfig())
    assert 0 < smoothed - got < 2.5 and w > 0.5, (smoothed, got, w)


def test_output_smoothing_steadies_a_still_light():
    """A still light, noisy colours (3 %): the output's frame-to-frame change with the default
    smoothing is a quarter of the fit's (measured 0.00033 against 0.00142, frames 10 on), its
    direction the same; the first frame and every frame after a fallback pass unsmoothed."""
    L = room_light(direction=LIGHT_DIR, radiance=(1.6, 1.5, 1.4), ambient=0.2)

    def run(cfg):
        est, rng, out, ws = LightEstimator(cfg), np.random.default_rng(5), [], []
        for f in range(40):
            o = room_observations(2000, L, "uniform", rng, noise=0.03)
            e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
            out.append(e.sh)
            ws.append(e.diagnostics["smoothing_weight"])
        return np.array(out), ws

    raw, w_raw = run(LightConfig(smoothing=1.0))
    sm, w_sm = run(LightConfig())
    assert set(w_raw) == {1.0} and w_sm[0] == 1.0 and set(w_sm[1:]) == {0.2}
    fl_raw = metrics.sh_relative_change(raw)[10:].mean()
    fl_sm = metrics.sh_relative_change(sm)[10:].mean()
    assert fl_sm < 0.35 * fl_raw, (fl_sm, fl_raw)
    d = shm.dominant_direction(L)
    dots = [metrics.dominant_directions(x[10:]) @ d for x in (raw, sm)]
    assert abs(dots[0].mean() - dots[1].mean()) < 0.002


def test_smoothed_output_keeps_only_the_bands_used():
    """The output smoothing does not fade a dropped band out: with 4 bands output in one frame and
    3 in the next (a small change, so the smoother averages: weight 0.2), band 3's coefficients
    are zero in the output and in the smoother's state, the bands kept smoothed."""
    est = LightEstimator()
    est.has_model = True
    est.l = _light()
    est.l[9:] = 0.002
    first = est._output({}, time.perf_counter(), samples_used=100, reason=None, bands=4)
    assert np.all(first.sh[9:] == 0.002)
    prev = est.l.copy()
    est.l = prev * 1.001
    est.l[9:] = 0.0
    e = est._output({}, time.perf_counter(), samples_used=100, reason=None, bands=3)
    assert e.diagnostics["smoothing_weight"] == 0.2
    assert e.bands == 3 and np.all(e.sh[9:] == 0) and np.all(est.smoother.x[9:] == 0)
    np.testing.assert_allclose(e.sh[:9], prev[:9] + 0.2 * (est.l[:9] - prev[:9]))


def test_flat_wall_uses_fewer_bands(rng):
    l = _light()
    est = LightEstimator()
    o = room_observations(3000, l, "uniform", rng, surfaces=("back",))
    e = est.update(0, o.colour, o.T, o.points, o.normals, o.camera_centre)
    assert e.bands == 1 and e.diagnostics["band_info"][1] < 1e-6
    o = room_observations(3000, l, "uniform", rng)
    e = LightEstimator().update(0, o.colour, o.T, o.points, o.normals, o.camera_centre)
    assert e.bands >= 2


def test_cluster_hint_used(rng):
    l = _light()
    o = room_observations(3000, l, "varied", rng)
    e = LightEstimator().update(0, o.colour, o.T, o.points, o.normals, o.camera_centre,
                                cluster_hint=o.albedo)
    assert e.diagnostics["clusters"] == 4


def test_albedo_clusters_shading_invariant(rng):
    """One albedo under strongly varying shading and gain stays one cluster."""
    base = np.array([0.6, 0.45, 0.3])
    shade = rng.uniform(0.05, 1.0, (5000, 1))
    ac = AlbedoClusters(8, radius=0.05, min_count=64)
    lab = ac.assign(base * shade * (1 + 0.01 * rng.standard_normal((5000, 3))))
    assert ac.n == 1 and np.all(lab == 0)
    assert np.allclose(chromaticity(base[None])[0], ac.centres[0], atol=1e-3)
    # a second albedo appears as a second, stable cluster
    other = np.array([0.2, 0.3, 0.5]) * shade
    lab2 = ac.assign(np.concatenate([base * shade, other]))
    assert ac.n == 2 and np.all(lab2[:5000] == 0) and np.all(lab2[5000:] == 1)


def test_asymmetric_huber_weights():
    """robust_weights: 1 inside each side's threshold, delta/|r| outside; the dark side (r < 0)
    uses its own threshold; equal thresholds are the symmetric Huber."""
    r = np.array([-0.5, -0.15, -0.05, 0.0, 0.05, 0.15, 0.5])
    w = robust_weights(r, 0.1, 0.2)
    np.testing.assert_allclose(w, [0.4, 1.0, 1.0, 1.0, 1.0, 0.1 / 0.15, 0.2], rtol=1e-12)
    ws = robust_weights(r, 0.1, 0.1)
    np.testing.assert_allclose(ws, robust_weights(-r, 0.1, 0.1), rtol=1e-12)
    assert np.all((w > 0) & (w <= 1))


def test_albedo_clusters_label_the_chromaticity_tail(rng):
    """One albedo under a warm key light and a cool fill: the few samples lit by the fill alone
    sit far out in chromaticity (beyond twice the radius) but are too few to seed a centre; they
    are the most informative about the light, so they keep the one centre's label instead of
    being dropped as unclustered (measured: dropping 0.1 % of the samples cost up to 0.03 of
    dot product on the synthetic sequences)."""
    base = np.array([0.5, 0.5, 0.5])
    key = np.array([1.0, 0.86, 0.70])
    fill = np.array([0.45, 0.70, 1.0]) * 0.2  # a bluish sky
    lit = rng.uniform(0.2, 1.0, (5000, 1))  # key-light cosine of most samples
    tail = np.zeros((20, 1))  # facing away from the key: fill only
    cos = np.concatenate([lit, tail])
    rgb = base * (cos * key + fill)
    ac = AlbedoClusters(8, radius=0.05, min_count=64)
    lab = ac.assign(rgb)
    d = np.linalg.norm(chromaticity(rgb[-20:]) - ac.centres[0], axis=1)
    assert ac.n == 1 and d.min() > 2 * ac.radius  # the tail is far out ...
    assert np.all(lab == 0)  # ... and still labelled
    strict = AlbedoClusters(8, radius=0.05, min_count=64, assign_factor=2.0)
    assert np.all(strict.assign(rgb)[-20:] == -1)  # the old rule dropped it


def _colour_switch_run(cfg, seed=7):
    """Fixed sample points (a still camera) on a beige floor and a grey wall (chromaticities 0.14
    apart), lit by a warm key light for 10 frames, then by a cool light from elsewhere (the warm
    lamp off, a blue sky on): the floor's observed chromaticity moves next to where the wall's
    was. Returns (estimator, labels before, labels after, last estimate, the cool light)."""
    albedo = {"floor": (0.60, 0.42, 0.25), "wall": (0.45, 0.45, 0.45),
              "table": (0.60, 0.42, 0.25), "sofa": (0.45, 0.45, 0.45)}
    warm = room_light(direction=LIGHT_DIR, radiance=(1.6, 1.3, 1.0), ambient=0.2)
    cool = room_light(direction=(-0.3, -0.9, -0.3), radiance=(1.0, 1.3, 1.6), ambient=0.2)
    est = LightEstimator(cfg)
    before = after = e = None
    for f in range(20):
        o = room_observations(3000, warm if f < 10 else cool, albedo, np.random.default_rng(seed))
        e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
        lab = est.world_labels.lookup(est.world_labels.cell_keys(o.points))[0]
        if f == 9:
            before = lab
        after = lab
    return est, before, after, e, cool


def test_world_cells_keep_their_cluster_when_the_light_colour_changes():
    est, before, after, e, cool = _colour_switch_run(LightConfig())
    assert est.clusters.n == 2
    known = before >= 0
    assert known.mean() > 0.9
    assert np.array_equal(before[known], after[known])
    assert e.diagnostics["settled"] > 0.9 * e.diagnostics["samples_in"]
    assert _dot(e, cool) > DOT_VARIED
    # the contrast: clusters from each frame's colour alone split the two surfaces into four
    est0, _, _, e0, _ = _colour_switch_run(LightConfig(label_settle=0))
    assert est0.clusters.n > 2 and e0.diagnostics["settled"] == 0


def test_albedos_held_across_a_detected_light_change():
    """After a confirmed light change the memory is reset, but the surfaces' albedos are kept
    (albedo_carry): they stay within 3 % of their values before the change, while re-estimating
    them from the new light alone lets them move."""
    l_on = _light()
    l_off = room_light(direction=(-0.5, -0.6, 0.6), radiance=(0.8, 0.8, 0.8), ambient=0.2)

    def run(cfg):
        est = LightEstimator(cfg)
        rng = np.random.default_rng(11)
        a_before = None
        reset = False
        for f in range(25):
            o = room_observations(2000, l_on if f < 12 else l_off, "varied", rng)
            e = est.update(f, o.colour, o.T, o.points, o.normals, o.camera_centre)
            reset |= e.diagnostics["reset"]
            if f == 11:
                a_before = est.albedo[: est.clusters.n].copy()
        a_after = est.albedo[: est.clusters.n]
        return reset, float(np.max(np.abs(a_after / a_before - 1))), e

    reset, drift, e = run(LightConfig())
    assert reset and drift < 0.03
    assert _dot(e, l_off) > DOT_VARIED
    reset0, drift0, _ = run(LightConfig(albedo_carry=0.0))
    assert reset0 and drift0 > drift


def test_world_labels_agree_with_a_dict_reference(rng):
    """WorldLabels (sorted packed keys, binary search, one merge per frame) against a plain dict
    of cell -> [label, frames seen] over 30 frames of points that revisit, leave and find cells."""
    from core.light.albedo import WorldLabels

    wl = WorldLabels(cell=0.05, settle=3)
    ref: dict[tuple, list] = {}
    for f in range(30):
        P = rng.uniform(-1.0, 1.0, (400, 3)) * (0.2 if f % 2 else 1.0) + rng.uniform(-0.1, 0.1, 3)
        labels = rng.integers(-1, 4, len(P))
        keys = wl.cell_keys(P)
        got, settled = wl.lookup(keys)
        cells = [tuple(np.floor(p / 0.05).astype(int)) for p in P]
        want = np.array([ref[c][0] if c in ref else -1 for c in cells])
        want_settled = np.array([c in ref and ref[c][1] >= 3 for c in cells])
        assert np.array_equal(got, want) and np.array_equal(settled, want_settled)
        young = ~settled
        wl.update(keys[young], labels[young])
        last: dict[tuple, int] = {}
        for c, lab, y in zip(cells, labels, young):
            if y and lab >= 0:
                last[c] = int(lab)  # the cell's last row wins
        for c, lab in last.items():
            if c not in ref:
                ref[c] = [lab, 1]
            elif ref[c][1] < 3:
                ref[c] = [lab, ref[c][1] + 1]
    assert len(wl) == len(ref)
    assert np.all(np.diff(wl.keys) > 0)
    # far and non-finite points do not break the packing (clamped to the border cell)
    k = wl.cell_keys(np.array([[1e9, -1e9, 0.0], [np.nan, 0.0, 0.0]]))
    assert k.dtype == np.int64 and len(np.unique(k)) == 2


@pytest.mark.slow
@pytest.mark.parametrize("albedo", ["uniform", "varied"])
def test_gain_does_not_walk_when_the_model_misses_shadows(albedo):
    """A fixed exposure, but 30 % of the samples in shadows the transfer does not know (half as
    bright as predicted), as through the pipeline's short visibility rays. The estimated gain
    must stay put. Measured: 1 (within the gain's dead band) for both over 60 frames, Huber
    threshold 0.15 above the prediction (1.048 (one albedo) and 1.063 (several) from frame 4 on
    with 0.05); a plain ratio over the inliers (the previous estimator) walked to 1.18-1.19 by
    frame 10, 1.44 by frame 59 and 1.66-1.69 by frame 99."""
    l = _light()
    est = LightEstimator()
    gains = []
    for f in range(60):
        o = room_observations(2500, l, albedo, np.random.default_rng(f))
        c = o.colour.copy()
        c[np.random.default_rng(1000 + f).random(len(c)) < 0.3] *= 0.5
        e = est.update(f, c, o.T, o.points, o.normals, o.camera_centre)
        gains.append(e.gain)
    assert np.max(np.abs(np.array(gains) - 1.0)) < 0.08, gains


def _brightening_run(albedo, use_saturated, scale=4.0, frames=16):
    """Eight frames of the room light, then the same light `scale` times brighter (the sun comes
    out): the lit planes clip at 1.0. Same sample points every frame, so the world cells settle
    on their cluster while nothing clips."""
    l1 = _light()
    est = LightEstimator(LightConfig(use_saturated=use_saturated))
    e = None
    for f in range(frames):
        L = l1 if f < frames // 2 else l1 * scale
        o = room_observations(4000, L, albedo, np.random.default_rng(5))
        e = est.update(f, np.minimum(o.colour, 1.0), o.T, o.points, o.normals, o.camera_centre)
    return e, l1 * scale


@pytest.mark.parametrize("albedo", ["uniform", "varied"])
def test_saturated_samples_bound_the_light(albedo):
    """Clipped samples enter as lower bounds (max(observed, predicted)) instead of being
    dropped. Measured, scale 4 (55 % / 31 % of the samples clipped, one / several albedos): dot
    0.974 / 0.982 and intensity 0.93 / 0.98 of the truth with bounds, dot 0.681 / 0.981 and
    intensity 0.63 / 0.92 without (dropping the lit planes leaves the light in the wrong place
    or too dim)."""
    e_on, L = _brightening_run(albedo, True)
    e_off, _ = _brightening_run(albedo, False)
    i_true = np.linalg.norm(shm.dominant_radiance(L))
    i_on = np.linalg.norm(e_on.dominant_color) / i_true
    i_off = np.linalg.norm(e_off.dominant_color) / i_true
    assert e_on.diagnostics["censored"] > 0.9 * e_on.diagnostics["rejected"]["saturated"]
    assert e_off.diagnostics["censored"] == 0
    assert _dot(e_on, L) >= DOT_SINGLE
    assert 0.85 <= i_on <= 1.2 and i_on > i_off + 0.05
    if albedo == "uniform":
        assert _dot(e_off, L) < 0.8  # the failure the bounds fix
    assert np.all(np.isfinite(e_on.sh)) and not e_on.fallback


def test_saturated_samples_of_unknown_albedo_are_not_used():
    """A bright light from the start: the floor (the brightest albedo) clips in every frame
    and is never seen unclipped, so no cluster can stand for it; its rows are dropped, not
    bound at another surface's albedo (measured: assigning them the nearest chromaticity
    cluster moved the direction from 0.98 to 0.89)."""
    l = _light() * 3.0
    res = {}
    for us in (False, True):
        est = LightEstimator(LightConfig(use_saturated=us))
        rng = np.random.default_rng(3)
        for f in range(5):
            o = room_observations(3000, l, "varied", rng)
            e = est.update(f, np.minimum(o.colour, 1.0), o.T, o.points, o.normals,
                           o.camera_centre)
        res[us] = e
    assert res[True].diagnostics["rejected"]["saturated"] > 500
    assert res[True].diagnostics["censored"] < 50
    assert _dot(res[True], l) >= _dot(res[False], l) - 0.01


def test_censored_labels_need_consistent_unclipped_channels():
    """One clipped channel: the two others must keep a cluster's proportions and the clipped
    one must not exceed what the cluster allows; two or three clipped: unknown (-1); with one
    cluster configured, always cluster 0."""
    est = LightEstimator()
    grey, brown = np.array([0.4, 0.4, 0.4]), np.array([0.35, 0.2, 0.1])
    est.clusters.assign(np.vstack([np.tile(grey, (200, 1)), np.tile(brown, (200, 1))]))
    est.seen[: est.clusters.n] = 1
    kg = est.clusters.assign(grey[None], update=False)[0]
    kb = est.clusters.assign(brown[None], update=False)[0]
    rows = np.array([
        [1.0, 0.8, 0.4],    # brown x 4 with red clipped (true 1.4): brown
        [1.0, 0.93, 0.93],  # grey with red just clipped (noise: within the 10 % slack): grey
        [1.0, 0.9, 0.6],    # G:B 1.5 matches neither
        [1.0, 1.0, 0.5],    # two channels clipped: unknown
        [1.0, 1.0, 1.0],    # all clipped: unknown
        [1.0, 0.45, 0.45],  # grey G:B, but red clipped at twice G: grey cannot make that
    ])
    lab = est._censored_labels(rows)
    assert lab.tolist() == [kb, kg, -1, -1, -1, -1]
    one = LightEstimator(LightConfig(albedo_clusters=1))
    assert one._censored_labels(rows).tolist() == [0] * len(rows)


def test_censored_rows_take_the_label_of_their_unclipped_rim():
    """An all-clipped row next to an unclipped sample of the same surface (within 2.5 label
    cells, same normal) takes its cluster; one across a corner (other normal) or far away is
    dropped."""
    est = LightEstimator()
    P_k = np.array([[0.0, 0.0, 2.0], [0.0, 1.0, 2.0]])
    N_k = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
    lab_k = np.array([3, 5])
    P = np.array([[0.02, 0.0, 2.0], [0.0, 0.98, 2.0], [0.5, 0.5, 2.0], [0.01, 0.0, 2.0]])
    N = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    col = np.ones((4, 3), np.float32)
    T = np.ones((4, 16), np.float32)
    c, clip, Tz, Nz, lab = est._censored_samples(col, T, P, N, np.ones(4, bool), P_k, N_k,
                                                 lab_k)
    assert lab.tolist() == [3, 5] and clip.all() and len(c) == len(Tz) == len(Nz) == 2


def test_cluster_balance_weights():
    """Weights max(n_k, floor m)^-beta, mean 1: clusters above the floor weigh the same in total,
    smaller ones in proportion to their samples; beta 0 gives ones."""
    lab = np.repeat([0, 1, 2], [900, 90, 10])  # 90 %, 9 %, 1 % of 1000
    w = cluster_balance(lab, 1.0, 0.05)
    assert abs(w.mean() - 1.0) < 1e-12
    tot = np.bincount(lab, weights=w)
    assert abs(tot[0] - tot[1]) < 1e-9 * tot[0]  # both above 5 %: equal votes
    assert abs(tot[2] / tot[1] - 10 / 50) < 1e-9  # 1 % weighted as if 5 %: 10 of 50 samples
    assert np.all(cluster_balance(lab, 0.0, 0.05) == 1.0)
    half = np.bincount(lab, weights=cluster_balance(lab, 0.5, 0.0))
    assert tot[0] / tot[1] < half[0] / half[1] < 10.0
    assert len(cluster_balance(np.zeros(0, np.int64), 1.0, 0.03)) == 0


@pytest.mark.parametrize("att,balanced_min,plain_max", [((0.7, 0.9, 1.0), 0.9, 0.85),
                                                        ((0.8, 0.8, 0.8), 0.95, None)])
def test_cluster_balance_limits_a_large_biased_cluster(att, balanced_min, plain_max):
    """The three grey walls form one large cluster (58 % of the samples); each is darkened by a
    different amount the transfer does not know (occluders beyond the visibility rays). Weighted
    by samples, the walls' bias turns the light (measured dot 0.778); with every cluster
    weighing the same, the table and sofa, whose faces do constrain the direction, hold it
    (0.928). A uniform darkening, which the walls' albedo absorbs, costs neither (0.973 /
    0.982)."""
    l = _light()
    dots = {}
    for cb in (0.0, 1.0):
        est = LightEstimator(LightConfig(cluster_balance=cb))
        rng = np.random.default_rng(2)
        for f in range(6):
            o = room_observations(4000, l, "varied", rng)
            col = o.colour.copy()
            for k, a in zip((1, 2, 3), att):  # back, left, right wall
                col[o.surface == k] *= a
            e = est.update(f, col, o.T, o.points, o.normals, o.camera_centre)
        dots[cb] = _dot(e, l)
    assert dots[1.0] >= balanced_min, dots
    if plain_max is not None:
        assert dots[0.0] < plain_max, dots  # the failure the balance fixes


# ---------------------------------------------------------------------------------------------
# the dark prior (light.dark_prior): light where no observed surface can receive it is held dark


def test_dark_gram_extremes():
    G, frac = dark_gram(np.zeros((16, 16)), 0.01)  # nothing observed: the whole sphere is dark
    assert frac == 1.0 and np.allclose(G, np.eye(16))
    # every direction observed alike (the basis is orthonormal, so Y(w)^T Y(w) is constant)
    G, frac = dark_gram(np.eye(9), 0.01)
    assert frac == 0.0 and np.allclose(G, 0.0)
    # only upward normals seen (a floor, up = +z): the dark part is below, never above
    from core.directions import fibonacci_sphere

    n = np.tile([0.0, 0.0, 1.0], (100, 1))
    T = shm.unoccluded_transfer(n)
    G, frac = dark_gram(T.T @ T, 0.05)
    assert 0.1 < frac < 0.6
    d = fibonacci_sphere(200).astype(np.float64)
    Y = shm.basis(d)
    dark = np.einsum("ni,ij,nj->n", Y, G, Y)
    # (G is band-limited, so it leaks smoothly: measured 1.16 below against 0.15 above)
    assert dark[d[:, 2] < -0.9].mean() > 5 * dark[d[:, 2] > 0.5].mean()


def _zenith_light(elevation_deg: float) -> np.ndarray:
    """core.synth.light's area light + sky at `elevation_deg` in the unit room (up = -y): dark
    below the horizon, as a room's light above an opaque floor is."""
    from core.synth import light as SL

    world_from_room = np.eye(4)
    world_from_room[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # room z (up) -> world -y
    spec = SL.AreaSky(elevation=np.radians(elevation_deg), azimuth=np.radians(-60))
    return SL.project_world(spec, world_from_room)


@pytest.mark.parametrize("elevation, off_max, on_min", [(85, 0.8, 0.9), (50, 1.0, 0.995)])
def test_dark_prior_finds_a_light_near_the_zenith(elevation, off_max, on_min):
    """A compact light near the zenith seen by the unit room's floor, walls and furniture: without
    the prior the unseen lower hemisphere is filled by the smallest coefficients and the dominant
    direction tilts (measured 0.57); held dark it is found (0.94). A lower light, which the
    normals constrain, is not changed (1.000 both)."""
    l = _zenith_light(elevation)
    dots = {}
    for mu in (0.0, 0.1):
        e = _run(l, "uniform", LightConfig(dark_prior=mu), frames=6)
        dots[mu] = _dot(e, l)
        frac = e.diagnostics["dark_fraction"]
        assert frac == 0.0 if mu == 0 else (frac > 0.02 if elevation > 80 else frac < 0.01)
    assert dots[0.0] <= off_max and dots[0.1] >= on_min, dots


def test_dark_prior_config_is_checked():
    with pytest.raises(ConfigError, match="dark_prior"):
        LightConfig(dark_prior=-1).validate("test")
    for v in (0.0, 1.0):
        with pytest.raises(ConfigError, match="dark_coverage"):
            LightConfig(dark_coverage=v).validate("test")
