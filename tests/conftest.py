"""Shared pytest setup. Blender's user folder is redirected to a temporary one before anything imports
``bpy``, so tests never read or write a real user profile; ``bpy`` is imported only by fixtures that need it.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

BLENDER_USER_FOLDER = tempfile.mkdtemp(prefix="hybrid_shearwarp_blender_user_")
os.environ["BLENDER_USER_RESOURCES"] = BLENDER_USER_FOLDER
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(BLENDER_USER_FOLDER, ignore_errors=True)


def load_example(name: str) -> ModuleType:
    """Import ``examples/<name>.py`` (examples are scripts, not a package)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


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
