"""What an evaluation covers: `EvalSpec` (sequences, albedos, methods, frames, size), its `--quick`
form `QUICK`, the sequence lists, and the paper's own numbers to report beside ours (ms, dot
products). Plain constants and one frozen dataclass; no arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

from core.config import PRESET_ORDER

#: bump when what a run stores or how a metric is computed changes (invalidates the cache).
EVAL_VERSION = 1
PAPER_SEQUENCES = ("static", "light-move", "cam-move", "both-move", "dynamic")
EXTRA_SEQUENCES = ("handheld", "light-switch", "emitter")
DEFAULT_SEQUENCES = PAPER_SEQUENCES + EXTRA_SEQUENCES
ALBEDOS = ("uniform", "varied")
#: the default evaluation's albedo: the paper's protocol (one albedo); both albedos double the time.
DEFAULT_ALBEDOS = ("uniform",)
#: camera still / moving, for Table 1 (light-switch, handheld and emitter are reported per sequence
#: only).
STATIC_CAMERA = ("static", "light-move")
MOVING_CAMERA = ("cam-move", "both-move", "dynamic")
#: the virtual scene of every run (`eval_scene()`: a box on the synthetic room's real table).
EVAL_SCENE = "eval-box-v1"
#: FLIP costs ~0.6 s per 640x480 frame on this machine: it runs on this many evenly spaced frames
#: per run (the frame-level mean is stable long before 100 frames on smooth sequences).
FLIP_FRAMES = 5
SEED = 0
#: `probeless eval`: a frame running longer than this is stuck (a 640x480 RM frame takes ~2-5 s
#: here); the process exits with a traceback and a rerun resumes from the cache, s.
WATCHDOG_S = 600.0

#: the paper's Figure 5 (GeForce 780, 640x480): radiance transfer + light estimation, ms.
PAPER_MS = {"RM": 203.5, "REG4": 88.9, "REG8": 83.4, "ART1": 117.1, "ART4": 85.3, "ART8": 79.8}
#: the paper's Table 1: dominant-direction dot product (static camera, moving camera).
PAPER_DOT = {"RM": (0.949, 0.962), "ART4": (0.948, 0.956)}


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation covers."""

    sequences: tuple[str, ...] = DEFAULT_SEQUENCES
    albedos: tuple[str, ...] = DEFAULT_ALBEDOS
    methods: tuple[str, ...] = PRESET_ORDER
    #: frames per sequence.
    frames: int = 100
    #: image size (width, height), pixels.
    size: tuple[int, int] = (640, 480)
    #: run the `auto` preset too.
    auto: bool = True
    #: frame-time budget of `auto`, ms (None: geometric mean of the front's fastest and slowest).
    budget_ms: float | None = None
    flip_frames: int = FLIP_FRAMES
    seed: int = SEED


#: `--quick`: three short, small sequences, one albedo, all six presets (+ auto). 192x144, not
#: 160x120: the reconstruction raycasts at half resolution with Open3D's range map 8x coarser,
#: and 72 / 8 = 9 rows is whole where 60 / 8 is not (Open3D's ray_cast can hang then).
QUICK = EvalSpec(
    sequences=("static", "cam-move", "light-switch"),
    albedos=("uniform",),
    frames=8,
    size=(192, 144),
    flip_frames=2,
)
