"""The frame loop: read -> track -> integrate -> raycast -> G-buffer -> sample -> estimate -> render.

`Pipeline.step` is the whole per-frame pipeline in one short function; everything else lives in
the stages (core.reconstruction.reconstruction, core.transfer.sampler, core.light.estimator,
app.render) and in app.placement (the floor and where the scene goes). Usable as a library from
a user's own loop (see README, "Use it from your own code").
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from app.placement import Placement
from app.render import Renderer, create_context
from core.config import Config, MethodConfig, Schedule, get_method, get_schedule
from core.frames import SRGB8_TO_LINEAR, Intrinsics, RGBDFrame
from core.geometry import rotation_angle
from core.light.estimator import LightEstimator
from core.reconstruction.reconstruction import Reconstruction
from core.scene.mesh import VirtualScene, raycast_virtual_buffers
from core.scene.spec import SceneSpec
from core.threads import single_thread_blas
from core.transfer.sampler import RadianceTransferSampler, VirtualBuffers

_SRGB_LUT = SRGB8_TO_LINEAR  # per-sample colour conversion without a full linear image

STAGES = ("read", "track", "integrate", "raycast", "gbuffer", "rt", "light", "render", "total")
#: the stages a schedule runs on some frames only (core.config.Schedule)
SCHEDULED = ("integrate", "rt", "light")


@dataclass
class FrameResult:
    """What one frame produced. Images (H, W, 3) uint8 sRGB; ms per stage."""

    index: int
    timestamp: float
    state: str
    world_from_camera: np.ndarray
    light: object
    transfer: object
    camera_image: np.ndarray
    ar_image: np.ndarray | None
    virtual_mask: np.ndarray
    maps: object = None
    ms: dict = field(default_factory=dict)
    #: the scheduled stages that ran on this frame (of SCHEDULED, in order; "mesh" after
    #: "integrate" when the visibility mesh was refreshed)
    ran: tuple = ()
    #: how many frames old the model, the transfer and the light this frame used are (0 = made now;
    #: -1 = none yet)
    ages: dict = field(default_factory=dict)
    #: the tracker's diagnostics (core.reconstruction TrackResult.info: the failed check's
    #: "reason" / "first_try" of a lost or recovered frame) and the placement's state
    #: (app.placement: "looking for the floor", "placed", ...).
    info: dict = field(default_factory=dict)
    floor_state: str = ""


def light_sample_indices(transfer, virtual_mask: np.ndarray, cap: int) -> np.ndarray:
    """Indices into the transfer result of the samples the light estimator sees: real surface
    points not covered by virtual content, at most one per spacing x spacing image tile (the
    adaptive presets add dense samples around virtual objects; kept, they would make the light
    estimate one of the floor around the object), at most `cap` (0 = all) by an even stride
    (which keeps their spatial spread). virtual_mask : (H, W) bool. Returns (K,) int64."""
    real = np.flatnonzero(~transfer.is_virtual)
    px = transfer.pixels[real]
    idx = real[~virtual_mask[px[:, 1], px[:, 0]]]
    n = int(transfer.spacing)
    if n > 1 and len(idx):
        p = transfer.pixels[idx].astype(np.int64)
        tile = (p[:, 1] // n) * (int(p[:, 0].max()) // n + 1) + p[:, 0] // n
        _, first = np.unique(tile, return_index=True)
        idx = idx[np.sort(first)]
    if cap and len(idx) > cap:
        idx = idx[np.linspace(0, len(idx) - 1, cap).astype(np.int64)]
    return idx


class _Timer:
    def __init__(self):
        self.ms: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t0) * 1e3


class Pipeline:
    """Probeless AR for one camera stream.

    cfg : the whole configuration (method preset by name in cfg.method)
    intrinsics : of the colour image (depth registered to it)
    scene : virtual objects with world poses, or a SceneSpec placed on the floor once found,
        or None (no virtual objects: light estimation only)
    poses : "track" (odometry) or "recording" (use frame.world_from_camera)
    render : build the GL renderer (False: light estimation only, virtual buffers by raycasting)
    """

    def __init__(self, cfg: Config, intrinsics: Intrinsics, scene: VirtualScene | SceneSpec | None = None,
                 poses: str = "track", render: bool = True, ctx=None):
        if poses not in ("track", "recording"):
            raise ValueError(f"poses must be 'track' or 'recording', got {poses!r}")
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.poses = poses
        self.method = cfg.method_config
        self.recon = Reconstruction(cfg.reconstruction, intrinsics)
        self.sampler = RadianceTransferSampler(self.method, cfg.visibility, cfg.reconstruction.voxel_size)
        self.estimator = LightEstimator(cfg.light)
        self.scene_spec = scene if isinstance(scene, SceneSpec) else None
        self._given_scene = scene if isinstance(scene, VirtualScene) else None
        self.placement = Placement(self.scene_spec, intrinsics)
        self.gravity_up = None  # up from the sensor's IMU, world (3,), None without one
        self.renderer = None
        if render:
            self.ctx = ctx or create_context(headless=True)
            self.renderer = Renderer(self.ctx, intrinsics.width, intrinsics.height, cfg.render)
            self.renderer.upsample_region = True  # the AR image only needs the affected region
        self._pending_method: MethodConfig | None = None
        self.schedule: Schedule = get_schedule(cfg.schedule)
        self.frame_count = 0
        self._forget_results()

    # ---------------------------------------------------------------- the loop
    def step(self, frame: RGBDFrame) -> FrameResult:
        """Run the pipeline on one frame: tracking, raycast, G-buffer and render always; fusion,
        the sampler and the light estimator when the schedule says so (`FrameResult.ran`), the
        sampler's last result reprojected to this pose and the last light kept otherwise. numpy's
        BLAS runs one thread meanwhile (core.threads)."""
        with single_thread_blas():
            return self._step(frame)

    def _step(self, frame: RGBDFrame) -> FrameResult:
        t = _Timer()
        t0 = time.perf_counter()
        self._apply_pending_method()
        fc = self.frame_count
        pose = frame.world_from_camera if self.poses == "recording" else None
        fuse = self.schedule.runs("integrate", fc)
        version = self.recon.mesh_version
        refresh = self.schedule.runs("mesh", fc)
        tr = self.recon.process(frame, pose=pose, integrate=fuse, mesh=refresh,  # track, integrate, raycast
                                raycast=self.schedule.runs("raycast", fc))
        t.ms.update({k: tr.ms.get(k, 0.0) for k in ("track", "integrate", "raycast", "mesh")})
        ran = ["integrate"] if self.recon.last_integrated == self.recon.frames - 1 else []
        self._gravity(frame, tr)
        self._place_scene(tr)
        with t("gbuffer"):
            vbuf = self._virtual_buffers(tr)
        with t("rt"):
            if self._rt_due(fc, tr):
                transfer = self.sampler.process(
                    fc, self.intrinsics, tr.world_from_camera, tr.maps, vbuf,
                    self.recon.mesh(refresh), self._visible_objects(), tsdf=None)
                self._transfer, self._transfer_pose, self._transfer_frame = transfer, tr.world_from_camera, fc
                ran.append("rt")
            else:
                transfer = self.sampler.reuse(self.intrinsics, tr.world_from_camera, tr.maps, vbuf,
                                              self._transfer)
        if self.recon.mesh_version != version:
            ran.insert(1 if ran[:1] == ["integrate"] else 0, "mesh")
        with t("light"):
            if self._light is None or self.schedule.runs("light", fc):
                self._light = self._estimate(frame, tr, transfer, vbuf)
                self._light_frame = fc
                ran.append("light")
        light = self._light
        ar = None
        if self.renderer is not None:
            with t("render"):
                ar = self.renderer.render(frame.color, self._gbuffer, transfer, light, tr.maps)
        t.ms["total"] = (time.perf_counter() - t0) * 1e3
        self.frame_count += 1
        last_fused = self.recon.last_integrated
        ages = {"model": self.recon.frames - 1 - last_fused if last_fused >= 0 else -1,
                "transfer": fc - self._transfer_frame, "light": fc - self._light_frame}
        return FrameResult(frame.index, frame.timestamp, tr.state, tr.world_from_camera, light,
                           transfer, frame.color, ar, vbuf.mask, tr.maps, t.ms, ran=tuple(ran), ages=ages,
                           info=tr.info, floor_state=self.floor_state)

    def _rt_due(self, fc: int, tr) -> bool:
        """Whether the sampler runs on this frame: by its slot, without a result to reuse, when the
        placed scene changed, or when the camera moved past the schedule's thresholds since."""
        sig = self._scene_signature()
        changed = sig != self._scene_sig
        self._scene_sig = sig
        if self._transfer is None or changed or self.schedule.runs("rt", fc):
            return True
        step = np.linalg.inv(self._transfer_pose) @ tr.world_from_camera
        return bool(np.linalg.norm(step[:3, 3]) > self.schedule.move_m
                    or np.degrees(rotation_angle(step[:3, :3])) > self.schedule.move_deg)

    def _scene_signature(self) -> tuple:
        """What the sampler's virtual scene depends on: the visible objects and their poses."""
        return tuple((id(o), np.asarray(getattr(o, "world_from_object", np.eye(4))).tobytes())
                     for o in self._visible_objects())

    def _forget_results(self) -> None:
        """No transfer and no light to reuse (a new sampler, a reset)."""
        self._transfer = self._transfer_pose = self._light = None
        self._transfer_frame = self._light_frame = -1
        self._scene_sig = None

    # ---------------------------------------------------------------- stages
    def _visible_objects(self):
        """The placed scene's visible objects ([] before placement); app/commands/play.py reads
        it too."""
        return self.scene.visible_objects() if self.scene is not None else []

    def _virtual_buffers(self, tr):
        """The virtual content seen from this frame's pose: the GL G-buffer (kept in `_gbuffer` for
        render()), or without a renderer the meshes' primary raycast. Returns VirtualBuffers."""
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.renderer is not None:  # GL G-buffer (render() needs its latest gbuffer())
            self._gbuffer = self.renderer.gbuffer(self.scene or VirtualScene([]), self.intrinsics,
                                                  tr.world_from_camera, tr.maps.depth)
            return self._gbuffer.to_virtual_buffers()
        self._gbuffer = None
        if not self._visible_objects():
            return VirtualBuffers(np.zeros((h, w), np.float32), np.zeros((h, w, 3), np.float32),
                                  np.zeros((h, w), bool))
        d, n, m, mid = raycast_virtual_buffers(self.scene, self.intrinsics, tr.world_from_camera,
                                               tr.maps.depth)
        return VirtualBuffers(d, n, m, mid)

    def _estimate(self, frame, tr, transfer, vbuf):
        """The light estimate from this frame's real samples (`light_sample_indices`), the floor
        handed over once it is found."""
        if self.estimator.use_floor and not self.estimator.has_floor and tr.state != "lost":
            self._light_floor(tr)
        idx = light_sample_indices(transfer, vbuf.mask, self.cfg.light.max_samples)
        x, y = transfer.pixels[idx, 0], transfer.pixels[idx, 1]
        colour = _SRGB_LUT[frame.color[y, x]]
        hint = tr.maps.colors[y, x] if getattr(tr.maps, "colors", None) is not None else None
        return self.estimator.update(
            self.frame_count, colour, transfer.T_real[idx], transfer.points[idx],
            transfer.normals[idx], tr.world_from_camera[:3, 3], exposure=frame.exposure,
            cluster_hint=hint, lost=tr.state == "lost")

    def _light_floor(self, tr):
        """Give the estimator the floor (an albedo cluster of its own, `light.floor_cluster`) once
        app.placement.Placement has a confident one."""
        if self.scene_spec is None:  # no scene to place: the floor is looked for for the light only
            self.placement.step(tr.maps, tr.world_from_camera, self.frame_count)
        floor = self.placement.confident_floor
        if floor is not None:
            self.estimator.set_floor(floor.normal, floor.offset)

    def _gravity(self, frame, tr):
        """The sensor's gravity (frame.gravity, camera axes) as the world's up (`gravity_up`,
        (3,) unit, world): the floor's up hint (app.placement) and the env-map exports' default
        up. Frames without gravity leave it as it was."""
        if frame.gravity is None or tr.state == "lost":
            return
        g = tr.world_from_camera[:3, :3] @ np.asarray(frame.gravity, np.float64)
        self.gravity_up = -g / np.linalg.norm(g)
        self.placement.up_hint = self.gravity_up

    def _place_scene(self, tr):
        """Put the scene spec's pieces on the floor once a floor is confident, and again when a
        better one is confirmed before the user moved a piece (`.floor`, `.scene`,
        `floor_state`)."""
        if self.scene_spec is None or tr.state == "lost" or self.placement.settled:
            return
        self.placement.step(tr.maps, tr.world_from_camera, self.frame_count)

    @property
    def scene(self) -> VirtualScene | None:
        """The virtual content: the scene given with its poses, else the one placed from the scene
        spec (app.placement.Placement.scene; None until a floor is confident)."""
        return self.placement.scene if self.scene_spec is not None else self._given_scene

    @property
    def floor(self):
        """The floor the placed scene stands on (app.placement.Placement.floor), None before and
        for a scene given with its poses."""
        return self.placement.floor

    @property
    def floor_state(self) -> str:
        """"looking for the floor", "placed" or "floor found, no spot in view" (app.placement);
        "placed" for a scene given with its poses."""
        if self.scene_spec is None:
            return "placed" if self.scene is not None else self.placement.tracker.state
        return self.placement.state

    def piece_moved(self) -> None:
        """The user moved or rotated a piece: the scene is no longer placed again automatically."""
        self.placement.moved = True

    # ---------------------------------------------------------------- control
    def set_method(self, method: str | MethodConfig) -> None:
        """Switch the method preset; takes effect at the next frame."""
        self._pending_method = get_method(method)

    def _apply_pending_method(self):
        if self._pending_method is None:
            return
        self.method = self._pending_method
        self._pending_method = None
        self.sampler = RadianceTransferSampler(self.method, self.cfg.visibility,
                                               self.cfg.reconstruction.voxel_size)
        self._forget_results()

    def reset(self) -> None:
        """Forget the reconstruction, caches and light history (the scene stays)."""
        self.recon.reset()
        self.sampler = RadianceTransferSampler(self.method, self.cfg.visibility,
                                               self.cfg.reconstruction.voxel_size)
        self._forget_results()
        self.estimator = LightEstimator(self.cfg.light)
        self.placement.reset()
        self.frame_count = 0

    def close(self) -> None:
        if self.renderer is not None and hasattr(self.renderer, "release"):
            self.renderer.release()
