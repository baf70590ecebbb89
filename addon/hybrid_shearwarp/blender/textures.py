"""Blender images -> the renderer's textures, as an Image Texture node hands them to a material.

What ``image.pixels`` holds: byte images their colour space's encoding, straight (Blender un-premultiplies them on
load); float images scene-linear colour premultiplied by alpha, unless the alpha is channel-packed or ignored
("NONE"), or the colour space holds data. Byte encodings are decoded with the sRGB curve except in linear, ACES
scene and data spaces (log and HDR encodings are decoded so too, with a warning). The node's Color output is the
straight colour where its Alpha output feeds the material, else the colour premultiplied by alpha (the transparent
parts of a logo on Base Color render black, as in Blender; channel-packed and data images keep their colour); the
renderer's opacity is the image's alpha only where it feeds the material's Alpha. An image without pixels (its
file missing) reads as Blender's missing-texture magenta, with a warning; one larger than the renderer's textures
is strided, with a warning.
"""

from __future__ import annotations

import numpy as np

from ..core.imageio import decode_srgb_levels
from ..core.scene import Texture
from .materials import ImageTexture

MISSING = np.array([[[1.0, 0.0, 1.0, 1.0]]], np.float32)  # what Blender renders for an image it cannot load
_LINEAR_SPACES = ("ACEScg", "ACES2065-1", "scene_linear")
_NOT_SRGB_ENCODINGS = ("Log", "ACEScc", "PQ", "HLG")


def make_texture(source: ImageTexture, warnings: list[str], decoded: dict[int, tuple[np.ndarray, bool]]) -> Texture:
    """The renderer's texture for an Image Texture node (see the module's notes). ``decoded``, kept by the caller
    across nodes, holds each image's texels once (keyed by its pointer): an image several nodes use with different
    settings is read, converted and warned about once."""
    if source.key not in decoded:
        decoded[source.key] = _texels(source, warnings)
    texels, raw = decoded[source.key]
    if source.alpha:
        alpha = "opacity"
    elif source.alpha_linked or raw:
        alpha = "ignore"
    else:
        alpha = "premultiply"
    return Texture(texels, extension=source.extension, interpolation=source.interpolation, alpha=alpha,
                   name=source.image.name)


def _texels(source: ImageTexture, warnings: list[str]) -> tuple[np.ndarray, bool]:
    """Straight linear texels, row 0 at the top, and whether the image's colour goes out as it is whatever its
    alpha (channel-packed and data images)."""
    image = source.image
    width, height = image.size
    channels = image.channels
    if width == 0 or height == 0 or channels not in (1, 2, 3, 4):
        warnings.append(f"Image '{image.name}' has no pixels (is its file missing?): rendered magenta, as Blender "
                        "does")
        return MISSING, True
    step = -(-max(width, height) // Texture.MAX_SIDE)
    if step > 1:
        warnings.append(f"Image '{image.name}' ({width}x{height}) is larger than the renderer's textures "
                        f"({Texture.MAX_SIDE} per side): one texel in {step} is used along each axis")
    pixels = np.empty(width * height * channels, np.float32)
    image.pixels.foreach_get(pixels)
    # Row 0 at the top, and strided before the per-texel passes below (they would give the same texels after).
    pixels = pixels.reshape(height, width, channels)[::-step, ::step]
    # Whole-array passes over one contiguous RGBA buffer (strided channel views made a 2k image take 0.6 s).
    if channels == 4:
        rgba = np.ascontiguousarray(pixels)
    else:
        rgba = np.empty(pixels.shape[:2] + (4,), np.float32)
        rgba[..., :3] = pixels[..., :1] if channels < 3 else pixels[..., :3]
        rgba[..., 3] = pixels[..., -1] if channels == 2 else 1.0
    space = image.colorspace_settings
    data = space.is_data
    if image.is_float:
        np.nan_to_num(rgba, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    elif not data and not space.name.startswith("Linear") and space.name not in _LINEAR_SPACES:
        if any(encoding in space.name for encoding in _NOT_SRGB_ENCODINGS):
            warnings.append(f"Image '{image.name}': its {space.name} encoding is decoded as sRGB")
        opacity = rgba[..., 3].copy()
        rgba = decode_srgb_levels((rgba * 255 + 0.5).astype(np.uint8))  # byte images hold k / 255
        rgba[..., 3] = opacity
    np.clip(rgba, 0.0, None, out=rgba)
    np.clip(rgba[..., 3], 0.0, 1.0, out=rgba[..., 3])
    mode = image.alpha_mode if channels in (2, 4) else "NONE"
    if mode == "NONE":
        rgba[..., 3] = 1.0
    raw = data or mode == "CHANNEL_PACKED"
    if image.is_float and mode in ("STRAIGHT", "PREMUL") and not data:  # held premultiplied: made straight
        colour, opacity = rgba[..., :3], rgba[..., 3:]
        np.divide(colour, opacity, out=colour, where=opacity > 1e-6)
        colour[np.broadcast_to(opacity <= 1e-6, colour.shape)] = 0.0
        np.minimum(colour, np.finfo(np.float32).max, out=colour)
    return rgba, raw
