"""Synthetic RGB-D sequences with exact ground truth (`probeless synth`): a procedural room and
camera paths (`room`), its true light (`light`), an independent renderer (`render`), and the
sequences, their disk cache and the truth queries other stages test against (`sequences`).
"""

from core.synth.sequences import ALBEDOS, SEQUENCES, ensure_sequence, generate

__all__ = ["ALBEDOS", "SEQUENCES", "ensure_sequence", "generate"]
