"""Flat colours from Blender materials and worlds.

The renderer takes one straight RGBA colour per triangle, lit or unlit. From a material's surface shader:
Principled BSDF -> Base Color and Alpha (Transmission Weight makes it translucent, keeping ``GLASS_OPACITY``
so glass stays visible); Diffuse BSDF -> Color; Glass BSDF -> Color at ``GLASS_OPACITY``; Transparent BSDF ->
invisible; Emission -> Color x Strength, unlit. A socket counts when it is unlinked or fed by an RGB or Value
node; a colour socket fed by a Color Attribute node takes that attribute's colour corner by corner (painted or
imported vertex colours); anything else (textures, mixes, groups) falls back to the viewport colour
(``diffuse_color``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

DEFAULT_SURFACE = (0.8, 0.8, 0.8, 1.0)  # what Blender renders for a face without a material
GLASS_OPACITY = 0.1
_OUTPUT_TARGETS = ("ALL", "CYCLES", "EEVEE")


@dataclass(frozen=True)
class SurfaceColor:
    rgba: tuple[float, float, float, float]
    lit: bool = True
    # The colour attribute whose RGB, times ``rgba``'s, colours each corner ("": the mesh's default one, as a
    # Color Attribute node with no name reads); None: the flat colour alone.
    attribute: str | None = None


def surface_color(material: Any) -> SurfaceColor:
    if material is None:
        return SurfaceColor(DEFAULT_SURFACE)
    viewport = tuple(material.diffuse_color)
    shader = _surface_shader(material)
    kind = shader.bl_idname if shader is not None else ""
    if kind == "ShaderNodeBsdfPrincipled":
        rgb, attribute = _colour(shader.inputs["Base Color"], viewport)
        alpha = _constant(shader.inputs["Alpha"])
        alpha = viewport[3] if alpha is None else alpha[0]
        transmission = (_constant(shader.inputs["Transmission Weight"]) or (0.0,))[0]
        opacity = alpha * (1.0 - transmission * (1.0 - GLASS_OPACITY))
        return SurfaceColor(_rgba(rgb, opacity), attribute=attribute)
    if kind == "ShaderNodeBsdfDiffuse":
        rgb, attribute = _colour(shader.inputs["Color"], viewport)
        return SurfaceColor(_rgba(rgb, viewport[3]), attribute=attribute)
    if kind == "ShaderNodeBsdfGlass":
        rgb, attribute = _colour(shader.inputs["Color"], viewport)
        return SurfaceColor(_rgba(rgb, GLASS_OPACITY), attribute=attribute)
    if kind == "ShaderNodeBsdfTransparent":
        return SurfaceColor(_rgba(viewport, 0.0))
    if kind == "ShaderNodeEmission":
        rgb, attribute = _colour(shader.inputs["Color"], viewport)
        strength = (_constant(shader.inputs["Strength"]) or (1.0,))[0]
        return SurfaceColor(_rgba([max(0.0, c * strength) for c in rgb[:3]], 1.0), lit=False, attribute=attribute)
    return SurfaceColor(_rgba(viewport, viewport[3]))


def world_color(world: Any) -> tuple[float, float, float]:
    """The world's uniform background colour: a Background shader's Color x Strength, else ``world.color``."""
    if world is None:
        return (0.0, 0.0, 0.0)
    fallback = tuple(world.color)
    shader = _surface_shader(world)
    if shader is None or shader.bl_idname != "ShaderNodeBackground":
        return fallback
    rgb = _constant(shader.inputs["Color"]) or fallback
    strength = (_constant(shader.inputs["Strength"]) or (1.0,))[0]
    r, g, b = (max(0.0, c * strength) for c in rgb[:3])
    return (r, g, b)


def _surface_shader(owner: Any) -> Any:
    tree = owner.node_tree
    if tree is None:
        return None
    for target in _OUTPUT_TARGETS:
        output = tree.get_output_node(target)
        if output is not None:
            break
    else:
        return None
    surface = output.inputs.get("Surface")
    return _source_node(surface) if surface is not None else None


def _source_node(socket: Any) -> Any:
    """The node feeding ``socket``, looking through reroutes; None when unlinked or muted."""
    while socket.is_linked:
        link = socket.links[0]
        if link.is_muted:
            return None
        node = link.from_node
        if node.bl_idname != "NodeReroute":
            return node
        socket = node.inputs[0]
    return None


def _constant(socket: Any) -> tuple[float, ...] | None:
    """The socket's value when it is constant: unlinked, or fed by an RGB or Value node."""
    if not socket.is_linked:
        value = socket.default_value
        return tuple(value) if hasattr(value, "__len__") else (float(value),)
    node = _source_node(socket)
    if node is not None and node.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue"):
        value = node.outputs[0].default_value
        return tuple(value) if hasattr(value, "__len__") else (float(value),) * 3
    return None


def _colour(socket: Any, viewport: tuple[float, ...]) -> tuple[tuple[float, ...], str | None]:
    """A colour socket's constant colour, or white and the name of the colour attribute feeding it."""
    node = _source_node(socket)
    if node is not None and node.bl_idname == "ShaderNodeVertexColor":
        return (1.0, 1.0, 1.0), node.layer_name
    return _constant(socket) or viewport, None


def _rgba(rgb: tuple[float, ...] | list[float], alpha: float) -> tuple[float, float, float, float]:
    r, g, b = (max(0.0, float(c)) for c in rgb[:3])
    return (r, g, b, min(1.0, max(0.0, float(alpha))))
