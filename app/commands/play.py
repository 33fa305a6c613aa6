"""`probeless play`: a recorded session through the whole pipeline, in the live window or
headless (AR frames as MP4 and PNG, the estimate JSON, optionally the final light's maps)."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import numpy as np

from app.capture import ReadAhead
from app.display import has_display
from app.inputs import check_scene, load_cfg, open_source
from app.lightfile import LightRecords, envmap_files, final_light, warn_if_unusable
from app.paths import PLAY_SCENE
from app.pipeline import SCHEDULED, Pipeline
from app.placement import placement_summary
from app.render.outputs import VideoWriter, side_by_side
from app.runs import (
    before_it,
    clear_earlier,
    frame_range,
    print_summary,
    progress_bar,
    summarise,
    writable_dir,
)
from app.window import run_window
from core.config import Config
from core.frames import keep_partial
from core.images import write_png
from core.scene.spec import load_scene_spec


def run(args) -> int:
    cfg = load_cfg(args)
    check_scene(args)
    src = open_source(args)
    headless = args.headless or not has_display()
    out = args.out or (f"out/play/{Path(args.recording).name}" if headless else None)
    summary = play(src, cfg, scene=args.scene, headless=headless, out_dir=out, start=args.start,
                   count=args.frames, realtime=args.realtime, poses=args.poses, loop=args.loop,
                   envmap_dir=args.envmap)
    print_summary(summary)
    return 0


#: what play writes into its folder besides frames/NNNNNN.png (an earlier run's copies go first).
PLAY_FILES = ("ar.mp4", "last.png", "light.json", "summary.json")


class FrameSink:
    """AR frames to PNG (every `png_every`-th and the last) and MP4 (app.render.outputs)."""

    def __init__(self, out_dir, fps: float = 15.0, png_every: int = 10, side_by_side=False):
        self.out = Path(out_dir)
        (self.out / "frames").mkdir(parents=True, exist_ok=True)
        self.png_every, self.sbs = png_every, side_by_side
        self.video = VideoWriter(self.out / "ar.mp4", fps=fps)
        self.count = 0
        self.last = None

    def write(self, res, image):
        frame = side_by_side(res.camera_image, image) if self.sbs else image
        self.video.write(frame)
        if self.count % self.png_every == 0:
            write_png(self.out / "frames" / f"{res.index:06d}.png", frame)
        self.last = (res.index, frame)
        self.count += 1

    def close(self):
        if self.last is not None:
            write_png(self.out / "frames" / f"{self.last[0]:06d}.png", self.last[1])
            write_png(self.out / "last.png", self.last[1])
        self.video.close()


def play(source, cfg: Config, scene=None, headless=True, out_dir=None, start=0, count=None,
         realtime=False, poses="track", loop=False, progress=True, envmap_dir=None) -> dict:
    """Play a recording through the whole pipeline; headless: PNG + MP4 into out_dir, and with
    envmap_dir the final light as app.lightfile.write_envmap writes it (up = the detected floor's
    normal). With a window: app.window.run_window."""
    if not headless:
        return run_window(cfg, source, scene=scene, start=start, count=count, realtime=realtime,
                          poses=poses, loop=loop)
    n = frame_range(source, start, count)
    out = writable_dir(out_dir, "--out")
    clear_earlier(out, PLAY_FILES, frames_dir="frames")
    if envmap_dir:
        clear_earlier(writable_dir(envmap_dir, "--envmap"), envmap_files())
    spec = load_scene_spec(scene or PLAY_SCENE)
    pipe = Pipeline(cfg, source.intrinsics, spec, poses=poses, render=True)
    sink = FrameSink(out_dir, fps=_recorded_fps(source))
    mss, states, records, ends = [], [], LightRecords(poses), []
    res = None
    bar = progress_bar(n, "play") if progress else None
    t_start = time.perf_counter()

    def save_partial(reason: str) -> str | None:
        if not records.frames:
            return None
        sink.close()  # the video ends at the last whole frame, last.png is that frame
        records.write(Path(out_dir) / "light.json", cfg.method, stopped=reason)
        return (f"{before_it(len(records.frames))} in {out_dir} (ar.mp4, frames/, "
                f"light.json with \"complete\": false)")

    frames = source.frames(start=start, count=n, realtime=realtime)
    reader = None if realtime else ReadAhead(frames)  # realtime: read when due, as recorded
    with keep_partial(save_partial, bar), contextlib.closing(reader or frames):
        for frame in reader or frames:
            res = pipe.step(frame)
            mss.append(res.ms)
            states.append(res.state)
            records.add(frame, res)
            sink.write(res, res.ar_image)
            ends.append(time.perf_counter())
            if bar:
                bar.update(1)
                bar.set_postfix(state=res.state, ms=f"{res.ms['total']:.0f}")
    sink.close()
    records.write(Path(out_dir) / "light.json", cfg.method)
    warn_if_unusable(records, Path(out_dir) / "light.json")
    wall = time.perf_counter() - t_start
    extra = {"out": str(out_dir), "wall_s": wall, "schedule": cfg.schedule,
             "ran": {s: sum(s in r["ran"] for r in records.frames) for s in (*SCHEDULED, "mesh")},
             "raycast_carried": sum("raycast_from" in r for r in records.frames),
             "objects": ", ".join(o.name for o in pipe._visible_objects()) or f"none ({pipe.floor_state})",
             **placement_summary(pipe.floor_state, pipe.placement, pipe.scene, records.first_from_world)}
    last = final_light(records, res, pipe, envmap_dir, extra)
    pipe.close()
    summary = summarise(mss, states, last, extra, frame_ends=ends)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _recorded_fps(source) -> float:
    ts = np.asarray(source.timestamps, dtype=float)
    if len(ts) > 1 and np.all(np.diff(ts) > 0):
        return float(np.clip(1.0 / np.median(np.diff(ts)), 1.0, 60.0))
    return 15.0
