"""Probeless SH light estimation (Gruber et al. 2012 / 2014, section 3.1), numpy.

Observation model per real sample j of albedo cluster k and channel c:

    colour_jc ≈ g · a_kc · (T_j · l_c)

colour : linear RGB, g : camera gain of the frame, a : per-cluster albedo, T_j : (16,) transfer,
l : (16, 3) SH light (docs/DESIGN.md section 2). The estimator solves l and a jointly by alternating
least squares (ALS) on per-cluster normal equations that are accumulated over frames in world
space with exponential forgetting (the light is fixed in the world while the camera moves):

    A_k = Σ w T Tᵀ (16, 16),  b_k = Σ w (colour / g) T (16, 3),  n_k = Σ w,  Σ w n (normals),

all float64. With albedos fixed, l_c solves (Σ_k a_kc² A_k + R) l_c = Σ_k a_kc b_kc; with l
fixed, a_kc = (l_cᵀ b_kc + μ p_kc) / (l_cᵀ A_k l_c + μ) (p: the albedo prior). The regulariser R
(times the data term's trace / nb) is the per-band ridge plus cfg.dark_prior times the Gram matrix
of the directions no observed surface can receive light from (`_dark_gram`): radiance there is
unobservable, and the smallest coefficients would fill it with ringing that tilts the dominant
direction (a compact light near the zenith over a room whose lower hemisphere nobody faces);
held dark, it is the light that explains the observations with nothing unseen. Robustness: Huber
IRLS weights per sample on the relative residual. Global scale: the mean albedo (weighted by how
much of each cluster has been seen) is cfg.mean_albedo per channel (grey world).

Safeguards where albedo and light cannot be separated: a cluster whose normals span a narrow cone
(1 - |mean normal| < cfg.min_spread) only fits its own albedo (it explains nothing about the light)
unless it was once seen with a wide cone, in which case it keeps that trusted albedo; the number
of SH bands is chosen from the information the visible normals carry (per-band normalised
eigenvalues of the within-cluster transfer scatter, so normals that only separate albedos count
for nothing); before there is enough evidence a neutral ambient fallback is returned and flagged.

Camera response: a per-frame gain from the recorded exposure, or estimated as the scale of the
accumulated model's prediction that best fits the frame under the light fit's own robust weights
and loss (so a model that cannot explain every sample, e.g. shadows beyond the visibility rays,
has its fixed point at the same scale and the gain does not walk), with a dead band; a sudden
large ratio is read as a light change, not as exposure. The estimate is in gain-corrected units:
renderers multiply the virtual radiance by the frame's gain (`at_camera_gain`).

Light changes: the median relative prediction error of the new frame against the accumulated model; `change_confirm` frames above threshold reset the memory
(clusters are kept), so the estimate follows a light switch within a few frames. The albedos
estimated before the change are carried over as a strong prior (`albedo_carry`): a surface keeps
its albedo when the lamp is switched, and re-fitting every albedo to the new light alone lets them
absorb its direction.

Output smoothing (`smoothing`, core.light.smoothing.AdaptiveSmoother): what is output is the fit
averaged over a few more frames while it stays within `smoothing_near` of the last output (a
still light's wander), and the fit itself once it departs by `smoothing_far` (a moving light); a
detected change or a fallback resets it. The fit, its predictions and its robust weights use the
unsmoothed light.

Cluster balance (`cluster_balance`, `cluster_balance_floor`): in the light fit each albedo cluster
weighs about the same, not in proportion to its area. With a free albedo a large plane says
little about the light's direction (its albedo absorbs its brightness), but it carries the
transfer's errors (far occluders the short visibility rays cannot see) and, with one sample per
pixel, outvotes the smaller objects whose normals do constrain it. Clusters below the floor's
share of the frame's samples keep weights in proportion to their size, so a few samples of an
unreliable cluster do not get a full vote.

Saturated samples (`use_saturated`) are censored, not dropped: the true colour is at least the
clipping level in the clipped channels, so each enters the IRLS at max(observed, predicted), a
one-sided bound that pulls a too-dim light up and never down. Only rows whose albedo is known
take part (a settled world cell, one clipped channel consistent with a cluster, or an unclipped
rim of the same surface within a few centimetres): a bound at the wrong albedo biases the light.

Cluster labels live in world space (core.light.albedo.WorldLabels): a world cell takes its cluster from
its key colour in its first `label_settle` frames and keeps it afterwards, so a change of the
light's colour (warm lamp off, cool daylight on: every chromaticity moves by more than a cluster
radius) does not move surfaces between clusters.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

from core.config import LightConfig
from core.directions import fibonacci_sphere
from core.light import sh as shm
from core.light.albedo import AlbedoClusters, FloorCluster, WorldLabels
from core.light.smoothing import AdaptiveSmoother
from core.tolerances import TOL

_LUM = shm.LUMINANCE
_BAND_SLICES = [slice(0, 1), slice(1, 4), slice(4, 9), slice(9, 16)]
#: Â_l/π per band used to normalise band information (band 3 uses band 2's: Â_3 = 0).
_BAND_REF = np.array([1.0, 2.0 / 3.0, 0.25, 0.25]) ** 2 / (4.0 * np.pi)
#: Y_0, the constant SH basis value.
_Y0 = 0.282095


@dataclass
class LightEstimate:
    """One frame's light.

    sh : (16, 3) float64 world SH radiance coefficients (docs/DESIGN.md section 2).
    dominant_direction : (3,) float64 unit towards the light (zeros when band 1 is zero).
    dominant_color : (3,) float64 per-channel radiance of the matching directional light.
    bands : SH bands used this frame (1..4). fallback : True when the neutral fallback is output.
    gain : camera gain of this frame (1 = the reference exposure).
    diagnostics : samples_in, samples_used, rejected (per reason), residual, prediction_error,
        condition_number, band_info, dark_fraction (the share of the sphere held dark by
        light.dark_prior), bands, gain, gain_source, clusters, albedo, change_detected, reset,
        memory_frames, smoothing_weight (the weight the output smoothing gave this frame's fit,
        1 = passed through, None when not smoothed), fallback_reason, lost, ms.
    """

    sh: np.ndarray
    dominant_direction: np.ndarray
    dominant_color: np.ndarray
    bands: int
    fallback: bool
    gain: float
    diagnostics: dict = field(default_factory=dict)

    @property
    def intensity(self) -> float:
        """Luminance of the dominant light's radiance."""
        return float(self.dominant_color @ _LUM)


def at_camera_gain(light) -> SimpleNamespace:
    """The light at the camera's gain (`light.gain`, 1 when absent or not a positive number):
    sh and dominant_color multiplied by it (the estimate is in gain-corrected units, the camera
    image is not)."""
    g = float(getattr(light, "gain", 1.0))
    g = g if np.isfinite(g) and g > 0 else 1.0
    return SimpleNamespace(
        sh=np.asarray(light.sh, np.float32) * np.float32(g),
        dominant_direction=np.asarray(light.dominant_direction),
        dominant_color=np.asarray(light.dominant_color, np.float64) * g,
    )


class _Stats:
    """Per-cluster sufficient statistics (float64)."""

    def __init__(self, k: int):
        self.A = np.zeros((k, 16, 16))
        self.b = np.zeros((k, 16, 3))
        self.n = np.zeros(k)
        self.nsum = np.zeros((k, 3))
        self.tsum = np.zeros((k, 16))
        self.s = np.zeros((k, 3))

    def scaled_add(self, lam: float, other: _Stats) -> _Stats:
        s = _Stats(0)
        s.A = lam * self.A + other.A
        s.b = lam * self.b + other.b
        s.n = lam * self.n + other.n
        s.nsum = lam * self.nsum + other.nsum
        s.tsum = lam * self.tsum + other.tsum
        s.s = lam * self.s + other.s
        return s

    def clear(self) -> None:
        self.A[:] = 0
        self.b[:] = 0
        self.n[:] = 0
        self.nsum[:] = 0
        self.tsum[:] = 0
        self.s[:] = 0


def frame_stats(
    colour: np.ndarray, T: np.ndarray, normals: np.ndarray, labels: np.ndarray, w: np.ndarray, k: int
) -> _Stats:
    """Per-cluster statistics of one frame. colour (m, 3) float64 gain-corrected, T (m, 16)
    float64, normals (m, 3), labels (m,) in [0, k), w (m,) weights."""
    s = _Stats(k)
    if len(labels) == 0:
        return s
    for c in np.unique(labels):
        idx = np.flatnonzero(labels == c)
        Tk, wk = T[idx], w[idx]
        wT = Tk * wk[:, None]
        s.A[c] = Tk.T @ wT
        s.b[c] = wT.T @ colour[idx]
        s.n[c] = wk.sum()
        s.nsum[c] = wk @ normals[idx]
        s.tsum[c] = wk @ Tk
        s.s[c] = wk @ (colour[idx] ** 2)
    return s


def band_information(stats: _Stats, active: np.ndarray) -> np.ndarray:
    """(4,) normalised information per band: the mean eigenvalue (each clipped to 1) of band l's
    block of the pooled within-cluster transfer scatter, after the lower bands are eliminated
    (Schur complement), relative to normals covering the whole sphere uniformly (= 1). Band 0 is
    1 when there are samples. Within-cluster: the part of the data a free per-cluster albedo
    absorbs (each cluster's mean transfer) carries no light information."""
    n_tot = stats.n[active].sum()
    info = np.zeros(4)
    if n_tot <= 0:
        return info
    info[0] = 1.0
    S = np.zeros((16, 16))
    for k in np.flatnonzero(active):
        if stats.n[k] <= 0:
            continue
        S += stats.A[k] - np.outer(stats.tsum[k], stats.tsum[k]) / stats.n[k]
    S = 0.5 * (S + S.T)
    lo = 1
    for band in (1, 2, 3):
        sl = _BAND_SLICES[band]
        Sll = S[sl, sl]
        if band > 1:
            P = S[lo : sl.start, lo : sl.start]
            C = S[lo : sl.start, sl]
            eps = max(1e-10 * float(np.trace(P)), 1e-12 * n_tot * _BAND_REF[band])
            Sll = Sll - C.T @ np.linalg.solve(P + eps * np.eye(len(P)), C)
        Sll = 0.5 * (Sll + Sll.T)
        if not np.all(np.isfinite(Sll)):
            break
        ev = np.linalg.eigvalsh(Sll)
        ref = n_tot * _BAND_REF[band]
        info[band] = float(np.mean(np.clip(ev / ref, 0.0, 1.0)))
    return info


class LightEstimator:
    """Temporal probeless SH light estimator (see the module docstring).

    `update(frame_index, colour_linear (M,3) float32, T_real (M,16), points (M,3), normals (M,3),
    camera_centre (3,), exposure=None, cluster_hint=None, lost=False) -> LightEstimate`.
    """

    def __init__(self, cfg: LightConfig | None = None):
        self.cfg = cfg or LightConfig()
        self.cfg.validate("LightEstimator")
        Kc = self.cfg.albedo_clusters
        self.use_floor = bool(self.cfg.floor_cluster and Kc > 1)
        K = Kc + int(self.use_floor)  # colour clusters 0..Kc-1, then the floor's
        self.K = K
        self.floor = FloorCluster(Kc)
        self.clusters = AlbedoClusters(
            Kc,
            radius=self.cfg.cluster_radius,
            min_fraction=self.cfg.cluster_min_fraction,
            min_count=self.cfg.min_samples,
        )
        self.world_labels = WorldLabels(self.cfg.label_cell, self.cfg.label_settle)
        self.hist = _Stats(K)
        self.albedo = np.full((K, 3), self.cfg.mean_albedo)
        self.albedo_init = np.full((K, 3), self.cfg.mean_albedo)
        self.trusted = np.zeros(K, dtype=bool)
        self.carried = np.zeros(K, dtype=bool)  # albedo held from before a light change
        self.albedo_carried = np.full((K, 3), self.cfg.mean_albedo)
        self.seen = np.zeros(K)  # samples ever seen per cluster (normalisation weights)
        self.l = np.zeros((16, 3))
        self.has_model = False
        self.gain = 1.0
        self.exposure_ref: float | None = None
        self.err_level: float | None = None
        self.frames_since_reset = 0
        self.memory = 0.0
        self.dark_fraction = 0.0
        self.pending: list[tuple] = []
        self.last: LightEstimate | None = None
        self.smoother = AdaptiveSmoother(self.cfg.smoothing, self.cfg.smoothing_near,
                                         self.cfg.smoothing_far)
        self.frames = 0

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget everything (clusters, albedos and the floor included)."""
        self.__init__(self.cfg)

    def set_floor(self, normal, offset: float) -> None:
        """The floor plane {x : normal . x = offset} (world): from now on, floor samples of the
        floor's colour get an albedo cluster of their own (`light.floor_cluster`; no effect with a
        single albedo). Call it once, as early as possible: world cells that settled before keep
        their labels. Later calls are ignored while a floor is set (reset() forgets it)."""
        if self.use_floor and not self.floor.known:
            self.floor.set(normal, offset)

    @property
    def has_floor(self) -> bool:
        return self.floor.known

    def update(
        self,
        frame_index: int,
        colour_linear: np.ndarray,
        T_real: np.ndarray,
        points: np.ndarray,
        normals: np.ndarray,
        camera_centre: np.ndarray,
        exposure: float | None = None,
        cluster_hint: np.ndarray | None = None,
        lost: bool = False,
    ) -> LightEstimate:
        t0 = time.perf_counter()
        cfg = self.cfg
        colour, T, P, N, cc, hint = _check_inputs(
            colour_linear, T_real, points, normals, camera_centre, cluster_hint
        )
        m_in = len(colour)
        diag: dict = {
            "frame": int(frame_index),
            "samples_in": m_in,
            "lost": bool(lost),
            "change_detected": False,
            "reset": False,
        }
        self.frames += 1
        if lost:
            diag["rejected"] = {"lost": m_in}
            return self._output(diag, t0, samples_used=0, reason="tracking lost (frame not used)")

        keep, censored, rejected = self._filter(colour, T, P, N, cc, hint)
        diag["rejected"] = rejected
        T_in, N_in = T, N
        c = colour[keep].astype(np.float64)
        T = T[keep].astype(np.float64)
        N = N[keep].astype(np.float64)
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        hint = None if hint is None else hint[keep].astype(np.float64)
        # albedo clusters: settled world cells keep their label, the others take it from their
        # key colour (chromaticity, so the camera gain does not matter and it comes first)
        key = c if hint is None else np.where(np.all(hint > 0, axis=1, keepdims=True), hint, c)
        cells = self.world_labels.cell_keys(P[keep])
        labels, settled = self.world_labels.lookup(cells)
        young = ~settled
        if young.any():
            lab_y = self.clusters.assign(key[young], update=True)
            if self.floor.known:  # set_floor sets one only with light.floor_cluster
                lab_y = self.floor.labels(P[keep][young], N[young], lab_y)
            labels[young] = lab_y
            self.world_labels.update(cells[young], labels[young])
        diag["settled"] = int(settled.sum())

        # camera gain -----------------------------------------------------------------
        g, gain_source, gain_jump = self._gain(c, T, labels, exposure)
        c = c / g
        cz = self._censored_samples(colour, T_in, P, N_in, censored, P[keep], N, labels)
        cz = (cz[0] / g, *cz[1:])
        diag["censored"] = int(len(cz[0]))
        ok = labels >= 0
        diag["unclustered"] = int((~ok).sum())
        c, T, N, labels = c[ok], T[ok], N[ok], labels[ok]
        m = len(c)
        self._init_new_clusters(c, T, labels)

        if m == 0:
            self.gain = g
            return self._output(diag, t0, samples_used=0, reason="no valid samples", g=g,
                                gain_source=gain_source)

        # light-change detection against the accumulated model --------------------------
        pred_err = self._prediction_error(c, T, labels) if self.has_model else None
        diag["prediction_error"] = pred_err
        if pred_err is not None:
            lvl = max(self.err_level if self.err_level is not None else 0.0, 1e-12)
            suspect = gain_jump or (
                self.err_level is not None
                and pred_err > max(cfg.change_abs, cfg.change_ratio * lvl)
            )
            if suspect:
                self.pending.append((c, T, N, labels, cz))
                if len(self.pending) < cfg.change_confirm:
                    diag["change_suspected"] = True
                    self.gain = g
                    return self._output(diag, t0, samples_used=0, reason=None, g=g,
                                        gain_source=gain_source, hold=True)
                diag["change_detected"] = diag["reset"] = True
                frames = self.pending
                self.pending = []
                self._reset_memory()
                for fr in frames[:-1]:
                    self._accumulate(*fr)
                c, T, N, labels, cz = frames[-1]
            else:
                self.pending = []
                self.err_level = (
                    pred_err if self.err_level is None else 0.8 * self.err_level + 0.2 * pred_err
                )
        self.gain = g
        resid, cond, info, bands = self._accumulate(c, T, N, labels, cz)
        self.frames_since_reset += 1
        if pred_err is not None and self.err_level is None:
            self.err_level = pred_err
        diag.update(residual=resid, condition_number=cond, band_info=info.tolist(),
                    dark_fraction=self.dark_fraction)
        reason = None
        n_eff = float(self.hist.n.sum())
        if n_eff < cfg.min_samples:
            reason = f"not enough evidence ({n_eff:.0f} < {cfg.min_samples} weighted samples)"
        return self._output(diag, t0, samples_used=m, reason=reason, g=g,
                            gain_source=gain_source, bands=bands)

    # ------------------------------------------------------------------ internals
    def _filter(self, colour, T, P, N, cc, hint):
        cfg = self.cfg
        finite = (
            np.isfinite(colour).all(1)
            & np.isfinite(T).all(1)
            & np.isfinite(P).all(1)
            & np.isfinite(N).all(1)
        )
        with np.errstate(invalid="ignore", over="ignore"):
            nn = np.linalg.norm(np.where(finite[:, None], N, 0.0), axis=1)
            good_n = finite & (nn > TOL.unit_norm_min)
            sat = finite & (colour > cfg.saturation).any(1)
            lum = np.where(finite[:, None], colour, 0.0) @ _LUM.astype(np.float32)
            black = finite & ~sat & ((lum < cfg.black_level) | (colour < 0).any(1))
            v = cc[None, :] - np.where(finite[:, None], P, 0.0)
            vn = np.linalg.norm(v, axis=1)
            cosv = np.einsum("ij,ij->i", np.where(good_n[:, None], N, 0.0), v) / np.maximum(
                nn * vn, 1e-30
            )
        grazing_any = good_n & ((cosv < cfg.min_view_cosine) | (vn <= 0))
        grazing = grazing_any & ~sat & ~black
        keep = good_n & ~sat & ~black & ~grazing
        # saturated: the true colour is at least the clipping level in the clipped channels
        censored = cfg.use_saturated & good_n & sat & ~grazing_any & (colour >= 0).all(1)
        if hint is not None:
            # a non-finite hint row only loses its hint (the observed colour is used instead)
            bad = ~np.isfinite(hint).all(1)
            hint[bad] = -1.0
        rejected = {
            "nonfinite": int((~finite).sum()),
            "zero_normal": int((finite & ~good_n).sum()),
            "saturated": int(sat.sum()),
            "black": int(black.sum()),
            "grazing": int(grazing.sum()),
        }
        return keep, censored, rejected

    def _predict(self, T, labels):
        """(m, 3) predicted gain-corrected colour a_k ⊙ (T · l)."""
        return self.albedo[labels] * (T @ self.l)

    def _gain(self, c, T, labels, exposure):
        cfg = self.cfg
        prev = self.gain
        if cfg.gain_mode == "fixed":
            return 1.0, "fixed", False
        if exposure is not None and np.isfinite(exposure) and exposure > 0:
            if self.exposure_ref is None:
                self.exposure_ref = float(exposure)
            return float(exposure) / self.exposure_ref, "exposure", False
        if cfg.gain_mode == "exposure":
            return prev, "held", False
        if not self.has_model or self.frames_since_reset < cfg.gain_warmup or len(c) == 0:
            return prev, "held", False
        ok = labels >= 0
        ok[ok] = self.hist.n[labels[ok]] > 0
        if ok.sum() < cfg.min_samples:
            return prev, "held", False
        P = self._predict(T[ok], labels[ok])  # (m, 3) at the previous gain's scale
        pred = P @ _LUM
        obs = c[ok] @ _LUM
        good = pred > 1e-3 * max(float(np.median(np.abs(pred))), 1e-300)
        if good.sum() < cfg.min_samples:
            return prev, "held", False
        g0 = float(np.median(obs[good] / pred[good]))
        if not np.isfinite(g0) or g0 <= 0:
            return prev, "held", False
        # refine with the light fit's own weights and loss (a scale of the prediction
        # fitted to the colours): at a steady state the fit itself satisfies this equation at
        # ratio 1, so a model that cannot explain everything (unmodelled shadows, the samples
        # the robust fit down-weights) does not make the gain walk. A plain ratio over the
        # inliers would: it sits above 1 when the fit is pulled down by weighted dark samples.
        Pg, Cg, pl, ol = P[good], c[ok][good], pred[good], obs[good]
        wb = _cluster_balance(labels[ok][good], cfg.cluster_balance, cfg.cluster_balance_floor)
        g1 = g0
        for _ in range(3):
            w = wb * _robust_weights(ol / (g1 * pl) - 1.0, cfg.huber_delta, cfg.huber_delta_dark)
            den = float(np.einsum("i,ij,ij->", w, Pg, Pg))
            g1 = float(np.einsum("i,ij,ij->", w, Cg, Pg)) / max(den, 1e-300)
            if not np.isfinite(g1) or g1 <= 0:
                return prev, "held", False
        step = abs(np.log(g1 / prev))
        if step > cfg.gain_max_step:
            return prev, "held (jump: light change?)", True
        if step < cfg.gain_deadband:
            return prev, "auto (dead band)", False
        return g1, "auto", False

    def _init_new_clusters(self, c, T, labels):
        """Albedo initial guess for clusters first seen this frame: the least-squares albedo under
        the current light when there is one, else the brightness ratio (grey world)."""
        if len(labels) == 0:
            return
        present = np.unique(labels)
        new = present[self.seen[present] == 0]
        cnt = np.bincount(labels, minlength=self.K).astype(np.float64)
        self.seen += cnt
        if len(new) == 0:
            return
        mean_all = c.mean(axis=0)
        for k in new:
            sel = labels == k
            guess = None
            if self.has_model:
                irr = T[sel] @ self.l
                d = (irr * irr).sum(0)
                if np.all(d > 0):
                    guess = (irr * c[sel]).sum(0) / d
            if guess is None or not np.all(np.isfinite(guess)) or np.any(guess <= 0):
                guess = self.cfg.mean_albedo * c[sel].mean(0) / np.maximum(mean_all, 1e-300)
            self.albedo[k] = guess
            self.albedo_init[k] = guess

    def _prediction_error(self, c, T, labels):
        ok = self.hist.n[labels] > 0
        if ok.sum() < self.cfg.min_samples:
            return None
        pred = self._predict(T[ok], labels[ok]) @ _LUM
        obs = c[ok] @ _LUM
        floor = 1e-3 * max(float(np.median(obs)), 1e-300)
        r = np.abs(obs - pred) / np.maximum(np.abs(pred), floor)
        e = float(np.median(r))
        return e if np.isfinite(e) else None

    def _reset_memory(self):
        if self.has_model:
            # the surfaces keep their albedo when the light changes: hold what was estimated
            seen = self.hist.n > 0
            self.albedo_carried[seen] = self.albedo[seen]
            self.carried |= seen
        self.hist.clear()
        self.has_model = False
        self.smoother.reset()
        self.err_level = None
        self.frames_since_reset = 0
        self.memory = 0.0

    def _censored_samples(self, colour, T, P, N, censored, Pk, Nk, labels_k):
        """Saturated rows whose albedo cluster is known, as lower bounds: (colour, clipped (m, 3)
        bool, T, N unit, labels). The cluster of a settled world cell, else `_censored_labels`,
        else that of the nearest unclipped sample of this frame on the same surface (Pk, unit
        normals Nk, labels_k; within 2.5 label cells, normals within 18°: a sunlit patch's
        unclipped rim); rows of unknown albedo are dropped. Nothing is created or moved from them
        (clusters, cells)."""
        idx = np.flatnonzero(censored)
        n = N[idx].astype(np.float64)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        if len(idx):
            lab, settled = self.world_labels.lookup(self.world_labels.cell_keys(P[idx]))
            young = ~settled
            if young.any():
                lab[young] = self._censored_labels(colour[idx][young].astype(np.float64))
            todo = np.flatnonzero(lab < 0)
            okk = labels_k >= 0
            if len(todo) and okk.any():
                r = 2.5 * self.cfg.label_cell
                tree = cKDTree(np.asarray(Pk[okk], np.float64))
                d, j = tree.query(np.asarray(P[idx[todo]], np.float64), k=8,
                                  distance_upper_bound=r)
                valid = np.isfinite(d)
                jj = np.where(valid, j, 0)
                nk = np.asarray(Nk[okk], np.float64)[jj]  # (t, 8, 3)
                same = valid & (np.einsum("tkc,tc->tk", nk, n[todo]) > 0.95)
                first = np.argmax(same, axis=1)
                hit = same.any(1)
                lk = labels_k[okk][jj[np.arange(len(todo)), first]]
                lab[todo[hit]] = lk[hit]
            keep = lab >= 0
            idx, lab, n = idx[keep], lab[keep], n[keep]
        else:
            lab = np.zeros(0, dtype=np.int64)
        c = colour[idx].astype(np.float64)
        return c, c > self.cfg.saturation, T[idx].astype(np.float64), n, lab

    def _censored_labels(self, c):
        """(m,) cluster of saturated rows (m, 3) outside settled world cells, -1 where unknown.
        Clipping moves the chromaticity, so a row takes a cluster only where it can tell: with a
        single cluster, or with exactly one channel clipped when the two unclipped channels'
        proportions are within a cluster radius of the centre's and the clipped channel is no
        smaller relative to them than observed (10 % slack; the true value is at least the
        clipping level). With two or three channels clipped the albedo is unknown: the
        surface may be brighter than every cluster seen unclipped, and a bound at the wrong
        albedo biases the light."""
        cl = self.clusters
        m = len(c)
        if cl.max_clusters == 1:
            return np.zeros(m, dtype=np.int64)
        out = np.full(m, -1, dtype=np.int64)
        n = cl.n
        clip = c > self.cfg.saturation
        one = np.flatnonzero(clip.sum(1) == 1)
        if n == 0 or len(one) == 0:
            return out
        C = np.column_stack([cl.centres[:n], 1.0 - cl.centres[:n].sum(1)])  # (n, 3) rgb shares
        cc, U = c[one], ~clip[one]
        ou = np.where(U, cc, 0.0)
        os_ = np.maximum(ou.sum(1), 1e-300)
        qu = np.where(U[:, None, :], C[None], 0.0)  # (r, n, 3)
        qs = np.maximum(qu.sum(-1), 1e-300)
        dist = np.linalg.norm(ou[:, None, :] / os_[:, None, None] - qu / qs[..., None], axis=-1)
        r_obs = (np.where(U, 0.0, cc).sum(1) / os_)[:, None]  # clipped / unclipped, observed
        r_c = np.where(U[:, None, :], 0.0, C[None]).sum(-1) / qs
        ok = (dist <= cl.radius) & (r_c >= 0.9 * r_obs) & (self.seen[:n] > 0)[None, :]
        k = np.argmin(np.where(ok, dist, np.inf), axis=1)
        out[one] = np.where(ok.any(1), k, -1)
        return out

    def _accumulate(self, c, T, N, labels, cz=None):
        """IRLS over this frame on top of the decayed history, then commit. cz: the saturated
        rows from `_censored_samples`, gain-corrected; each clipped channel enters at
        max(observed, predicted), so it pulls the prediction up to the clipping level and never
        down (a hinge, iterated with the IRLS; not in a first frame's first pass, which has no
        prediction). Returns (residual, condition number, band info, bands)."""
        cfg = self.cfg
        K = self.K
        lam = cfg.forgetting
        m = len(c)
        nz = 0 if cz is None else len(cz[0])
        if nz:
            c_all = np.concatenate([c, cz[0]])
            T_all = np.concatenate([T, cz[2]])
            N_all = np.concatenate([N, cz[3]])
            l_all = np.concatenate([labels, cz[4]])
        else:
            c_all, T_all, N_all, l_all = c, T, N, labels
        w0 = _cluster_balance(l_all, cfg.cluster_balance, cfg.cluster_balance_floor)
        w = w0.copy()
        w[m:] = 0.0
        lum_obs = c @ _LUM
        floor = 1e-3 * max(float(np.median(lum_obs)), 1e-300)
        info = np.zeros(4)
        bands = 1
        cond = float("nan")
        for it in range(cfg.irls_iterations + 1):
            if it > 0 or self.has_model:
                if nz:
                    pz = self._predict(cz[2], cz[4])
                    c_all[m:] = np.where(cz[1], np.maximum(cz[0], pz), cz[0])
                pred = self._predict(T_all, l_all) @ _LUM
                rs = (c_all @ _LUM - pred) / np.maximum(np.abs(pred), floor)
                w = w0 * _robust_weights(rs, cfg.huber_delta, cfg.huber_delta_dark)
            fs = frame_stats(c_all, T_all, N_all, l_all, w, K)
            tot = self.hist.scaled_add(lam, fs)
            active = (tot.n > 0) & (self.seen > 0)
            info = band_information(tot, active)
            bands = 1
            for b in range(1, cfg.bands):
                if info[b] >= cfg.band_min_info:
                    bands = b + 1
                else:
                    break
            cond = self._solve(tot, active, bands)
        self.hist = tot
        self.memory = lam * self.memory + 1.0
        pred = self._predict(T, labels) @ _LUM
        resid = float(np.median(np.abs(lum_obs - pred) / np.maximum(np.abs(pred), floor)))
        return resid, cond, info, bands

    def _solve(self, st: _Stats, active: np.ndarray, bands: int) -> float:
        """ALS on the accumulated statistics; updates self.l, self.albedo. Returns the condition
        number of the light step's (regularised) normal matrix (luminance-weighted channel)."""
        cfg = self.cfg
        nb = bands * bands
        ks = np.flatnonzero(active)
        if len(ks) == 0 or st.n[ks].sum() <= 0:
            return float("nan")
        A = st.A[ks][:, :nb, :nb]  # (k, nb, nb)
        b = st.b[ks][:, :nb, :]  # (k, nb, 3)
        a = self.albedo[ks].copy()  # (k, 3)
        spread = 1.0 - np.linalg.norm(st.nsum[ks], axis=1) / np.maximum(st.n[ks], 1e-300)
        narrow = spread < cfg.min_spread
        trusted = self.trusted[ks]
        prior = np.where(trusted[:, None], self.albedo[ks], self.albedo_init[ks])
        rho = np.where(narrow & trusted, 20.0, cfg.albedo_prior)
        carried = self.carried[ks] & (cfg.albedo_carry > 0)
        prior = np.where(carried[:, None], self.albedo_carried[ks], prior)
        rho = np.where(carried, max(cfg.albedo_carry, cfg.albedo_prior), rho)
        ridge_w = np.asarray(cfg.ridge, dtype=np.float64)[shm.BAND_OF[:nb]]
        # regulariser relative to the data term's trace: the per-band ridge, and the light held
        # dark where no observed surface can receive it (from the current albedos' data term)
        reg = np.diag(ridge_w)
        self.dark_fraction = 0.0
        if cfg.dark_prior > 0:
            G, self.dark_fraction = _dark_gram(np.einsum("k,kij->ij", (a * a).mean(1), A),
                                               cfg.dark_coverage)
            reg = reg + cfg.dark_prior * G
        wts = np.maximum(self.seen[ks], 1.0)
        s_tot = np.ones(3)
        # the joint solve starts the albedos (its light is recomputed by the first light step)
        joint = _joint_linear(A, b, st.s[ks], reg, prior, rho, wts, cfg.mean_albedo)
        if joint is not None:
            a = joint[1]

        def light_step(a):
            # (Σ_k a_kc² A_k + ridge_c) l_c = Σ_k a_kc b_kc, channels batched
            H = np.einsum("kc,kij->cij", a * a, A)
            r = np.einsum("kc,kic->ci", a, b)
            tr = np.trace(H, axis1=1, axis2=2) / nb
            tr = np.where(tr > 0, tr, 1.0)
            H = H + reg[None] * tr[:, None, None]
            try:
                return np.linalg.solve(H, r[..., None])[..., 0].T, H  # (nb, 3)
            except np.linalg.LinAlgError:
                return np.stack([np.linalg.lstsq(H[c], r[c], rcond=None)[0] for c in range(3)], 1), H

        for _ in range(cfg.als_iterations):
            l = light_step(a)[0]
            # albedo step
            d = np.einsum("ic,kij,jc->kc", l, A, l)
            e = np.einsum("ic,kic->kc", l, b)
            scale = max(float(np.mean(d)), 1e-300)
            mu = rho[:, None] * d + 1e-9 * scale
            a_new = (e + mu * prior) / (d + mu)
            a = np.where(np.isfinite(a_new) & (a_new > 0), a_new, a)
            # global scale: weighted mean albedo = cfg.mean_albedo per channel
            mean = (wts @ a) / wts.sum()
            s = np.where(mean > 0, cfg.mean_albedo / mean, 1.0)
            a = a * s
            prior = prior * s
            s_tot = s_tot * s
        # end on a light step: the light is then the exact least-squares light for these albedos,
        # so the accumulated fit satisfies Σ w p·(c/g) = Σ w p·p (up to the ridge), the fixed
        # point the camera gain is estimated at (an unconverged alternation leaves a small scale
        # bias there that the gain follows, a slow walk)
        l, H = light_step(a)
        Hl = np.tensordot(_LUM, H, axes=(0, 0))
        ev = np.linalg.eigvalsh(0.5 * (Hl + Hl.T))
        cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
        if not np.all(np.isfinite(l)):
            return cond
        self.l[:] = 0.0
        self.l[:nb] = l
        self.albedo[ks] = a
        # keep the other (unseen / inactive) clusters on the same scale
        self.albedo_init[ks] = self.albedo_init[ks] * s_tot
        inactive = np.setdiff1d(np.arange(self.K), ks)
        self.albedo[inactive] *= s_tot
        self.albedo_init[inactive] *= s_tot
        self.albedo_carried *= s_tot
        self.trusted[ks] |= (~narrow) & (st.n[ks] >= cfg.min_samples)
        self.has_model = True
        return cond

    def _output(self, diag, t0, samples_used, reason, g=None, gain_source="held", bands=None,
                hold=False):
        """Build the LightEstimate. hold: repeat the last output (a suspected light change is
        waiting for confirmation)."""
        g = self.gain if g is None else g
        if hold and self.last is not None:
            sh = self.last.sh.copy()
            bands = self.last.bands
            fallback = self.last.fallback
            reason = "light change suspected: holding the last estimate" if fallback else None
        elif reason is not None or not self.has_model:
            fallback = True
            sh = self._fallback_sh()
            bands = 1
            reason = reason or "no model yet"
        else:
            fallback = False
            sh = self.l.copy()
        if not np.all(np.isfinite(sh)):
            sh = self._fallback_sh()
            fallback = True
            reason = "non-finite solution"
        smooth_w = None
        if fallback:
            self.smoother.reset()  # the first estimate after a fallback is output as it is
        elif not hold:
            # only the bands the fit used this frame (a band dropped is not faded out)
            sh, smooth_w = self.smoother(sh, keep=int(bands or 1) ** 2)
        bands = int(bands or 1)
        K = self.clusters.n
        diag.update(
            samples_used=int(samples_used),
            bands=bands,
            gain=float(g),
            gain_source=gain_source,
            clusters=int(K),
            albedo=self.albedo[:K].tolist(),
            albedo_weights=self.seen[:K].tolist(),
            floor_albedo=(self.albedo[self.floor.label].tolist()
                          if self.use_floor and self.seen[self.floor.label] > 0 else None),
            memory_frames=float(self.memory),
            smoothing_weight=smooth_w,
            fallback_reason=reason if fallback else None,
        )
        for key in ("residual", "condition_number", "band_info", "prediction_error",
                    "dark_fraction"):
            diag.setdefault(key, None)
        est = LightEstimate(
            sh=sh,
            dominant_direction=shm.dominant_direction(sh),
            dominant_color=shm.dominant_radiance(sh),
            bands=bands,
            fallback=bool(fallback),
            gain=float(g),
            diagnostics=diag,
        )
        diag["dominant_intensity"] = est.intensity
        diag["ms"] = (time.perf_counter() - t0) * 1e3
        self.last = est
        return est

    def _fallback_sh(self) -> np.ndarray:
        """Neutral fallback: uniform ambient. Keeps the last light's mean brightness when there is
        one, else the uniform radiance at which a surface of the mean albedo appears at the mean
        observed colour (L = 1 when nothing was ever seen)."""
        sh = np.zeros((16, 3))
        st = self.hist
        n0 = st.A[:, 0, 0].sum()
        if n0 > 0 and np.all(np.isfinite(st.b[:, 0, :])):
            # Σ w c T_0 / Σ w T_0² = l_0 * albedo under uniform light
            l0 = st.b[:, 0, :].sum(0) / n0 / self.cfg.mean_albedo
            if np.all(np.isfinite(l0)) and np.all(l0 >= 0):
                sh[0] = l0
                return sh
        if self.has_model and np.all(np.isfinite(self.l)):
            sh[0] = np.maximum(self.l[0], 0.0)
            return sh
        sh[0] = 1.0 / _Y0
        return sh


def _cluster_balance(labels, beta, floor):
    """(m,) per-sample weights max(n_k, floor·m)^-beta of the sample's albedo cluster k (n_k of
    its m samples in this frame), mean 1. beta = 1: every cluster with at least `floor` of the
    samples weighs the same in the light fit, whatever its area; smaller clusters in proportion
    to their samples. beta = 0: ones (every sample the same)."""
    m = len(labels)
    if beta <= 0 or m == 0:
        return np.ones(m)
    _, inv, cnt = np.unique(labels, return_inverse=True, return_counts=True)
    w = np.maximum(cnt[inv].astype(np.float64), max(floor * m, 1.0)) ** (-beta)
    return w * (m / w.sum())


def _robust_weights(r, delta, delta_dark):
    """Asymmetric Huber IRLS weights of signed relative residuals r = (obs - pred) / pred:
    threshold `delta` above the prediction, `delta_dark` below it. Samples much darker than their
    cluster's prediction are more likely shadowed by geometry the short visibility rays cannot see
    (walls, a table) than brighter ones are lit by something unmodelled."""
    d = np.where(r < 0, delta_dark, delta)
    a = np.abs(r)
    return np.where(a > d, d / np.maximum(a, 1e-300), 1.0)


#: directions on which `_dark_gram` measures observability (equal weights 4 pi / N).
_DARK_DIRS = 512


@functools.lru_cache(maxsize=1)
def _dark_basis() -> np.ndarray:
    return shm.basis(fibonacci_sphere(_DARK_DIRS).astype(np.float64))  # (N, 16)


def _dark_gram(H: np.ndarray, coverage: float) -> tuple[np.ndarray, float]:
    """Gram matrix of the directions the data cannot see, for the prior that the light is dark
    there. H (nb, nb): the light step's data matrix (Σ albedo² Σ w T Tᵀ). The observability of light
    from direction ω is o(ω) = Y(ω)ᵀ H Y(ω), the summed squared response of the samples to a unit
    light from ω; u(ω) = clip(1 - o(ω) / (coverage · max o), 0, 1) weighs the unseen ones, and
    G = (4π/N) Σ u(ω) Y(ω) Y(ω)ᵀ (nb, nb; G = I when nothing is seen, since the basis is
    orthonormal), so that `dark_prior` · lᵀ G l (times the data term's trace / nb) penalises the
    light's energy over the unseen directions. Returns (G, unseen fraction of the sphere)."""
    nb = H.shape[0]
    Y = _dark_basis()[:, :nb]
    o = np.einsum("ni,ij,nj->n", Y, H, Y)
    top = float(o.max()) if o.size else 0.0
    if not top > 0 or not np.isfinite(top):
        return np.eye(nb), 1.0
    u = np.clip(1.0 - o / (coverage * top), 0.0, 1.0)
    G = (Y * u[:, None]).T @ Y * (4.0 * np.pi / len(Y))
    return 0.5 * (G + G.T), float(u.mean())


def _joint_linear(A, b, S, reg, prior, rho, wts, mean_albedo):
    """Closed-form joint light + albedo solve in the inverse-albedo parametrisation.

    With r_k = 1 / a_k the model colour / a_k = T · l is linear in x = (l, r): per channel c,
    minimise Σ_k [r_k² S_k - 2 r_k b_kᵀ l + lᵀ A_k l] + lᵀ R l + Σ_k μ_k (r_k - 1/p_k)² subject to
    Σ_k wts_k r_k = Σ_k wts_k / mean_albedo (fixes the global scale), a KKT system of size
    nb + K + 1. The global optimum of the (irradiance-domain) least squares: no alternation
    swamp where a large flat cluster and the light trade brightness. A (k, nb, nb), b (k, nb, 3),
    S (k, 3) Σ w colour², reg (nb, nb) the regulariser relative to the data term's trace / nb
    (R = reg · tr), prior (k, 3) albedo, rho (k,) prior weight relative to S_k. Returns
    (l (nb, 3), a (k, 3)) or None when the system is degenerate."""
    k, nb = A.shape[0], A.shape[1]
    sigma = np.sqrt(np.maximum(S.sum(0), 0.0) / max(float(np.trace(A.sum(0))), 1e-300))
    if not np.all(sigma > 0) or not np.all(np.isfinite(sigma)):
        return None
    Asum = A.sum(0)
    tr = np.trace(Asum) / nb
    if not tr > 0:
        return None
    R = reg * tr
    n = nb + k + 1
    h = wts.sum() / mean_albedo
    bc = np.moveaxis(b, 2, 0) / sigma[:, None, None]  # (3, k, nb), colours at unit RMS scale
    Sc = S.T / sigma[:, None] ** 2  # (3, k)
    mu = rho[None, :] * Sc + 1e-12 * np.maximum(Sc.max(axis=1, keepdims=True), 1e-300)
    r0 = sigma[:, None] / np.maximum(prior.T, 1e-300)  # prior on r in scaled units
    Kk = np.zeros((3, n, n))
    Kk[:, :nb, :nb] = Asum + R
    Kk[:, :nb, nb : nb + k] = -np.swapaxes(bc, 1, 2)
    Kk[:, nb : nb + k, :nb] = -bc
    idx = np.arange(nb, nb + k)
    Kk[:, idx, idx] = Sc + mu
    Kk[:, nb : nb + k, -1] = 0.5 * wts
    Kk[:, -1, nb : nb + k] = wts
    rhs = np.zeros((3, n))
    rhs[:, nb : nb + k] = mu * r0
    rhs[:, -1] = h * sigma
    try:
        x = np.linalg.solve(Kk, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        x = np.stack([np.linalg.lstsq(Kk[c], rhs[c], rcond=None)[0] for c in range(3)])
    r = x[:, nb : nb + k]
    if not np.all(np.isfinite(x)) or np.any(r <= 0):
        return None
    # back to colour units: colour / sigma = (T · l) / r_scaled, so a = sigma / r_scaled
    a = (sigma[:, None] / r).T
    l = x[:, :nb].T
    mean = (wts @ a) / wts.sum()
    s = mean_albedo / mean
    return l / s, a * s


def _check_inputs(colour, T, P, N, cc, hint):
    """Shapes and dtypes at the public entry point; returns float arrays (no copies when float32).
    Raises ValueError on wrong shapes or mismatched row counts."""
    def arr(name, a, cols):
        a = np.asarray(a)
        if a.dtype.kind not in "fiu":
            raise ValueError(f"{name}: expected a numeric array, got dtype {a.dtype}")
        if a.ndim != 2 or a.shape[1] != cols:
            raise ValueError(f"{name}: expected shape (M, {cols}), got {a.shape}")
        return a if a.dtype.kind == "f" else a.astype(np.float32)

    colour = arr("colour_linear", colour, 3)
    T = arr("T_real", T, 16)
    P = arr("points", P, 3)
    N = arr("normals", N, 3)
    m = len(colour)
    for name, a in (("T_real", T), ("points", P), ("normals", N)):
        if len(a) != m:
            raise ValueError(f"{name}: {len(a)} rows but colour_linear has {m}")
    cc = np.asarray(cc, dtype=np.float64).reshape(-1)
    if cc.shape != (3,) or not np.all(np.isfinite(cc)):
        raise ValueError(f"camera_centre: expected a finite (3,) vector, got {cc!r}")
    if hint is not None:
        hint = arr("cluster_hint", hint, 3).astype(np.float64)
        if len(hint) != m:
            raise ValueError(f"cluster_hint: {len(hint)} rows but colour_linear has {m}")
    return colour, T, P, N, cc, hint
