"""The estimated light written for people and tools: the estimate JSON (docs/DESIGN.md, command
line) and the environment maps and game-engine SH of the final light."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from app.errors import RunWarning
from app.jsonable import jsonable
from core.light import envmap, sh
from core.light import export as sh_export

#: the estimator's per-frame diagnostics written to the estimate JSON (docs/INTERFACES.md).
DIAGNOSTIC_KEYS = (
    "samples_in", "samples_used", "rejected", "censored", "unclustered", "settled", "residual",
    "prediction_error", "condition_number", "band_info", "dark_fraction", "gain_source", "clusters",
    "albedo",
    "change_detected", "reset", "memory_frames", "smoothing_weight", "fallback_reason",
    "dominant_intensity",
    "floor_albedo",
)


def light_record(res) -> dict:
    """One frame of the estimate JSON from an app.pipeline.FrameResult."""
    L = res.light
    info = getattr(res, "info", None) or {}
    return {
        "index": int(res.index),
        "timestamp": float(res.timestamp),
        "state": res.state,
        "sh": np.asarray(L.sh, dtype=float).round(6).tolist(),
        "dominant_direction": np.asarray(L.dominant_direction, dtype=float).round(6).tolist(),
        "dominant_color": np.asarray(L.dominant_color, dtype=float).round(6).tolist(),
        "bands": int(L.bands),
        "fallback": bool(L.fallback),
        "gain": float(getattr(L, "gain", 1.0)),
        "emitters": [e.as_dict() for e in getattr(L, "emitters", None) or []],
        "ms": {k: round(float(v), 3) for k, v in res.ms.items()},
        "ran": list(getattr(res, "ran", ())),
        "ages": dict(getattr(res, "ages", {})),
        # the frame whose model raycast this frame carried (reconstruction.carry_raycast)
        **({"raycast_from": int(info["raycast_from"])} if "raycast_from" in info else {}),
        "diagnostics": json_safe({k: v for k, v in (getattr(L, "diagnostics", None) or {}).items()
                                  if k in DIAGNOSTIC_KEYS}),
        **({"reason": state_reason(res.state, info)}
           if res.state in ("recovered", "lost") else {}),
    }


def state_reason(state: str, info: dict) -> str:
    """Why a frame was `recovered` or `lost`, in words, from the tracker's info
    (core.reconstruction.tracking): the check the first try failed, then what the later tries
    did."""
    first = info.get("first_try") or info.get("reason")
    parts = [first or "no reason recorded"]
    if info.get("second_try") and info.get("second_try") != first:
        parts.append(f"then {info['second_try']}")
    if state == "recovered":
        if "relocalised_from" in info:
            parts.append(f"relocalised from keyframe {info['relocalised_from']}")
        elif info.get("after_lost"):
            parts.append("tracked again with wide settings")
        elif first:
            parts.append("re-tracked with wide settings")
    else:
        if info.get("reason") and info.get("reason") != first:
            parts.append(f"then {info['reason']}")
        if info.get("relocalise"):
            parts.append(info["relocalise"])
    return "; ".join(parts)


def json_safe(v):
    """Diagnostics -> strict JSON values (floats to 6 digits, non-finite -> None)."""
    return jsonable(v, digits=6)


def write_light_json(path, method: str, records: list[dict], extra: dict | None = None) -> None:
    """The estimate JSON, written to a temporary file and renamed over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    doc = {"method": method, "world": "first camera frame", **(extra or {}), "frames": records}
    try:
        tmp.write_text(json.dumps(doc))
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)  # gone after the rename; a failed write leaves no stray copy


def in_first_camera(record: dict, first_from_world: np.ndarray) -> dict:
    """One estimate-JSON frame (`light_record`) expressed in the first camera's frame: the SH and
    the dominant direction rotated by first_from_world (4, 4). With `--poses recording` the pipeline
    works in the recording's own world, while the estimate JSON is in the first camera's frame
    (docs/DESIGN.md); for tracked poses the two are the same."""
    R = np.asarray(first_from_world, dtype=np.float64)[:3, :3]
    out = dict(record)
    out["sh"] = sh.rotate(np.asarray(record["sh"], dtype=np.float64), R).round(6).tolist()
    out["dominant_direction"] = (R @ np.asarray(record["dominant_direction"])).round(6).tolist()
    M = np.asarray(first_from_world, dtype=np.float64)
    out["emitters"] = [
        {**e, "direction": (R @ np.asarray(e["direction"])).round(6).tolist(),
         "position": (M[:3, :3] @ np.asarray(e["position"]) + M[:3, 3]).round(6).tolist()}
        for e in record.get("emitters", [])]
    return out


class LightRecords:
    """The estimate JSON's frames (`light_record`) in the first camera's frame whatever the poses:
    with poses "recording" each is turned out of the recording's world by the first frame's pose
    (`in_first_camera`), and the JSON names that pose."""

    def __init__(self, poses: str):
        self.poses = poses
        self.first_from_world = None
        self.frames: list[dict] = []

    def add(self, frame, res) -> None:
        rec = light_record(res)
        if self.poses == "recording":
            if self.first_from_world is None:
                wfc = np.asarray(frame.world_from_camera, dtype=np.float64)
                self.first_from_world = np.linalg.inv(wfc)
            rec = in_first_camera(rec, self.first_from_world)
        self.frames.append(rec)

    def write(self, path, method: str, stopped: str | None = None) -> None:
        """stopped : why the run ended before its last frame (None: it did not); the JSON says
        `"complete": false` and `"stopped": stopped` then."""
        meta = {"poses": self.poses, "complete": stopped is None, "usable": self.usable}
        if not self.usable:
            meta["unusable"] = self.unusable_reason()
        if stopped is not None:
            meta["stopped"] = stopped
        if self.first_from_world is not None:
            meta["recording_world_from_first_camera"] = (
                np.linalg.inv(self.first_from_world).round(9).tolist())
        write_light_json(path, method, self.frames, meta)

    @property
    def usable(self) -> bool:
        """Whether any frame's light was estimated from its samples (not every frame lost or a
        fallback): a run can be complete and still say nothing about the light."""
        return any(not f["fallback"] for f in self.frames)

    def unusable_reason(self) -> str:
        """Why no frame gave an estimate, in words (for the JSON and the warning)."""
        if self.frames and all(f["state"] == "lost" for f in self.frames[1:]) and len(self.frames) > 1:
            return "every frame after the first was lost: the light is the fallback throughout"
        return "no frame had enough usable samples: the light is the fallback throughout"

    def last(self, bands: int):
        """The last frame's light in the JSON's frame (sh, dominant_direction, bands), or None."""
        if not self.frames:
            return None
        r = self.frames[-1]
        return SimpleNamespace(sh=np.asarray(r["sh"]), bands=bands,
                               dominant_direction=np.asarray(r["dominant_direction"]))

    def to_first_camera(self, v):
        """A world direction (3,) in the JSON's frame (None stays None)."""
        if v is None or self.first_from_world is None:
            return v
        return self.first_from_world[:3, :3] @ np.asarray(v, dtype=np.float64)


def envmap_files(stem: str = "envmap") -> list[str]:
    """The names `write_envmap` writes: equirect EXR and PNG, cube EXR and PNG, the engines' JSON."""
    return [f"{stem}.exr", f"{stem}.png", f"{stem}_cube.exr", f"{stem}_cube.png", f"{stem}_engines.json"]


def write_envmap(sh_coeffs, out_dir, floor_normal=None, stem="envmap") -> list[str]:
    """The final light for other tools, into out_dir (returns the paths):
    - `{stem}.exr` / `.png`: the environment map, equirectangular 256 x 128;
    - `{stem}_cube.exr` / `.png`: the cube map, 64 x 64 faces side by side in
      core.light.envmap.CUBE_FACES order (+X, -X, +Y, -Y, +Z, -Z, for a three.js CubeTexture);
    - `{stem}_engines.json`: the first three bands for game engines (core.light.export: Unity's
      SphericalHarmonicsL2 and its shader constants, three.js's SphericalHarmonics3).
    Both maps are laid out for the engines (core.light.envmap: the equirect as three.js and Unity
    sample it) and name their frame in the EXR header (probeless:world/up/right/forward/layout).
    EXR float32 linear radiance, non-negative and ringing-free (core.light.envmap.radiance_sh: the
    estimate smoothed by the heat kernel; the mean radiance is the estimate's), PNG an sRGB preview;
    the engines' SH are the estimate itself (`core.light.export.export_json`). Up = floor_normal (world) when known, else
    -y of the world (docs/DESIGN.md), for the maps and the engines' +y alike."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    l = np.asarray(sh_coeffs, dtype=np.float64)
    up = None if floor_normal is None else np.asarray(floor_normal, dtype=np.float64)
    img = envmap.radiance_equirect(l, 256, 128, up=up)
    cube = envmap.cube_strip(envmap.radiance_cube_map(l, 64, up=up))
    files = [out_dir / n for n in envmap_files(stem)]
    envmap.write_exr(files[0], img, envmap.frame_attributes(envmap.EQUIRECT_LAYOUT, up))
    envmap.write_png(files[1], img)
    envmap.write_exr(files[2], cube, envmap.frame_attributes(envmap.CUBE_LAYOUT, up))
    envmap.write_png(files[3], cube)
    doc = {"world": "first camera frame",
           "up": (up if up is not None else np.array([0.0, -1.0, 0.0])).tolist(),
           **sh_export.export_json(l, up)}
    files[4].write_text(json.dumps(jsonable(doc, 7)))
    return [str(f) for f in files]


def final_light(records: LightRecords, res, pipe, envmap_dir, extra: dict):
    """The last frame's light (`LightRecords.last`, None without frames); with envmap_dir also
    written there (`write_envmap`, up = the floor's normal in the JSON's frame, else the
    sensor's gravity, else the world's -y), extra["envmap"] naming the files."""
    last = records.last(res.light.bands) if res is not None else None
    if envmap_dir and last is not None:
        up = pipe.floor.normal if pipe.floor is not None else getattr(pipe, "gravity_up", None)
        fl = records.to_first_camera(up)
        extra["envmap"] = ", ".join(write_envmap(last.sh, envmap_dir, fl))
    return last


def warn_if_unusable(records: LightRecords, path) -> None:
    """A RunWarning when no frame of a finished run gave a light estimate (the JSON says
    "usable": false)."""
    if records.frames and not records.usable:
        warnings.warn(RunWarning(f"{records.unusable_reason()}; {path} says \"usable\": false"),
                      stacklevel=2)
