"""Scene files (config/scenes/*.toml): which virtual pieces, with which materials, where.

An object is placed on the detected floor (`placement = "floor"`, default) relative to the spot
where the first view's optical axis meets the floor, or at an explicit `world_from_object`
(4x4 row-major list, world = first camera frame).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from core.config import CONFIG_DIR, ConfigError
from core.scene.catalogue import CATALOGUE
from core.scene.mesh import Material, VirtualMesh, VirtualScene
from core.scene.mesh_io import load_mesh

_KEYS = {"kind", "mesh", "name", "placement", "offset", "yaw", "scale", "albedo", "specular",
         "shininess", "visible", "world_from_object"}


@dataclass
class ObjectSpec:
    kind: str | None = None
    mesh: str | None = None
    name: str = ""
    placement: str = "floor"
    #: [right, forward] metres on the floor from the default spot.
    offset: tuple[float, float] = (0.0, 0.0)
    #: rotation about the floor normal, degrees.
    yaw: float = 0.0
    scale: float = 1.0
    albedo: tuple | None = None
    specular: tuple | None = None
    shininess: float | None = None
    visible: bool = True
    world_from_object: np.ndarray | None = None


@dataclass
class SceneSpec:
    objects: list[ObjectSpec] = field(default_factory=list)
    source: str = ""


def resolve_scene_path(name: str | Path) -> Path:
    """A path, or a name in config/scenes (with or without .toml)."""
    p = Path(name)
    if p.is_file():
        return p
    for cand in (CONFIG_DIR / "scenes" / f"{name}", CONFIG_DIR / "scenes" / f"{name}.toml"):
        if cand.is_file():
            return cand
    known = ", ".join(sorted(q.stem for q in (CONFIG_DIR / "scenes").glob("*.toml")))
    raise ConfigError(f"scene {str(name)!r} not found (a TOML file, or one of: {known})")


def load_scene_spec(name: str | Path) -> SceneSpec:
    path = resolve_scene_path(name)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    unknown = set(data) - {"object"}
    if unknown:
        raise ConfigError(f"{path}: unknown key '{sorted(unknown)[0]}' (expected [[object]] tables)")
    objs = []
    for i, o in enumerate(data.get("object", [])):
        src = f"{path}: object {i}"
        bad = set(o) - _KEYS
        if bad:
            raise ConfigError(f"{src}: unknown key '{sorted(bad)[0]}' (known: {', '.join(sorted(_KEYS))})")
        spec = ObjectSpec(**{k: v for k, v in o.items() if k != "world_from_object"})
        if "world_from_object" in o:
            m = np.asarray(o["world_from_object"], dtype=np.float64)
            if m.shape != (4, 4):
                raise ConfigError(f"{src}: key 'world_from_object' must be 4x4")
            spec.world_from_object = m
            spec.placement = "pose"
        if spec.kind is None and spec.mesh is None:
            raise ConfigError(f"{src}: give 'kind' ({', '.join(CATALOGUE)}) or 'mesh'")
        if spec.kind is not None and spec.kind not in CATALOGUE:
            raise ConfigError(f"{src}: key 'kind' {spec.kind!r} unknown; known: {', '.join(CATALOGUE)}")
        if spec.placement not in ("floor", "pose"):
            raise ConfigError(f"{src}: key 'placement' must be floor or pose")
        if spec.scale <= 0:
            raise ConfigError(f"{src}: key 'scale' must be > 0")
        if spec.mesh is not None:
            mp = Path(spec.mesh)
            if not mp.is_absolute():
                mp = path.parent / mp
            spec.mesh = str(mp)
        objs.append(spec)
    return SceneSpec(objects=objs, source=str(path))


def floor_frame(floor_normal: np.ndarray, floor_point: np.ndarray,
                world_from_camera: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_floor: origin at `floor_point`, y = up (floor normal), z = the camera's
    viewing direction projected on the floor (pointing away from the camera), x = y × z... chosen
    so (x, y, z) is right-handed with x to the camera's right."""
    up = np.asarray(floor_normal, dtype=np.float64)
    up = up / np.linalg.norm(up)
    fwd = world_from_camera[:3, 2] - up * np.dot(world_from_camera[:3, 2], up)
    if np.linalg.norm(fwd) < 1e-6:
        fwd = world_from_camera[:3, 0] - up * np.dot(world_from_camera[:3, 0], up)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(up, fwd)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, up, fwd, floor_point
    return T


def default_spot(floor_normal: np.ndarray, floor_offset: float, world_from_camera: np.ndarray,
                 min_dist: float = 0.8, max_dist: float = 2.5) -> np.ndarray:
    """Where the optical axis meets the floor plane n·x = offset (core.reconstruction.floor.FloorPlane), its
    distance along the floor clamped to [min_dist, max_dist] from the camera's foot point.
    (3,) world point."""
    n = np.asarray(floor_normal, dtype=np.float64)
    c = world_from_camera[:3, 3]
    z = world_from_camera[:3, 2]
    height = np.dot(n, c) - floor_offset
    foot = c - n * height
    denom = np.dot(n, z)
    dist = None
    if denom < -1e-6:
        hit = c + (-height / denom) * z
        dist = np.linalg.norm(hit - foot)
    fwd = z - n * np.dot(n, z)
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    dist = float(np.clip(dist if dist is not None else 1.5, min_dist, max_dist))
    return foot + fwd * dist


def free_floor_spot(points: np.ndarray, floor_normal: np.ndarray, floor_offset: float,
                    world_from_camera: np.ndarray, radius: float, cell: float = 0.05,
                    clearance: float = 0.03, min_known: float = 0.5) -> np.ndarray | None:
    """A spot on the floor where a piece of footprint `radius` (metres) stands free: inside the
    disk no real geometry rises more than `clearance` above the floor, and at least `min_known` of
    the disk is seen floor (not unknown space). Of those, the one nearest `default_spot`.

    points : (N, 3) float world points of the real scene (e.g. the raycast maps' valid points).
    Returns a (3,) world point on the floor, or None when no such spot is in view.
    """
    n = np.asarray(floor_normal, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return None
    near = radius + 0.8
    target = default_spot(n, floor_offset, world_from_camera, min_dist=near, max_dist=near)
    F = floor_frame(n, target, world_from_camera)
    rel = p - target
    h = rel @ F[:3, 1]
    uv = np.stack([rel @ F[:3, 0], rel @ F[:3, 2]], 1)
    lo = uv.min(0) - radius - cell
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    shape = tuple(ij.max(0) + int(np.ceil(radius / cell)) + 2)
    if shape[0] * shape[1] > 4_000_000:
        return None
    floor_m = np.zeros(shape, bool)
    occ = np.zeros(shape, bool)
    on_floor = np.abs(h) < clearance
    above = (h >= clearance) & (h < 2.0)
    floor_m[ij[on_floor, 0], ij[on_floor, 1]] = True
    occ[ij[above, 0], ij[above, 1]] = True
    r = int(np.ceil(radius / cell))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (yy**2 + xx**2) <= r * r
    blocked = ndimage.binary_dilation(occ, structure=disk)
    known = ndimage.convolve(floor_m.astype(np.float32), disk.astype(np.float32), mode="constant")
    ok = floor_m & ~blocked & (known >= min_known * disk.sum())
    if not ok.any():
        return None
    cand = np.argwhere(ok)
    centres = lo + (cand + 0.5) * cell
    best = centres[np.argmin(np.linalg.norm(centres, axis=1))]
    return target + F[:3, 0] * best[0] + F[:3, 2] * best[1]


def footprint_radius(spec: SceneSpec) -> float:
    """Footprint radius (metres) of the first visible piece of a scene spec (for free-spot search)."""
    for o in spec.objects:
        if o.visible and o.kind is not None:
            v, _ = CATALOGUE[o.kind][0]()
            xz = v[:, [0, 2]] * o.scale
            return float(np.linalg.norm(xz, axis=1).max())
    return 0.4


def build_scene(spec: SceneSpec, world_from_floor: np.ndarray | None) -> VirtualScene:
    """Meshes with world poses from a scene spec; `world_from_floor` from `floor_frame`."""
    objs = []
    for i, o in enumerate(spec.objects):
        if o.kind is not None:
            make, mat = CATALOGUE[o.kind]
            v, t = make()
            mat = Material(**{**mat.__dict__})
            normals = uvs = None
        else:
            vm = load_mesh(o.mesh)
            v, t, mat, normals, uvs = vm.vertices, vm.triangles, vm.material, vm.normals, vm.uvs
        if o.albedo is not None:
            mat.albedo = tuple(o.albedo)
        if o.specular is not None:
            mat.specular = tuple(o.specular)
        if o.shininess is not None:
            mat.shininess = float(o.shininess)
        v = np.asarray(v, np.float32) * np.float32(o.scale)
        if o.placement == "pose":
            pose = o.world_from_object
        else:
            if world_from_floor is None:
                raise ConfigError(f"{spec.source}: object {i} is placed on the floor, but no floor was found")
            a = np.radians(o.yaw)
            local = np.eye(4)
            local[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
            local[0, 3], local[2, 3] = o.offset[0], o.offset[1]
            pose = world_from_floor @ local
        objs.append(VirtualMesh(v, t, pose, mat, normals=normals, uvs=uvs,
                                name=o.name or o.kind or Path(o.mesh).stem, visible=o.visible))
    return VirtualScene(objs)
