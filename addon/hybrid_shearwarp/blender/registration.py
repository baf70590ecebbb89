"""``register()`` / ``unregister()``: classes, settings pointers, menu entries, and the built-in panels the
engine shares.

Unregistering removes everything registering added (classes, pointers, menu entries, the engine in built-in
panels' COMPAT_ENGINES, pending image writes, cached grids), so that register/unregister cycles leave no
trace.
"""

from __future__ import annotations

import bpy

from ..core.render import release_render_buffers
from ..ui import operators, panels, properties
from .engine import ENGINE_ID, HybridShearWarpRenderEngine
from .image import discard_pending
from .volumes import grid_cache

CLASSES = (*properties.CLASSES, *operators.CLASSES, *panels.CLASSES, HybridShearWarpRenderEngine)

# Built-in panels written for any engine ('BLENDER_RENDER' marks those) show for this one too, except for
# features it does not render. The EEVEE material and world panels draw the node inputs it reads.
_UNSUPPORTED_PANEL_PREFIXES = ("RENDER_PT_freestyle", "VIEWLAYER_PT_freestyle", "RENDER_PT_gpencil",
                               "RENDER_PT_grease_pencil")
_EXTRA_PANELS = ("EEVEE_MATERIAL_PT_context_material", "EEVEE_MATERIAL_PT_surface", "EEVEE_WORLD_PT_surface")

_shared_panels: list[type] = []
_registered = False


def register() -> None:
    global _registered
    if _registered:
        return
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for owner, attribute, settings in properties.POINTERS:
        setattr(owner, attribute, bpy.props.PointerProperty(type=settings))
    for menu, draw in panels.MENUS:
        menu.append(draw)
    for panel in _panels_to_share():
        panel.COMPAT_ENGINES.add(ENGINE_ID)
        _shared_panels.append(panel)
    _registered = True


def unregister() -> None:
    global _registered
    if not _registered:
        return
    discard_pending()
    grid_cache.clear()
    release_render_buffers()
    for panel in _shared_panels:
        panel.COMPAT_ENGINES.discard(ENGINE_ID)
    _shared_panels.clear()
    for menu, draw in panels.MENUS:
        menu.remove(draw)
    for owner, attribute, _ in properties.POINTERS:
        delattr(owner, attribute)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    _registered = False


def _panels_to_share() -> list[type]:
    shared = []
    for panel in bpy.types.Panel.__subclasses__():
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if not isinstance(engines, set) or ENGINE_ID in engines:
            continue
        generic = "BLENDER_RENDER" in engines and not panel.__name__.startswith(_UNSUPPORTED_PANEL_PREFIXES)
        if generic or panel.__name__ in _EXTRA_PANELS:
            shared.append(panel)
    return shared
