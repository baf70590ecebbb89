"""The runnable examples run and write their images (small sizes)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def _read(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    return oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)


def test_demo_writes_its_image(tmp_path):
    out = tmp_path / "demo.png"
    assert "wrote" in _run("demo.py", "--output", str(out), "--size", "160", "120")
    pixels = _read(out)
    assert pixels.shape == (120, 160, 4) and pixels[..., :3].max() > 0.5


def test_paper_figures_write_their_images(tmp_path):
    printed = _run("paper_figures.py", "--output-dir", str(tmp_path), "--size", "96")
    for name in ("figure4", "figure5a", "figure5b", "figure6"):
        assert name in printed
        assert _read(tmp_path / f"{name}.png")[..., :3].max() > 0.3
