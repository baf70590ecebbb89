"""Transfer-function builders on top of the presets of ``TransferFunction``: CT window/level, opacity scaling
and a gradient-magnitude ramp. Pure numpy; the Blender settings map onto these one to one."""

from __future__ import annotations

from .scene import TransferFunction


def window_level(window: float, level: float, opacity: float = 0.5) -> TransferFunction:
    """A grey ramp over the CT display window ``[level - window / 2, level + window / 2]``: transparent black
    below it, white with ``opacity`` above it, as a radiologist's window maps Hounsfield units to grey."""
    if not window > 0:
        raise ValueError(f"the CT window width must be positive, got {window}")
    low, high = level - window / 2, level + window / 2
    return TransferFunction([(low, 0.0, 0.0, 0.0, 0.0), (high, 1.0, 1.0, 1.0, opacity)])


def scale_opacity(transfer: TransferFunction, factor: float) -> TransferFunction:
    """The same colours with every point's alpha multiplied by ``factor`` (clamped to 1)."""
    if not factor >= 0:
        raise ValueError(f"the opacity factor must be >= 0, got {factor}")
    points = [(v, r, g, b, min(1.0, a * factor)) for v, r, g, b, a in transfer.points]
    return TransferFunction(points, transfer.gradient_opacity, transfer.unit_length)


def with_gradient_ramp(transfer: TransferFunction, low: float, high: float) -> TransferFunction:
    """Replace the gradient opacity with a ramp from 0 at magnitude ``low`` to 1 at ``high`` (value units per
    voxel step), which keeps boundaries and hides homogeneous regions."""
    if not high > low:
        raise ValueError(f"the gradient ramp needs low < high, got {low:.6g} and {high:.6g}")
    return TransferFunction(transfer.points, [(low, 0.0), (high, 1.0)], transfer.unit_length)
