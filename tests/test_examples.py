"""The runnable examples run and write their images (small sizes): the Blender scenes on the ``bpy`` module and,
as ``blender -b -P script.py -- ...`` runs them, on the installed extension alone."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from examples_loader import EXAMPLES, load_example

FIGURES = ("figure4", "figure5a", "figure5b", "figure6")

# Blender running a script with -P: the add-on is the enabled extension, not an importable hybrid_shearwarp, and
# the script's arguments follow '--'.
AS_BLENDER_DASH_P = """
import runpy, sys
import bpy

zip_path, script, *arguments = sys.argv[1:]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
sys.modules["hybrid_shearwarp"] = None  # not importable under that name, as in Blender
sys.argv = ["blender", "-b", "-P", script, "--", *arguments]
runpy.run_path(script, run_name="__main__")
print("ALIASED TO " + sys.modules["hybrid_shearwarp"].__name__)
"""


def _run(script: str, *args: str, env: dict[str, str] | None = None) -> str:
    done = subprocess.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True,
                          timeout=300, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def _read(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    return oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)


def test_demo_writes_its_image(tmp_path):
    out = tmp_path / "demo.png"
    assert "wrote" in _run("demo.py", "--output", str(out), "--size", "160", "120")
    pixels = _read(out)
    assert pixels.shape == (120, 160, 4) and pixels[..., :3].max() > 0.5
    assert list(tmp_path.iterdir()) == [out]  # the phantom's VDB went to a temporary folder


def test_paper_figures_write_their_images(tmp_path):
    printed = _run("paper_figures.py", "--output-dir", str(tmp_path), "--size", "96")
    for name in FIGURES:
        assert name in printed
        assert _read(tmp_path / f"{name}.png")[..., :3].max() > 0.3


def test_blender_paper_figures_write_their_images_and_blend_file(tmp_path):
    blend = tmp_path / "scenes" / "figures.blend"
    printed = _run("blender_paper_figures.py", "--output-dir", str(tmp_path), "--size", "64", "--blend", str(blend))
    images = {}
    for name in FIGURES:
        assert re.search(rf"^{name}\.png +\d+ ms", printed, re.MULTILINE)  # its row of render times
        images[name] = _read(tmp_path / f"{name}.png")
        assert images[name].shape == (64, 64, 4) and images[name][..., :3].max() > 0.3
    # The shown section of the cutting plane tints Fig. 5a blue where Fig. 5b shows only the cropped head.
    assert images["figure5a"][..., 2].mean() > images["figure5b"][..., 2].mean() + 0.05
    assert sorted(p.name for p in blend.parent.iterdir()) == ["figures.blend", "head.vdb", "head_resampled.vdb"]


def test_blender_paper_figures_run_as_blender_dash_p_with_the_extension(tmp_path):
    zip_path = load_example("build_extension").build_extension(tmp_path / "dist")
    environment = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user")}
    done = subprocess.run(
        [sys.executable, "-c", AS_BLENDER_DASH_P, str(zip_path), str(EXAMPLES / "blender_paper_figures.py"),
         "--output-dir", str(tmp_path / "out"), "--size", "32"],
        capture_output=True, text=True, timeout=300, env=environment,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "ALIASED TO bl_ext.user_default.hybrid_shearwarp" in done.stdout
    for name in FIGURES:
        assert _read(tmp_path / "out" / f"{name}.png")[..., :3].max() > 0.3
