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


def image_texels(image: Any, alpha: bool, warnings: list[str]) -> np.ndarray:
    width, height = image.size
    channels = image.channels
    if width == 0 or height == 0 or channels not in (1, 2, 3, 4):
        warnings.append(f"Image '{image.name}' has no pixels (is its file missing?): rendered magenta, as Blender "
                        "does")
        return MISSING
    pixels = np.empty(width * height * channels, np.float32)
    image.pixels.foreach_get(pixels)
    pixels = np.nan_to_num(pixels.reshape(height, width, channels)[::-1], nan=0.0, posinf=0.0, neginf=0.0)
    rgb = np.repeat(pixels[..., :1], 3, axis=2) if channels < 3 else pixels[..., :3]
    opacity = pixels[..., channels - 1:] if channels in (2, 4) else np.ones((height, width, 1), np.float32)
    opacity = np.clip(opacity, 0.0, 1.0)
    if channels in (2, 4) and image.alpha_mode == "PREMUL":
        rgb = np.where(opacity > 0, rgb / np.maximum(opacity, 1e-12), 0.0)
    if not image.is_float and "srgb" in image.colorspace_settings.name.lower():
        rgb = srgb_to_linear(rgb)
    if not alpha or image.alpha_mode == "NONE":
        opacity = np.ones_like(opacity)
    texels = np.concatenate([np.maximum(rgb, 0.0), opacity], axis=2).astype(np.float32)
    step = -(-max(width, height) // Mesh.MAX_TEXTURE_SIDE)
    if step > 1:
        warnings.append(f"Image '{image.name}' ({width}x{height}) is larger than the renderer's textures "
                        f"({Mesh.MAX_TEXTURE_SIDE} per side): every {step}th texel is used")
        texels = texels[::step, ::step]
    return np.ascontiguousarray(texels)
