"""Virtual meshes from files: OBJ (+MTL), PLY, glTF/GLB, STL, OFF via Open3D's readers.

`load_meshes(path)` returns one `core.scene.mesh.VirtualMesh` per mesh of the file with its material;
`load_mesh(path)` merges them into one mesh (first material). Conventions:
- vertices in the file's units, taken as metres; normals from the file, else area-weighted.
- uvs per vertex in the OpenGL convention (v up, origin at the bottom-left of the texture image),
  which is what Open3D returns for OBJ and glTF (it flips glTF's top-left origin). Meshes with
  per-corner uvs are unwelded so that each triangle corner has its own vertex.
- material: albedo = base colour (glTF baseColorFactor / MTL Kd, linear), texture = the albedo
  image (uint8 sRGB, row 0 = top; the renderer multiplies it by albedo). Specular: MTL Ks / Ns when
  the MTL gives them (else none); glTF metallic-roughness as Blinn-Phong with
  ks = 0.04 (1 - metallic) + metallic * albedo, shininess = 2 / roughness^4 - 2 (at least 1).
- PLY with vertex colours and no material: albedo = mean vertex colour (linearised).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import open3d as o3d

from core.frames import srgb_to_linear
from core.scene.mesh import Material, VirtualMesh

SUPPORTED = (".obj", ".ply", ".gltf", ".glb", ".stl", ".off")


class SceneIOError(ValueError):
    """A mesh file that cannot be read (the path is named)."""


def _parse_mtl(obj_path: Path) -> dict[str, dict]:
    """{material name: {"Kd": (3,), "Ks": (3,), "Ns": float}} from the OBJ's mtllib files."""
    out: dict[str, dict] = {}
    try:
        libs = [ln.split(None, 1)[1].strip() for ln in obj_path.read_text(errors="replace").splitlines()
                if ln.startswith("mtllib ")]
    except OSError:
        return out
    for lib in libs:
        p = obj_path.parent / lib
        if not p.is_file():
            continue
        cur = None
        for ln in p.read_text(errors="replace").splitlines():
            t = ln.strip().split()
            if not t:
                continue
            if t[0] == "newmtl" and len(t) > 1:
                cur = out.setdefault(t[1], {})
            elif cur is not None and t[0] in ("Kd", "Ks") and len(t) >= 4:
                cur[t[0]] = tuple(float(x) for x in t[1:4])
            elif cur is not None and t[0] == "Ns" and len(t) >= 2:
                cur["Ns"] = float(t[1])
    return out


def _obj_material_order(obj_path: Path) -> list[str]:
    try:
        names = re.findall(r"^usemtl\s+(\S+)", obj_path.read_text(errors="replace"), re.M)
    except OSError:
        return []
    seen: list[str] = []
    for n in names:
        if n not in seen:
            seen.append(n)
    return seen


def _material_from_record(rec, mtl: dict | None, name: str) -> Material:
    base = np.asarray(rec.base_color, dtype=np.float64)[:3] if rec is not None else np.full(3, 0.6)
    tex = None
    if rec is not None and rec.albedo_img is not None:
        img = np.asarray(rec.albedo_img)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        if img.dtype != np.uint8:
            img = np.clip(np.round(img.astype(np.float64) * (255.0 if img.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
        tex = np.ascontiguousarray(img[..., :3])
    if mtl is not None:
        ks = tuple(float(x) for x in mtl.get("Ks", (0.0, 0.0, 0.0)))
        shin = float(mtl.get("Ns", 32.0))
    else:
        metal = float(rec.base_metallic) if rec is not None else 0.0
        rough = float(rec.base_roughness) if rec is not None else 1.0
        ks = tuple(float(x) for x in 0.04 * (1 - metal) + metal * base)
        shin = max(2.0 / max(rough, 1e-3) ** 4 - 2.0, 1.0)
    return Material(albedo=tuple(float(x) for x in np.clip(base, 0, 1)), specular=ks,
                    shininess=max(shin, 1.0), texture=tex, name=name)


def _virtual_from_legacy(m, material: Material, name: str) -> VirtualMesh:
    v = np.asarray(m.vertices, dtype=np.float32)
    f = np.asarray(m.triangles, dtype=np.int32)
    if len(v) == 0 or len(f) == 0:
        raise SceneIOError(f"{name}: mesh has no triangles")
    n = np.asarray(m.vertex_normals, dtype=np.float32) if m.has_vertex_normals() else None
    uv_c = np.asarray(m.triangle_uvs, dtype=np.float32)
    uvs = None
    if len(uv_c) == 3 * len(f):
        corner = f.reshape(-1)
        v = v[corner]
        n = n[corner] if n is not None else None
        uvs = uv_c
        f = np.arange(3 * len(f), dtype=np.int32).reshape(-1, 3)
    if material.texture is not None and uvs is None:
        material.texture = None  # an image without coordinates cannot be applied
    if n is not None:
        ln = np.linalg.norm(n, axis=1)
        if not np.all(ln > 0.5):
            n = None
    return VirtualMesh(v, f, np.eye(4), material, normals=n, uvs=uvs, name=name)


def load_meshes(path: str | Path, material: Material | None = None) -> list[VirtualMesh]:
    """All meshes of a file as VirtualMesh (object frame = file frame, metres). `material`
    overrides the file's materials."""
    path = Path(path)
    if not path.is_file():
        raise SceneIOError(f"{path}: mesh file not found")
    if path.suffix.lower() not in SUPPORTED:
        raise SceneIOError(f"{path}: unsupported mesh format (supported: {', '.join(SUPPORTED)})")
    mtl = _parse_mtl(path) if path.suffix.lower() == ".obj" else {}
    order = _obj_material_order(path) if mtl else []
    model = o3d.io.read_triangle_model(str(path))
    out = []
    if model is not None and len(model.meshes):
        for k, mi in enumerate(model.meshes):
            rec = model.materials[mi.material_idx] if 0 <= mi.material_idx < len(model.materials) else None
            mname = order[mi.material_idx] if 0 <= mi.material_idx < len(order) else None
            mat = material or _material_from_record(rec, mtl.get(mname) if mname else None,
                                                    mname or f"{path.stem}_{k}")
            mesh = mi.mesh
            if material is None and rec is not None and rec.albedo_img is None and mesh.has_vertex_colors():
                vc = np.asarray(mesh.vertex_colors)
                mat.albedo = tuple(float(x) for x in srgb_to_linear(vc.mean(0).astype(np.float32)))
            out.append(_virtual_from_legacy(mesh, mat, f"{path.stem}" if len(model.meshes) == 1
                                            else f"{path.stem}:{mi.mesh_name or k}"))
    else:
        m = o3d.io.read_triangle_mesh(str(path))
        if len(m.triangles) == 0:
            raise SceneIOError(f"{path}: no triangles read (empty or unreadable mesh file)")
        mat = material or Material(name=path.stem)
        if material is None and m.has_vertex_colors():
            vc = np.asarray(m.vertex_colors)
            mat.albedo = tuple(float(x) for x in srgb_to_linear(vc.mean(0).astype(np.float32)))
        out.append(_virtual_from_legacy(m, mat, path.stem))
    if not out:
        raise SceneIOError(f"{path}: no meshes read")
    return out


def load_mesh(path: str | Path, material: Material | None = None,
              world_from_object: np.ndarray | None = None, name: str | None = None) -> VirtualMesh:
    """One VirtualMesh from a file: its meshes merged (the first mesh's material wins; use
    load_meshes to keep one material per part)."""
    parts = load_meshes(path, material)
    if len(parts) == 1:
        vm = parts[0]
    else:
        offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        v = np.concatenate([p.vertices for p in parts])
        f = np.concatenate([p.triangles + o for p, o in zip(parts, offs)])
        n = np.concatenate([p.normals for p in parts])
        uvs = None
        if all(p.uvs is not None for p in parts):
            uvs = np.concatenate([p.uvs for p in parts])
        mat = parts[0].material
        if uvs is None:
            mat.texture = None
        vm = VirtualMesh(v, f, np.eye(4), mat, normals=n, uvs=uvs, name=Path(path).stem)
    if world_from_object is not None:
        vm.world_from_object = np.asarray(world_from_object, dtype=np.float64)
    if name is not None:
        vm.name = name
    return vm
