"""The crash-safe writer of the native layout (recordings/README.md): colour as 8-bit sRGB PNG,
depth as uint16 PNG (metres x depth_scale), poses to groundtruth.txt, SH lights to light.json,
one line per frame in frames.txt.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from core.frames import FrameError, Intrinsics, RGBDFrame, sanitize_depth
from core.io.recordings.images import DEPTH_SATURATED
from core.io.recordings.poses import pose_to_tum

NATIVE_FORMAT = "probeless-native"
NATIVE_VERSION = 1
LIGHT_CONVENTION = (
    "real orthonormal SH, no Condon-Shortley phase, index i = l(l+1)+m, 4 bands (16 coefficients), "
    "linear RGB radiance arriving from direction w (w points towards the light), world frame "
    "(docs/DESIGN.md section 2)"
)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, data: bytes, durable: bool = True) -> None:
    """Write `data` under a temporary name in the same folder, fsync, then rename over `path`."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


class RecordingWriter:
    """Write a native recording, crash-safe (recordings/README.md).

    Per frame: colour and depth PNGs are written under temporary names and renamed into place,
    then the pose is appended to groundtruth.txt and the light rewritten into light.json (temp +
    rename), and only then the frame's line is appended to frames.txt and fsynced. A frame listed
    in frames.txt is therefore whole; a writer killed at any point leaves a recording readable up
    to its last listed frame.

    frames.txt is always flushed and fsynced per frame. `durable=True` also fsyncs every image and
    the folders before the index line (survives power loss, not only a killed process; writing
    is then slower: docs/NOTES.md).

    Frames are numbered 0, 1, 2, ... in write order (the frame's own `index` is not used).
    Depth is stored as uint16 = round(depth_m * depth_scale); 0 = invalid; depths that do not fit
    (> 65534 units) are stored as 0 (invalid) and counted in `self.clipped`.
    """

    def __init__(
        self,
        path: str | Path,
        intrinsics: Intrinsics,
        depth_scale: float = 1000.0,
        sensor: str = "unknown",
        meta: dict | None = None,
        durable: bool = False,
    ) -> None:
        self.path = Path(path)
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"depth_scale must be > 0 units per metre, got {depth_scale}")
        self.intrinsics = intrinsics.validate(f"RecordingWriter({self.path})")
        self.depth_scale = float(depth_scale)
        self.durable = durable
        if (self.path / "frames.txt").exists():
            raise FileExistsError(f"{self.path}: already holds a recording (frames.txt exists)")
        (self.path / "color").mkdir(parents=True, exist_ok=True)
        (self.path / "depth").mkdir(parents=True, exist_ok=True)
        m = {
            "format": NATIVE_FORMAT,
            "version": NATIVE_VERSION,
            "intrinsics": self.intrinsics.to_open3d_json(),
            "depth_scale": self.depth_scale,
            "sensor": sensor,
            "color_encoding": "png, 8-bit sRGB",
            "depth_encoding": "png, uint16, metres = value / depth_scale, 0 and 65535 = invalid",
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        for k, v in (meta or {}).items():
            if k in m:
                raise ValueError(f"meta key {k!r} is reserved by the native format")
            m[k] = v
        self.meta = m
        _atomic_write(self.path / "meta.json", (json.dumps(m, indent=2) + "\n").encode(), durable)
        self._index = open(self.path / "frames.txt", "a", encoding="utf-8")
        self._gt = None
        self._grav = None
        self._light: list[str] = []  # '"index":[[r,g,b],...]' per frame with a light
        self._light_head = (
            '{"convention":' + json.dumps(LIGHT_CONVENTION) + ',"frame":"world","frames":{'
        )
        self.count = 0
        self.clipped = 0
        self._last_t: float | None = None
        self._closed = False

    def write(self, frame: RGBDFrame) -> int:
        """Append `frame`; returns its index in the recording."""
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        K = self.intrinsics
        if frame.color.shape != (K.height, K.width, 3) or frame.color.dtype != np.uint8:
            raise FrameError(
                f"{self.path}: frame {frame.index}: colour must be ({K.height}, {K.width}, 3) uint8, "
                f"got {frame.color.shape} {frame.color.dtype}"
            )
        if frame.depth.shape != (K.height, K.width):
            raise FrameError(
                f"{self.path}: frame {frame.index}: depth must be ({K.height}, {K.width}), got {frame.depth.shape}"
            )
        t = float(frame.timestamp)
        if not np.isfinite(t):
            raise FrameError(f"{self.path}: frame {frame.index}: timestamp {t} is not finite")
        if self._last_t is not None and t <= self._last_t:
            raise FrameError(
                f"{self.path}: frame {frame.index}: timestamp {t!r} does not increase (previous {self._last_t!r})"
            )
        i = self.count
        stem = f"{i:06d}"
        fast = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # 2x faster than 3, ~2 % larger on camera images
        ok, color_png = cv2.imencode(".png", cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR), fast)
        d = sanitize_depth(frame.depth) * np.float32(self.depth_scale)
        too_far = d > DEPTH_SATURATED - 1
        self.clipped += int(too_far.sum())
        d[too_far] = 0.0
        ok2, depth_png = cv2.imencode(".png", np.round(d).astype(np.uint16), fast)
        if not (ok and ok2):
            raise FrameError(f"{self.path}: frame {i}: PNG encoding failed")
        _atomic_write(self.path / "color" / f"{stem}.png", color_png.tobytes(), self.durable)
        _atomic_write(self.path / "depth" / f"{stem}.png", depth_png.tobytes(), self.durable)
        if frame.world_from_camera is not None:
            T = np.asarray(frame.world_from_camera, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise FrameError(
                    f"{self.path}: frame {frame.index}: pose must be a finite (4, 4) matrix"
                )
            if self._gt is None:
                self._gt = open(self.path / "groundtruth.txt", "a", encoding="utf-8")
                self._gt.write("# timestamp tx ty tz qx qy qz qw (world_from_camera)\n")
            self._gt.write(" ".join(repr(float(v)) for v in (t, *pose_to_tum(T))) + "\n")
            self._gt.flush()
            if self.durable:
                os.fsync(self._gt.fileno())
        if frame.light is not None:
            L = np.asarray(frame.light, dtype=np.float64)
            if L.shape != (16, 3) or not np.all(np.isfinite(L)):
                raise FrameError(f"{self.path}: frame {frame.index}: light must be finite (16, 3)")
            self._light.append(f'"{i}":' + json.dumps([[float(c) for c in row] for row in L]))
            doc = self._light_head + ",".join(self._light) + "}}"
            _atomic_write(
                self.path / "light.json",
                doc.encode(),
                self.durable,
            )
        if self.durable:
            _fsync_dir(self.path / "color")
            _fsync_dir(self.path / "depth")
        if frame.gravity is not None:  # before the frame's line: a listed frame is whole
            if self._grav is None:
                self._grav = open(self.path / "gravity.txt", "a", encoding="utf-8")
                self._grav.write("# index gx gy gz (m/s^2, colour camera axes, pointing down)\n")
            g = np.asarray(frame.gravity, dtype=np.float64)
            self._grav.write(f"{i} " + " ".join(repr(float(v)) for v in g) + "\n")
            self._grav.flush()
            if self.durable:
                os.fsync(self._grav.fileno())
        line = f"{i} {t!r}"
        if frame.exposure is not None:
            line += f" {float(frame.exposure)!r}"
        self._index.write(line + "\n")
        self._index.flush()
        os.fsync(self._index.fileno())
        self._last_t = t
        self.count += 1
        return i

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._index.close()
        if self._gt is not None:
            self._gt.close()
        if self._grav is not None:
            self._grav.close()
        if self.durable:
            _fsync_dir(self.path)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
