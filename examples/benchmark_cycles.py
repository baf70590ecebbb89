"""The demo scene (VDB blob, translucent plane, opaque sphere, sun) through the Hybrid Shear-Warp engine and
through Cycles (32 samples, CPU), end to end through ``bpy.ops.render.render(write_still=True)``.

    python examples/benchmark_cycles.py [--sizes 256 512] [--repeats 5] [--cycles-repeats 1] [--antialiasing 2]

For our engine the time is split into export (depsgraph -> arrays), render (the native renderer) and
write-back (render result + image datablock); the rest of the end-to-end time is Blender's render pipeline
(render depsgraph evaluation, which loads the VDB, colour management and saving the PNG). Each engine renders
once to warm up (first-use costs: kernel loading, the grid cache) before timing; times are medians. Ours
anti-aliases with the add-on's default 2 x 2 samples a pixel unless ``--antialiasing`` says otherwise.

It also checks whether Cycles renders the VDB volume at all: the ``bpy`` 5.0.1 wheel's Cycles renders VDB Volume
objects as empty (a mesh volume with the same material renders), and its times then leave the volume out.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="hybrid_shearwarp_benchmark_"))

import bpy  # noqa: E402  (after BLENDER_USER_RESOURCES: never touch a real Blender profile)

import hybrid_shearwarp  # noqa: E402
from hybrid_shearwarp.ui.properties import DEFAULT_ANTIALIASING  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_scene  # noqa: E402

CYCLES_SAMPLES = 32


def _render_seconds(repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        times.append(time.perf_counter() - start)
    return times


def benchmark(size: int, repeats: int, cycles_repeats: int, antialiasing: int, folder: str) -> dict[str, float]:
    from hybrid_shearwarp.blender.pipeline import last_timings

    demo = blender_scene.build_demo_scene(folder, width=size, height=size)
    scene = demo.scene
    scene.hybrid_shearwarp.antialiasing = antialiasing
    scene.render.filepath = os.path.join(folder, f"hybrid_{size}.png")
    _render_seconds(1)
    stages: dict[str, list[float]] = {"export": [], "render": [], "write_back": []}
    ours = []
    for _ in range(repeats):
        ours += _render_seconds(1)
        for stage, values in stages.items():
            values.append(last_timings[stage])

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = CYCLES_SAMPLES
    scene.render.filepath = os.path.join(folder, f"cycles_{size}.png")
    _render_seconds(1)
    cycles = _render_seconds(cycles_repeats)

    result = {"size": size, "ours": statistics.median(ours), "cycles": statistics.median(cycles),
              "cycles_denoising": scene.cycles.use_denoising}
    result.update({stage: statistics.median(values) for stage, values in stages.items()})
    result["blender_pipeline"] = result["ours"] - sum(result[stage] for stage in stages)
    return result


def cycles_renders_the_volume(folder: str) -> bool:
    """Whether Cycles shows the demo's blob, alone on a transparent film (it covers about a third of the frame):
    some opacity in at least a twentieth of the pixels (a stray sample lights one or two)."""
    demo = blender_scene.build_demo_scene(folder, width=32, height=24)
    for prop in (demo.plane, demo.sphere):
        prop.hide_render = True
    scene = demo.scene
    scene.render.engine, scene.cycles.samples, scene.render.film_transparent = "CYCLES", 4, True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = os.path.join(folder, "cycles_volume_alone.exr")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    alpha = list(image.pixels)[3::4]
    bpy.data.images.remove(image)
    return sum(a > 0.05 for a in alpha) > len(alpha) / 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--repeats", type=int, default=5, help="timed renders with our engine per size")
    parser.add_argument("--cycles-repeats", type=int, default=1, help="timed Cycles renders per size")
    parser.add_argument("--antialiasing", type=int, default=DEFAULT_ANTIALIASING,
                        help=f"our samples per pixel along each axis (default {DEFAULT_ANTIALIASING}, the add-on's)")
    args = parser.parse_args()
    hybrid_shearwarp.register()
    print(f"Cycles: {CYCLES_SAMPLES} samples, CPU, {os.cpu_count()} logical cores; ours: {args.antialiasing} x "
          f"{args.antialiasing} samples a pixel; times in ms (medians)")
    print(f"{'size':>9} {'cycles':>9} {'ours':>8} {'speed-up':>8} | {'export':>7} {'render':>7} "
          f"{'write':>6} {'blender':>8}")
    with tempfile.TemporaryDirectory(prefix="hybrid_shearwarp_benchmark_") as folder:
        for size in args.sizes:
            r = benchmark(size, args.repeats, args.cycles_repeats, args.antialiasing, folder)
            print(f"{size:>4}x{size:<4} {r['cycles'] * 1e3:>9.0f} {r['ours'] * 1e3:>8.1f} "
                  f"{r['cycles'] / r['ours']:>7.0f}x | {r['export'] * 1e3:>7.1f} {r['render'] * 1e3:>7.1f} "
                  f"{r['write_back'] * 1e3:>6.1f} {r['blender_pipeline'] * 1e3:>8.1f}"
                  f"{'' if not r['cycles_denoising'] else '   (Cycles denoising on)'}")
        if not cycles_renders_the_volume(folder):
            print("note: this Cycles renders the VDB volume as empty (as the bpy 5.0.1 wheel's does), so its times "
                  "do not include rendering the volume")
    hybrid_shearwarp.unregister()


if __name__ == "__main__":
    main()
