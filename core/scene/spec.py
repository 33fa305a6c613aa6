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
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (a scene is UTF-8 TOML)") from None
    except OSError as e:  # a folder, no permission, ...
        raise ConfigError(f"{path}: cannot read scene file ({e.strerror})") from None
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
