"""Hybrid shear-warp rendering: volumes and translucent polygons composited through a zlist-buffer.

Importing the package never needs ``bpy``; ``register()`` / ``unregister()`` load the Blender layer lazily.
"""

from __future__ import annotations

from .core.io import load_volume
from .core.render import (
    DEPTH_NONE,
    RenderCancelled,
    RenderPasses,
    render,
    render_passes,
    render_reference,
    render_reference_with_depth,
    render_with_depth,
)
from .core.scene import Camera, CuttingPlane, Light, Material, Mesh, Scene, Texture, TransferFunction, Volume

__all__ = [
    "DEPTH_NONE", "Camera", "CuttingPlane", "Light", "Material", "Mesh", "RenderCancelled", "RenderPasses", "Scene",
    "Texture", "TransferFunction", "Volume", "load_volume", "register", "render", "render_passes", "render_reference",
    "render_reference_with_depth", "render_with_depth", "unregister",
]


def register() -> None:
    from .blender import registration

    registration.register()


def unregister() -> None:
    from .blender import registration

    registration.unregister()
