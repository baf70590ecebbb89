"""Blender images -> the renderer's texels: linear straight RGBA float32, row 0 at the top.

Byte images hold their colour space's encoding (``image.pixels`` reads the bytes / 255): sRGB-based spaces are
decoded to linear, linear and Non-Color ones kept; float images are linear already. The alpha is kept only where
the material reads it (else 1, as Blender's Base Color ignores it); premultiplied images are made straight. An
image without pixels (its file missing) reads as Blender's missing-texture magenta, with a warning.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.imageio import srgb_to_linear
from ..core.scene import Mesh

MISSING = np.array([[[1.0, 0.0, 1.0, 1.0]]], np.float32)  # what Blender renders for an image it cannot load


# Byte images hold k / 255: decoding them is a lookup (np.power took 0.6 s of a 2k image).
_SRGB_BYTES = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


def image_texels(image: Any, alpha: bool, warnings: list[str]) -> np.ndarray:
    width, height = image.size
    channels = image.channels
    if width == 0 or height == 0 or channels not in (1, 2, 3, 4):
        warnings.append(f"Image '{image.name}' has no pixels (is its file missing?): rendered magenta, as Blender "
                        "does")
        return MISSING
    step = -(-max(width, height) // Mesh.MAX_TEXTURE_SIDE)
    if step > 1:
        warnings.append(f"Image '{image.name}' ({width}x{height}) is larger than the renderer's textures "
                        f"({Mesh.MAX_TEXTURE_SIDE} per side): every {step}th texel is used")
    pixels = np.empty(width * height * channels, np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(height, width, channels)
    # Whole-array passes over one contiguous RGBA buffer (strided channel views made a 2k image take 0.6 s).
    if channels == 4:
        rgba = pixels
    else:
        rgba = np.empty((height, width, 4), np.float32)
        rgba[..., :3] = pixels[..., :1] if channels < 3 else pixels[..., :3]
        rgba[..., 3] = pixels[..., -1] if channels == 2 else 1.0
    has_alpha = channels in (2, 4) and image.alpha_mode != "NONE" and alpha
    if image.is_float:
        np.nan_to_num(rgba, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    elif "srgb" in image.colorspace_settings.name.lower():
        opacity = rgba[..., 3].copy()
        rgba = _SRGB_BYTES[(rgba * 255 + 0.5).astype(np.uint8)]
        rgba[..., 3] = opacity
    if has_alpha:
        np.clip(rgba[..., 3], 0.0, 1.0, out=rgba[..., 3])
        if image.alpha_mode == "PREMUL":
            np.divide(rgba[..., :3], rgba[..., 3:], out=rgba[..., :3], where=rgba[..., 3:] > 0)
    else:
        rgba[..., 3] = 1.0
    np.maximum(rgba, 0.0, out=rgba)
    return np.ascontiguousarray(rgba[::-step, ::step])  # row 0 at the top
