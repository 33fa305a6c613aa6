"""Radiance transfer (paper sections 3.1-3.3): for the sample points of a frame, how light from
each SH direction reaches them, with visibility rays into the reconstruction (T_real) and into
the reconstruction plus the virtual objects (T_full).

Steps: adaptive image-space sample selection (`selection`), interleaved visibility subsets and
ray tests (`visibility`), image-aligned and world-space visibility caches (`caches`), all driven
by `RadianceTransferSampler` (`sampler`).
"""

from core.transfer.sampler import RadianceTransferSampler, TransferResult, VirtualBuffers

__all__ = ["RadianceTransferSampler", "TransferResult", "VirtualBuffers"]
