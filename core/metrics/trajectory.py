"""Trajectory accuracy on (n, 4, 4) float64 world_from_camera pose arrays (metres).

- ATE: absolute trajectory error, RMSE of the camera-centre differences after a rigid
  (rotation + translation, no scale) Umeyama alignment of the estimate to the ground truth, as
  `evo_ape tum gt est --align` computes it (agreement tested in tests/core/reconstruction/test_reconstruction.py).
- RPE: relative pose error over a frame delta, RMSE of the translation part of
  (gt_i^-1 gt_{i+d})^-1 (est_i^-1 est_{i+d}) (evo_rpe's translation_part, delta in frames) and the
  RMSE of its rotation angle (radians).
"""

from __future__ import annotations

import numpy as np


def umeyama(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid (4, 4) T minimising sum |dst - T src|^2 for (n, 3) point sets (Umeyama 1991, s = 1)."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    ms, md = src.mean(0), dst.mean(0)
    C = (dst - md).T @ (src - ms) / len(src)
    U, _, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = md - R @ ms
    return T


def ate(gt: np.ndarray, est: np.ndarray, align: bool = True) -> dict:
    """gt, est : (n, 4, 4) corresponding poses -> {"rmse", "mean", "max"} metres, "align" (4, 4)."""
    pg, pe = gt[:, :3, 3], est[:, :3, 3]
    T = umeyama(pe, pg) if align and len(pg) >= 3 else np.eye(4)
    pa = pe @ T[:3, :3].T + T[:3, 3]
    e = np.linalg.norm(pa - pg, axis=1)
    return {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(e.mean()), "max": float(e.max()), "align": T}


def rpe(gt: np.ndarray, est: np.ndarray, delta: int = 1) -> dict:
    """-> {"trans_rmse" metres, "rot_rmse" radians} over pairs (i, i + delta)."""
    n = len(gt)
    if n <= delta:
        return {"trans_rmse": float("nan"), "rot_rmse": float("nan")}
    inv = np.linalg.inv
    dg = np.einsum("nij,njk->nik", inv(gt[:-delta]), gt[delta:])
    de = np.einsum("nij,njk->nik", inv(est[:-delta]), est[delta:])
    E = np.einsum("nij,njk->nik", inv(dg), de)
    t = np.linalg.norm(E[:, :3, 3], axis=1)
    c = np.clip((np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)
    a = np.arccos(c)
    return {"trans_rmse": float(np.sqrt(np.mean(t**2))), "rot_rmse": float(np.sqrt(np.mean(a**2)))}
