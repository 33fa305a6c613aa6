"""Typed configuration: nested frozen dataclasses loaded from TOML.

Resolution: command line > user file > `config/default.toml`; method presets from
`config/methods/*.toml` into one registry (`METHODS`). An unknown key, a wrong type or an impossible
value is a `ConfigError` naming the key and the file. Every field states its unit.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import ConfigError
from core.tolerances import TOL

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "config"


@dataclass(frozen=True)
class MethodConfig:
    """A radiance-transfer method preset (docs/DESIGN.md section 3)."""

    #: preset name (RM, REG4, ...).
    name: str = "ART4"
    #: regular image-space sample spacing n, pixels (1 = every pixel).
    spacing: int = 4
    #: add dense samples where virtual content changes the light (step 1 of the paper).
    adaptive: bool = True
    #: interleave k: frame f traces subset f mod k of the directions; k > 1 enables image caches.
    interleave: int = 4
    #: number of visibility directions N (spherical Fibonacci, world space).
    rays: int = 81
    #: maximum visibility-ray length, metres.
    max_ray_length: float = 0.10
    #: use the world-space visibility-state cache (section 3.3).
    world_cache: bool = True
    #: dilation of the dense real-pixel region hit by rays from virtual objects, pixels.
    dense_dilate: int = 2

    def validate(self, src: str) -> None:
        _require(self.spacing >= 1, src, "spacing", f"must be >= 1, got {self.spacing}")
        _require(self.rays >= 1, src, "rays", f"must be >= 1, got {self.rays}")
        _require(
            1 <= self.interleave <= self.rays,
            src,
            "interleave",
            f"must be in 1..rays ({self.rays}), got {self.interleave}",
        )
        _require(
            self.max_ray_length > 0,
            src,
            "max_ray_length",
            f"must be > 0 metres, got {self.max_ray_length}",
        )
        _require(self.dense_dilate >= 0, src, "dense_dilate", "must be >= 0")


@dataclass(frozen=True)
class ReconstructionConfig:
    """Tracking and TSDF fusion (Open3D tensor API)."""

    #: Open3D device string: "CPU:0" or "CUDA:0" (error when absent, no silent fallback).
    device: str = "CPU:0"
    #: voxel edge length, metres (2 m / 268 = 7.5 mm, the paper's working volume).
    voxel_size: float = 0.0075
    #: voxels per block edge (8: Open3D 0.20's raycast skips empty space a block at a time and
    #: jumps over thin surface bands of 16^3 blocks, 32 % holes at 16 against 4 % at 8).
    block_resolution: int = 8
    #: hash-map capacity, blocks (bounds memory).
    block_count: int = 40000
    #: truncation distance, in voxels.
    trunc_voxels: float = 4.0
    #: depth beyond this is ignored for fusion and tracking, metres.
    depth_max: float = 3.0
    #: depth below this is ignored, metres.
    depth_min: float = 0.1
    #: TSDF weight cap (lets changes show within a few frames), observations.
    weight_cap: float = 20.0
    #: image scale for tracking and raycasting (1 = full, 0.5 = half resolution).
    tracking_scale: float = 0.5
    #: refresh the visibility mesh after every M fused frames.
    mesh_every: int = 10
    #: odometry method: "point_to_plane", "hybrid" or "intensity".
    odometry: str = "point_to_plane"
    #: keyframes kept for global relocalisation (core.reconstruction.relocalise); 0 = off.
    relocalise_keyframes: int = 200
    #: depth anchors against tracking drift (core.reconstruction.anchors): each well-tracked
    #: frame's pose moves this fraction of the way to its pose tracked against the nearest
    #: anchor; 0 = off.
    anchor_blend: float = 0.5
    #: anchors kept at most (one per 15 cm / 15 degrees of camera motion).
    anchors: int = 64
    #: a raycast that has not returned after this many seconds ends the process with its stack
    #: on stderr (core.reconstruction.watchdog: Open3D's ray_cast can hang); 0 = wait for ever.
    raycast_timeout_s: float = 60.0
    #: on frames that fuse nothing (schedules other than every-frame), the last raycast warped
    #: to the new pose instead of a new one while the camera stays within 10 cm / 10 degrees of
    #: where it was cast (core.reconstruction.warp); false = a raycast on every frame.
    carry_raycast: bool = True

    def validate(self, src: str) -> None:
        _require(self.voxel_size >= TOL.voxel_size_min, src, "voxel_size",
                 f"must be at least {TOL.voxel_size_min * 1e3:g} mm ({TOL.voxel_size_min:g} m), got "
                 f"{self.voxel_size:g} m: a finer TSDF costs minutes a frame and no depth sensor "
                 f"resolves it")
        _require(self.block_resolution >= 2, src, "block_resolution", "must be >= 2")
        _require(self.block_count >= 1, src, "block_count", "must be >= 1")
        _require(self.trunc_voxels > 0, src, "trunc_voxels", "must be > 0")
        _require(0 <= self.depth_min < self.depth_max, src, "depth_max", "need 0 <= depth_min < depth_max")
        _require(self.weight_cap >= 1, src, "weight_cap", "must be >= 1")
        _require(0 < self.tracking_scale <= 1, src, "tracking_scale", "must be in (0, 1]")
        _require(self.mesh_every >= 1, src, "mesh_every", "must be >= 1")
        _require(self.relocalise_keyframes >= 0, src, "relocalise_keyframes", "must be >= 0")
        _require(0 <= self.anchor_blend <= 1, src, "anchor_blend", "must be in [0, 1]")
        _require(self.anchors >= 0, src, "anchors", "must be >= 0")
        _require(self.raycast_timeout_s >= 0, src, "raycast_timeout_s", "must be >= 0 seconds")
        _require(
            self.odometry in ("point_to_plane", "hybrid", "intensity"),
            src,
            "odometry",
            f"must be point_to_plane, hybrid or intensity, got {self.odometry!r}",
        )
        _require(
            self.device.split(":")[0] in ("CPU", "CUDA"),
            src,
            "device",
            f"must be CPU:0 or CUDA:N, got {self.device!r}",
        )


@dataclass(frozen=True)
class VisibilityConfig:
    """Visibility ray testing."""

    #: "embree" (Open3D RaycastingScene, fast) or "tsdf" (numpy marcher, reference).
    backend: str = "embree"
    #: ray origin offset along the normal, voxels (avoids self-intersection).
    normal_offset_voxels: float = 1.5
    #: world cache: a point is "unoccluded" when at most this fraction of its rays is blocked.
    unoccluded_fraction: float = 0.05
    #: image cache reprojection depth test threshold, metres.
    cache_depth_threshold: float = 0.02
    #: world-space visibility-state cache granularity: "voxel" (one flag per voxel) or "block"
    #: (one flag per 16^3-voxel block); benchmarks/bench_transfer.py measures both.
    world_cache_cell: str = "voxel"

    def validate(self, src: str) -> None:
        _require(self.backend in ("embree", "tsdf"), src, "backend", "must be embree or tsdf")
        _require(self.world_cache_cell in ("voxel", "block"), src, "world_cache_cell", "must be voxel or block")
        _require(self.normal_offset_voxels >= 0, src, "normal_offset_voxels", "must be >= 0")
        _require(0 <= self.unoccluded_fraction <= 1, src, "unoccluded_fraction", "must be in [0, 1]")
        _require(self.cache_depth_threshold > 0, src, "cache_depth_threshold", "must be > 0 metres")


@dataclass(frozen=True)
class LightConfig:
    """SH light estimation."""

    #: maximum SH bands estimated (1..4); fewer are used when the normals cannot constrain them.
    bands: int = 4
    #: mean albedo of the real surfaces that fixes the global scale (docs/DESIGN.md section 2).
    mean_albedo: float = 0.5
    #: ridge weight per band l = 0..3 (relative to the data term's trace).
    ridge: tuple[float, float, float, float] = (1e-4, 1e-3, 1e-2, 1e-1)
    #: weight (relative to the data term's trace) of the prior that the light is dark where no
    #: observed surface can receive it (below the floor, behind the only wall in view): that
    #: unseen radiance is pulled to 0 instead of filled by the smallest coefficients' ringing,
    #: which tilts the dominant direction (core.light.dark_prior). 0 = off.
    dark_prior: float = 0.1
    #: a direction counts as unseen where its observability (the light-step matrix's response to
    #: light from it) is below this fraction of the best-observed direction's, fading to it.
    dark_coverage: float = 0.01
    #: Huber threshold for samples brighter than predicted, relative residual (0.3: near the
    #: textbook 1.345 sigma of the pipeline's residuals, about 0.26).
    huber_delta: float = 0.3
    #: Huber threshold for samples darker than predicted, relative residual (asymmetric Huber;
    #: = huber_delta is the symmetric one). Small because the 0.10 m rays miss the far field's
    #: occlusion, which only darkens: a sample well below its prediction is more likely shadowed
    #: by walls out of reach than one above it is lit by something unmodelled.
    huber_delta_dark: float = 0.05
    #: IRLS iterations per frame (reweighting passes after the first fit).
    irls_iterations: int = 3
    #: exponential forgetting factor of the history per frame (1 = never forget). The history
    #: holds about f / (1 - f) frames: a moving light is trailed by that many frames of its
    #: motion, a still one flickers less the longer the memory.
    forgetting: float = 0.8
    #: output smoothing weight (core.light.smoothing.AdaptiveSmoother) of a new estimate that
    #: stays within smoothing_near of the last output; 1 = off. The fit never sees the
    #: smoothed light.
    smoothing: float = 0.2
    #: relative SH change (Frobenius) from the last output up to which the smoothing weight
    #: applies: a still light's frame-to-frame wander stays below it.
    smoothing_near: float = 0.02
    #: relative SH change at which the weight has risen linearly to 1 (passed through): a moving
    #: or switched light is not smoothed.
    smoothing_far: float = 0.05
    #: linear-RGB values above this (any channel) are saturated: excluded, or lower bounds
    #: with use_saturated.
    saturation: float = 0.95
    #: saturated samples enter the fit as lower bounds (each clipped channel at max(observed,
    #: predicted)) instead of being dropped: a window or a sunlit wall that clips is where the
    #: light comes from.
    use_saturated: bool = True
    #: visible emitters (core.light.emitters): samples brighter than emitter_ratio times what any
    #: diffuse surface of the scene's albedos could show under the fit are kept out of it and
    #: added to the light as compact sources at their reconstructed direction.
    emitters: bool = True
    #: ... the brightness ratio over the brightest possible diffuse surface.
    emitter_ratio: float = 2.0
    #: ... samples within this distance (metres) belong to the same emitter ...
    emitter_radius: float = 0.05
    #: ... and an emitter needs at least this many samples.
    emitter_min_samples: int = 8
    #: ... when more than this share of a frame's samples are that bright, none is an emitter:
    #: the light itself changed (the sun came out) and the fit must follow it.
    emitter_max_fraction: float = 0.1
    #: per-sample weight in the light fit (n_k / m)^-cluster_balance of the sample's albedo
    #: cluster (n_k of the frame's m samples): 1 = each cluster weighs the same, 0 = each sample.
    cluster_balance: float = 1.0
    #: clusters with a smaller share of the frame's samples than this are weighted as if they had
    #: it (their vote stays in proportion to their samples).
    cluster_balance_floor: float = 0.03
    #: linear-RGB luminance below this is near-black and excluded.
    black_level: float = 0.004
    #: n·view cosine below this is grazing and excluded.
    min_view_cosine: float = 0.2
    #: number of albedo clusters (1 = single albedo, no floor cluster either).
    albedo_clusters: int = 8
    #: the floor (once the caller gives it: LightEstimator.set_floor) gets an albedo cluster of
    #: its own, whose free albedo absorbs the far-field occlusion and interreflection the 10 cm
    #: rays do not model (walls out of view cutting the floor's sky). Off: it helps with perfect
    #: geometry but costs the whole pipeline.
    floor_cluster: bool = False
    #: minimum samples: of weighted history before an estimate is trusted (else the neutral
    #: fallback, flagged), and of the frame for a new albedo cluster, a gain or a change test.
    min_samples: int = 64
    #: at most this many real samples per frame go to the estimator (an even stride over the
    #: sample list; 0 = all): 48 unknowns need thousands, not the 20k+ of a 640x480 ART4 frame.
    max_samples: int = 6000
    #: albedo clusters: chromaticity radius of a cluster centre, (r, g) chromaticity units.
    cluster_radius: float = 0.05
    #: a new albedo cluster needs at least this fraction of a frame's samples.
    cluster_min_fraction: float = 0.01
    #: world-space cells (metres) that keep their albedo cluster once settled ...
    label_cell: float = 0.02
    #: ... after this many frames seen (0 = clusters from the colour of each frame only).
    label_settle: int = 5
    #: albedo prior weight, relative to the cluster's own data term (0 = free albedo).
    albedo_prior: float = 0.05
    #: prior weight (relative to the data term) holding the albedos estimated before a detected
    #: light change (surfaces keep their albedo when the light switches; 0 = re-estimate them).
    albedo_carry: float = 20.0
    #: alternating least-squares iterations (light <-> albedo) per IRLS pass.
    als_iterations: int = 8
    #: normal spread 1 - |mean normal| below which a cluster cannot separate albedo from light.
    min_spread: float = 0.05
    #: the darkest albedo cluster at least the brightest / this, per channel (0 = no bound; off:
    #: a room with black surfaces beside white ones breaks it, docs/NOTES.md issue 31)
    albedo_ratio_max: float = 0.0
    #: camera gain: "auto" (recorded exposure when given, else estimated), "exposure", "fixed".
    gain_mode: str = "auto"
    #: estimated gain changes smaller than this (|log ratio|) are ignored (no random walk).
    gain_deadband: float = 0.01
    #: larger per-frame gain jumps (|log ratio|) are read as a light change, not exposure.
    gain_max_step: float = 0.2
    #: frames after a (re)start before the gain is estimated.
    gain_warmup: int = 3
    #: light-change detection: prediction error > change_ratio x its running level ...
    change_ratio: float = 3.0
    #: ... and > this absolute relative error (median |observed - predicted| / predicted).
    change_abs: float = 0.1
    #: frames in a row that must exceed the thresholds before the memory is reset.
    change_confirm: int = 2
    #: a band is used when the visible normals give it at least this fraction of the information
    #: of normals covering the whole sphere (mean normalised eigenvalue of its Schur block).
    band_min_info: float = 0.02

    def validate(self, src: str) -> None:
        _require(1 <= self.bands <= 4, src, "bands", f"must be in 1..4, got {self.bands}")
        _require(self.mean_albedo > 0, src, "mean_albedo", "must be > 0")
        _require(len(self.ridge) == 4 and all(r >= 0 for r in self.ridge), src, "ridge", "4 values >= 0")
        _require(self.huber_delta > 0, src, "huber_delta", "must be > 0")
        _require(self.huber_delta_dark > 0, src, "huber_delta_dark", "must be > 0")
        _require(self.irls_iterations >= 0, src, "irls_iterations", "must be >= 0")
        _require(0 < self.forgetting <= 1, src, "forgetting", "must be in (0, 1]")
        _require(0 < self.smoothing <= 1, src, "smoothing", "must be in (0, 1] (1 = off)")
        _require(self.smoothing_near >= 0, src, "smoothing_near", "must be >= 0")
        _require(self.smoothing_far > self.smoothing_near, src, "smoothing_far",
                 "must be > smoothing_near")
        _require(0 < self.saturation <= 1, src, "saturation", "must be in (0, 1]")
        _require(0 <= self.black_level < self.saturation, src, "black_level", "must be in [0, saturation)")
        _require(0 <= self.min_view_cosine < 1, src, "min_view_cosine", "must be in [0, 1)")
        _require(self.albedo_clusters >= 1, src, "albedo_clusters", "must be >= 1")
        _require(self.emitter_ratio > 1, src, "emitter_ratio", "must be > 1")
        _require(self.emitter_radius > 0, src, "emitter_radius", "must be > 0 metres")
        _require(self.emitter_min_samples >= 1, src, "emitter_min_samples", "must be >= 1")
        _require(0 < self.emitter_max_fraction <= 1, src, "emitter_max_fraction",
                 "must be in (0, 1]")
        _require(self.min_samples >= 1, src, "min_samples", "must be >= 1")
        _require(self.max_samples >= 0, src, "max_samples", "must be >= 0 (0 = all)")
        _require(self.cluster_radius > 0, src, "cluster_radius", "must be > 0")
        _require(0 <= self.cluster_min_fraction <= 1, src, "cluster_min_fraction", "must be in [0, 1]")
        _require(self.label_cell > 0, src, "label_cell", "must be > 0 metres")
        _require(self.label_settle >= 0, src, "label_settle", "must be >= 0")
        _require(self.albedo_prior >= 0, src, "albedo_prior", "must be >= 0")
        _require(self.albedo_carry >= 0, src, "albedo_carry", "must be >= 0")
        _require(0 <= self.cluster_balance <= 1, src, "cluster_balance", "must be in [0, 1]")
        _require(0 <= self.cluster_balance_floor <= 1, src, "cluster_balance_floor",
                 "must be in [0, 1]")
        _require(self.als_iterations >= 1, src, "als_iterations", "must be >= 1")
        _require(0 <= self.min_spread <= 1, src, "min_spread", "must be in [0, 1]")
        _require(self.albedo_ratio_max == 0 or self.albedo_ratio_max >= 1, src, "albedo_ratio_max",
                 "must be 0 (off) or >= 1")
        _require(
            self.gain_mode in ("auto", "exposure", "fixed"),
            src,
            "gain_mode",
            f"must be auto, exposure or fixed, got {self.gain_mode!r}",
        )
        _require(self.gain_deadband >= 0, src, "gain_deadband", "must be >= 0")
        _require(self.gain_max_step > self.gain_deadband, src, "gain_max_step", "must be > gain_deadband")
        _require(self.gain_warmup >= 0, src, "gain_warmup", "must be >= 0")
        _require(self.change_ratio > 1, src, "change_ratio", "must be > 1")
        _require(self.change_abs > 0, src, "change_abs", "must be > 0")
        _require(self.change_confirm >= 1, src, "change_confirm", "must be >= 1")
        _require(self.band_min_info >= 0, src, "band_min_info", "must be >= 0")
        _require(self.dark_prior >= 0, src, "dark_prior", "must be >= 0")
        _require(0 < self.dark_coverage < 1, src, "dark_coverage", "must be in (0, 1)")


@dataclass(frozen=True)
class RenderConfig:
    """Deferred differential renderer."""

    #: MSAA samples for virtual edges (0 or 1 = off).
    msaa: int = 4
    #: exposure multiplier applied before sRGB encoding (1 = none).
    exposure: float = 1.0
    #: joint-bilateral upsampling depth sigma, metres.
    upsample_depth_sigma: float = 0.02
    #: joint-bilateral upsampling normal sigma (1 - cos).
    upsample_normal_sigma: float = 0.2
    #: Blinn-Phong specular strength multiplier for virtual materials.
    specular_scale: float = 1.0

    def validate(self, src: str) -> None:
        _require(self.msaa in (0, 1, 2, 4, 8, 16), src, "msaa", "must be 0, 1, 2, 4, 8 or 16")
        _require(self.exposure > 0, src, "exposure", "must be > 0")
        _require(self.upsample_depth_sigma > 0, src, "upsample_depth_sigma", "must be > 0 metres")
        _require(self.upsample_normal_sigma > 0, src, "upsample_normal_sigma", "must be > 0")
        _require(self.specular_scale >= 0, src, "specular_scale", "must be >= 0")


@dataclass(frozen=True)
class Config:
    """Whole-system configuration."""

    #: name of the method preset in `METHODS`.
    method: str = "ART4"
    #: name of the frame schedule in `SCHEDULES`: which stages run on which frame.
    schedule: str = "every-frame"
    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    light: LightConfig = field(default_factory=LightConfig)
    render: RenderConfig = field(default_factory=RenderConfig)

    def validate(self, src: str) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if hasattr(v, "validate"):
                v.validate(f"{src} [{f.name}]")

    @property
    def method_config(self) -> MethodConfig:
        return get_method(self.method)


def _require(ok: bool, src: str, key: str, why: str) -> None:
    if not ok:
        raise ConfigError(f"{src}: key '{key}' {why}")


def _type_ok(tp: Any, v: Any) -> tuple[bool, Any]:
    """Check a TOML value against a field type; returns (ok, converted)."""
    origin = typing.get_origin(tp)
    if tp is bool:
        return isinstance(v, bool), v
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool), v
    if tp is float:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return ok, float(v) if ok else v
    if tp is str:
        return isinstance(v, str), v
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(v, (list, tuple)) or len(v) != len(args):
            return False, v
        out = []
        for a, x in zip(args, v):
            ok, c = _type_ok(a, x)
            if not ok:
                return False, v
            out.append(c)
        return True, tuple(out)
    if origin in (typing.Union, types.UnionType):
        for a in typing.get_args(tp):
            if a is type(None) and v is None:
                return True, v
            ok, c = _type_ok(a, v)
            if ok:
                return True, c
        return False, v
    return True, v


def _build(cls, data: dict, base, src: str, prefix: str = ""):
    """Overlay `data` (a TOML table) on the dataclass instance `base`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: key '{prefix.rstrip('.')}' must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kw = {}
    for k, v in data.items():
        key = prefix + k
        if k not in names:
            raise ConfigError(f"{src}: unknown key '{key}' (known: {', '.join(sorted(names))})")
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            kw[k] = _build(tp, v, getattr(base, k), src, key + ".")
            continue
        ok, conv = _type_ok(tp, v)
        if not ok:
            tname = getattr(tp, "__name__", str(tp))
            raise ConfigError(f"{src}: key '{key}' must be {tname}, got {type(v).__name__} {v!r}")
        kw[k] = conv
    return dataclasses.replace(base, **kw)


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (a TOML config is UTF-8 text)") from None
    except OSError as e:  # a folder, no permission, ...
        raise ConfigError(f"{path}: cannot read config file ({e.strerror})") from None


def load_method(path: str | Path) -> MethodConfig:
    """Load one method preset TOML (keys of MethodConfig; `name` defaults to the file stem)."""
    path = Path(path)
    data = _read_toml(path)
    data.setdefault("name", path.stem)
    m = _build(MethodConfig, data, MethodConfig(), str(path))
    m.validate(str(path))
    return m


def _load_registry() -> dict[str, MethodConfig]:
    reg = {}
    for p in sorted((CONFIG_DIR / "methods").glob("*.toml")):
        m = load_method(p)
        reg[m.name] = m
    return reg


METHODS: dict[str, MethodConfig] = _load_registry()
PRESET_ORDER = ("RM", "REG4", "REG8", "ART1", "ART4", "ART8")


def _lookup(registry: dict, name, kind: str):
    """`registry[name]` with the name matched case-insensitively; a ConfigError listing the known names."""
    for k, v in registry.items():
        if k.lower() == str(name).lower():
            return v
    raise ConfigError(f"unknown {kind} {name!r}; known: {', '.join(registry)}")


def get_method(name: str | MethodConfig) -> MethodConfig:
    """The preset named `name` (case-insensitive), or `name` itself when already a MethodConfig."""
    return name if isinstance(name, MethodConfig) else _lookup(METHODS, name, "method preset")


@dataclass(frozen=True)
class Schedule:
    """Which stages of the frame loop run on which frame (app.pipeline).

    Tracking, the model raycast (the tracking target and the real geometry the renderer needs), the
    virtual G-buffer and the compositing run on every frame. Fusion, the radiance-transfer sampler
    and the light estimator run on frame f when f mod `period` is in their slots; on other frames
    the sampler's last result is reprojected to the current pose (RadianceTransferSampler.reuse)
    and the last light is kept. Slots spread the heavy stages over frames so that no frame runs them
    all. The sampler also runs when the virtual scene changed, when the camera moved more than
    `move_m` metres or `move_deg` degrees since it last ran, and whenever it has no result yet.
    Fusion runs on every one of the first `warmup` frames: tracking against a model made of one
    or two frames loses centimetres that later fusion does not give back. The visibility mesh is
    extracted (after every `reconstruction.mesh_every` fused frames) only on its slots' frames, one without
    another slow stage where the schedule has one. With `raycast` slots the model raycast after a
    fusion waits for the next of them (the last raycast carried to the pose meanwhile, with
    `reconstruction.carry_raycast`, at most MAX_DEFERRED_FUSIONS fusions behind); without, it
    runs on the first frame after each fusion.
    """

    name: str
    period: int = 1
    integrate: tuple[int, ...] = (0,)
    rt: tuple[int, ...] = (0,)
    light: tuple[int, ...] = (0,)
    mesh: tuple[int, ...] = (0,)
    raycast: tuple[int, ...] | None = None
    move_m: float = math.inf
    move_deg: float = math.inf
    warmup: int = 10

    def runs(self, stage: str, frame: int) -> bool:
        """Whether `stage` (integrate, rt, light, mesh, raycast) is due on frame number `frame` by
        its slot (the raycast on every frame without slots; fusion and the raycast on each of the
        first `warmup` frames)."""
        if stage in ("integrate", "raycast") and frame < self.warmup:
            return True
        slots = getattr(self, stage)
        return True if slots is None else frame % self.period in slots


#: the named schedules; "every-frame" is the reference loop (every stage on every frame).
SCHEDULES: dict[str, Schedule] = {
    s.name: s for s in (
        Schedule("every-frame"),
        # rt + light on even frames, fusion on odd ones
        Schedule("alternate", period=2, integrate=(1,), rt=(0,), light=(0,), mesh=(1,), move_m=0.10,
                 move_deg=10.0),
        # one slow stage per frame: fusion, sampler, light with the model raycast (+ the mesh when due)
        Schedule("stagger3", period=3, integrate=(0,), rt=(1,), light=(2,), mesh=(2,), raycast=(2,),
                 move_m=0.10, move_deg=10.0),
        # fusion and the mesh (when due) on two frames in six, the sampler and the light on one each,
        # the model raycast two frames after each fusion
        Schedule("stagger6", period=6, integrate=(0, 3), rt=(1,), light=(4,), mesh=(2, 5), raycast=(2, 5),
                 move_m=0.15, move_deg=15.0),
    )
}


def get_schedule(name: str | Schedule) -> Schedule:
    """The schedule named `name` (case-insensitive), or `name` itself when already a Schedule."""
    return name if isinstance(name, Schedule) else _lookup(SCHEDULES, name, "schedule")


def register_method(m: MethodConfig) -> None:
    m.validate(f"method {m.name}")
    METHODS[m.name] = m


def parse_overrides(items: list[str], src: str = "command line") -> dict:
    """`["light.bands=3", "method=RM"]` -> nested dict of TOML-typed values."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"{src}: override {it!r} must be key=value")
        k, v = it.split("=", 1)
        try:
            val = tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError:
            val = v  # bare string
        d = out
        parts = k.strip().split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = val
    return out


def load_config(
    user_file: str | Path | None = None,
    overrides: dict | None = None,
    defaults_file: str | Path | None = None,
) -> Config:
    """Defaults file, then the user file, then command-line overrides (a nested dict)."""
    defaults_file = Path(defaults_file) if defaults_file else CONFIG_DIR / "default.toml"
    cfg = Config()
    layers = [(str(defaults_file), _read_toml(defaults_file))]
    if user_file:
        layers.append((str(user_file), _read_toml(Path(user_file))))
    if overrides:
        layers.append(("command line", overrides))
    for src, data in layers:
        cfg = _build(Config, data, cfg, src)
        cfg.validate(src)
        try:  # checked per layer so the error names the file that set it
            name = get_method(cfg.method).name
        except ConfigError as e:
            raise ConfigError(f"{src}: key 'method' {e}") from None
        if name != cfg.method:  # "rm" -> "RM": outputs name the preset as the registry does
            cfg = dataclasses.replace(cfg, method=name)
        try:
            sched = get_schedule(cfg.schedule).name
        except ConfigError as e:
            raise ConfigError(f"{src}: key 'schedule' {e}") from None
        if sched != cfg.schedule:
            cfg = dataclasses.replace(cfg, schedule=sched)
    return cfg
