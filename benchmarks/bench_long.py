"""Thousands of frames through the whole pipeline: does anything grow or slow down?

    .venv/bin/python benchmarks/bench_long.py [--frames 3000] [--sequence cam-move]
        [--albedo varied] [--size 320x240] [--method ART4] [--no-render] [--every 100]
        [--set key=value ...] [--json out.json] [--plot out.png]

A short synthetic sequence (60 frames) is played forwards and backwards again and again (a
ping-pong, so the camera never jumps) through tracking, fusion, the RT sampler, the estimator and
(unless --no-render) the renderer, as the live app runs for minutes. Every --every frames it
prints and records the process's resident memory (VmRSS), the median ms per stage over the
window, the voxel blocks, keyframes, world-cache cells and albedo-label cells held, the tracking
states, the dominant-direction dot product against the sequence's ground truth, and the tracked
pose's error against the true one at the window's last frame (both relative to the first frame)
and the median frame-to-frame error of the tracked camera's step (jitter, `step mm`). The table
ends with the growth from the first window to the last: memory and per-frame time should be flat
once the room has been seen, and the light as good at the end as at the start.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from core.config import METHODS, load_config, parse_overrides  # noqa: E402
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.scene.spec import load_scene_spec  # noqa: E402
from core.synth import ALBEDOS, SEQUENCES, ensure_sequence  # noqa: E402

STAGES = ("track", "integrate", "raycast", "rt", "light", "render", "total")


def rss_mb() -> float:
    """Resident memory of this process, MB (Linux /proc; the peak from getrusage elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def ping_pong(n: int, total: int):
    """Frame indices 0..n-1, n-2..0, 1..n-1, ... (total of them): the camera never jumps."""
    period = max(1, 2 * (n - 1))
    for k in range(total):
        p = k % period if n > 1 else 0
        yield p if p < n else period - p


def drift(tracked: np.ndarray, true: np.ndarray) -> dict:
    """Pose error of one frame, both poses relative to the first frame: translation mm, rotation
    degrees (how far tracking has wandered after thousands of frames)."""
    E = np.linalg.inv(true) @ np.asarray(tracked, dtype=np.float64)
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return {"drift_mm": float(np.linalg.norm(E[:3, 3]) * 1e3), "drift_deg": float(ang)}


def step_error_mm(prev_tracked, tracked, prev_true, true) -> float:
    """Frame-to-frame error, mm: how far the tracked camera's step from the previous frame is from
    the true step (the jitter a virtual object shows; drift is what these add up to)."""
    inv = np.linalg.inv
    E = inv(inv(prev_true) @ true) @ (inv(prev_tracked) @ np.asarray(tracked, dtype=np.float64))
    return float(np.linalg.norm(E[:3, 3]) * 1e3)


def held(pipe: Pipeline) -> dict:
    """What the pipeline keeps from frame to frame (the counts that could grow)."""
    world = pipe.sampler.world
    return {
        "blocks": int(pipe.recon.vbg.hashmap().size()),
        "keyframes": len(pipe.recon.keyframes),
        "world_cells": len(world) if world is not None else 0,
        "label_cells": len(pipe.estimator.world_labels),
    }


def run(sequence: str, albedo: str, size, frames: int, method: str, render: bool, every: int,
        src_frames: int = 60, progress: bool = True, overrides: dict | None = None) -> dict:
    src = open_recording(ensure_sequence(sequence, albedo, src_frames, size, 0, progress=False))
    cfg = load_config(overrides={**(overrides or {}), "method": method})
    pipe = Pipeline(cfg, src.intrinsics, load_scene_spec("single") if render else None,
                    poses="track", render=render)
    windows, ms, dots, states, steps = [], [], [], [], []
    gt0 = None  # the first frame's true pose: tracked poses are in the first camera's frame
    prev = None  # (tracked, true) poses of the previous frame
    t0 = time.perf_counter()
    for k, i in enumerate(ping_pong(len(src), frames)):
        f = src[i]
        r = pipe.step(f)
        if gt0 is None:
            gt0 = np.linalg.inv(np.asarray(f.world_from_camera, dtype=np.float64))
        ms.append(r.ms)
        states.append(r.state)
        true = gt0 @ np.asarray(f.world_from_camera, dtype=np.float64)
        if prev is not None:
            steps.append(step_error_mm(prev[0], r.world_from_camera, prev[1], true))
        prev = (np.asarray(r.world_from_camera, dtype=np.float64), true)
        if f.light is not None and not r.light.fallback:
            dots.append(float(np.dot(r.light.dominant_direction, sh.dominant_direction(f.light))))
        if not np.isfinite(r.light.sh).all():
            raise FloatingPointError(f"frame {k} (recording frame {i}): the light is not finite")
        if (k + 1) % every == 0 or k + 1 == frames:
            w = {"frame": k + 1, "rss_mb": rss_mb(),
                 "ms": {s: float(np.median([m.get(s, 0.0) for m in ms])) for s in STAGES},
                 **held(pipe),
                 "lost": states.count("lost"), "dot": float(np.mean(dots)) if dots else float("nan"),
                 **drift(r.world_from_camera, true),
                 "step_mm": float(np.median(steps)) if steps else 0.0,
                 "wall_s": time.perf_counter() - t0}
            windows.append(w)
            if progress:
                print(row_text(w), flush=True)
            ms, dots, states, steps = [], [], [], []
    pipe.close()
    first, last = windows[0], windows[-1]
    return {
        "sequence": sequence, "albedo": albedo, "size": list(size), "frames": frames,
        "method": method, "render": render, "every": every, "windows": windows,
        "growth": {
            "rss_mb": last["rss_mb"] - first["rss_mb"],
            "total_ms_ratio": last["ms"]["total"] / max(first["ms"]["total"], 1e-9),
            "dot": last["dot"] - first["dot"],
            "blocks": last["blocks"] - first["blocks"],
            "drift_mm": last["drift_mm"] - first["drift_mm"],
        },
    }


def header() -> str:
    return (f"{'frame':>6}{'RSS MB':>8}" + "".join(f"{s:>10}" for s in STAGES)
            + f"{'blocks':>8}{'kf':>5}{'world':>8}{'labels':>8}{'lost':>5}{'dot':>7}{'drift mm':>9}{'deg':>6}{'step mm':>8}")


def row_text(w: dict) -> str:
    return (f"{w['frame']:>6}{w['rss_mb']:>8.0f}" + "".join(f"{w['ms'][s]:>10.1f}" for s in STAGES)
            + f"{w['blocks']:>8}{w['keyframes']:>5}{w['world_cells']:>8}{w['label_cells']:>8}"
            + f"{w['lost']:>5}{w['dot']:>7.3f}{w['drift_mm']:>9.1f}{w['drift_deg']:>6.2f}{w['step_mm']:>8.2f}")


def plot(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ws = res["windows"]
    x = [w["frame"] for w in ws]
    fig, ax = plt.subplots(1, 4, figsize=(17, 3.4))
    ax[0].plot(x, [w["rss_mb"] for w in ws], "o-")
    ax[0].set_ylabel("resident memory, MB")
    b = ax[0].twinx()
    b.plot(x, [w["blocks"] for w in ws], "s--", color="grey", ms=3)
    b.set_ylabel("voxel blocks (grey)")
    for s in ("total", "rt", "light", "track"):
        ax[1].plot(x, [w["ms"][s] for w in ws], "o-", label=s)
    ax[1].set_ylabel(f"median ms per frame (window of {res['every']})")
    ax[1].legend(fontsize=8)
    ax[2].plot(x, [w["dot"] for w in ws], "o-")
    ax[2].set_ylabel("dot vs ground truth (window mean)")
    ax[3].plot(x, [w["drift_mm"] for w in ws], "o-")
    ax[3].set_ylabel("tracking drift, mm (window's last frame)")
    b = ax[3].twinx()
    b.plot(x, [w.get("step_mm", 0.0) for w in ws], "s--", color="grey", ms=3)
    b.set_ylabel("median step error, mm (grey)")
    for a in ax:
        a.set_xlabel("frame")
        a.grid(alpha=0.3)
    fig.suptitle(f"{res['frames']} frames, {res['sequence']} ({res['albedo']}) ping-pong, "
                 f"{res['size'][0]}x{res['size'][1]}, {res['method']}"
                 + (", rendering" if res["render"] else ""))
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=argtypes.count, default=3000)
    ap.add_argument("--sequence", default="cam-move", choices=SEQUENCES)
    ap.add_argument("--albedo", default="varied", choices=ALBEDOS)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--method", default="ART4", choices=sorted(METHODS))
    ap.add_argument("--no-render", action="store_true", help="leave the renderer out")
    ap.add_argument("--every", type=argtypes.count, default=100, help="frames per reported window")
    ap.add_argument("--source-frames", type=argtypes.count, default=60,
                    help="frames of the synthetic sequence played back and forth")
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override, e.g. --set reconstruction.weight_cap=100 (repeatable)")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--plot", metavar="PNG")
    a = ap.parse_args(argv)
    print(f"{a.frames} frames of {a.sequence} ({a.albedo}, {a.source_frames} frames ping-pong), "
          f"{a.size[0]}x{a.size[1]}, {a.method}, {'no ' if a.no_render else ''}rendering")
    print(header())
    res = run(a.sequence, a.albedo, a.size, a.frames, a.method, not a.no_render, a.every,
              a.source_frames, overrides=parse_overrides(a.set))
    res["set"] = a.set
    g = res["growth"]
    print(f"first -> last window: memory {g['rss_mb']:+.0f} MB, total ms x{g['total_ms_ratio']:.2f}, "
          f"voxel blocks {g['blocks']:+d}, drift {g['drift_mm']:+.1f} mm, dot {g['dot']:+.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    if a.plot:
        plot(res, a.plot)
        print(f"plot: {a.plot}")
    return res


if __name__ == "__main__":
    main()
