"""Writing rendered images to files (PNG/JPEG as 8-bit sRGB, EXR/TIFF as linear float) with OpenImageIO, and the
sRGB transfer function both ways (also for decoding textures)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    c = np.clip(linear, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse: 8- and 16-bit images hold sRGB-encoded colour."""
    c = np.clip(encoded, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4))


def decode_srgb_levels(levels: np.ndarray) -> np.ndarray:
    """8- or 16-bit sRGB-encoded values (uint8 or uint16) as linear float32: a lookup in a table of every level
    (np.power over a 2k byte image took a second)."""
    return _srgb_table(np.iinfo(levels.dtype).max + 1)[levels]


@functools.cache
def _srgb_table(levels: int) -> np.ndarray:
    return srgb_to_linear(np.arange(levels) / (levels - 1.0)).astype(np.float32)


def save_image(path: str | Path, image: np.ndarray, background: Sequence[float] | None = None) -> Path:
    """Saves a premultiplied linear RGBA render. With ``background`` (linear RGB) the image is composited over
    it and saved opaque; otherwise alpha is kept (straight alpha for 8-bit formats)."""
    import OpenImageIO as oiio

    path = Path(path)
    if image.ndim != 3 or image.shape[2] != 4:
        raise ValueError(f"expected an (height, width, 4) RGBA image, got shape {image.shape}")
    rgba = np.asarray(image, dtype=np.float32)
    if background is not None:
        bg = np.asarray(background, dtype=np.float32).reshape(1, 1, 3)
        rgba = np.concatenate([rgba[..., :3] + bg * (1 - rgba[..., 3:4]), np.ones_like(rgba[..., 3:4])], axis=2)
    floating = path.suffix.lower() in (".exr", ".tif", ".tiff", ".hdr")
    if floating:
        pixels, fmt = rgba, "float"
    else:
        alpha = rgba[..., 3:4]
        straight = np.where(alpha > 0, rgba[..., :3] / np.maximum(alpha, 1e-12), 0.0)
        pixels = np.concatenate([linear_to_srgb(straight), np.clip(alpha, 0, 1)], axis=2)
        pixels, fmt = np.round(pixels * 255).astype(np.uint8), "uint8"
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise ValueError(f"cannot write image {path}: {oiio.geterror()}")
    spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, fmt)
    if not out.open(str(path), spec) or not out.write_image(pixels) or not out.close():
        raise ValueError(f"cannot write image {path}: {out.geterror()}")
    return path
