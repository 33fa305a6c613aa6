"""`probeless` command line (docs/DESIGN.md, command line): parse the arguments, dispatch to the
command's module (app/commands/<name>.py), and say an error the user can fix on one line.

Every command has --help with examples. Errors in what the user gave (a wrong path, format, preset
or scene) end in one line saying what was wrong and what is accepted, exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import warnings

from app import args as argtypes
from app.errors import Stopped, UserError, one_line
from core.errors import ConfigError, FrameError, SensorError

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
    "export-web": "examples:\n  probeless export-web out/demo --out out/web\n"
    "  probeless export-web light.json --piece lamp --size 800x600 --out out/web-lamp",
    "track": "examples:\n  probeless track recordings/sample --out traj.txt --mesh room.ply\n"
    "  probeless track ../shared/data/open3d_redwood_sample",
    "estimate": "examples:\n  probeless estimate recordings/sample --out light.json\n"
    "  probeless estimate REC --method RM --poses recording --scene config/scenes/shop.toml",
    "eval": "examples:\n  probeless eval --quick --out out/eval-quick\n"
    "  probeless eval --out out/eval --frames 300\n  probeless eval --json --budget-ms 150\n"
    "  probeless eval --out out/eval --from-cache --results   # report again, nothing rerun",
}

#: command name -> the module whose `run(args)` carries it out; imported when the command runs,
#: so `probeless --help` and each command load only what they use (Open3D, GL, sensor SDKs).
COMMANDS = {
    "demo": "app.commands.demo",
    "live": "app.commands.live",
    "play": "app.commands.play",
    "record": "app.commands.record",
    "synth": "app.commands.synth",
    "track": "app.commands.track",
    "estimate": "app.commands.estimate",
    "eval": "app.commands.eval",
    "export-web": "app.commands.export_web",
}

#: signals that stop a run the way Ctrl-C does: what kill, docker stop, systemd and CI time-outs
#: send, and what a closed terminal sends.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: errors that are the user's to fix, said in one line (OSError: a path that cannot be read or
#: written: missing, a file where a folder goes, no permission, disk full).
USER_ERRORS = (UserError, ConfigError, FrameError, SensorError, OSError)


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


def _add_schedule(p):
    p.add_argument("--schedule", metavar="S",
                   help="which stages run on which frame: every-frame alternate stagger3 stagger6 "
                        "(default: the config's, every-frame; docs/DESIGN.md)")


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
    _add_schedule(p)
    _add_range(p)
    _add_common(p, recording=False)

    p = sub.add_parser("live", help="the live AR desktop app", epilog=EXAMPLES["live"],
                       formatter_class=fmt)
    p.add_argument("--sensor", default="auto", metavar="S",
                   help="auto | openni | depthai | realsense | PATH to a recording")
    p.add_argument("--scene", metavar="S", help="scene TOML (config/scenes/*.toml)")
    p.add_argument("--hud-in-screenshots", action="store_true",
                   help="screenshots (key S) are the window as shown, HUD included (default: the AR "
                        "image alone, at the recording's size)")
    _add_method(p)
    _add_schedule(p)
    _add_common(p)

    p = sub.add_parser("play", help="recorded-session playback", epilog=EXAMPLES["play"],
                       formatter_class=fmt)
    p.add_argument("recording", metavar="REC", help="recording folder (native, TUM or Redwood)")
    p.add_argument("--scene", metavar="S", help="scene TOML (default: one piece on the floor)")
    _add_method(p)
    _add_schedule(p)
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
    p.add_argument("--results", action="store_true",
                   help="write the tables into docs/RESULTS.md between its eval markers")
    p.add_argument("--from-cache", action="store_true",
                   help="run nothing: redo the report from the runs cached in DIR/cache")

    p = sub.add_parser("export-web", help="a static web page showing the light in three.js",
                       epilog=EXAMPLES["export-web"], formatter_class=fmt)
    p.add_argument("light", metavar="LIGHT", help="estimate JSON (light.json) or the folder of a run")
    p.add_argument("--out", default="out/web", metavar="DIR", help="the page's folder")
    p.add_argument("--piece", default="sofa", metavar="NAME",
                   help="catalogue piece (sofa, table, lamp, side_table, cube)")
    p.add_argument("--size", type=argtypes.size, default=(640, 480), metavar="WxH",
                   help="size of reference.png, the project's render of the page's first view")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.command:
        ap.print_help()
        return 0
    with stop_signals_as_interrupts(), warnings_as_lines(args.command):
        try:
            command = importlib.import_module(COMMANDS[args.command])
            return command.run(args) or 0
        except USER_ERRORS as e:
            print(f"probeless {args.command}: {one_line(e)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as e:
            print(f"probeless {args.command}: {one_line(e, str(e) or 'interrupted')}", file=sys.stderr)
            return 128 + getattr(e, "signum", signal.SIGINT)


@contextlib.contextmanager
def warnings_as_lines(command: str):
    """While the body runs, a warning is one line, `probeless COMMAND: warning: MESSAGE` (not
    Python's source path and code line)."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"probeless {command}: warning: {message}", file=file or sys.stderr)

    before = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = before


@contextlib.contextmanager
def stop_signals_as_interrupts():
    """While the body runs, SIGINT, SIGTERM and SIGHUP raise `Stopped` (a KeyboardInterrupt) in the
    main thread, so every command keeps what it has done as it does for Ctrl-C. From the first
    signal on the others are ignored: a second Ctrl-C cannot break the saving of the outputs. The
    handlers the process had are restored afterwards."""
    def stop(signum, frame):
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        raise Stopped(signum)

    before = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
