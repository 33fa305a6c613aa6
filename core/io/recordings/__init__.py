"""Recorded RGB-D sessions: one frame-source interface over the native, TUM RGB-D and Open3D/Redwood
layouts, and the crash-safe writer of the native layout (recordings/README.md is the format).

`source` (FrameSource, RecordingWarning), `images` (decoding image files, decode_depth), `files`
(FileRecording, the reader shared by the layouts), `lines` (the layouts' text files), `poses`
(TUM pose lines, ground truth at frame times), one reader per layout (`native`, `tum`, `redwood`),
`writer` (RecordingWriter) and `layouts` (detect_format, open_recording).

Frames: color (H, W, 3) uint8 sRGB, depth (H, W) float32 metres with 0 = invalid, timestamp in
seconds as recorded; depth scale is in raw units per metre (metres = raw / depth_scale).
"""

from core.io.recordings.files import FileRecording
from core.io.recordings.images import DEPTH_SATURATED, decode_depth
from core.io.recordings.layouts import detect_format, open_recording
from core.io.recordings.native import read_light_json, read_native
from core.io.recordings.poses import pose_to_tum, poses_at, read_tum_trajectory, tum_to_poses
from core.io.recordings.redwood import read_open3d_log, read_redwood
from core.io.recordings.source import FrameSource, RecordingWarning
from core.io.recordings.tum import pair_by_timestamp, read_tum
from core.io.recordings.writer import RecordingWriter

__all__ = [
    "DEPTH_SATURATED",
    "FileRecording",
    "FrameSource",
    "RecordingWarning",
    "RecordingWriter",
    "decode_depth",
    "detect_format",
    "open_recording",
    "pair_by_timestamp",
    "pose_to_tum",
    "poses_at",
    "read_light_json",
    "read_native",
    "read_open3d_log",
    "read_redwood",
    "read_tum",
    "read_tum_trajectory",
    "tum_to_poses",
]
