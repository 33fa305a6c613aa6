"""The affected region of a frame: the pixel box outside which no virtual object changes the
shading, so the renderer's upsampling pass can be limited to it (a GL scissor box).

Boxes are int pixel boxes: `mask_box` gives inclusive corners (x0, y0, x1, y1) of an (H, W) bool
mask, `affected_region` the scissor order (x, y, w, h) with rows as image rows. No GL here.
"""

from __future__ import annotations

import numpy as np

#: tent radius of the upsampling filter, grid cells (the 3x3 tap window covers it).
UPSAMPLE_RADIUS = 1.5


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Inclusive pixel box (x0, y0, x1, y1) of a (H, W) bool mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def affected_region(transfer, virtual_box, width: int, height: int) -> tuple[int, int, int, int]:
    """(x, y, w, h) pixel box (GL scissor order; rows are image rows here) outside which no
    virtual object changes the shading: the union of the virtual pixels' box, the dense samples
    and the reach (the upsampling tent, UPSAMPLE_RADIUS grid cells) of every grid sample whose
    T_full differs from its T_real. (0, 0, 0, 0) when nothing is affected.

    transfer : spacing, grid_T_real / grid_T_full (Hg, Wg, 16), optional grid_valid (Hg, Wg) and
        dense_pixels (D, 2) (x, y); virtual_box : mask_box of the virtual pixels, or None.
    """
    n = int(transfer.spacing)
    boxes = [virtual_box] if virtual_box is not None else []
    diff = np.any(np.asarray(transfer.grid_T_real) != np.asarray(transfer.grid_T_full), axis=-1)
    valid = getattr(transfer, "grid_valid", None)
    if valid is not None:
        diff &= np.asarray(valid, bool)
    box = mask_box(diff)
    if box is not None:
        reach = int(np.ceil(n * UPSAMPLE_RADIUS)) + 1
        half = n // 2
        boxes.append((box[0] * n + half - reach, box[1] * n + half - reach,
                      box[2] * n + half + reach, box[3] * n + half + reach))
    px = getattr(transfer, "dense_pixels", None)
    if px is not None and len(px):
        px = np.asarray(px)
        boxes.append((int(px[:, 0].min()), int(px[:, 1].min()), int(px[:, 0].max()), int(px[:, 1].max())))
    if not boxes:
        return (0, 0, 0, 0)
    b = np.array(boxes)
    x0, y0 = max(0, int(b[:, 0].min())), max(0, int(b[:, 1].min()))
    x1, y1 = min(width - 1, int(b[:, 2].max())), min(height - 1, int(b[:, 3].max()))
    if x1 < x0 or y1 < y0:
        return (0, 0, 0, 0)
    return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
