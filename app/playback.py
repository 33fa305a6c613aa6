"""Recorded-session playback (`probeless play`) and light-only estimation (`probeless estimate`)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from app.jsonable import jsonable
from core.config import Config
from core.frames import keep_partial
from core.light import sh
from core.scene.spec import load_scene_spec

HUD_STATES = {"tracking": (90, 220, 90), "recovered": (230, 200, 60), "lost": (230, 70, 60),
              "initial": (200, 200, 200)}


def _progress(total, desc):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True)


def frame_range(source, start: int, count: int | None) -> int:
    n = len(source)
    if start < 0 or start >= n:
        from app.cli import UserError

        raise UserError(f"--start {start} is outside the recording's {n} frames (0..{n - 1})")
    return n - start if count is None else max(0, min(count, n - start))


def summarise(results_ms: list[dict], states: list[str], light=None, extra=None) -> dict:
    """Median ms per stage, FPS, tracking states and the final light direction."""
    keys = sorted({k for m in results_ms for k in m})
    med = {k: float(np.median([m.get(k, 0.0) for m in results_ms])) for k in keys} if results_ms else {}
    out = {"frames": len(results_ms)}
    if "total" in med and med["total"] > 0:
        out["fps"] = 1000.0 / med["total"]
    out["median_ms"] = med
    out["states"] = {s: states.count(s) for s in sorted(set(states))}
    if light is not None:
        d = np.asarray(light.dominant_direction, dtype=float)
        out["dominant_direction"] = "(" + ", ".join(f"{v:+.3f}" for v in d) + ")"
        out["bands"] = int(light.bands)
    if extra:
        out.update(extra)
    return out


def light_record(res) -> dict:
    """One frame of the estimate JSON (DESIGN.md section 5)."""
    L = res.light
    return {
        "index": int(res.index),
        "timestamp": float(res.timestamp),
        "state": res.state,
        "sh": np.asarray(L.sh, dtype=float).round(6).tolist(),
        "dominant_direction": np.asarray(L.dominant_direction, dtype=float).round(6).tolist(),
        "dominant_color": np.asarray(L.dominant_color, dtype=float).round(6).tolist(),
        "bands": int(L.bands),
        "fallback": bool(L.fallback),
        "gain": float(getattr(L, "gain", 1.0)),
        "ms": {k: round(float(v), 3) for k, v in res.ms.items()},
        "diagnostics": _json_safe({k: v for k, v in (getattr(L, "diagnostics", None) or {}).items()
                                   if k in DIAGNOSTIC_KEYS}),
    }


#: the estimator's per-frame diagnostics written to the estimate JSON (docs/INTERFACES.md).
DIAGNOSTIC_KEYS = (
    "samples_in", "samples_used", "rejected", "censored", "unclustered", "settled", "residual",
    "prediction_error", "condition_number", "band_info", "dark_fraction", "gain_source", "clusters",
    "albedo",
    "change_detected", "reset", "memory_frames", "smoothing_weight", "fallback_reason",
    "dominant_intensity",
    "floor_albedo",
)


def _json_safe(v):
    """Diagnostics -> strict JSON values (floats to 6 digits, non-finite -> None)."""
    return jsonable(v, digits=6)


def write_light_json(path, method: str, records: list[dict], extra: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    doc = {"method": method, "world": "first camera frame", **(extra or {}), "frames": records}
    tmp.write_text(json.dumps(doc))
    tmp.replace(path)


def in_first_camera(record: dict, first_from_world: np.ndarray) -> dict:
    """One estimate-JSON frame (`light_record`) expressed in the first camera's frame: the SH and
    the dominant direction rotated by first_from_world (4, 4). With `--poses recording` the pipeline
    works in the recording's own world (DESIGN.md section 2), while the estimate JSON is in the
    first camera's frame (section 5); for tracked poses the two are the same."""
    R = np.asarray(first_from_world, dtype=np.float64)[:3, :3]
    out = dict(record)
    out["sh"] = sh.rotate(np.asarray(record["sh"], dtype=np.float64), R).round(6).tolist()
    out["dominant_direction"] = (R @ np.asarray(record["dominant_direction"])).round(6).tolist()
    return out


class LightRecords:
    """The estimate JSON's frames (`light_record`) in the first camera's frame whatever the poses:
    with poses "recording" each is turned out of the recording's world by the first frame's pose
    (`in_first_camera`), and the JSON names that pose."""

    def __init__(self, poses: str):
        self.poses = poses
        self.first_from_world = None
        self.frames: list[dict] = []

    def add(self, frame, res) -> None:
        rec = light_record(res)
        if self.poses == "recording":
            if self.first_from_world is None:
                wfc = np.asarray(frame.world_from_camera, dtype=np.float64)
                self.first_from_world = np.linalg.inv(wfc)
            rec = in_first_camera(rec, self.first_from_world)
        self.frames.append(rec)

    def write(self, path, method: str, stopped: str | None = None) -> None:
        """stopped : why the run ended before its last frame (None: it did not); the JSON says
        `"complete": false` and `"stopped": stopped` then."""
        meta = {"poses": self.poses, "complete": stopped is None}
        if stopped is not None:
            meta["stopped"] = stopped
        if self.first_from_world is not None:
            meta["recording_world_from_first_camera"] = (
                np.linalg.inv(self.first_from_world).round(9).tolist())
        write_light_json(path, method, self.frames, meta)

    def last(self, bands: int):
        """The last frame's light in the JSON's frame (sh, dominant_direction, bands), or None."""
        if not self.frames:
            return None
        r = self.frames[-1]
        return SimpleNamespace(sh=np.asarray(r["sh"]), bands=bands,
                               dominant_direction=np.asarray(r["dominant_direction"]))

    def to_first_camera(self, v):
        """A world direction (3,) in the JSON's frame (None stays None)."""
        if v is None or self.first_from_world is None:
            return v
        return self.first_from_world[:3, :3] @ np.asarray(v, dtype=np.float64)


def write_envmap(sh_coeffs, out_dir, floor_normal=None, stem="envmap") -> list[str]:
    """The final light for other tools, into out_dir (returns the paths):
    - `{stem}.exr` / `.png`: the environment map, equirectangular 256 x 128;
    - `{stem}_cube.exr` / `.png`: the cube map, 64 x 64 faces side by side in core.light.envmap.CUBE_FACES
      order (+X, -X, +Y, -Y, +Z, -Z, OpenGL orientation);
    - `{stem}_engines.json`: the first three bands for game engines (core.light.export: Unity's
      SphericalHarmonicsL2 and its shader constants, three.js's SphericalHarmonics3).
    EXR float32 linear radiance, PNG an sRGB preview. Up = floor_normal (world) when known, else
    -y of the world (DESIGN.md section 2), for the maps and the engines' +y alike."""
    from core.light import envmap
    from core.light import export as sh_export

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    l = np.asarray(sh_coeffs, dtype=np.float64)
    up = None if floor_normal is None else np.asarray(floor_normal, dtype=np.float64)
    img = envmap.equirect(l, 256, 128, up=up)
    cube = envmap.cube_strip(envmap.cube_map(l, 64, up=up))
    files = [out_dir / f"{stem}.exr", out_dir / f"{stem}.png", out_dir / f"{stem}_cube.exr",
             out_dir / f"{stem}_cube.png", out_dir / f"{stem}_engines.json"]
    envmap.write_exr(files[0], img)
    envmap.write_png(files[1], img)
    envmap.write_exr(files[2], cube)
    envmap.write_png(files[3], cube)
    doc = {"world": "first camera frame",
           "up": (up if up is not None else np.array([0.0, -1.0, 0.0])).tolist(),
           **sh_export.export_json(l, up)}
    files[4].write_text(json.dumps(jsonable(doc, 7)))
    return [str(f) for f in files]


def estimate_recording(source, cfg: Config, out_json="light.json", poses="track", scene=None,
                       start=0, count=None, envmap_dir=None, progress=True) -> dict:
    """Light estimation only (no renderer). JSON as in DESIGN.md section 5."""
    from app.pipeline import Pipeline

    n = frame_range(source, start, count)
    spec = load_scene_spec(scene) if scene else None
    pipe = Pipeline(cfg, source.intrinsics, spec, poses=poses, render=False)
    records, mss, states = LightRecords(poses), [], []
    bar = _progress(n, "estimate") if progress else None
    res = None

    def save_partial(reason: str) -> str | None:
        if not records.frames:
            return None
        records.write(out_json, cfg.method, stopped=reason)
        return f"the {len(records.frames)} frames before it are in {out_json} (\"complete\": false)"

    with keep_partial(save_partial, bar):
        for frame in source.frames(start=start, count=n):
            res = pipe.step(frame)
            records.add(frame, res)
            mss.append(res.ms)
            states.append(res.state)
            if bar:
                bar.update(1)
                bar.set_postfix(state=res.state, bands=res.light.bands)
    records.write(out_json, cfg.method)
    extra = {"light_json": str(out_json)}
    last = _final_light(records, res, pipe, envmap_dir, extra)
    return summarise(mss, states, last, extra)


def _final_light(records: LightRecords, res, pipe, envmap_dir, extra: dict):
    """The last frame's light (`LightRecords.last`, None without frames); with envmap_dir also
    written there (`write_envmap`, up = the floor's normal in the JSON's frame), extra["envmap"]
    naming the files."""
    last = records.last(res.light.bands) if res is not None else None
    if envmap_dir and last is not None:
        fl = records.to_first_camera(pipe.floor.normal if pipe.floor is not None else None)
        extra["envmap"] = ", ".join(write_envmap(last.sh, envmap_dir, fl))
    return last


def hud(image: np.ndarray, res, method: str, fps: float | None = None, env_inset=None) -> np.ndarray:
    """Draw the HUD (FPS, per-stage ms, tracking state, preset, bands, light direction, env-map
    inset) onto a copy of an (H, W, 3) uint8 RGB image."""
    import cv2

    img = np.ascontiguousarray(image).copy()
    h, w = img.shape[:2]
    s = max(0.35, w / 1600)
    lines = [
        f"{method}  {fps:.1f} FPS" if fps else method,
        f"state: {res.state}",
        f"bands: {res.light.bands}{'  (fallback)' if res.light.fallback else ''}",
        "ms " + " ".join(f"{k}:{res.ms[k]:.0f}" for k in ("track", "integrate", "raycast", "rt",
                                                           "light", "render") if k in res.ms),
    ]
    y = int(18 * s / 0.4)
    for i, line in enumerate(lines):
        col = HUD_STATES.get(res.state, (255, 255, 255)) if i == 1 else (255, 255, 255)
        cv2.putText(img, line, (6, y), cv2.FONT_HERSHEY_SIMPLEX, s, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, line, (6, y), cv2.FONT_HERSHEY_SIMPLEX, s, col, 1, cv2.LINE_AA)
        y += int(16 * s / 0.4)
    if env_inset is not None:
        eh, ew = env_inset.shape[:2]
        img[h - eh - 4 : h - 4, w - ew - 4 : w - 4] = env_inset
        d = np.asarray(res.light.dominant_direction, dtype=float)
        if np.linalg.norm(d) > 0:
            # mark the dominant direction on the inset (equirect, up = -y)
            lon = np.arctan2(d[0], d[2])
            lat = np.arcsin(np.clip(-d[1], -1, 1))
            px = int((lon / (2 * np.pi) + 0.5) * (ew - 1)) + w - ew - 4
            py = int((0.5 - lat / np.pi) * (eh - 1)) + h - eh - 4
            cv2.circle(img, (px, py), 4, (255, 255, 0), 1, cv2.LINE_AA)
    return img


def env_inset(light, width=128, floor_normal=None) -> np.ndarray:
    from core.frames import linear_to_srgb8
    from core.light import envmap

    e = envmap.equirect(np.asarray(light.sh), width, width // 2, up=floor_normal)
    m = float(np.percentile(e, 99)) or 1.0
    return linear_to_srgb8(np.clip(e / m, 0, 1))


class FrameSink:
    """AR frames to PNG (every `png_every`-th and the last) and MP4 (app.render.outputs)."""

    def __init__(self, out_dir, fps: float = 15.0, png_every: int = 10, side_by_side=False):
        from app.render.outputs import VideoWriter

        self.out = Path(out_dir)
        (self.out / "frames").mkdir(parents=True, exist_ok=True)
        self.png_every, self.sbs = png_every, side_by_side
        self.video = VideoWriter(self.out / "ar.mp4", fps=fps)
        self.count = 0
        self.last = None

    def write(self, res, image):
        from app.render.outputs import side_by_side, write_png

        frame = side_by_side(res.camera_image, image) if self.sbs else image
        self.video.write(frame)
        if self.count % self.png_every == 0:
            write_png(self.out / "frames" / f"{res.index:06d}.png", frame)
        self.last = (res.index, frame)
        self.count += 1

    def close(self):
        from app.render.outputs import write_png

        if self.last is not None:
            write_png(self.out / "frames" / f"{self.last[0]:06d}.png", self.last[1])
            write_png(self.out / "last.png", self.last[1])
        self.video.close()


def play(source, cfg: Config, scene=None, headless=True, out_dir=None, start=0, count=None,
         realtime=False, poses="track", loop=False, progress=True, envmap_dir=None) -> dict:
    """Play a recording through the whole pipeline; headless: PNG + MP4 into out_dir, and with
    envmap_dir the final light as `write_envmap` writes it (up = the detected floor's normal)."""
    if not headless:
        from app.live import run_window

        return run_window(cfg, source, scene=scene, start=start, count=count, realtime=realtime,
                          poses=poses, loop=loop)
    from app.pipeline import Pipeline

    n = frame_range(source, start, count)
    spec = load_scene_spec(scene or "single")
    pipe = Pipeline(cfg, source.intrinsics, spec, poses=poses, render=True)
    sink = FrameSink(out_dir, fps=_recorded_fps(source))
    mss, states, records = [], [], LightRecords(poses)
    res = None
    bar = _progress(n, "play") if progress else None
    t_start = time.perf_counter()

    def save_partial(reason: str) -> str | None:
        if not records.frames:
            return None
        sink.close()  # the video ends at the last whole frame, last.png is that frame
        records.write(Path(out_dir) / "light.json", cfg.method, stopped=reason)
        return (f"the {len(records.frames)} frames before it are in {out_dir} (ar.mp4, frames/, "
                f"light.json with \"complete\": false)")

    with keep_partial(save_partial, bar):
        for frame in source.frames(start=start, count=n, realtime=realtime):
            res = pipe.step(frame)
            mss.append(res.ms)
            states.append(res.state)
            records.add(frame, res)
            sink.write(res, res.ar_image)
            if bar:
                bar.update(1)
                bar.set_postfix(state=res.state, ms=f"{res.ms['total']:.0f}")
    sink.close()
    records.write(Path(out_dir) / "light.json", cfg.method)
    wall = time.perf_counter() - t_start
    extra = {"out": str(out_dir), "wall_s": wall,
             "objects": ", ".join(o.name for o in pipe._visible_objects()) or "none (no floor found)"}
    last = _final_light(records, res, pipe, envmap_dir, extra)
    pipe.close()
    return summarise(mss, states, last, extra)


def _recorded_fps(source) -> float:
    ts = np.asarray(source.timestamps, dtype=float)
    if len(ts) > 1 and np.all(np.diff(ts) > 0):
        return float(np.clip(1.0 / np.median(np.diff(ts)), 1.0, 60.0))
    return 15.0
