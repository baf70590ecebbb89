"""The extension zip builds, installs into a temporary Blender user folder and renders.

The installed extension runs in a fresh process: the development package is imported in this one, and two
copies of the add-on cannot register the same Blender classes side by side.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

from examples_loader import EXAMPLES, load_example

INSTALL_AND_RENDER = """
import json, os, sys, tempfile
import bpy
import numpy as np

zip_path, examples = sys.argv[1], sys.argv[2]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
sys.path.insert(0, examples)
import blender_scene

demo = blender_scene.build_demo_scene(tempfile.mkdtemp())
demo.scene.render.filepath = os.path.join(tempfile.mkdtemp(), "still.png")
bpy.ops.render.render(write_still=True)
image = bpy.data.images["Hybrid Shear-Warp"]
pixels = np.empty(len(image.pixels), np.float32)
image.pixels.foreach_get(pixels)
core = sys.modules["bl_ext.user_default.hybrid_shearwarp._core"]
print("RESULT " + json.dumps({
    "enabled": "bl_ext.user_default.hybrid_shearwarp" in bpy.context.preferences.addons,
    "development_package_imported": "hybrid_shearwarp" in sys.modules,
    "core": core.__file__,
    "saved": os.path.exists(demo.scene.render.filepath),
    "mean_alpha": float(pixels[3::4].mean()),
}))
"""


def test_extension_zip_builds_installs_and_renders(tmp_path):
    zip_path = load_example("build_extension").build_extension(tmp_path / "dist")
    assert zip_path.name == "hybrid_shearwarp-0.1.0-linux_x64.zip"
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names and "blender/engine.py" in names
    assert any(name.startswith("_core.") and name.endswith(".so") for name in names)
    assert not any("__pycache__" in name for name in names)

    user_folder = tmp_path / "user"
    environment = {**os.environ, "BLENDER_USER_RESOURCES": str(user_folder)}
    completed = subprocess.run(
        [sys.executable, "-c", INSTALL_AND_RENDER, str(zip_path), str(EXAMPLES)],
        env=environment, capture_output=True, text=True, timeout=120,
    )
    lines = [line for line in completed.stdout.splitlines() if line.startswith("RESULT ")]
    assert completed.returncode == 0 and lines, completed.stdout + completed.stderr
    result = json.loads(lines[-1][len("RESULT "):])
    assert result["enabled"] and result["saved"]
    assert not result["development_package_imported"]
    assert result["core"].startswith(str(user_folder))
    assert result["mean_alpha"] > 0.1


def test_extension_bundles_the_readers_wheels(tmp_path):
    tool = load_example("build_extension")
    try:
        wheels = tool.download_wheels(tmp_path / "wheels")
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"PyPI was not reachable to download the readers' wheels: {exc}")
    names = {wheel.name.split("-")[0].lower() for wheel in wheels}
    assert {"pydicom", "nibabel", "pynrrd", "openimageio"} <= names
    zip_path = tool.build_extension(tmp_path / "dist", wheels=wheels)
    archive = zipfile.ZipFile(zip_path)
    bundled = [name for name in archive.namelist() if name.startswith("wheels/")]
    assert len(bundled) == len(wheels)
    manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    assert sorted(manifest["wheels"]) == sorted(f"./wheels/{wheel.name}" for wheel in wheels)
    assert manifest["permissions"]  # the wheel list did not swallow the tables after it
