"""The light fit: robust least squares over SH with a free albedo per cluster, numpy float64.

Observation model per real sample j of albedo cluster k and channel c (docs/DESIGN.md section 2):

    colour_jc ≈ g · a_kc · (T_j · l_c)

colour : linear RGB, g : the frame's camera gain, a : (K, 3) per-cluster albedo, T_j : (16,)
transfer, l : (16, 3) SH light. The data enter as per-cluster normal equations (`ClusterStats`,
accumulated over frames by the estimator):

    A_k = Σ w T Tᵀ (16, 16),  b_k = Σ w (colour / g) T (16, 3),  n_k = Σ w,  Σ w n (normals),

and `solve` finds l and a: a closed-form joint solve (`joint_linear`) starts the albedos, then
alternating least squares (with albedos fixed, l_c solves (Σ_k a_kc² A_k + R) l_c = Σ_k a_kc b_kc;
with l fixed, a_kc = (l_cᵀ b_kc + μ p_kc) / (l_cᵀ A_k l_c + μ), p the albedo prior) ends on a light
step. R (`regulariser`, relative to the data term's trace / nb) is the per-band ridge plus the dark
prior (core.light.dark_prior). The global scale: the seen-weighted mean albedo is `mean_albedo`
per channel (grey world). Per-sample weights: asymmetric Huber IRLS (`robust_weights`) times the
cluster balance (`cluster_balance`). `band_information` says how many SH bands the visible normals
can constrain.
"""

from __future__ import annotations

import numpy as np

from core.light import sh as shm
from core.light.dark_prior import dark_gram

_LUM = shm.LUMINANCE
#: coefficient slices of bands 0..3.
BAND_SLICES = [slice(0, 1), slice(1, 4), slice(4, 9), slice(9, 16)]
#: information per sample of normals covering the sphere uniformly, per band: (Â_l/π)² / 4π
#: (band 3 uses band 2's: Â_3 = 0).
BAND_REF = np.array([1.0, 2.0 / 3.0, 0.25, 0.25]) ** 2 / (4.0 * np.pi)


class ClusterStats:
    """Per-cluster sufficient statistics of K clusters, float64: A (K, 16, 16) Σ w T Tᵀ,
    b (K, 16, 3) Σ w colour T, n (K,) Σ w, nsum (K, 3) Σ w normal, tsum (K, 16) Σ w T,
    s (K, 3) Σ w colour²."""

    def __init__(self, k: int):
        self.A = np.zeros((k, 16, 16))
        self.b = np.zeros((k, 16, 3))
        self.n = np.zeros(k)
        self.nsum = np.zeros((k, 3))
        self.tsum = np.zeros((k, 16))
        self.s = np.zeros((k, 3))

    def scaled_add(self, lam: float, other: ClusterStats) -> ClusterStats:
        """lam · self + other, a new ClusterStats (the history decayed by `lam` plus a frame)."""
        s = ClusterStats(0)
        s.A = lam * self.A + other.A
        s.b = lam * self.b + other.b
        s.n = lam * self.n + other.n
        s.nsum = lam * self.nsum + other.nsum
        s.tsum = lam * self.tsum + other.tsum
        s.s = lam * self.s + other.s
        return s

    def clear(self) -> None:
        """All statistics to zero, in place."""
        self.A[:] = 0
        self.b[:] = 0
        self.n[:] = 0
        self.nsum[:] = 0
        self.tsum[:] = 0
        self.s[:] = 0


def frame_stats(
    colour: np.ndarray, T: np.ndarray, normals: np.ndarray, labels: np.ndarray, w: np.ndarray, k: int
) -> ClusterStats:
    """Per-cluster statistics of one frame. colour (m, 3) float64 gain-corrected, T (m, 16)
    float64, normals (m, 3), labels (m,) in [0, k), w (m,) weights."""
    s = ClusterStats(k)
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


def band_information(stats: ClusterStats, active: np.ndarray) -> np.ndarray:
    """(4,) normalised information per band: the mean eigenvalue (each clipped to 1) of band l's
    block of the pooled within-cluster transfer scatter, after the lower bands are eliminated
    (Schur complement), relative to normals covering the whole sphere uniformly (= 1). Band 0 is
    1 when there are samples. Within-cluster: the part of the data a free per-cluster albedo
    absorbs (each cluster's mean transfer) carries no light information. active : (K,) bool."""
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
        sl = BAND_SLICES[band]
        Sll = S[sl, sl]
        if band > 1:
            P = S[lo : sl.start, lo : sl.start]
            C = S[lo : sl.start, sl]
            eps = max(1e-10 * float(np.trace(P)), 1e-12 * n_tot * BAND_REF[band])
            Sll = Sll - C.T @ np.linalg.solve(P + eps * np.eye(len(P)), C)
        Sll = 0.5 * (Sll + Sll.T)
        if not np.all(np.isfinite(Sll)):
            break
        ev = np.linalg.eigvalsh(Sll)
        ref = n_tot * BAND_REF[band]
        info[band] = float(np.mean(np.clip(ev / ref, 0.0, 1.0)))
    return info


def usable_bands(info: np.ndarray, max_bands: int, min_info: float) -> int:
    """SH bands to fit (1..max_bands): band 0, then each next band while its `band_information`
    reaches `min_info`."""
    bands = 1
    for b in range(1, max_bands):
        if info[b] >= min_info:
            bands = b + 1
        else:
            break
    return bands


def cluster_balance(labels: np.ndarray, beta: float, floor: float) -> np.ndarray:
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


def robust_weights(r: np.ndarray, delta: float, delta_dark: float) -> np.ndarray:
    """Asymmetric Huber IRLS weights of signed relative residuals r = (obs - pred) / pred:
    threshold `delta` above the prediction, `delta_dark` below it. Samples much darker than their
    cluster's prediction are more likely shadowed by geometry the short visibility rays cannot see
    (walls, a table) than brighter ones are lit by something unmodelled."""
    d = np.where(r < 0, delta_dark, delta)
    a = np.abs(r)
    return np.where(a > d, d / np.maximum(a, 1e-300), 1.0)


def regulariser(
    ridge, dark_prior: float, coverage: float, a: np.ndarray, A: np.ndarray
) -> tuple[np.ndarray, float]:
    """R relative to the data term's trace / nb: (nb, nb) the per-band ridge (4 weights, bands
    0..3) plus `dark_prior` times the Gram matrix of the directions no observed surface can
    receive light from, computed from the current albedos a (k, 3) and A (k, nb, nb). Returns
    (R, the share of the sphere held dark; 0 without the dark prior)."""
    nb = A.shape[1]
    ridge_w = np.asarray(ridge, dtype=np.float64)[shm.BAND_OF[:nb]]
    reg = np.diag(ridge_w)
    fraction = 0.0
    if dark_prior > 0:
        G, fraction = dark_gram(np.einsum("k,kij->ij", (a * a).mean(1), A), coverage)
        reg = reg + dark_prior * G
    return reg, fraction


def joint_linear(A, b, S, reg, prior, rho, wts, mean_albedo):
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


def light_step(A: np.ndarray, b: np.ndarray, a: np.ndarray, reg: np.ndarray):
    """The light for fixed albedos a (k, 3): (Σ_k a_kc² A_k + R_c) l_c = Σ_k a_kc b_kc, channels
    batched, R_c = reg times H_c's trace / nb. Returns (l (nb, 3), H (3, nb, nb) the regularised
    normal matrices)."""
    nb = A.shape[1]
    H = np.einsum("kc,kij->cij", a * a, A)
    r = np.einsum("kc,kic->ci", a, b)
    tr = np.trace(H, axis1=1, axis2=2) / nb
    tr = np.where(tr > 0, tr, 1.0)
    H = H + reg[None] * tr[:, None, None]
    try:
        return np.linalg.solve(H, r[..., None])[..., 0].T, H  # (nb, 3)
    except np.linalg.LinAlgError:
        return np.stack([np.linalg.lstsq(H[c], r[c], rcond=None)[0] for c in range(3)], 1), H


def solve(A, b, S, a, prior, rho, reg, wts, mean_albedo: float, iterations: int,
          ratio_max: float = 0.0):
    """Light and albedos of the active clusters: the joint solve (when not degenerate) starts the
    albedos, `iterations` alternations refine them, and a last light step ends it. A (k, nb, nb),
    b (k, nb, 3), S (k, 3) as in ClusterStats; a (k, 3) the current albedos; prior (k, 3) and rho
    (k,) the albedo prior and its weight relative to the data term; reg (nb, nb) from
    `regulariser`; wts (k,) the weights of the mean-albedo scale; ratio_max > 0: after each
    albedo step no albedo is below the brightest / ratio_max, per channel. Returns (l (nb, 3), a (k, 3),
    s_tot (3,) the scale applied to the albedos, so the other clusters can follow it, cond: the
    condition number of the light step's regularised normal matrix, luminance-weighted)."""
    s_tot = np.ones(3)
    # the joint solve starts the albedos (its light is recomputed by the first light step)
    joint = joint_linear(A, b, S, reg, prior, rho, wts, mean_albedo)
    if joint is not None:
        a = joint[1]
    if ratio_max > 0:
        a = np.maximum(a, a.max(0) / ratio_max)
    for _ in range(iterations):
        l = light_step(A, b, a, reg)[0]
        # albedo step
        d = np.einsum("ic,kij,jc->kc", l, A, l)
        e = np.einsum("ic,kic->kc", l, b)
        scale = max(float(np.mean(d)), 1e-300)
        mu = rho[:, None] * d + 1e-9 * scale
        a_new = (e + mu * prior) / (d + mu)
        a = np.where(np.isfinite(a_new) & (a_new > 0), a_new, a)
        if ratio_max > 0:
            a = np.maximum(a, a.max(0) / ratio_max)
        # global scale: weighted mean albedo = mean_albedo per channel
        mean = (wts @ a) / wts.sum()
        s = np.where(mean > 0, mean_albedo / mean, 1.0)
        a = a * s
        prior = prior * s
        s_tot = s_tot * s
    # end on a light step: the light is then the exact least-squares light for these albedos,
    # so the accumulated fit satisfies Σ w p·(c/g) = Σ w p·p (up to the ridge), the fixed
    # point the camera gain is estimated at (an unconverged alternation leaves a small scale
    # bias there that the gain follows, a slow walk)
    l, H = light_step(A, b, a, reg)
    Hl = np.tensordot(_LUM, H, axes=(0, 0))
    ev = np.linalg.eigvalsh(0.5 * (Hl + Hl.T))
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    return l, a, s_tot, cond
