"""`probeless export-web LIGHT [--out DIR] [--piece NAME] [--size WxH]`: a static web page that
shows an estimated light at work in three.js (app.web.page), from an estimate JSON (light.json of
`estimate`, `play`, `demo`) or a folder holding one. Up is the "up" of envmap_engines.json beside
it (the floor's normal when the run found one), else -y of the world."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app.errors import UserError
from app.runs import print_summary, writable_dir
from app.web import page
from core.scene.catalogue import CATALOGUE


def read_light(path) -> tuple[dict, np.ndarray, str, Path]:
    """(the last frame of the estimate JSON, up (3,), where up came from, the JSON's path);
    UserError naming the file and key for anything unusable."""
    p = Path(path)
    if p.is_dir():
        p = p / "light.json"
    if not p.is_file():
        raise UserError(f"{p}: no such estimate JSON (give light.json or the folder of a run)")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: not JSON ({str(e).splitlines()[0]})") from None
    frames = doc.get("frames") if isinstance(doc, dict) else None
    if isinstance(frames, dict):
        raise UserError(f"{p}: a recording's ground-truth light (frames keyed by index), not an "
                        f"estimate JSON: run `probeless estimate {p.parent}` and give its light.json")
    if not frames or not isinstance(frames, list):
        raise UserError(f"{p}: no frames (key 'frames' missing, empty or not a list)")
    f = frames[-1]
    if not isinstance(f, dict):
        raise UserError(f"{p}: frame {len(frames) - 1}: not an object")
    for key, shape in (("sh", (16, 3)), ("dominant_direction", (3,)), ("dominant_color", (3,))):
        try:
            a = np.asarray(f[key], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise UserError(f"{p}: frame {f.get('index', len(frames) - 1)}: key '{key}' missing or "
                            "not numbers") from None
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise UserError(f"{p}: frame {f.get('index', len(frames) - 1)}: '{key}' must be "
                            f"{shape} finite numbers, got shape {a.shape}")
    up, up_from = np.array([0.0, -1.0, 0.0]), "-y of the world (no envmap_engines.json beside it)"
    eng = p.parent / "envmap_engines.json"
    if eng.is_file():
        try:
            u = np.asarray(json.loads(eng.read_text())["up"], dtype=np.float64)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            raise UserError(f"{eng}: key 'up' missing or not three numbers") from None
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) == 0:
            raise UserError(f"{eng}: 'up' must be three finite numbers, not all 0")
        up, up_from = u / np.linalg.norm(u), str(eng)
    return f, up, up_from, p


def run(args) -> int:
    if args.piece not in CATALOGUE:
        raise UserError(f"--piece {args.piece!r}: choose one of {', '.join(CATALOGUE)}")
    frame, up, up_from, src = read_light(args.light)
    out = writable_dir(args.out, "--out")
    files = page.write_page(out, frame["sh"], frame["dominant_direction"], frame["dominant_color"], up,
                            piece=args.piece, size=tuple(args.size),
                            source=f"{src} (frame {frame.get('index', '?')})")
    print_summary({"page": str(out / "index.html"), "light": f"{src}, frame {frame.get('index', '?')}",
                   "up": up_from, "reference": str(out / "reference.png"),
                   "files": ", ".join(str(f) for f in files)})
    return 0
