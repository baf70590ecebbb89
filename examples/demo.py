"""The README demo: a procedural CT head phantom with props inside, rendered with hybrid shear-warp.

    python examples/demo.py --output demo.png [--size 640 480] [--perspective/--orthographic]

Two perpendicular translucent planes cross the head, an opaque implant sits behind the skull, a translucent
glass sphere floats half outside it: everything is composited at its exact depth inside the volume.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.imageio import save_image
from hybrid_shearwarp.core.phantom import head_phantom


def demo_scene() -> hsw.Scene:
    volume = head_phantom((128, 128, 112), spacing=(1.6, 1.6, 1.85))  # millimetres, centred at the origin
    transfer = hsw.TransferFunction(
        [(-500, 0.9, 0.55, 0.45, 0.0), (-300, 0.95, 0.65, 0.55, 0.012), (150, 0.95, 0.7, 0.6, 0.012),
         (350, 1.0, 0.95, 0.85, 0.25), (1500, 1.0, 1.0, 0.95, 0.6)]
    )
    props = [
        shapes.quad((0, 0, 0), (120, 0, 0), (0, 0, 110), (0.2, 0.55, 1.0, 0.35), name="coronal plane"),
        shapes.quad((0, 0, 0), (0, 120, 0), (0, 0, 110), (1.0, 0.55, 0.15, 0.35), name="sagittal plane"),
        shapes.uv_sphere((35, -30, 40), 22, (0.9, 0.15, 0.1, 1.0), segments=32, rings=16, name="implant"),
        shapes.uv_sphere((-60, -70, 45), 30, (0.6, 1.0, 0.7, 0.3), segments=32, rings=16, name="glass"),
        shapes.cylinder((90, -90, -60), (-70, 60, 70), 4, (0.8, 0.8, 0.85, 1.0), name="probe"),
    ]
    lights = [hsw.Light((0.5, -1.0, 0.8), intensity=1.0), hsw.Light((-1.0, 0.3, 0.2), intensity=0.35)]
    return hsw.Scene(volume=volume, transfer=transfer, meshes=props, lights=lights)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=Path("demo.png"))
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--orthographic", action="store_true")
    args = parser.parse_args()
    width, height = args.size
    eye, target = (330.0, -420.0, 170.0), (0.0, 0.0, 0.0)
    if args.orthographic:
        camera = hsw.Camera.look_at(eye, target, width=width, height=height, ortho_scale=330)
    else:
        camera = hsw.Camera.look_at(eye, target, width=width, height=height, fov_degrees=36)
    scene = demo_scene()
    stats: dict = {}
    start = time.perf_counter()
    image = hsw.render(scene, camera, stats=stats)
    first = time.perf_counter() - start
    start = time.perf_counter()
    image = hsw.render(scene, camera, stats=stats)
    again = time.perf_counter() - start
    save_image(args.output, image, background=(0.02, 0.02, 0.025))
    print(f"wrote {args.output} ({width}x{height}): first render {first * 1000:.0f} ms (with classification), "
          f"next {again * 1000:.0f} ms; zlist nodes {int(stats.get('zlist_nodes', 0))}")
    assert np.isfinite(image).all()


if __name__ == "__main__":
    main()
