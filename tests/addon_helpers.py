"""Helpers for the add-on tests: pixels out of Blender images and files, and renders through the engine."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import bpy
import numpy as np
import OpenImageIO as oiio

IMAGE_NAME = "Hybrid Shear-Warp"


def image_pixels(name: str = IMAGE_NAME) -> np.ndarray:
    """An image datablock's float pixels as (height, width, 4), row 0 = top."""
    image = bpy.data.images[name]
    width, height = image.size
    pixels = np.empty(width * height * 4, np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(height, width, 4)[::-1]


def file_pixels(path: str | Path) -> np.ndarray:
    """A saved image's pixels as float (height, width, channels), row 0 = top."""
    return oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)


def render_still(scene: Any, path: Path, file_format: str = "OPEN_EXR") -> Path:
    """``bpy.ops.render.render(write_still=True)`` to ``path`` (linear EXR by default; give the extension)."""
    scene.render.image_settings.file_format = file_format
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return path
