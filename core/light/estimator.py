"""The temporal SH light estimator (paper section 3.1, Gruber et al. 2012): one `update` per frame
of real samples (linear colour, transfer, world points and normals) -> `LightEstimate`.

A frame's samples are filtered, labelled with an albedo cluster, corrected for the camera gain and
fitted (core.light.fit: robust least squares over SH with per-cluster albedo) on top of the
earlier frames, held in world space as per-cluster normal equations with exponential forgetting
(`light.forgetting`): the light is fixed in the world while the camera moves. The estimate is in
gain-corrected units: renderers multiply the virtual radiance by the frame's gain
(`at_camera_gain`).

- Albedo clusters (core.light.albedo): chromaticity centres, kept per world cell once the cell has
  settled (`label_settle` frames), so a change of the light's colour (a warm lamp off, cool
  daylight on) does not move surfaces between clusters; with `floor_cluster`, the floor's own.
- Where albedo and light cannot be separated: a cluster whose normals span a narrow cone
  (1 - |mean normal| < `min_spread`) only fits its own albedo, unless it was once seen with a
  wide cone (then it keeps that trusted albedo); the SH bands are those the visible normals
  inform (`band_min_info`); before there is enough evidence a neutral ambient fallback is output
  and flagged.
- Camera gain: from the recorded exposure, or the scale of the model's prediction that best fits
  the frame under the light fit's own weights and loss (so a model that cannot explain every
  sample has its fixed point at the same scale and the gain does not walk), with a dead band; a
  sudden large ratio is read as a light change, not as exposure.
- Saturated samples (`use_saturated`) are censored, not dropped: each clipped channel enters the
  fit at max(observed, predicted), a bound that pulls a too-dim light up and never down. Only
  rows whose albedo is known take part: a bound at the wrong albedo biases the light.
- Visible emitters (`light.emitters`, core.light.emitters): rows brighter than any diffuse
  surface of the scene's albedos could be under the last fit (and the clipped rows next to them)
  stay out of the fit, clipped or not, and join the output light as compact sources (their band
  3); none before there is a fit, none when most of a frame is that bright (a light change).
- Cluster balance: each albedo cluster weighs about the same in the fit, not in proportion to its
  area: a large plane with a free albedo says little about the light's direction but carries
  the transfer's errors (far occluders the short rays miss) and would outvote the smaller
  objects whose normals do constrain it.
- Light changes: the median relative prediction error against the accumulated model;
  `change_confirm` frames above threshold reset the memory. Clusters are kept and the albedos
  carried over as a strong prior (`albedo_carry`): a surface keeps its albedo when the lamp is
  switched, and albedos re-fitted to the new light alone absorb its direction.
- Output smoothing (core.light.smoothing.AdaptiveSmoother) acts on what is output only; the fit,
  its predictions and its robust weights use the unsmoothed light.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

from core.config import LightConfig
from core.light import emitters as em
from core.light import fit
from core.light import sh as shm
from core.light.albedo import AlbedoClusters, FloorCluster, WorldLabels
from core.light.smoothing import AdaptiveSmoother
from core.threads import single_thread_blas
from core.tolerances import TOL

_LUM = shm.LUMINANCE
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
    #: visible emitters of this frame (core.light.emitters.Emitter, world), already in `sh`.
    emitters: list = field(default_factory=list)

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


class LightEstimator:
    """Temporal probeless SH light estimator (see the module docstring).

    `update(frame_index, colour_linear (M,3) float32, T_real (M,16), points (M,3), normals (M,3),
    camera_centre (3,), exposure=None, cluster_hint=None, lost=False) -> LightEstimate`.
    A frame's samples travel between the steps as float64 rows: c (m, 3) colour, T (m, 16)
    transfer, N (m, 3) unit normals, labels (m,) int64 albedo cluster (-1 = unclustered), and
    cz, the censored saturated rows (`_censored_samples`).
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
        self.hist = fit.ClusterStats(K)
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
        self._emitters: list = []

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
        """One frame: check inputs, filter, label albedo clusters, camera gain, censored
        samples, change detection, accumulate and solve, output. colour_linear (M, 3) linear
        RGB, T_real (M, 16), points and normals (M, 3) world, camera_centre (3,) world, exposure
        the recorded exposure (any unit, None = unknown), cluster_hint (M, 3) key colours (the
        TSDF's fused colour) or None, lost: tracking lost (the frame is not used). Runs with one
        BLAS thread (core.threads.single_thread_blas): its products are small."""
        with single_thread_blas():
            return self._update(frame_index, colour_linear, T_real, points, normals, camera_centre,
                                exposure, cluster_hint, lost)

    def _update(self, frame_index, colour_linear, T_real, points, normals, camera_centre, exposure,
                cluster_hint, lost) -> LightEstimate:
        t0 = time.perf_counter()
        colour, T, P, N, cc, hint = _check_inputs(
            colour_linear, T_real, points, normals, camera_centre, cluster_hint
        )
        diag: dict = {
            "frame": int(frame_index),
            "samples_in": len(colour),
            "lost": bool(lost),
            "change_detected": False,
            "reset": False,
        }
        self.frames += 1
        self._emitters = []  # this frame's (core.light.emitters.Emitter), set after the fit
        if lost:
            diag["rejected"] = {"lost": len(colour)}
            return self._output(diag, t0, samples_used=0, reason="tracking lost (frame not used)")

        keep, censored, diag["rejected"] = self._filter(colour, T, P, N, cc, hint)
        emit, emit_groups = self._emitter_rows(colour, N, P, keep | censored)
        keep &= ~emit
        censored &= ~emit
        diag["rejected"]["emitter"] = int(emit.sum())
        c, Tk, Pk, Nk, key = _kept_rows(colour, T, P, N, hint, keep)
        labels, diag["settled"] = self._label(Pk, Nk, key)
        g, gain_source, gain_jump = self._gain(c, Tk, labels, exposure)
        self.gain = g
        cz = self._censored_samples(colour, T, P, N, censored, Pk, Nk, labels)
        cz = (cz[0] / g, *cz[1:])
        diag["censored"] = int(len(cz[0]))
        c, Tk, Nk, labels = self._clustered(c / g, Tk, Nk, labels, diag)
        m = len(c)
        if m == 0:
            return self._output(diag, t0, samples_used=0, reason="no valid samples", g=g,
                                gain_source=gain_source)

        frame = self._detect_change((c, Tk, Nk, labels, cz), gain_jump, diag)
        if frame is None:
            return self._output(diag, t0, samples_used=0, reason=None, g=g,
                                gain_source=gain_source, hold=True)
        resid, cond, info, bands = self._accumulate(*frame)
        self._emitters = self._find_emitters([P[g] for g in emit_groups], Pk)
        self.frames_since_reset += 1
        diag.update(residual=resid, condition_number=cond, band_info=info.tolist(),
                    dark_fraction=self.dark_fraction)
        return self._output(diag, t0, samples_used=m, reason=self._evidence_reason(), g=g,
                            gain_source=gain_source, bands=bands)

    # ------------------------------------------------------------------ the steps
    def _emitter_rows(self, colour, N, P, cand):
        """(rows (M,) bool, groups: a list of (k,) int64 row indices, largest first): candidate
        rows (cand) brighter than any diffuse surface of the scene's albedos could be under the
        current fit (core.light.emitters.brighter_than_diffuse, at the last frame's gain), with
        the clipped rows next to them, in groups that make an emitter
        (core.light.emitters.group); none before there is a model, with light.emitters off, or
        when too many rows pass (a light change)."""
        cfg = self.cfg
        out = np.zeros(len(colour), dtype=bool)
        if not cfg.emitters or not self.has_model or not cand.any():
            return out, []
        seen = self.seen > 0
        if not seen.any():
            return out, []
        idx = np.flatnonzero(cand)
        n = N[idx].astype(np.float64)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        out[idx] = em.brighter_than_diffuse(colour[idx] / self.gain, n, self.l,
                                            self.albedo[seen].max(0), cfg.emitter_ratio)
        # an emitter's clipped pixels that face the light pass the test less clearly: clipped
        # candidates next to a flagged row belong to it
        clipped = cand & (colour > cfg.saturation).all(1) & ~out
        if out.any() and clipped.any():
            out[clipped] = em.near(P[clipped], P[out], cfg.emitter_radius)
        if out.sum() > cfg.emitter_max_fraction * cand.sum():
            # most of the frame brighter than the light allows: the light changed (the sun came
            # out), which the fit must follow; emitters are compact
            out[:] = False
        # only rows that form an emitter leave the fit (a stray bright row, a depth edge's
        # mixed colour, stays in it under the robust weights as before)
        idx = np.flatnonzero(out)
        out[:] = False
        groups = [idx[ix] for ix in em.group(P[idx], cfg.emitter_radius, cfg.emitter_min_samples)]
        for g in groups:
            out[g] = True
        return out, groups

    def _find_emitters(self, groups, P_diffuse):
        """The emitters of this frame from its emitter groups' points (a list of (k, 3)), seen
        from the median of the diffuse samples' points (m, 3), bounded by the fit's light."""
        if len(groups) == 0 or len(P_diffuse) == 0:
            return []
        centre = np.median(np.asarray(P_diffuse, np.float64), axis=0)
        out = []
        for pts in groups:
            e = em.emitter_from_samples(pts, centre, self.l)
            if e is not None and np.all(np.isfinite(e.colour)):
                out.append(e)
        return out

    def _filter(self, colour, T, P, N, cc, hint):
        """Which rows to use: (keep (M,) bool: finite, with a normal, neither saturated, nearly
        black nor seen at a grazing angle; censored (M,) bool: saturated rows that may enter as
        lower bounds; rejected: counts per reason). Non-finite hint rows are set to -1 in place
        (they lose their hint, the observed colour keys them)."""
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

    def _label(self, P, N, key):
        """Albedo clusters of the kept rows (points P, unit normals N, key colours, (m, 3)):
        settled world cells keep their label, the others take it from their key colour
        (chromaticity, so the camera gain does not matter and it comes first) and, when the
        floor is known, the floor's cluster; the young cells record their label. Returns
        (labels (m,) int64, -1 = unclustered; the number of rows in settled cells)."""
        cells = self.world_labels.cell_keys(P)
        labels, settled = self.world_labels.lookup(cells)
        young = ~settled
        if young.any():
            lab_y = self.clusters.assign(key[young], update=True)
            if self.floor.known:  # set_floor sets one only with light.floor_cluster
                lab_y = self.floor.labels(P[young], N[young], lab_y)
            labels[young] = lab_y
            self.world_labels.update(cells[young], labels[young])
        return labels, int(settled.sum())

    def _gain(self, c, T, labels, exposure):
        """This frame's camera gain from the kept rows (c (m, 3) colour, T (m, 16), labels (m,))
        or the recorded exposure: (gain, its source, jump: a step beyond gain_max_step, read as a
        light change and not taken)."""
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
        wb = fit.cluster_balance(labels[ok][good], cfg.cluster_balance, cfg.cluster_balance_floor)
        g1 = g0
        for _ in range(3):
            w = wb * fit.robust_weights(ol / (g1 * pl) - 1.0, cfg.huber_delta, cfg.huber_delta_dark)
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

    def _clustered(self, c, T, N, labels, diag):
        """The rows with an albedo cluster (the unclustered are counted in diag and dropped),
        after giving the clusters first seen now their initial albedo. Returns (c, T, N,
        labels)."""
        ok = labels >= 0
        diag["unclustered"] = int((~ok).sum())
        c, T, N, labels = c[ok], T[ok], N[ok], labels[ok]
        self._init_new_clusters(c, T, labels)
        return c, T, N, labels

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

    def _detect_change(self, frame, gain_jump, diag):
        """Light-change detection against the accumulated model. frame: (c, T, N, labels, cz)
        of this frame; gain_jump: the gain stepped beyond gain_max_step. Returns the frame to
        accumulate, or None while a suspected change waits for confirmation (the caller holds
        the last output). On the `change_confirm`-th frame in a row the memory is reset, the
        earlier suspect frames are accumulated into it and the last one is returned."""
        cfg = self.cfg
        c, T, _, labels, _ = frame
        pred_err = self._prediction_error(c, T, labels) if self.has_model else None
        diag["prediction_error"] = pred_err
        if pred_err is None:
            return frame
        lvl = max(self.err_level if self.err_level is not None else 0.0, 1e-12)
        suspect = gain_jump or (
            self.err_level is not None
            and pred_err > max(cfg.change_abs, cfg.change_ratio * lvl)
        )
        if not suspect:
            self.pending = []
            self.err_level = (
                pred_err if self.err_level is None else 0.8 * self.err_level + 0.2 * pred_err
            )
            return frame
        self.pending.append(frame)
        if len(self.pending) < cfg.change_confirm:
            diag["change_suspected"] = True
            return None
        diag["change_detected"] = diag["reset"] = True
        frames = self.pending
        self.pending = []
        self._reset_memory()
        for fr in frames[:-1]:
            self._accumulate(*fr)
        self.err_level = pred_err  # the new light's error level starts at this frame's
        return frames[-1]

    def _prediction_error(self, c, T, labels):
        """Median relative luminance error |observed - predicted| / predicted of the rows whose
        cluster has history, or None when fewer than min_samples have (or it is not finite)."""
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
        """Forget the history after a light change; the clusters stay and the albedos estimated
        so far are carried over as a prior."""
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

    def _accumulate(self, c, T, N, labels, cz=None):
        """IRLS over this frame on top of the decayed history, then commit. cz: the saturated
        rows from `_censored_samples`, gain-corrected; each clipped channel enters at
        max(observed, predicted), so it pulls the prediction up to the clipping level and never
        down (a hinge, iterated with the IRLS; not in a first frame's first pass, which has no
        prediction). Returns (residual: median relative luminance error of the unclipped rows,
        condition number, band info (4,), bands)."""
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
        w0 = fit.cluster_balance(l_all, cfg.cluster_balance, cfg.cluster_balance_floor)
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
                w = w0 * fit.robust_weights(rs, cfg.huber_delta, cfg.huber_delta_dark)
            fs = fit.frame_stats(c_all, T_all, N_all, l_all, w, K)
            tot = self.hist.scaled_add(lam, fs)
            active = (tot.n > 0) & (self.seen > 0)
            info = fit.band_information(tot, active)
            bands = fit.usable_bands(info, cfg.bands, cfg.band_min_info)
            cond = self._solve(tot, active, bands)
        self.hist = tot
        self.memory = lam * self.memory + 1.0
        pred = self._predict(T, labels) @ _LUM
        resid = float(np.median(np.abs(lum_obs - pred) / np.maximum(np.abs(pred), floor)))
        return resid, cond, info, bands

    def _solve(self, st: fit.ClusterStats, active: np.ndarray, bands: int) -> float:
        """Light and albedos of the active clusters on the accumulated statistics (core.light.fit
        .solve) under this estimator's albedo priors; commits self.l, self.albedo (and the other
        clusters' albedos to the same scale). Returns the condition number of the light step's
        regularised normal matrix (luminance-weighted channel)."""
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
        # the light held dark where no observed surface can receive it (from the current
        # albedos' data term)
        reg, self.dark_fraction = fit.regulariser(cfg.ridge, cfg.dark_prior, cfg.dark_coverage,
                                                  a, A)
        wts = np.maximum(self.seen[ks], 1.0)
        l, a, s_tot, cond = fit.solve(A, b, st.s[ks], a, prior, rho, reg, wts, cfg.mean_albedo,
                                      cfg.als_iterations, cfg.albedo_ratio_max)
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

    def _evidence_reason(self) -> str | None:
        """Why the fit is not trusted yet (too few weighted samples in the history), or None."""
        n_eff = float(self.hist.n.sum())
        if n_eff < self.cfg.min_samples:
            return f"not enough evidence ({n_eff:.0f} < {self.cfg.min_samples} weighted samples)"
        return None

    def _output(self, diag, t0, samples_used, reason, g=None, gain_source="held", bands=None,
                hold=False):
        """The LightEstimate of this frame: the fit (smoothed), or the fallback when `reason`
        says why not (or there is no model yet); hold: repeat the last output (a suspected light
        change is waiting for confirmation). Completes diag and keeps the estimate as
        self.last."""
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
        emitters = [] if fallback else list(self._emitters)
        if fallback:
            self.smoother.reset()  # the first estimate after a fallback is output as it is
        elif not hold:
            # only the bands the fit used this frame (a band dropped is not faded out)
            sh, smooth_w = self.smoother(sh, keep=int(bands or 1) ** 2)
        if hold and self.last is not None:
            emitters = list(self.last.emitters)
        elif emitters:
            # the emitters' band 3 (the fit holds their bands 0..2 already)
            sh = sh + sum(em.emitter_sh(e) for e in emitters)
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
            emitters=[e.as_dict() for e in emitters],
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
            emitters=emitters,
        )
        diag["dominant_intensity"] = est.intensity
        diag["ms"] = (time.perf_counter() - t0) * 1e3
        self.last = est
        return est

    def _fallback_sh(self) -> np.ndarray:
        """Neutral fallback (16, 3): uniform ambient, the radiance at which a surface of the mean
        albedo appears at the history's mean observed colour; without a history the last light's
        mean brightness; L = 1 when nothing was ever seen."""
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

    def _predict(self, T, labels):
        """(m, 3) predicted gain-corrected colour a_k ⊙ (T · l)."""
        return self.albedo[labels] * (T @ self.l)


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


def _kept_rows(colour, T, P, N, hint, keep):
    """The rows that passed the filters (keep (M,) bool): colour c (m, 3), transfer (m, 16) and
    unit normals (m, 3) as float64, the points (m, 3) as given, and the key colour (m, 3) that
    picks the albedo cluster (the hint where it has one, else the observed colour)."""
    c = colour[keep].astype(np.float64)
    Tk = T[keep].astype(np.float64)
    Nk = N[keep].astype(np.float64)
    Nk /= np.linalg.norm(Nk, axis=1, keepdims=True)
    hint = None if hint is None else hint[keep].astype(np.float64)
    key = c if hint is None else np.where(np.all(hint > 0, axis=1, keepdims=True), hint, c)
    return c, Tk, P[keep], Nk, key
