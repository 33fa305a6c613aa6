"""`probeless estimate`: light estimation only (no renderer); the estimate JSON and, with
--envmap, the final light's environment maps and game-engine SH."""

from __future__ import annotations

import contextlib

from app.capture import ReadAhead
from app.inputs import check_scene, load_cfg, open_source
from app.lightfile import LightRecords, envmap_files, final_light, warn_if_unusable
from app.pipeline import Pipeline
from app.runs import (
    before_it,
    clear_earlier,
    frame_range,
    print_summary,
    progress_bar,
    summarise,
    writable_dir,
    writable_file,
)
from core.config import Config
from core.frames import keep_partial
from core.scene.spec import load_scene_spec


def run(args) -> int:
    cfg = load_cfg(args)
    check_scene(args)
    src = open_source(args)
    summary = estimate_recording(src, cfg, out_json=args.out, poses=args.poses, scene=args.scene,
                                 start=args.start, count=args.frames, envmap_dir=args.envmap)
    print_summary(summary)
    return 0


def estimate_recording(source, cfg: Config, out_json="light.json", poses="track", scene=None,
                       start=0, count=None, envmap_dir=None, progress=True) -> dict:
    """Light estimation only (no renderer) over a frame source; the estimate JSON to out_json.
    Returns the run's summary (app.runs.summarise)."""
    n = frame_range(source, start, count)
    writable_file(out_json, "--out", "light.json")
    if envmap_dir:
        clear_earlier(writable_dir(envmap_dir, "--envmap"), envmap_files())
    spec = load_scene_spec(scene) if scene else None
    pipe = Pipeline(cfg, source.intrinsics, spec, poses=poses, render=False)
    records, mss, states = LightRecords(poses), [], []
    bar = progress_bar(n, "estimate") if progress else None
    res = None

    def save_partial(reason: str) -> str | None:
        if not records.frames:
            return None
        records.write(out_json, cfg.method, stopped=reason)
        return f"{before_it(len(records.frames))} in {out_json} (\"complete\": false)"

    reader = ReadAhead(source.frames(start=start, count=n))
    with keep_partial(save_partial, bar), contextlib.closing(reader):
        for frame in reader:
            res = pipe.step(frame)
            records.add(frame, res)
            mss.append(res.ms)
            states.append(res.state)
            if bar:
                bar.update(1)
                bar.set_postfix(state=res.state, bands=res.light.bands)
    records.write(out_json, cfg.method)
    warn_if_unusable(records, out_json)
    extra = {"light_json": str(out_json)}
    last = final_light(records, res, pipe, envmap_dir, extra)
    return summarise(mss, states, last, extra)
