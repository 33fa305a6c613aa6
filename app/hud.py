"""The heads-up display drawn over the live window's image: preset, FPS, tracking state, bands,
per-stage ms and an environment-map inset with the dominant direction marked."""

from __future__ import annotations

import cv2
import numpy as np

from core.light import envmap

#: colour of the tracking-state line per state, RGB.
HUD_STATES = {"tracking": (90, 220, 90), "recovered": (230, 200, 60), "lost": (230, 70, 60),
              "initial": (200, 200, 200)}


def hud(image: np.ndarray, res, method: str, fps: float | None = None, env_inset=None) -> np.ndarray:
    """Draw the HUD (FPS, per-stage ms, tracking state, the floor's state ("looking for the
    floor" until the pieces are placed), preset, bands, light direction, env-map inset) onto a
    copy of an (H, W, 3) uint8 RGB image."""
    img = np.ascontiguousarray(image).copy()
    h, w = img.shape[:2]
    s = max(0.35, w / 1600)
    lines = [
        f"{method}  {fps:.1f} FPS" if fps else method,
        f"state: {res.state}",
        f"floor: {res.floor_state}" if getattr(res, "floor_state", "") else "",
        f"bands: {res.light.bands}{'  (fallback)' if res.light.fallback else ''}",
        "ms " + " ".join(f"{k}:{res.ms[k]:.0f}" for k in ("track", "integrate", "raycast", "rt",
                                                           "light", "render") if k in res.ms),
    ]
    lines = [line for line in lines if line]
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
    """(width // 2, width, 3) uint8 sRGB equirectangular preview of the light, scaled so that its
    99th percentile is white (`core.light.envmap.percentile_preview`)."""
    e = envmap.equirect(np.asarray(light.sh), width, width // 2, up=floor_normal)
    return envmap.percentile_preview(e, 99)
