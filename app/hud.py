"""The heads-up display drawn over the live window's image: preset, FPS, tracking state, bands,
per-stage ms and an environment-map inset with the dominant direction marked."""

from __future__ import annotations

import cv2
import numpy as np

from core.light import envmap

#: colour of the tracking-state line per state, RGB.
HUD_STATES = {"tracking": (90, 220, 90), "recovered": (230, 200, 60), "lost": (230, 70, 60),
              "initial": (200, 200, 200)}


def hud(image: np.ndarray, res, method: str, fps: float | None = None, env_inset=None,
        up=None) -> np.ndarray:
    """Draw the HUD (FPS, per-stage ms, tracking state, the floor's state ("looking for the
    floor" until the pieces are placed), preset, bands, light direction, env-map inset) onto a
    copy of an (H, W, 3) uint8 RGB image: the live window's image at window resolution
    (app.window), so the text is `text_scale(H)` whatever the recording's size."""
    img = np.ascontiguousarray(image).copy()
    h, w = img.shape[:2]
    s = text_scale(h)
    thick = max(1, round(1.6 * s))
    lines = [
        f"{method}  {fps:.1f} FPS" if fps else method,
        f"state: {res.state}",
        f"floor: {res.floor_state}" if getattr(res, "floor_state", "") else "",
        f"bands: {res.light.bands}{'  (fallback)' if res.light.fallback else ''}",
        "ms " + " ".join(f"{k}:{res.ms[k]:.0f}" for k in ("track", "integrate", "raycast", "rt",
                                                           "light", "render") if k in res.ms),
    ]
    lines = [line for line in lines if line]
    y = int(34 * s)
    x = int(12 * s)
    for i, line in enumerate(lines):
        col = HUD_STATES.get(res.state, (255, 255, 255)) if i == 1 else (255, 255, 255)
        _outlined_text(img, line, (x, y), s, col, thick)
        y += int(32 * s)
    if env_inset is not None:
        eh, ew = env_inset.shape[:2]
        img[h - eh - 4 : h - 4, w - ew - 4 : w - 4] = env_inset
        d = np.asarray(res.light.dominant_direction, dtype=float)
        if np.linalg.norm(d) > 0:
            # mark the dominant direction on the inset (the equirect layout, `up` as the inset's)
            col, row = envmap.equirect_uv(d, up)
            px = int(col * ew) + w - ew - 4
            py = min(int(row * eh), eh - 1) + h - eh - 4
            cv2.circle(img, (px, py), 4, (255, 255, 0), 1, cv2.LINE_AA)
    return img


def _outlined_text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, colour, thick: int):
    """Text with a 2-pixel black outline, in place. The outline is the glyphs' mask dilated (cv2
    advances its glyphs by the stroke thickness, so a thicker black copy would not line up)."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x0, y0 = max(0, org[0] - 3), max(0, org[1] - th - 3)
    x1, y1 = min(img.shape[1], org[0] + tw + 3), min(img.shape[0], org[1] + base + 3)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.putText(mask, text, (org[0] - x0, org[1] - y0), cv2.FONT_HERSHEY_SIMPLEX, scale, 255, thick,
                cv2.LINE_AA)
    ring = cv2.dilate(mask, np.ones((5, 5), np.uint8))
    roi = img[y0:y1, x0:x1].astype(np.float32)
    roi *= 1.0 - ring[..., None] / 255.0
    a = mask[..., None] / 255.0
    roi = roi * (1.0 - a) + np.asarray(colour, np.float32) * a
    img[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)


#: smallest text scale of the HUD (cv2 FONT_HERSHEY_SIMPLEX; capitals about 22 px at scale 1):
#: 0.6 gives 13-pixel capitals, legible on any screen.
MIN_TEXT_SCALE = 0.6


def text_scale(height: int) -> float:
    """HUD text scale for an image `height` pixels high: MIN_TEXT_SCALE, growing past 900 pixels so
    the HUD keeps its share of a large window."""
    return max(MIN_TEXT_SCALE, height / 1500)


def inset_width(width: int) -> int:
    """Width of the env-map inset for an image `width` pixels wide: a fifth of it, at least 128."""
    return max(128, width // 5)


#: the last inset made (its light, width and up as bytes, the image): a held light is not redrawn.
_last_inset: list = [None, None]


def env_inset(light, width=128, floor_normal=None) -> np.ndarray:
    """(width // 2, width, 3) uint8 sRGB equirectangular preview of the light, scaled so that its
    99th percentile is white (`core.light.envmap.percentile_preview`), of the non-negative map
    (`core.light.envmap.radiance_equirect`). Read-only: the same array comes back while the light,
    width and up stay the same."""
    sh = np.asarray(light.sh)
    up = None if floor_normal is None else np.asarray(floor_normal)
    key = (sh.tobytes(), sh.shape, sh.dtype.str, int(width), None if up is None else (up.tobytes(), up.dtype.str))
    if _last_inset[0] != key:
        e = envmap.radiance_equirect(sh, width, width // 2, up=up)
        img = envmap.percentile_preview(e, 99)
        img.flags.writeable = False
        _last_inset[:] = [key, img]
    return _last_inset[1]
