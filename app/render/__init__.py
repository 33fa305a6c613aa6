"""GL rendering (moderngl): contexts, shader preprocessing, programs, the deferred differential
renderer (its passes, GL resources, mesh copies and affected region), its numpy reference and
image/video outputs. `core` never imports this package."""

from app.render.context import RenderContextError, create_context
from app.render.renderer import GBuffer, Renderer, projection_matrix

__all__ = ["GBuffer", "RenderContextError", "Renderer", "create_context", "projection_matrix"]
