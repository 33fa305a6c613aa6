"""The numbers scripts/gpu_check.sh collects on an NVIDIA machine, into one JSON (argv[1]):
the GPU (nvidia-smi), the GL renderer moderngl gets headless, the GL tests' result on it, the
reconstruction's ATE and ms per frame on CUDA:0 and on CPU:0 (the synthetic cam-move sequence,
640x480), and bench_live's rows (serial and clocked; every-frame and stagger3). Each part
that fails is recorded with its error and the others still run."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 120


def gpu() -> dict:
    q = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"],
                       capture_output=True, text=True, timeout=30)
    return {"nvidia_smi": q.stdout.strip()}


def gl() -> dict:
    from app.render import create_context

    ctx = create_context(headless=True)
    info = {k: ctx.info.get(k) for k in ("GL_VENDOR", "GL_RENDERER", "GL_VERSION")}
    ctx.release()
    return info


def gl_tests() -> dict:
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "tests/app/render"], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    return {"rc": p.returncode, "last_line": (p.stdout.strip().splitlines() or [""])[-1],
            "s": time.perf_counter() - t}


def reconstruction(frames: int = FRAMES, size=(640, 480)) -> dict:
    import numpy as np

    from app.commands.track import track_recording
    from core import metrics as M
    from core.config import load_config
    from core.io.recordings import open_recording
    from core.synth import ensure_sequence

    path = ensure_sequence("cam-move", "varied", frames, tuple(size), 0, progress=False)
    out: dict = {"sequence": f"cam-move-varied {frames} frames {size[0]}x{size[1]}"}
    for dev in ("CPU:0", "CUDA:0"):
        src = open_recording(path)
        try:
            cfg = load_config(overrides={"reconstruction": {"device": dev}}).reconstruction
            r = track_recording(src, cfg, progress=False)
        except Exception as e:  # noqa: BLE001 - recorded: the device is what is being checked
            out[dev] = {"error": f"{type(e).__name__}: {e}"}
            continue
        gt = np.array([f.world_from_camera for f in src.frames()])
        gt = np.array([np.linalg.inv(gt[0]) @ g for g in gt])
        out[dev] = {"ate_mm": 1e3 * M.ate(gt, np.asarray(r["poses"]))["rmse"], "states": r["states"],
                    "ms": r["ms"]}
    if "ate_mm" in out["CPU:0"] and "ate_mm" in out["CUDA:0"]:
        out["ate_difference_mm"] = abs(out["CUDA:0"]["ate_mm"] - out["CPU:0"]["ate_mm"])
    return out


def bench_live() -> dict:
    from benchmarks import bench_live
    rows = []
    for s in ("every-frame", "stagger3"):
        for m in ("serial", "clocked"):
            from core.synth import ensure_sequence

            path = str(ensure_sequence("cam-move", "varied", 300, (640, 480), 0, progress=False))
            rows.append(bench_live.run(m, path, 300, "ART4", s))
    return {"rows": rows}


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/gpu_check.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    doc: dict = {"when": time.strftime("%Y-%m-%d %H:%M:%S")}
    for name, part in (("gpu", gpu), ("gl", gl), ("gl_tests", gl_tests),
                       ("reconstruction", reconstruction), ("bench_live", bench_live)):
        t = time.perf_counter()
        try:
            doc[name] = part()
        except Exception as e:  # noqa: BLE001 - recorded, the other parts still run
            doc[name] = {"error": f"{type(e).__name__}: {e}"}
        print(f"gpu_check: {name} done in {time.perf_counter() - t:.0f} s", flush=True)
        out.write_text(json.dumps(doc, indent=1, default=str))
    print(f"gpu_check: wrote {out}")


if __name__ == "__main__":
    main()
