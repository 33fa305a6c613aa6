"""Reading the TUM RGB-D layout: rgb.txt + depth.txt (or associations.txt) listing timestamped
images, depth scale 5000 by default, poses from groundtruth.txt interpolated to the frame times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.frames import FrameError
from core.io.recordings.files import FileRecording, _Entry, _resolve_intrinsics
from core.io.recordings.lines import _read_lines, _warn_not_increasing
from core.io.recordings.poses import poses_at, read_tum_trajectory

#: TUM nearest-timestamp pairing of colour and depth (when there is no associations.txt), seconds.
TUM_PAIR_MAX_DT = 0.020


def _read_tum_list(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """TUM rgb.txt / depth.txt -> (timestamps (n,), file names, line numbers)."""
    ts, names, nums = [], [], []
    for n, s in _read_lines(path):
        parts = s.split()
        try:
            if len(parts) < 2:
                raise ValueError
            t = float(parts[0])
            if not np.isfinite(t):
                raise ValueError
        except ValueError:
            raise FrameError(f"{path}:{n}: expected 'timestamp filename', got {s!r}") from None
        ts.append(t)
        names.append(parts[1])
        nums.append(n)
    return np.array(ts, dtype=np.float64), names, nums


def pair_by_timestamp(
    t_a: np.ndarray, t_b: np.ndarray, max_dt: float = TUM_PAIR_MAX_DT
) -> list[tuple[int, int]]:
    """One-to-one nearest-timestamp pairs (i, j) with |t_a[i] - t_b[j]| <= max_dt, chosen greedily
    by increasing time difference (as TUM's associate.py), returned in order of i."""
    if len(t_a) == 0 or len(t_b) == 0:
        return []
    order_b = np.argsort(t_b, kind="stable")
    sb = t_b[order_b]
    # candidates: the two neighbours in b of each a, and the two neighbours in a of each b
    j = np.searchsorted(sb, t_a)
    cand = []
    for off in (-1, 0):
        jj = np.clip(j + off, 0, len(sb) - 1)
        cand.append(np.stack([np.arange(len(t_a)), order_b[jj]], axis=1))
    c = np.unique(np.concatenate(cand), axis=0)
    dt = np.abs(t_a[c[:, 0]] - t_b[c[:, 1]])
    keep = dt <= max_dt
    c, dt = c[keep], dt[keep]
    used_a, used_b, pairs = set(), set(), []
    for k in np.argsort(dt, kind="stable"):
        a, b = int(c[k, 0]), int(c[k, 1])
        if a not in used_a and b not in used_b:
            used_a.add(a)
            used_b.add(b)
            pairs.append((a, b))
    return sorted(pairs)


def read_tum(path: Path, intrinsics=None, depth_scale: float | None = None) -> FileRecording:
    """Read a TUM RGB-D folder. Pairs from associations.txt when present (either column order:
    the pair whose file is listed in depth.txt or lies under depth/ is the depth), else
    nearest-timestamp pairing within TUM_PAIR_MAX_DT. The frame timestamp is the colour image's.
    Depth scale 5000 unless overridden. groundtruth.txt poses are interpolated to the frame times."""
    path = Path(path)
    K, ksrc = _resolve_intrinsics(
        intrinsics, [path / "intrinsics.json", path / "camera_intrinsic.json"], path
    )
    depth_scale = 5000.0 if depth_scale is None else float(depth_scale)
    rgb_p, dep_p, assoc_p = path / "rgb.txt", path / "depth.txt", path / "associations.txt"
    rgb = _read_tum_list(rgb_p) if rgb_p.is_file() else None
    dep = _read_tum_list(dep_p) if dep_p.is_file() else None
    triples: list[tuple[float, str, str, int]] = []  # (timestamp, colour, depth, line)
    if assoc_p.is_file():
        depth_names = set(dep[1]) if dep else set()
        rgb_names = set(rgb[1]) if rgb else set()
        lines = _read_lines(assoc_p)
        for n, s in lines:
            parts = s.split()
            try:
                if len(parts) < 4:
                    raise ValueError
                ta, tb = float(parts[0]), float(parts[2])
            except ValueError:
                raise FrameError(
                    f"{assoc_p}:{n}: expected 'timestamp file timestamp file', got {s!r}"
                ) from None
            fa, fb = parts[1], parts[3]
            a_is_depth = (
                fa in depth_names
                or fb in rgb_names
                or (
                    not (fb in depth_names or fa in rgb_names)
                    and fa.split("/")[0].lower().startswith("depth")
                )
            )
            if a_is_depth:
                triples.append((tb, fb, fa, n))
            else:
                triples.append((ta, fa, fb, n))
        n_rgb = len(rgb[0]) if rgb else None
        n_dep = len(dep[0]) if dep else None
        if n_rgb is not None and n_dep is not None:
            paired_rgb = {c for _, c, _, _ in triples}
            paired_dep = {d for _, _, d, _ in triples}
            self_note = (
                f"associations.txt: {len(triples)} pairs; {len(set(rgb[1]) - paired_rgb)} colour and "
                f"{len(set(dep[1]) - paired_dep)} depth images unpaired"
            )
        else:
            self_note = f"associations.txt: {len(triples)} pairs"
        ts_lines = [n for *_, n in triples]
        ts_file = assoc_p
    else:
        if rgb is None or dep is None:
            raise FrameError(
                f"{path}: TUM layout needs rgb.txt and depth.txt (or associations.txt)"
            )
        pairs = pair_by_timestamp(rgb[0], dep[0])
        triples = [(rgb[0][a], rgb[1][a], dep[1][b], rgb[2][a]) for a, b in pairs]
        self_note = (
            f"paired by nearest timestamp within {TUM_PAIR_MAX_DT * 1000:g} ms: {len(pairs)} pairs; "
            f"{len(rgb[0]) - len(pairs)} colour and {len(dep[0]) - len(pairs)} depth images unpaired"
        )
        ts_lines = [n for *_, n in triples]
        ts_file = rgb_p
    if not triples:
        raise FrameError(f"{path}: TUM layout without any colour/depth pair")
    t = np.array([x[0] for x in triples], dtype=np.float64)
    _warn_not_increasing(ts_file, ts_lines, t)
    entries = [_Entry(k, x[0], path / x[1], path / x[2]) for k, x in enumerate(triples)]
    gt_p = path / "groundtruth.txt"
    if gt_p.is_file():
        gt_t, gt_T = read_tum_trajectory(gt_p)
        for e, T in zip(entries, poses_at(gt_t, gt_T, t), strict=True):
            e.pose = T
    rec = FileRecording(path, "tum", entries, K, depth_scale, ksrc)
    rec.notes.append(self_note)
    if rec.has_poses:
        n_pose = sum(e.pose is not None for e in rec._entries)
        rec.notes.append(f"groundtruth.txt: poses for {n_pose} of {len(rec)} frames")
    return rec
