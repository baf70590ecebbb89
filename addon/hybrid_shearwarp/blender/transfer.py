"""A Volume object's settings (``object.hybrid_shearwarp.volume``) as a ``TransferFunction``."""

from __future__ import annotations

from typing import Any

from ..core import presets
from ..core.scene import TransferFunction
from .errors import SceneError
from .volume_material import material_transfer
from .volumes import VolumeFacts, volume_facts_of

# Presets defined in absolute units (Hounsfield, 8-bit density) ignore the grid's value range.
_ABSOLUTE_PRESETS = {
    "CT_BONE": TransferFunction.ct_bone,
    "CT_SOFT_TISSUE": TransferFunction.ct_soft_tissue,
    "CT_SKIN": TransferFunction.ct_skin,
    "VOLPACK_BRAIN": TransferFunction.volpack_brain,
}


def transfer_from_settings(settings: Any, facts: VolumeFacts, object_name: str,
                           warnings: list[str] | None = None) -> TransferFunction:
    """``settings`` is a ``HybridShearWarpVolumeSettings``; ``facts`` what the rendered grid and its object give
    (the From Material preset adds its notes to ``warnings``)."""
    try:
        transfer = _preset_transfer(settings, facts, object_name, warnings if warnings is not None else [])
        if settings.opacity_scale != 1.0:
            transfer = presets.scale_opacity(transfer, settings.opacity_scale)
        if settings.use_gradient_opacity:
            transfer = presets.with_gradient_ramp(transfer, settings.gradient_low, settings.gradient_high)
    except ValueError as exc:
        raise SceneError(f"Volume object '{object_name}': invalid transfer function: {exc}") from None
    return transfer


def _preset_transfer(settings: Any, facts: VolumeFacts, object_name: str, warnings: list[str]) -> TransferFunction:
    """The chosen preset before opacity scaling and the gradient override."""
    preset, value_range = settings.transfer_preset, facts.value_range
    if preset == "MATERIAL":
        return material_transfer(facts.material, facts.grid_name, facts.grid_names, value_range, facts.unit_length,
                                 object_name, warnings)
    if preset == "FIT":
        return TransferFunction.fit(*value_range)
    if preset == "MR":
        return TransferFunction.mr(*value_range)
    if preset == "WINDOW_LEVEL":
        return presets.window_level(settings.window_width, settings.window_level)
    if preset == "CUSTOM":
        return _custom_points(settings, object_name)
    return _ABSOLUTE_PRESETS[preset]()


def _custom_points(settings: Any, object_name: str) -> TransferFunction:
    if not len(settings.points):
        raise SceneError(
            f"Volume object '{object_name}': the Custom Points transfer function has no points; add points or"
            " copy them from a preset"
        )
    # Points are kept in the order the user typed them; the transfer function needs increasing values. The sort is
    # by value alone (and stable), so that two points at one value make the step the user typed.
    points = sorted(((p.value, *p.color, p.alpha) for p in settings.points), key=lambda point: point[0])
    return TransferFunction(points)


def copy_preset_to_points(settings: Any, facts: VolumeFacts, object_name: str) -> None:
    """Replace the editable points with the current preset's and switch to Custom Points, so that a preset can
    be edited. A preset's gradient ramp carries over into the gradient-opacity settings."""
    try:
        transfer = _preset_transfer(settings, facts, object_name, [])
    except ValueError as exc:
        raise SceneError(f"Volume object '{object_name}': invalid transfer function: {exc}") from None
    settings.points.clear()
    for value, r, g, b, alpha in transfer.points:
        point = settings.points.add()
        point.value, point.color, point.alpha = value, (r, g, b), alpha
    settings.active_point_index = 0
    if transfer.gradient_opacity:
        settings.use_gradient_opacity = True
        settings.gradient_low, settings.gradient_high = _ramp_ends(transfer.gradient_opacity)
    settings.transfer_preset = "CUSTOM"


def _ramp_ends(ramp: tuple[tuple[float, float], ...]) -> tuple[float, float]:
    """Where a rising gradient ramp leaves its minimum and reaches its maximum."""
    factors = [f for _, f in ramp]
    top = max(factors)
    first_top = next(i for i, f in enumerate(factors) if f == top)
    last_bottom = max((i for i in range(first_top) if factors[i] == min(factors)), default=first_top)
    low, high = ramp[last_bottom][0], ramp[first_top][0]
    return low, high if high > low else low + 1.0


def add_point(settings: Any) -> None:
    """Insert a point after the active one, halfway to the next (or one gap beyond the last point)."""
    points, index = settings.points, settings.active_point_index
    if not len(points):
        points.add()
        settings.active_point_index = 0
        return
    index = min(index, len(points) - 1)
    active = points[index]
    if index + 1 < len(points):
        value = (active.value + points[index + 1].value) / 2
    else:
        gap = active.value - points[index - 1].value if index > 0 else 1.0
        value = active.value + gap
    point = points.add()
    point.value, point.color, point.alpha = value, tuple(active.color), active.alpha
    points.move(len(points) - 1, index + 1)
    settings.active_point_index = index + 1


def remove_point(settings: Any) -> None:
    points, index = settings.points, settings.active_point_index
    if index < len(points):
        points.remove(index)
        settings.active_point_index = max(0, min(index, len(points) - 1))


def copy_object_preset_to_points(depsgraph: Any, obj: Any) -> None:
    """``copy_preset_to_points`` for the volume ``obj`` renders, with its grid's value range."""
    settings = obj.hybrid_shearwarp.volume
    copy_preset_to_points(settings, volume_facts_of(depsgraph, obj), obj.name)
