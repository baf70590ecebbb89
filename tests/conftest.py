"""Shared pytest setup. Blender's user folder is redirected to a temporary one before anything imports
``bpy``, so tests never read or write a real user profile; ``bpy`` is imported only by fixtures that need it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from examples_loader import load_example

BLENDER_USER_FOLDER = tempfile.mkdtemp(prefix="hybrid_shearwarp_blender_user_")
os.environ["BLENDER_USER_RESOURCES"] = BLENDER_USER_FOLDER


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(BLENDER_USER_FOLDER, ignore_errors=True)


@pytest.fixture(scope="session")
def bpy_module() -> ModuleType:
    import bpy

    return bpy


@pytest.fixture(scope="session")
def addon(bpy_module: ModuleType) -> Iterator[ModuleType]:
    """The add-on registered for the whole session (register/unregister cycles are tested on their own)."""
    import hybrid_shearwarp

    hybrid_shearwarp.register()
    yield hybrid_shearwarp
    hybrid_shearwarp.unregister()


@pytest.fixture
def empty_blender(addon: ModuleType, bpy_module: ModuleType) -> Iterator[Any]:
    """An empty Blender file, as Molecular Nodes' tests reset it (``read_homefile`` keeps add-ons enabled)."""
    bpy_module.ops.wm.read_homefile(use_empty=True)
    yield bpy_module.context.scene
    bpy_module.ops.wm.read_homefile(use_empty=True)


@pytest.fixture(scope="session")
def blender_scene(bpy_module: ModuleType) -> ModuleType:
    """``examples/blender_scene.py``: the demo scene builder shared with the Cycles benchmark."""
    return load_example("blender_scene")


@pytest.fixture
def demo(empty_blender: Any, blender_scene: ModuleType, tmp_path: Path) -> Any:
    """The demo scene (VDB blob, translucent plane through it, red sphere in front, sun, camera) at 64x48."""
    return blender_scene.build_demo_scene(str(tmp_path), width=64, height=48)
