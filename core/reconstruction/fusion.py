"""The TSDF volume: an Open3D VoxelBlockGrid (attrs tsdf, weight, colour) that frames are fused
into, with carving and a weight cap so that scene changes show, plus its frustum queries, mesh,
memory and numpy view.

Data form: frames at full resolution, depth (H, W) float32 metres (0 = invalid) and colour
(H, W, 3) float32 linear; poses world_from_camera (4, 4) float64; block keys (K, 3) int32 block
coordinates (world position / (block_resolution * voxel_size)).

Open3D 0.20 workarounds here:
- `integrate` rounds the projected voxel position down to a pixel (floor, not round), which
  biases tilted surfaces; the intrinsics handed to it have the principal point shifted by
  INTEGRATE_PIXEL_SHIFT so that floor(u + 0.5) = round(u).
- `integrate` visits only the blocks it is given, so geometry that disappears would stay for
  ever: allocated blocks seen in front of the observed depth are fused as free space too
  (carving), and with the weight cap a removed object vanishes within a few frames.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from core.config import ReconstructionConfig
from core.frames import Intrinsics
from core.geometry import rotate
from core.reconstruction.device import k_tensor
from core.reconstruction.kernels import cap_weights, unique_keys
from core.reconstruction.tsdf import TSDFView

#: mesh extraction keeps voxels with weight above this (Open3D's test is "weight > threshold"):
#: 0.5 = observed at least once.
MESH_WEIGHT_THRESHOLD = 0.5
#: half-pixel shift of the principal point handed to Open3D's integrate (see the module docstring).
INTEGRATE_PIXEL_SHIFT = 0.5


class TSDFVolume:
    """The fused model of the room (see the module docstring). `vbg` is the VoxelBlockGrid,
    `trunc` the truncation distance in metres, `blocks_full` whether a frame found no room for
    new blocks (then it is fused only into the blocks that exist)."""

    def __init__(self, cfg: ReconstructionConfig, intrinsics: Intrinsics, device: o3c.Device):
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.device = device
        self.trunc = cfg.trunc_voxels * cfg.voxel_size
        self._K_full = k_tensor(intrinsics)
        self._K_int = k_tensor(intrinsics, INTEGRATE_PIXEL_SHIFT)
        self.reset()

    def reset(self) -> None:
        """An empty grid of `cfg.block_count` blocks."""
        c = self.cfg
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            ["tsdf", "weight", "color"],
            [o3c.float32, o3c.float32, o3c.float32],
            [[1], [1], [3]],
            c.voxel_size,
            c.block_resolution,
            c.block_count,
            self.device,
        )
        self.blocks_full = False

    def blocks(self) -> int:
        """Allocated blocks."""
        return int(self.vbg.hashmap().size())

    def integrate(self, depth: np.ndarray, color: np.ndarray, world_from_camera: np.ndarray) -> dict:
        """Fuse one full-resolution frame at `world_from_camera` into the blocks it sees, the
        blocks carved in front of it, capping their weight at `cfg.weight_cap`. -> info
        (frustum_blocks, and blocks_full / carve_blocks when they apply)."""
        extr = o3c.Tensor(np.linalg.inv(world_from_camera), o3c.float64)
        di = o3d.t.geometry.Image(o3c.Tensor(depth).to(self.device))
        ci = o3d.t.geometry.Image(o3c.Tensor(color).to(self.device))
        tv = self.cfg.trunc_voxels
        bc = self.vbg.compute_unique_block_coordinates(di, self._K_full, extr, 1.0, self.cfg.depth_max, tv)
        hm = self.vbg.hashmap()
        info = {"frustum_blocks": int(bc.shape[0])}
        if bc.shape[0] == 0:
            return info
        _, found = hm.find(bc)
        n_new = int(bc.shape[0] - found.to(o3c.int64).sum().item())
        if hm.size() + n_new > self.cfg.block_count:
            # memory bound: fuse only into blocks that exist
            bc = bc[found]
            self.blocks_full = True
            info["blocks_full"] = True
            if bc.shape[0] == 0:
                return info
        carve = self.carve_blocks(depth, world_from_camera)
        if len(carve):
            # existing blocks in front of the observed surface: fused as free space, so that
            # removed or moved geometry fades (with the weight cap) instead of staying forever
            allk = np.concatenate([bc.cpu().numpy().astype(np.int32), carve], axis=0)
            bc = o3c.Tensor(unique_keys(allk)).to(self.device)
            info["carve_blocks"] = int(len(carve))
        self.vbg.integrate(bc, di, ci, self._K_int, self._K_int, extr, 1.0, self.cfg.depth_max, tv)
        # weight cap on the blocks touched by this frame (the only ones whose weight grew)
        buf, _ = self.vbg.hashmap().find(bc)
        w = self.vbg.attribute("weight")
        cap = float(self.cfg.weight_cap)
        if self.device.get_type() == o3c.Device.DeviceType.CPU:
            # in place on the shared buffer (compiled; numpy's gather/scatter and Open3D's
            # IndexSet are far slower, docs/NOTES.md)
            cap_weights(w.numpy().reshape(w.shape[0], -1), buf.numpy(), cap)
        else:
            w2 = w.reshape((w.shape[0], -1))  # a view of the same buffer
            idx = buf.to(o3c.int64)
            w2[idx] = w2[idx].clip(0.0, cap)
        return info

    def frustum_keys(self, world_from_camera: np.ndarray) -> o3c.Tensor:
        """Allocated block keys (K, 3) int32 whose bounding sphere meets the view frustum between
        depth_min and depth_max: the raycast's range map is built from these only (cost grows
        with the blocks handed over, not with the map)."""
        hm = self.vbg.hashmap()
        keys_t = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)]
        keys = keys_t.cpu().numpy()
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        rad = 0.87 * bs
        centres = (keys.astype(np.float32) + 0.5) * np.float32(bs)
        cam_from_world = np.linalg.inv(world_from_camera)
        pc = rotate(centres, cam_from_world[:3, :3]) + cam_from_world[:3, 3].astype(np.float32)
        z = pc[:, 2]
        intr = self.intrinsics
        ok = (z > self.cfg.depth_min - rad) & (z < self.cfg.depth_max + rad)
        zs = np.maximum(z, self.cfg.depth_min * 0.5)
        mu = rad * intr.fx / zs
        mv = rad * intr.fy / zs
        u = pc[:, 0] / zs * intr.fx + intr.cx
        v = pc[:, 1] / zs * intr.fy + intr.cy
        ok &= (u > -0.5 - mu) & (u < intr.width - 0.5 + mu) & (v > -0.5 - mv) & (v < intr.height - 0.5 + mv)
        near = z <= self.cfg.depth_min + rad  # blocks around the camera: keep (projection unstable)
        ok |= near & (np.abs(pc[:, 0]) < 2 * rad + z * intr.width / intr.fx) & (np.abs(pc[:, 1]) < 2 * rad + z * intr.height / intr.fy) & (z > -rad)
        return o3c.Tensor(np.ascontiguousarray(keys[ok])).to(self.device)

    def carve_blocks(self, depth: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
        """(K, 3) int32 keys of allocated blocks whose centre is seen in front of the observed
        depth (more than the truncation plus half a block diagonal): free space now."""
        hm = self.vbg.hashmap()
        if hm.size() == 0:
            return np.zeros((0, 3), np.int32)
        keys = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)].cpu().numpy()
        bs = self.cfg.block_resolution * self.cfg.voxel_size
        centres = (keys.astype(np.float32) + 0.5) * np.float32(bs)
        cam_from_world = np.linalg.inv(world_from_camera)
        pc = rotate(centres, cam_from_world[:3, :3]) + cam_from_world[:3, 3].astype(np.float32)
        z = pc[:, 2]
        intr = self.intrinsics
        ok = z > self.cfg.depth_min
        zs = np.where(ok, z, 1.0)
        u = np.round(pc[:, 0] / zs * intr.fx + intr.cx).astype(np.int64)
        v = np.round(pc[:, 1] / zs * intr.fy + intr.cy).astype(np.int64)
        ok &= (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        d = np.zeros_like(z)
        d[ok] = depth[v[ok], u[ok]]
        margin = self.trunc + 0.87 * bs
        ok &= (d > 0) & (z < d - margin)
        return keys[ok].astype(np.int32)

    def extract_mesh(self) -> o3d.t.geometry.TriangleMesh:
        """Triangle mesh (world) of the voxels observed at least once (MESH_WEIGHT_THRESHOLD);
        an empty mesh when no block is allocated."""
        if self.vbg.hashmap().size() == 0:
            return o3d.t.geometry.TriangleMesh(self.device)
        return self.vbg.extract_triangle_mesh(MESH_WEIGHT_THRESHOLD)

    def tsdf_view(self, with_color: bool = False) -> TSDFView:
        """Numpy snapshot of the TSDF blocks (re-fetch after every integrate)."""
        return TSDFView.from_voxel_block_grid(self.vbg, self.cfg.voxel_size, self.trunc, with_color)

    def memory_bytes(self) -> int:
        """Bytes held by the voxel grid: value buffers (allocated for block_count blocks up front)
        plus keys; bounded by `block_count` whatever the scene."""
        hm = self.vbg.hashmap()
        total = hm.key_tensor().num_elements() * 4
        for a in ("tsdf", "weight", "color"):
            t = self.vbg.attribute(a)
            total += t.num_elements() * t.dtype.byte_size()
        return int(total)
