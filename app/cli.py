"""`probeless` command line (DESIGN.md section 5).

Every command has --help with examples. Errors in what the user gave (a wrong path, format, preset
or scene) end in one line saying what was wrong and what is accepted, exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from app import args as argtypes

EXAMPLES = {
    "demo": "examples:\n  probeless demo\n  probeless demo --out out/demo --frames 40 --headless",
    "live": "examples:\n  probeless live\n  probeless live --sensor depthai --method ART8\n"
    "  probeless live --sensor recordings/sample",
    "play": "examples:\n  probeless play recordings/sample --headless --out out/play\n"
    "  probeless play ../shared/data/real_room_tum --method ART8 --headless --out out/tum\n"
    "  probeless play REC --scene config/scenes/shop.toml --start 10 --frames 50 --realtime",
    "record": "examples:\n  probeless record --sensor openni out/session1\n"
    "  probeless record --sensor depthai --frames 300 out/session2",
    "synth": "examples:\n  probeless synth --list\n  probeless synth cam-move out/cam-move\n"
    "  probeless synth light-switch out/ls --albedo varied --frames 100 --size 320x240 --seed 3",
    "track": "examples:\n  probeless track recordings/sample --out traj.txt --mesh room.ply\n"
    "  probeless track ../shared/data/open3d_redwood_sample",
    "estimate": "examples:\n  probeless estimate recordings/sample --out light.json\n"
    "  probeless estimate REC --method RM --poses recording --scene config/scenes/shop.toml",
    "eval": "examples:\n  probeless eval --quick --out out/eval-quick\n"
    "  probeless eval --out out/eval --frames 300\n  probeless eval --json --budget-ms 150\n"
    "  probeless eval --out out/eval --from-cache --readme   # report again, nothing rerun",
}


class UserError(Exception):
    """An error in what the user asked for; printed as one line, exit status 2."""


def _add_common(p: argparse.ArgumentParser, recording: bool = True) -> None:
    p.add_argument("--config", metavar="FILE", help="user config TOML (overrides config/default.toml)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a config key, e.g. --set light.bands=3 (repeatable)",
    )
    if recording:
        p.add_argument("--intrinsics", metavar="FILE", help="Open3D PinholeCameraIntrinsic JSON")
        p.add_argument("--depth-scale", type=argtypes.positive, metavar="S", help="depth units per metre")


def _add_method(p):
    p.add_argument("--method", metavar="M", help="method preset: RM REG4 REG8 ART1 ART4 ART8")


def _add_range(p):
    p.add_argument("--start", type=argtypes.index, default=0, metavar="I", help="first frame index")
    p.add_argument("--frames", type=argtypes.count, default=None, metavar="N", help="number of frames")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="probeless",
        description="Probeless photometric registration for AR from one RGB-D camera.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'probeless COMMAND --help' for a command's options and examples.",
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    fmt = argparse.RawDescriptionHelpFormatter

    p = sub.add_parser("demo", help="interior-shopping demo on the bundled recording",
                       epilog=EXAMPLES["demo"], formatter_class=fmt)
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (headless)")
    p.add_argument("--headless", action="store_true", help="no window even with a display")
    _add_method(p)
    _add_range(p)
    _add_common(p, recording=False)

    p = sub.add_parser("live", help="the live AR desktop app", epilog=EXAMPLES["live"],
                       formatter_class=fmt)
    p.add_argument("--sensor", default="auto", metavar="S",
                   help="auto | openni | depthai | realsense | PATH to a recording")
    p.add_argument("--scene", metavar="S", help="scene TOML (config/scenes/*.toml)")
    _add_method(p)
    _add_common(p)

    p = sub.add_parser("play", help="recorded-session playback", epilog=EXAMPLES["play"],
                       formatter_class=fmt)
    p.add_argument("recording", metavar="REC", help="recording folder (native, TUM or Redwood)")
    p.add_argument("--scene", metavar="S", help="scene TOML (default: one piece on the floor)")
    _add_method(p)
    p.add_argument("--headless", action="store_true", help="no window; write frames to --out")
    p.add_argument("--out", metavar="DIR", help="output folder for PNG/MP4 (headless)")
    p.add_argument("--envmap", metavar="DIR",
                   help="also write the final light here (headless; as estimate --envmap)")
    p.add_argument("--realtime", action="store_true", help="pace at the recorded timestamps")
    p.add_argument("--loop", action="store_true", help="loop the recording (windowed)")
    p.add_argument("--poses", choices=("track", "recording"), default="track",
                   help="track the camera or use the recording's poses")
    _add_range(p)
    _add_common(p)

    p = sub.add_parser("record", help="record a session from a sensor", epilog=EXAMPLES["record"],
                       formatter_class=fmt)
    p.add_argument("--sensor", default="auto", metavar="S", help="auto | openni | depthai | realsense")
    p.add_argument("out", metavar="OUT", help="output recording folder")
    p.add_argument("--frames", type=argtypes.count, default=None, metavar="N", help="stop after N frames")

    p = sub.add_parser("synth", help="write a synthetic sequence with ground truth",
                       epilog=EXAMPLES["synth"], formatter_class=fmt)
    p.add_argument("name", nargs="?", metavar="NAME", help="sequence name (see --list)")
    p.add_argument("out", nargs="?", metavar="OUT", help="output recording folder")
    p.add_argument("--list", action="store_true", help="list the sequence names")
    p.add_argument("--albedo", choices=("uniform", "varied"), default="uniform")
    p.add_argument("--frames", type=argtypes.count, default=300, metavar="N")
    p.add_argument("--size", type=argtypes.size, default=(640, 480), metavar="WxH")
    p.add_argument("--seed", type=argtypes.index, default=0, metavar="S")

    p = sub.add_parser("track", help="tracking + fusion only; TUM trajectory out",
                       epilog=EXAMPLES["track"], formatter_class=fmt)
    p.add_argument("recording", metavar="REC")
    p.add_argument("--out", metavar="TRAJ", help="TUM trajectory file")
    p.add_argument("--mesh", metavar="PLY", help="write the fused mesh")
    _add_range(p)
    _add_common(p)

    p = sub.add_parser("estimate", help="light estimation only", epilog=EXAMPLES["estimate"],
                       formatter_class=fmt)
    p.add_argument("recording", metavar="REC")
    _add_method(p)
    p.add_argument("--poses", choices=("track", "recording"), default="track")
    p.add_argument("--scene", metavar="S", help="scene TOML (default: no virtual objects)")
    p.add_argument("--out", default="light.json", metavar="FILE", help="light JSON")
    p.add_argument("--envmap", metavar="DIR",
                   help="also write the final light here: environment map (equirect + cube, EXR + PNG) "
                        "and the Unity / three.js SH exports")
    _add_range(p)
    _add_common(p)

    p = sub.add_parser("eval", help="the paper's evaluation: methods x sequences",
                       epilog=EXAMPLES["eval"], formatter_class=fmt)
    p.add_argument("--out", default="out/eval", metavar="DIR")
    p.add_argument("--quick", action="store_true", help="short, small sequences")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--frames", type=argtypes.count, default=None, metavar="N")
    p.add_argument("--budget-ms", type=argtypes.positive, default=None, metavar="B",
                   help="frame-time budget for the auto preset")
    p.add_argument("--size", type=argtypes.size, default=None, metavar="WxH", help="sequence size (default 640x480)")
    p.add_argument("--albedo", choices=("uniform", "varied", "both"), default=None,
                   help="albedo variants (default uniform, the paper's protocol)")
    p.add_argument("--readme", action="store_true", help="write the tables into README.md")
    p.add_argument("--from-cache", action="store_true",
                   help="run nothing: redo the report from the runs cached in DIR/cache")
    return ap


def load_cfg(args):
    from core.config import get_method, load_config, parse_overrides

    ov = parse_overrides(getattr(args, "set", []) or [])
    if getattr(args, "method", None):
        get_method(args.method)  # raises ConfigError listing the known presets
        ov["method"] = args.method
    return load_config(getattr(args, "config", None), ov)


def open_source(args, path=None):
    from core.io.recordings import open_recording

    path = path or args.recording
    if not Path(path).exists():
        raise UserError(f"recording not found: {path} (a folder in the native, TUM or Redwood layout)")
    intr = None
    if getattr(args, "intrinsics", None):
        from core.frames import Intrinsics

        intr = Intrinsics.load(args.intrinsics)
    return open_recording(path, intrinsics=intr, depth_scale=getattr(args, "depth_scale", None))


def cmd_synth(args) -> int:
    from core.synth import sequences as synth

    if args.list or not args.name:
        for n in synth.SEQUENCES:
            print(n)
        return 0
    if args.name not in synth.SEQUENCES:
        raise UserError(f"unknown sequence {args.name!r}; known: {', '.join(synth.SEQUENCES)}")
    if not args.out:
        raise UserError("synth: give an output folder: probeless synth NAME OUT")
    w, h = args.size
    synth.generate(args.name, args.out, albedo=args.albedo, frames=args.frames, size=(w, h),
                   seed=args.seed, progress=True)
    print(f"wrote {args.name} ({args.albedo}, {args.frames} frames, {w}x{h}) to {args.out}")
    return 0


def cmd_track(args) -> int:
    from core.reconstruction.reconstruction import track_recording

    cfg = load_cfg(args)
    src = open_source(args)
    summary = track_recording(src, cfg.reconstruction, out_traj=args.out, out_mesh=args.mesh,
                              start=args.start, count=args.frames, progress=True)
    _print_summary(track_report(summary, args.start, args.out, args.mesh))
    return 0


def track_report(summary: dict, start: int = 0, traj=None, mesh=None) -> dict:
    """What `probeless track` prints from core.reconstruction.reconstruction.track_recording's summary: counts,
    timings and where the files went, not the per-frame arrays (those are in the trajectory)."""
    lost = [(start + i, r) for i, (g, r) in enumerate(zip(summary["ok"], summary["reasons"])) if not g]
    shown = ", ".join(f"{i}" + (f" ({r})" if r else "") for i, r in lost[:10])
    out = {
        "frames": summary["frames"],
        "states": summary["states"],
        "lost": "none" if not lost else f"{len(lost)}: {shown}" + (" ..." if len(lost) > 10 else ""),
        "ms": summary["ms"],
        "ms_mean": summary["ms_mean"],
        "memory_mib": summary["memory_bytes"] / 2**20,
        "blocks": summary["blocks"],
    }
    if "anchored" in summary:
        out["anchored"] = (f"{summary['anchored']} of {summary['frames']} frames "
                           f"({summary['anchors']} depth anchors kept)")
    if traj:
        out["trajectory"] = f"{traj} ({summary['frames'] - len(lost)} poses, TUM)"
    if mesh:
        out["mesh"] = f"{mesh} ({summary['mesh_ms']:.0f} ms to extract)"
    return out


def _print_summary(summary: dict) -> None:
    for k, v in summary.items():
        if isinstance(v, dict):
            print(f"{k}: " + ", ".join(f"{a}={_fmt(b)}" for a, b in v.items()))
        else:
            print(f"{k}: {_fmt(v)}")


def _fmt(v):
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def cmd_estimate(args) -> int:
    from app.playback import estimate_recording

    cfg = load_cfg(args)
    _check_scene(args)
    src = open_source(args)
    summary = estimate_recording(src, cfg, out_json=args.out, poses=args.poses, scene=args.scene,
                                 start=args.start, count=args.frames, envmap_dir=args.envmap)
    _print_summary(summary)
    return 0


def _check_scene(args) -> None:
    if getattr(args, "scene", None):
        from core.scene.spec import load_scene_spec

        load_scene_spec(args.scene)  # ConfigError naming the file and the known scenes


def cmd_play(args) -> int:
    from app.playback import play

    cfg = load_cfg(args)
    _check_scene(args)
    src = open_source(args)
    headless = args.headless or not has_display()
    out = args.out or (f"out/play/{Path(args.recording).name}" if headless else None)
    summary = play(src, cfg, scene=args.scene, headless=headless, out_dir=out, start=args.start,
                   count=args.frames, realtime=args.realtime, poses=args.poses, loop=args.loop,
                   envmap_dir=args.envmap)
    _print_summary(summary)
    return 0


def cmd_demo(args) -> int:
    from app.demo import run_demo

    cfg = load_cfg(args)
    headless = args.headless or not has_display()
    summary = run_demo(cfg, out_dir=args.out, headless=headless, start=args.start,
                       count=args.frames)
    _print_summary(summary)
    return 0


def cmd_live(args) -> int:
    from app.live import run_live

    cfg = load_cfg(args)
    return run_live(cfg, sensor=args.sensor, scene=args.scene, args=args)


def cmd_record(args) -> int:
    from core.io.record import record
    from core.io.sensors import open_sensor

    src = open_sensor(args.sensor)
    try:
        n = record(src, args.out, frames=args.frames, progress=True)
    finally:
        src.close()
    print(f"recorded {n} frames to {args.out}")
    return 0


def cmd_eval(args) -> int:
    from app.evaluation import main_eval

    return main_eval(args)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


COMMANDS = {
    "demo": cmd_demo,
    "live": cmd_live,
    "play": cmd_play,
    "record": cmd_record,
    "synth": cmd_synth,
    "track": cmd_track,
    "estimate": cmd_estimate,
    "eval": cmd_eval,
}


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.command:
        ap.print_help()
        return 0
    from core.config import ConfigError
    from core.frames import FrameError

    # OSError: a path that cannot be read or written (missing, a file where a folder goes, no
    # permission, disk full) is the user's to fix, said in one line with the path
    user_errors: tuple = (UserError, ConfigError, FrameError, OSError)
    try:
        from core.io.sensors import SensorError

        user_errors += (SensorError,)
    except ImportError:
        pass
    try:
        return COMMANDS[args.command](args) or 0
    except user_errors as e:
        print(f"probeless {args.command}: {_with_notes(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"probeless {args.command}: {_with_notes(e, 'interrupted')}", file=sys.stderr)
        return 130


def _with_notes(e: BaseException, text: str | None = None) -> str:
    """The error's message and its notes (core.frames.keep_partial: what was kept) on one line;
    an OSError as "PATH: reason" (not "[Errno 20] Not a directory: 'PATH'")."""
    if text is None:
        text = str(e)
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            text = f"{e.filename}: {e.strerror.lower()}"
            if e.filename2 is not None:
                text += f" ({e.filename2})"
    return "; ".join([text, *getattr(e, "__notes__", [])])


if __name__ == "__main__":
    # `python -m app.cli` runs this file as __main__: call the main of the importable module, so
    # that UserError raised by other modules (they import app.cli) is the class caught above
    from app.cli import main as _main

    sys.exit(_main())
