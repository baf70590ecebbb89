"""The hybrid shear-warp paper's three scenes (Zakaria & Selvanathan, Figs. 4-6) as Blender scenes, rendered
through the Hybrid Shear-Warp render engine.

    python examples/blender_paper_figures.py --output-dir out [--size 384] [--blend out/paper_figures.blend]
    blender -b --python-exit-code 1 -P examples/blender_paper_figures.py -- --output-dir out [...]

The geometry is ``paper_figures.py``'s (the same scenes through the Python API alone), on the paper's MRI head
(../shared/data/brainsmall.den) when it is there, else on the procedural phantom, one voxel per millimetre. One
Blender file holds four scenes: 'Figure 4' (two perpendicular translucent planes and a polygonal sphere in the
head), 'Figure 5a' (a cutting-plane object whose two-sided section is shown, the head cut by it), 'Figure 5b'
(the head cropped by it) and 'Figure 6' (the head resampled to 256x256x168, turned 60 degrees about the vertical
and tilted 15, with a hat and sunglasses). The heads are written to VDB files by the add-on's importer (beside
``--blend`` when given, else into a temporary folder). Prints each render time next to the paper's (0.6 s for
Fig. 4 and about 2 s for Fig. 6 on a Pentium 133).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path
from typing import Any

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import demo  # noqa: E402  (first: it makes the add-on importable as hybrid_shearwarp, in Blender too)
import paper_figures  # noqa: E402


@dataclasses.dataclass
class Figure:
    scene: Any  # bpy.types.Scene
    image: str
    paper_time: str


def build_figures(size: int, directory: str) -> tuple[list[Figure], str]:
    """The four scenes in the current (empty) Blender file; returns them and the head's source."""
    data, upright, transfer, source = paper_figures.head_data()
    extent = 1.3 * max(data.shape)
    cropped = paper_figures.figure5(data, upright, transfer, cropped=True)
    (plane,) = cropped.cutting_planes
    shown = dataclasses.replace(cropped, cutting_planes=[dataclasses.replace(plane, show=True)])
    # Figs. 4 and 5 share one head object; Fig. 6 has its own, resampled and turned.
    jobs = [
        ("Figure 4", paper_figures.figure4(data, upright, transfer), "head", extent, "figure4.png", "0.6 s"),
        ("Figure 5a", shown, "head", extent, "figure5a.png", "-"),
        ("Figure 5b", cropped, "head", extent, "figure5b.png", "-"),
        ("Figure 6", paper_figures.figure6(data, upright, transfer), "head_resampled", 2.2 * extent,
         "figure6.png", "about 2 s"),
    ]
    figures: list[Figure] = []
    heads: dict[str, Any] = {}
    for name, api_scene, head, view_extent, image, paper_time in jobs:
        scene = demo.new_scene(name, paper_figures.camera(size, view_extent), paper_figures.BACKGROUND,
                               None if figures else bpy.context.scene)
        heads[head] = demo.add_api_scene(scene, api_scene, head, directory, heads.get(head))
        figures.append(Figure(scene, image, paper_time))
    return figures, source


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=Path("examples/images"))
    parser.add_argument("--size", type=int, default=384)
    parser.add_argument("--blend", type=Path, help="also save the four scenes as this .blend file")
    args = parser.parse_args(demo.script_arguments())
    with tempfile.TemporaryDirectory(prefix="hybrid_shearwarp_figures_") as scratch:
        directory = demo.new_file(args.blend, scratch)
        figures, source = build_figures(args.size, directory)
        print(f"head: {source}; {args.size}x{args.size} through the Hybrid Shear-Warp engine")
        print(f"{'image':14} {'first render':>13} {'(renderer)':>10} {'next render':>12} {'(renderer)':>10}"
              "   paper (Pentium 133)")
        for figure in figures:
            path = args.output_dir / figure.image
            (first, first_native), (again, again_native) = (demo.render_still(figure.scene, path) for _ in range(2))
            print(f"{figure.image:14} {first * 1000:10.0f} ms {first_native * 1000:7.0f} ms {again * 1000:9.0f} ms"
                  f" {again_native * 1000:7.0f} ms   {figure.paper_time}")
        if args.blend:
            demo.save_file(args.blend)


if __name__ == "__main__":
    main()
