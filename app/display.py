"""Whether a window can open, and the one-line error when it cannot."""

from __future__ import annotations

import os

from app.errors import UserError


def has_display() -> bool:
    """True when an X11 or Wayland display is set in the environment."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def no_display(what: str | None = None) -> UserError:
    """The one-line error when the live window cannot open: what failed (None: no display is set
    at all), and how to run without a display."""
    if what is None:
        why = "the live window needs a display: DISPLAY and WAYLAND_DISPLAY are not set"
    else:
        shown = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or "none set"
        why = f"the live window cannot open on display {shown!r}: {what}"
    return UserError(f"{why}. Without a display: probeless play REC --headless --out DIR, or "
                     "xvfb-run -s '-screen 0 1280x1024x24' probeless live ...")
