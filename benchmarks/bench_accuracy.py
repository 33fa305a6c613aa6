"""Light-estimation accuracy through the whole pipeline (tracking, TSDF, RT sampler, estimator) on
the synthetic sequences, per preset and albedo variant (issue 5's accuracy table, the paper's
Table 1 and Figure 8 measures).

    .venv/bin/python benchmarks/bench_accuracy.py [--frames 60] [--size 320x240]
        [--methods RM,ART4] [--sequences static,cam-move,...] [--albedo uniform,varied]
        [--poses track|recording] [--set light.key=value ...] [--ray-length L]
        [--per-frame K] [--flicker] [--true-normals] [--json out.json] [--markdown]
    .venv/bin/python benchmarks/bench_accuracy.py --from-json a.json [b.json ...]

Prints a table (dominant-direction dot product mean and std against ground truth, env-map error
median (docs/DESIGN.md section 2's radiance maps), what an estimate with the frame's band count scores
when its bands are exact (`env min`, core.metrics.light.envmap_error_floor: the truth's own first three
bands at 3 bands, 0 at 4; the synthetic area light keeps most of its map in band 3, which diffuse
surfaces show only through occlusion), the irradiance-map error (`irr err`,
core.metrics.light.irradiance_error: the same metric on the shading the two lights give a diffuse
object; no such floor; `irr up` over the normals facing up only: no surface in view faces down,
so light from below is unobservable), frames where tracking was lost, ms per frame of rt +
light, the visible emitters (on `emitter`: frames whose estimate lists an emitter at the lamp of
the frames it is in view; elsewhere emitters listed where there is no lamp, `false`), the dot
product mean against
a light probe above the table (core.synth.sequences.probe_light_sh: the light with the room's walls in the
way); on light-switch, frames to follow each switch, core.metrics.light.frames_to_follow with the
intensity on the floor's normal, against the distant truth and against the probe) and the JSON.
--ray-length L runs each preset with its visibility rays cut at L metres instead of its own
max_ray_length (named M@Lm in the table). --per-frame K prints under each row the dot product of
every K-th frame and of the last one (how an estimate drifts over a long sequence); the JSON holds
every scored frame's dot product either way (`dots` at `dot_frames`: from frame 5 on, fallback
frames left out; `dots_probe` against the probe) and, on light-switch, at every frame the
error of the irradiance on the floor's normal that the follow test bounds by 0.2 (`floor_error`,
`floor_error_probe`: core.metrics.light.follow_terms' err_i; `switches`: the switch frames). --flicker prints under each row the output light's mean relative SH change per
frame (core.metrics.light.sh_relative_change) over all frames and from frame 40 on, once the
reconstruction has settled (the JSON's `flicker`, `flicker_settled`). --true-normals replaces
the raycast's normals by the synthetic room's true ones before the radiance transfer (the static
room only, so not on `dynamic`): the light with perfect normals and everything else the
pipeline's own. --markdown prints the table as docs/RESULTS.md has it, and --from-json prints that
table from earlier --json files without running anything (say RM and ART4 run apart).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app import args as argtypes  # noqa: E402
from app.pipeline import Pipeline  # noqa: E402
from core import determinism  # noqa: E402
from core import metrics as M  # noqa: E402
from core.config import (  # noqa: E402
    METHODS,
    get_method,
    load_config,
    parse_overrides,
    register_method,
)
from core.io.recordings import open_recording  # noqa: E402
from core.light import sh  # noqa: E402
from core.light.envmap import env_error, equirect  # noqa: E402
from core.synth import (  # noqa: E402
    ALBEDOS,
    SEQUENCES,
    ensure_sequence,
    floor_plane,
    has_lamp,
    lamp_centre_world,
    probe_light_sh,
)
from core.synth.room import LAMP_RADIUS  # noqa: E402


def lamp_in_view(intr, world_from_camera) -> bool:
    """Whether the `emitter` sequence's lamp centre projects inside the image, in front."""
    p = np.linalg.inv(world_from_camera) @ np.append(lamp_centre_world(), 1.0)
    if p[2] <= 0:
        return False
    u, v = intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy
    return bool(0 <= u < intr.width and 0 <= v < intr.height)


def lamp_found(light, tol: float = 0.1) -> bool:
    """Whether an emitter of the estimate lies within LAMP_RADIUS + tol metres of the lamp."""
    lamp = lamp_centre_world()
    return any(np.linalg.norm(np.asarray(e.position) - lamp) < LAMP_RADIUS + tol
               for e in getattr(light, "emitters", []))


def use_true_normals(pipe: Pipeline) -> None:
    """Make `pipe` replace its raycast normals by the room's true ones (core.synth.sequences.surface_truth
    at each frame's recorded pose) before the radiance transfer: the light estimate with perfect
    normals and everything else the pipeline's own (reconstruction, visibility, samples,
    colours)."""
    from core.synth import surface_truth

    process = pipe.recon.process

    def with_true_normals(frame, pose=None, **kw):
        tr = process(frame, pose=pose, **kw)
        _, n, hit = surface_truth(pipe.intrinsics, frame.world_from_camera)
        v = tr.maps.valid & hit
        # a copy: the maps may be the reconstruction's kept raycast (carried to later frames)
        tr.maps.normals = tr.maps.normals.copy()
        tr.maps.normals[v] = n[v]
        return tr

    pipe.recon.process = with_true_normals


def run_one(seq: str, albedo: str, method: str, frames: int, size, poses: str, skip: int = 5,
            overrides: dict | None = None, true_normals: bool = False) -> dict:
    if true_normals and seq == "dynamic":
        raise SystemExit("bench_accuracy: --true-normals knows the static room only, not dynamic's")
    path = ensure_sequence(seq, albedo, frames, size, 0, progress=False)
    src = open_recording(path)
    cfg = load_config(overrides={**(overrides or {}), "method": method})
    pipe = Pipeline(cfg, src.intrinsics, None, poses=poses, render=False)
    if true_normals:
        use_true_normals(pipe)
    dots, errs, irr, irr_up, floors, ms, lost, bands = [], [], [], [], [], [], 0, []
    est_all, true_all, used = [], [], []
    lamp = has_lamp(seq)
    em_view = em_found = em_false = 0
    for f in src.frames():
        r = pipe.step(f)
        if f.index >= skip and not r.light.fallback:
            seen = bool(lamp and lamp_in_view(src.intrinsics, f.world_from_camera))
            found = bool(lamp and lamp_found(r.light))
            em_view += seen
            em_found += seen and found
            # an emitter where there is none (every emitter when the scene has no lamp)
            em_false += sum(1 for _ in r.light.emitters) - int(found)
        est_all.append(r.light.sh)
        true_all.append(f.light)
        lost += r.state == "lost"
        if f.index < skip or r.light.fallback:
            continue
        used.append(len(est_all) - 1)
        d_true = sh.dominant_direction(f.light)
        dots.append(float(np.dot(r.light.dominant_direction, d_true)))
        errs.append(env_error(equirect(r.light.sh, 64, 32), equirect(f.light, 64, 32)))
        irr.append(M.irradiance_error(r.light.sh, f.light))
        irr_up.append(M.irradiance_error(r.light.sh, f.light, upward=True))
        floors.append(M.envmap_error_floor(f.light, r.light.bands))
        ms.append(r.ms["rt"] + r.ms["light"])
        bands.append(r.light.bands)
    true_all, est_all = np.array(true_all), np.array(est_all)
    sw = M.light_switches(true_all)
    # light-switch: frames after each switch until the estimate agrees with the truth (intensity
    # as the floor's normal sees it, direction within dot 0.9); None = never before the next one.
    # Against the distant light and against a light probe above the table (the light the room's
    # walls let through to where virtual objects stand, core.synth.sequences.probe_light_sh).
    probe = probe_light_sh(seq, len(true_all), albedo)
    up = floor_plane()[0]
    follow = M.frames_to_follow(est_all, true_all, sw, up=up) if len(sw) else []
    follow_probe = M.frames_to_follow(est_all, probe, sw, up=up) if len(sw) else []
    # per frame (every frame): the error of the irradiance on the floor's normal, the scale
    # removed, against either truth (what `follow` tests; plot_accuracy.py --follow draws it)
    floor = {k: M.follow_terms(est_all, t, sw, up=up)["err_i"].tolist() if len(sw) else []
             for k, t in (("floor_error", true_all), ("floor_error_probe", probe))}
    dots_probe = (M.dominant_directions(est_all[used]) * M.dominant_directions(probe[used])).sum(1)
    change = M.sh_relative_change(est_all)  # frame-to-frame flicker of the output light
    return {
        "sequence": seq, "albedo": albedo, "method": method, "poses": poses, "follow": follow,
        "follow_probe": follow_probe, "switches": sw.tolist(), **floor,
        "dots_probe": dots_probe.tolist(),
        "dot_probe_mean": float(np.mean(dots_probe)) if used else float("nan"),
        "dot_mean": float(np.mean(dots)) if dots else float("nan"),
        "dot_std": float(np.std(dots)) if dots else float("nan"),
        "env_err_median": float(np.median(errs)) if errs else float("nan"),
        "env_err_floor_median": float(np.median(floors)) if floors else float("nan"),
        "irr_err_median": float(np.median(irr)) if irr else float("nan"),
        "irr_err_upward_median": float(np.median(irr_up)) if irr_up else float("nan"),
        "frames_used": len(dots), "lost": lost, "dots": dots, "dot_frames": used,
        "bands_median": float(np.median(bands)) if bands else 0,
        "rt_light_ms": float(np.median(ms)) if ms else float("nan"),
        "flicker": float(np.mean(change)) if len(change) else float("nan"),
        "flicker_settled": M.settled_flicker(est_all),
        "emitter_in_view": em_view, "emitter_found": em_found, "emitter_false": em_false,
    }


def _follow(v, p) -> str:
    if not v:
        return ""
    return "; ".join(", ".join("never" if x is None else str(x) for x in w) for w in (v, p))


MARKDOWN_HEADER = (
    "| sequence | albedo | method | dot mean | dot std | probe dot | env-map error (least) "
    "| irradiance error | facing up | lost | bands | rt+light ms | follow (distant; probe) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def markdown_table(rows: list[dict]) -> str:
    """The rows as docs/RESULTS.md's accuracy table (Markdown), in the order sequence, albedo, method
    of SEQUENCES, ALBEDOS and the order the methods first appear in."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    seq = {s: i for i, s in enumerate(SEQUENCES)}
    alb = {a: i for i, a in enumerate(ALBEDOS)}
    lines = [MARKDOWN_HEADER]
    for r in sorted(rows, key=lambda r: (seq.get(r["sequence"], len(seq)),
                                         alb.get(r["albedo"], len(alb)), methods.index(r["method"]))):
        lines.append(
            f"| {r['sequence']} | {r['albedo']} | {r['method']} | {r['dot_mean']:.3f} "
            f"| {r['dot_std']:.3f} | {r['dot_probe_mean']:.3f} | {r['env_err_median']:.3f} "
            f"({r['env_err_floor_median']:.3f}) | {r['irr_err_median']:.3f} "
            f"| {r['irr_err_upward_median']:.3f} | {r['lost']} | {r['bands_median']:.0f} "
            f"| {r['rt_light_ms']:.1f} | {_follow(r['follow'], r['follow_probe']) or '-'} |")
    return "\n".join(lines)


def with_ray_length(method: str, length: float | None) -> str:
    """The preset `method`, or a copy of it with visibility rays of `length` metres registered as
    `method@{length}m`; returns the name to run."""
    if length is None:
        return method
    name = f"{method}@{length:g}m"
    if name not in METHODS:
        register_method(dataclasses.replace(get_method(method), name=name, max_ray_length=length))
    return name


def per_frame_line(r: dict, every: int) -> str:
    """`    frame 5: 0.994, 10: 0.986, ...` for every `every`-th frame of row r and its last one."""
    pts = [(f, d) for f, d in zip(r["dot_frames"], r["dots"], strict=True)
           if f % every == 0 or f == r["dot_frames"][-1]]
    return "    frame " + ", ".join(f"{f}: {d:.3f}" for f, d in pts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=argtypes.count, default=60)
    ap.add_argument("--size", type=argtypes.size, default="320x240")
    ap.add_argument("--methods", type=argtypes.names(sorted(METHODS), "preset"), default="RM,ART4")
    ap.add_argument("--sequences", type=argtypes.names(SEQUENCES, "sequence"), default=",".join(SEQUENCES))
    ap.add_argument("--albedo", type=argtypes.names(ALBEDOS, "albedo"), default="uniform,varied")
    ap.add_argument("--poses", default="track", choices=("track", "recording"))
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="config override, e.g. --set light.use_saturated=false (repeatable)")
    ap.add_argument("--ray-length", type=argtypes.positive, metavar="L",
                    help="visibility rays of L metres instead of each preset's max_ray_length")
    ap.add_argument("--per-frame", type=argtypes.count, metavar="K",
                    help="print every K-th frame's dot product under each row")
    ap.add_argument("--flicker", action="store_true",
                    help="print under each row the light's flicker: mean relative SH change per "
                         f"frame, over all frames and from frame {M.FLICKER_SETTLED} on")
    ap.add_argument("--true-normals", action="store_true",
                    help="replace the raycast's normals by the synthetic room's true ones (not "
                         "on dynamic): what perfect normals would change")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table in docs/RESULTS.md's Markdown form as well")
    ap.add_argument("--from-json", metavar="FILE", nargs="+",
                    help="run nothing: print the Markdown table of the rows in these --json files")
    a = ap.parse_args(argv)
    if a.from_json:
        rows = []
        for f in a.from_json:
            try:
                rows += json.loads(Path(f).read_text())["rows"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise SystemExit(f"bench_accuracy: {f}: not a --json file of this benchmark ({e})") from None
        try:
            print(markdown_table(rows))
        except (KeyError, TypeError, ValueError) as e:
            raise SystemExit(f"bench_accuracy: a row of {', '.join(a.from_json)} lacks a field ({e})") from None
        return
    methods = [with_ray_length(m, a.ray_length) for m in a.methods]
    overrides = parse_overrides(a.set)
    size = a.size
    rows = []
    t0 = time.time()
    print(f"{'sequence':<13}{'albedo':<9}{'method':<10}{'dot mean':>9}{'std':>7}{'env err':>9}"
          f"{'env min':>8}{'irr err':>8}{'irr up':>7}{'lost':>6}{'bands':>6}{'rt+light ms':>12}"
          f"{'probe dot':>10}  follow (distant; probe)")
    for seq in a.sequences:
        for alb in a.albedo:
            for m in methods:
                r = run_one(seq, alb, m, a.frames, size, a.poses, overrides=overrides,
                            true_normals=a.true_normals)
                rows.append(r)
                print(f"{seq:<13}{alb:<9}{m:<10}{r['dot_mean']:>9.3f}{r['dot_std']:>7.3f}"
                      f"{r['env_err_median']:>9.3f}{r['env_err_floor_median']:>8.3f}"
                      f"{r['irr_err_median']:>8.3f}{r['irr_err_upward_median']:>7.3f}"
                      f"{r['lost']:>6}{r['bands_median']:>6.0f}"
                      f"{r['rt_light_ms']:>12.1f}{r['dot_probe_mean']:>10.3f}  "
                      f"{_follow(r['follow'], r['follow_probe'])}"
                      f"  emitters {r['emitter_found']}/{r['emitter_in_view']} found, "
                      f"{r['emitter_false']} false", flush=True)
                if a.per_frame and r["dots"]:
                    print(per_frame_line(r, a.per_frame), flush=True)
                if a.flicker:
                    print(f"    flicker {r['flicker']:.5f}, from frame {M.FLICKER_SETTLED} on "
                          f"{r['flicker_settled']:.5f}", flush=True)
    out = {"frames": a.frames, "size": list(size), "poses": a.poses, "set": a.set,
           "true_normals": a.true_normals,
           "ray_length": a.ray_length, "deterministic": determinism.requested(), "rows": rows,
           "wall_s": time.time() - t0}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    if a.markdown:
        print(markdown_table(rows))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
