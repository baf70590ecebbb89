"""register()/unregister() cycles leave nothing behind, and the engine and its settings appear while
registered."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

import hybrid_shearwarp
from hybrid_shearwarp.blender import registration
from hybrid_shearwarp.core import render as core_render

ENGINE = "HYBRID_SHEARWARP"


def _engine_registered() -> bool:
    """The engine list is dynamic: selecting the engine is the test."""
    render = bpy.context.scene.render
    previous = render.engine
    try:
        render.engine = ENGINE
    except TypeError:
        return False
    render.engine = previous
    return True


def _traces() -> dict[str, object]:
    """Everything registration could leave behind."""
    return {
        "types": {name for name in dir(bpy.types) if "hybrid" in name.lower()},
        "classes": [cls.__name__ for cls in registration.CLASSES if cls.is_registered],
        "engine": _engine_registered(),
        "scene settings": hasattr(bpy.types.Scene, "hybrid_shearwarp"),
        "object settings": hasattr(bpy.types.Object, "hybrid_shearwarp"),
        "shared panels": sorted(p.__name__ for p in bpy.types.Panel.__subclasses__()
                                if ENGINE in getattr(p, "COMPAT_ENGINES", ())
                                and not p.__module__.startswith(hybrid_shearwarp.__name__)),
        # The renderer's kept working memory and worker threads (a render while registered makes them).
        "render buffers": getattr(core_render._per_thread, "buffers", None) is not None,
    }


@pytest.fixture
def unregistered(bpy_module):
    """Start unregistered and restore the session's registration state afterwards."""
    was_registered = registration._registered
    hybrid_shearwarp.unregister()
    yield
    if was_registered:
        hybrid_shearwarp.register()


def _operator_registered() -> bool:
    try:
        bpy.ops.hybrid_shearwarp.render_image.get_rna_type()
    except KeyError:
        return False
    return True


def _render_something() -> None:
    volume = hybrid_shearwarp.Volume(np.ones((4, 4, 4), np.float32), np.eye(4))
    camera = hybrid_shearwarp.Camera.look_at((0, -20, 0), (1.5, 1.5, 1.5), width=16, height=16, ortho_scale=8)
    hybrid_shearwarp.render(hybrid_shearwarp.Scene(volume=volume), camera)


def test_register_unregister_twice_leaves_nothing_behind(unregistered):
    clean = _traces()
    assert not any(clean.values())
    for _ in range(2):
        hybrid_shearwarp.register()
        assert _engine_registered() and _operator_registered()
        assert all(cls.is_registered for cls in registration.CLASSES)
        assert bpy.context.scene.hybrid_shearwarp.image_name == "Hybrid Shear-Warp"
        assert "RENDER_PT_format" in _traces()["shared panels"]
        _render_something()
        assert _traces()["render buffers"]
        hybrid_shearwarp.unregister()
        assert _traces() == clean
        assert not _operator_registered()


def test_register_and_unregister_are_idempotent(unregistered):
    hybrid_shearwarp.unregister()
    hybrid_shearwarp.register()
    hybrid_shearwarp.register()
    assert _engine_registered()
    hybrid_shearwarp.unregister()
    assert not _engine_registered()
