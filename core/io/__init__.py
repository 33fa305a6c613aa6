"""Frames in and out: recorded sessions in the native, TUM RGB-D and Open3D/Redwood layouts
(`recordings`, with the native writer), `recorder.record` (any frame source to disk), and live sensors
behind the same frame-source interface (`sensors`: OpenNI2, Luxonis OAK, RealSense).
"""

from core.io.recordings import (
    FrameSource,
    RecordingWarning,
    RecordingWriter,
    open_recording,
)

__all__ = ["FrameSource", "RecordingWarning", "RecordingWriter", "open_recording"]
