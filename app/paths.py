"""Where the application finds its bundled data and writes by default."""

from __future__ import annotations

from core.config import ROOT

#: the recording `probeless demo` plays (scripts/make_sample.sh makes it).
SAMPLE = ROOT / "recordings" / "sample"
#: the scene `probeless demo` and `probeless live` place on the floor.
DEMO_SCENE = "shop"
#: the scene `probeless play` places when none is given: one piece on the floor.
PLAY_SCENE = "single"
#: the live window's screenshots, light exports and recordings go below this.
LIVE_OUT = "out"
