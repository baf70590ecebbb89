"""Flat colours from Blender materials and worlds.

The renderer takes one straight RGBA colour per triangle, lit or unlit, and light it emits. From a material's
surface shader: Principled BSDF -> Base Color and Alpha (Transmission Weight makes it translucent, keeping
``GLASS_OPACITY`` so glass stays visible; Emission Color x Strength added, where both are constant); Diffuse BSDF ->
Color; Glass BSDF -> Color at ``GLASS_OPACITY``; Transparent BSDF -> invisible; Emission -> Color x Strength, unlit.
A socket counts when it is unlinked or fed by an RGB or Value node; a colour socket fed by a Color Attribute node
takes that attribute's colour corner by corner (painted or imported vertex colours), and one fed by an Image Texture
node's Color takes that image (see ``textures``) at the UV map its Vector reads (unlinked or from Texture
Coordinate's UV: the mesh's active render UV map; from a UV Map node: that map; anything else between, such as a
Mapping node, is read as unlinked and reported), with the node's extension and interpolation (Cubic and Smart read
as Linear); Principled Alpha fed by the same node's Alpha takes the image's alpha. A material with a Volume shader
and no Surface shader (a smoke or fog domain) is invisible, as in Blender, and reported: meshes render as surfaces
only. Anything else (procedural textures, mixes, groups) falls back to the viewport colour (``diffuse_color``).

The highlight follows the shader too (``finish``): Principled Roughness r sets the Blinn-Phong shininess 1.25 / r^4
(20 at Blender's default 0.5, the renderer's default; clamped to 1..256) and Specular IOR Level s the specular
coefficient 0.5 s (0.25 at the default 0.5, the renderer's); Glass BSDF its Roughness the same way; a Diffuse BSDF
has none. Principled Metallic is the renderer's (``Material.metallic``: a metal keeps only a highlight in its Base
Color); the other lobes (coat, sheen, subsurface) are not rendered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..core.scene import Material

DEFAULT_SURFACE = (0.8, 0.8, 0.8, 1.0)  # what Blender renders for a face without a material
GLASS_OPACITY = 0.1
_OUTPUT_TARGETS = ("CYCLES", "EEVEE")  # each also finds an output for all renderers


@dataclass(frozen=True)
class ImageTexture:
    """An Image Texture node feeding a material's colour: what makes the renderer's texture (the image and the
    node's settings: equal for nodes that make the same texture) and where its coordinates come from."""

    image: Any = field(compare=False, hash=False)  # the bpy Image (identified by ``key``)
    key: int  # the image's pointer
    extension: str  # the renderer's names: repeat, extend, clip, mirror
    interpolation: str  # linear or closest
    alpha_linked: bool  # the node's Alpha output feeds the material through unmuted links (Color is then straight)
    alpha: bool  # the material's alpha is the image's
    uv_map: str = field(default="", compare=False)  # the UV map it reads ("": the mesh's active render one)
    # What the renderer reads differently from Blender (a Mapping node, a projection, UDIM tiles), to report.
    caveats: tuple[str, ...] = field(default=(), compare=False)


@dataclass(frozen=True)
class SurfaceColor:
    rgba: tuple[float, float, float, float]
    lit: bool = True
    # The colour attribute whose RGB, times ``rgba``'s, colours each corner ("": the mesh's default one, as a
    # Color Attribute node with no name reads); None: the flat colour alone.
    attribute: str | None = None
    texture: ImageTexture | None = None  # an image whose colour multiplies ``rgba``'s
    note: str = ""  # what the renderer leaves out of the material, to report
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)  # linear RGB added to the shaded colour
    finish: Material | None = None  # its lighting coefficients (the highlight), else the scene's material


def surface_color(material: Any) -> SurfaceColor:
    if material is None:
        return SurfaceColor(DEFAULT_SURFACE)
    viewport = tuple(material.diffuse_color)
    if _volume_only(material):
        # A smoke or fog domain: Blender renders its volume through a surface that is not there.
        return SurfaceColor(_rgba(viewport, 0.0), note="its Volume shader is not rendered (meshes render as "
                            "surfaces only) and it has no Surface shader, so the object is invisible")
    shader = _surface_shader(material)
    kind = shader.bl_idname if shader is not None else ""
    if kind == "ShaderNodeBsdfPrincipled":
        rgb, attribute, image_node = _colour(shader.inputs["Base Color"], viewport)
        alpha = _constant(shader.inputs["Alpha"])
        image_alpha = image_node is not None and _linked_output(shader.inputs["Alpha"]) == (image_node, "Alpha")
        alpha = (1.0,) if image_alpha else alpha
        alpha = viewport[3] if alpha is None else alpha[0]
        transmission = (_constant(shader.inputs["Transmission Weight"]) or (0.0,))[0]
        opacity = alpha * (1.0 - transmission * (1.0 - GLASS_OPACITY))
        emission, emission_note = _principled_emission(shader)
        finish, finish_note = _finish(shader.inputs["Roughness"], shader.inputs["Specular IOR Level"],
                                      shader.inputs["Metallic"])
        return SurfaceColor(_rgba(rgb, opacity), attribute=attribute, texture=_texture(image_node, image_alpha),
                            note="; ".join(n for n in (emission_note, finish_note) if n), emission=emission,
                            finish=finish)
    if kind == "ShaderNodeBsdfDiffuse":
        rgb, attribute, image_node = _colour(shader.inputs["Color"], viewport)
        return SurfaceColor(_rgba(rgb, viewport[3]), attribute=attribute, texture=_texture(image_node),
                            finish=Material(specular=0.0))
    if kind == "ShaderNodeBsdfGlass":
        rgb, attribute, image_node = _colour(shader.inputs["Color"], viewport)
        finish, note = _finish(shader.inputs["Roughness"], None)
        return SurfaceColor(_rgba(rgb, GLASS_OPACITY), attribute=attribute, texture=_texture(image_node),
                            finish=finish, note=note)
    if kind == "ShaderNodeBsdfTransparent":
        return SurfaceColor(_rgba(viewport, 0.0))
    if kind == "ShaderNodeHoldout":  # an object all of whose materials are holdouts is held out (see is_holdout)
        return SurfaceColor(_rgba(viewport, viewport[3]), note="its Holdout shader holds out only objects all of "
                            "whose materials are Holdout shaders; with the object's other materials it renders in "
                            "its viewport colour")
    if kind == "ShaderNodeEmission":
        rgb, attribute, image_node = _colour(shader.inputs["Color"], viewport)
        strength = (_constant(shader.inputs["Strength"]) or (1.0,))[0]
        return SurfaceColor(_rgba([max(0.0, c * strength) for c in rgb[:3]], 1.0), lit=False, attribute=attribute,
                            texture=_texture(image_node))
    return SurfaceColor(_rgba(viewport, viewport[3]))


def is_holdout(material: Any) -> bool:
    """Whether the material's surface is a Holdout shader."""
    if material is None:
        return False
    shader = _surface_shader(material)
    return shader is not None and shader.bl_idname == "ShaderNodeHoldout"


# Blender's Principled defaults (Roughness 0.5, Specular IOR Level 0.5) give the renderer's default highlight.
_DEFAULT_ROUGHNESS, _DEFAULT_SPECULAR_LEVEL = 0.5, 0.5
_MAX_SHININESS = 256.0


def _finish(roughness_socket: Any, level_socket: Any | None,
            metallic_socket: Any | None = None) -> tuple[Material | None, str]:
    """The lighting coefficients for a shader's Roughness, Specular IOR Level and Metallic (absent, or fed by nodes
    the renderer does not read: Blender's defaults, and a note saying so); None where they are the renderer's
    default material."""
    sockets = (roughness_socket, level_socket, metallic_socket)
    unread = [socket.name for socket in sockets if socket is not None and _constant(socket) is None]
    note = (f"its {' and '.join(unread)} {'come' if len(unread) > 1 else 'comes'} from nodes the renderer does not "
            "read (a texture or another shader node): Blender's default is used") if unread else ""
    roughness = (_constant(roughness_socket) or (_DEFAULT_ROUGHNESS,))[0]
    level = (_constant(level_socket) or (_DEFAULT_SPECULAR_LEVEL,))[0] if level_socket is not None else \
        _DEFAULT_SPECULAR_LEVEL
    metallic = min(max((_constant(metallic_socket) or (0.0,))[0], 0.0), 1.0) if metallic_socket is not None else 0.0
    if roughness == _DEFAULT_ROUGHNESS and level == _DEFAULT_SPECULAR_LEVEL and metallic == 0.0:
        return None, note
    default = Material()
    rough = min(max(roughness, 0.0), 1.0)
    shininess = _MAX_SHININESS if rough == 0 else min(_MAX_SHININESS, max(1.0, default.shininess * (
        _DEFAULT_ROUGHNESS / rough) ** 4))
    specular = default.specular * max(level, 0.0) / _DEFAULT_SPECULAR_LEVEL
    # Whole shininess values are raised by squaring (the renderer's fast path) and group equal materials together.
    return Material(specular=specular, shininess=float(math.floor(shininess + 0.5)), metallic=metallic), note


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


def output_node(tree: Any) -> Any:
    """The node tree's active output node that Cycles renders (its own, else one for all renderers), else EEVEE's,
    or None."""
    return next((output for output in map(tree.get_output_node, _OUTPUT_TARGETS) if output is not None), None)


def _surface_shader(owner: Any) -> Any:
    tree = owner.node_tree
    output = output_node(tree) if tree is not None else None
    if output is None:
        return None
    surface = output.inputs.get("Surface")
    return _source_node(surface) if surface is not None else None


def _volume_only(material: Any) -> bool:
    """Whether the material's output takes a Volume shader and no Surface shader."""
    tree = material.node_tree
    output = output_node(tree) if tree is not None else None
    if output is None or "Volume" not in output.inputs:
        return False
    return _source_node(output.inputs["Volume"]) is not None and _source_node(output.inputs["Surface"]) is None


def source_output(socket: Any) -> tuple[Any, Any] | None:
    """The node feeding ``socket`` and its output socket, looking through reroutes; None when unlinked, or linked
    as Blender ignores it (a muted or invalid link, as in a loop, or one to or from a socket not in use)."""
    while socket.is_linked:
        link = socket.links[0]
        if link.is_muted or not link.is_valid or not link.from_socket.enabled or not link.to_socket.enabled:
            return None
        node = link.from_node
        if node.bl_idname != "NodeReroute":
            return node, link.from_socket
        socket = node.inputs[0]
    return None


def _linked_output(socket: Any) -> tuple[Any, str] | None:
    """The node feeding ``socket`` and the name of its output (see source_output)."""
    source = source_output(socket)
    return (source[0], source[1].name) if source is not None else None


def _source_node(socket: Any) -> Any:
    """The node feeding ``socket``, looking through reroutes; None when unlinked or muted."""
    source = _linked_output(socket)
    return source[0] if source is not None else None


def _principled_emission(principled: Any) -> tuple[tuple[float, float, float], str]:
    """A Principled BSDF's Emission Color x Strength where both are constant; else none, and a note when the
    nodes feeding them may make it emit."""
    strength, colour = _constant(principled.inputs["Emission Strength"]), _constant(principled.inputs["Emission Color"])
    if strength is not None and colour is not None:
        r, g, b = (max(0.0, c * strength[0]) for c in colour[:3])
        return (r, g, b), ""
    if (strength is not None and not strength[0] > 0) or (colour is not None and not max(colour[:3]) > 0):
        return (0.0, 0.0, 0.0), ""
    return (0.0, 0.0, 0.0), ("its Principled Emission comes from nodes the renderer does not read (a texture or "
                             "another shader node): it is not rendered")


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


def _colour(socket: Any, viewport: tuple[float, ...]) -> tuple[tuple[float, ...], str | None, Any]:
    """A colour socket's constant colour, or white and the colour attribute or the Image Texture node feeding it."""
    source = _linked_output(socket)
    node = source[0] if source is not None else None
    if node is not None and node.bl_idname == "ShaderNodeVertexColor":
        return (1.0, 1.0, 1.0), node.layer_name, None
    if node is not None and node.bl_idname == "ShaderNodeTexImage" and node.image is not None and source[1] == "Color":
        return (1.0, 1.0, 1.0), None, node
    return _constant(socket) or viewport, None, None


_EXTENSIONS = {"REPEAT": "repeat", "EXTEND": "extend", "CLIP": "clip", "MIRROR": "mirror"}


def _texture(node: Any, alpha: bool = False) -> ImageTexture | None:
    """An Image Texture node's image, settings and the UV map its Vector reads."""
    if node is None:
        return None
    caveats = []
    vector, output = _linked_output(node.inputs["Vector"]) or (None, "")
    uv_map = ""
    if vector is not None and vector.bl_idname == "ShaderNodeUVMap":
        uv_map = vector.uv_map
    elif vector is not None and not (vector.bl_idname == "ShaderNodeTexCoord" and output == "UV"):
        caveats.append(f"its Vector comes from a {vector.bl_label} node, read as the plain UV map")
    if node.projection != "FLAT":
        caveats.append(f"its {node.projection.lower()} projection is read as flat")
    if node.image.source == "TILED":
        caveats.append("its UDIM tiles are read as the first tile, repeated")
    extension = _EXTENSIONS.get(node.extension, "repeat")
    interpolation = "closest" if node.interpolation == "Closest" else "linear"
    return ImageTexture(node.image, node.image.as_pointer(), extension, interpolation, _feeds_output(node, "Alpha"),
                        alpha, uv_map, tuple(caveats))


def _feeds_output(node: Any, output: str) -> bool:
    """Whether the node's output reaches the material's output through unmuted links (Blender treats a link to a
    node that reaches nothing as no link)."""
    target = output_node(node.id_data)
    if target is None:
        return False
    feeding, pending = {target.as_pointer()}, [target]
    while pending:  # the output and the nodes it reads, through unmuted links
        current = pending.pop()
        for socket in current.inputs:
            for link in socket.links:
                if not link.is_muted and link.from_node.as_pointer() not in feeding:
                    feeding.add(link.from_node.as_pointer())
                    pending.append(link.from_node)
    return any(not link.is_muted and link.to_node.as_pointer() in feeding for link in node.outputs[output].links)


def _rgba(rgb: tuple[float, ...] | list[float], alpha: float) -> tuple[float, float, float, float]:
    r, g, b = (max(0.0, float(c)) for c in rgb[:3])
    return (r, g, b, min(1.0, max(0.0, float(alpha))))
