"""Built-in furniture catalogue for the interior-shopping demo, made in code (no mesh files).

Object frame of every piece: x right, y UP, z forward, metres, origin at the centre of the
footprint on the floor. Functions return `(vertices (V, 3) float32, triangles (F, 3) int32)`.
"""

from __future__ import annotations

import numpy as np

from core.scene.mesh import Material, box


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, tris, off = [], [], 0
    for v, t in parts:
        verts.append(v)
        tris.append(t + off)
        off += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(tris).astype(np.int32)


def _box(sx, sy, sz, cx, cy, cz):
    """core.scene.mesh.box in the catalogue's shorthand: size (sx, sy, sz), centre (cx, cy, cz)."""
    return box((sx, sy, sz), (cx, cy, cz))


def cylinder(radius: float, height: float, y0: float = 0.0, segments: int = 24,
             radius_top: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Capped (truncated) cone along +y from y0 to y0 + height; sharp caps (separate vertices)."""
    rt = radius if radius_top is None else radius_top
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    bottom = np.stack([radius * c, np.full_like(c, y0), radius * s], 1)
    top = np.stack([rt * c, np.full_like(c, y0 + height), rt * s], 1)
    verts = [bottom, top]
    tris = []
    n = segments
    for i in range(n):
        j = (i + 1) % n
        # side, outward CCW: bottom i, top i, top j / bottom i, top j, bottom j (seen from outside)
        tris += [[i, n + j, n + i], [i, j, n + j]]
    # caps
    cb = len(bottom) + len(top)
    verts.append(bottom.copy())
    verts.append(top.copy())
    verts.append(np.array([[0, y0, 0], [0, y0 + height, 0]], dtype=np.float64))
    centre_b, centre_t = cb + 2 * n, cb + 2 * n + 1
    for i in range(n):
        j = (i + 1) % n
        tris.append([centre_b, cb + i, cb + j])  # bottom faces -y
        tris.append([centre_t, cb + n + j, cb + n + i])  # top faces +y
    v = np.concatenate(verts).astype(np.float32)
    t = np.array(tris, dtype=np.int32)
    return _orient_outward(v, t)


def _orient_outward(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flip triangles whose normal points towards the mesh centroid (convex pieces only)."""
    c = v.mean(0)
    p = v[t]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, p.mean(1) - c) < 0
    t = t.copy()
    t[flip] = t[flip][:, ::-1]
    return v, t


def sofa() -> tuple[np.ndarray, np.ndarray]:
    """A two-seater, 1.6 x 0.8 x 0.85 m."""
    return _merge([
        _box(1.6, 0.40, 0.80, 0, 0.20, 0),           # base
        _box(1.6, 0.45, 0.18, 0, 0.625, -0.31),       # back rest
        _box(0.16, 0.25, 0.80, -0.72, 0.525, 0),      # arms
        _box(0.16, 0.25, 0.80, 0.72, 0.525, 0),
        _box(0.62, 0.10, 0.58, -0.32, 0.45, 0.08),    # cushions
        _box(0.62, 0.10, 0.58, 0.32, 0.45, 0.08),
    ])


def table() -> tuple[np.ndarray, np.ndarray]:
    """A coffee table, 0.9 x 0.45 x 0.5 m, four legs."""
    legs = [_box(0.05, 0.42, 0.05, sx * 0.40, 0.21, sz * 0.20) for sx in (-1, 1) for sz in (-1, 1)]
    return _merge([_box(0.9, 0.04, 0.5, 0, 0.44, 0), *legs])


def lamp() -> tuple[np.ndarray, np.ndarray]:
    """A floor lamp, 1.5 m: round base, pole, conical shade."""
    return _merge([
        cylinder(0.16, 0.03, 0.0),
        cylinder(0.015, 1.2, 0.03, segments=12),
        cylinder(0.22, 0.28, 1.2, radius_top=0.12),
    ])


def side_table() -> tuple[np.ndarray, np.ndarray]:
    """A round side table, 0.36 m across, 0.45 m high: top, stem, foot."""
    return _merge([
        cylinder(0.14, 0.025, 0.0, segments=20),
        cylinder(0.025, 0.40, 0.025, segments=12),
        cylinder(0.18, 0.03, 0.425, segments=28),
    ])


def cube() -> tuple[np.ndarray, np.ndarray]:
    """A 0.3 m box (tests and quick looks)."""
    return _box(0.3, 0.3, 0.3, 0, 0.15, 0)


CATALOGUE = {
    "sofa": (sofa, Material(albedo=(0.45, 0.18, 0.10), specular=(0.03, 0.03, 0.03),
                            shininess=8.0, name="fabric")),
    "table": (table, Material(albedo=(0.35, 0.22, 0.12), specular=(0.25, 0.25, 0.25),
                              shininess=40.0, name="varnished wood")),
    "lamp": (lamp, Material(albedo=(0.75, 0.72, 0.65), specular=(0.5, 0.5, 0.5),
                            shininess=60.0, name="metal and linen")),
    "side_table": (side_table, Material(albedo=(0.62, 0.60, 0.56), specular=(0.3, 0.3, 0.3),
                                        shininess=50.0, name="lacquer")),
    "cube": (cube, Material(albedo=(0.6, 0.6, 0.6), name="grey")),
}
