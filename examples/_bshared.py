"""What props cost: brainsmall alone vs with the paper's Fig. 4 props vs with a 100k-triangle translucent prop
inside (not a test; prints a side-by-side table with ratios measured in one run).

    python examples/benchmark_hybrid.py [--size 512] [--frames 24] [--threads 1] [--repeats 3] [--chunk 8] [--fov 28]

Orthographic views unless --fov gives a perspective camera's field of view (degrees), as Blender's cameras are.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes

sys.path.insert(0, str(Path(__file__).resolve().parent))
import paper_figures  # noqa: E402  (the Fig. 4 scene and brainsmall's orientation)


def median_ms(scenes: dict[str, hsw.Scene], cameras: list[hsw.Camera], repeats: int, chunk: int,
              **settings: object) -> tuple[dict[str, float], dict[str, list[float]], dict[str, list[float]],
                                           dict[str, dict]]:
    """Median ms per scene, and each scene's ratios to the first, one per round: each scene renders a run of
    `chunk` consecutive views in turn (as a turntable or a viewport does, so each scene's data stays in the
    caches it would have), a fraction of a second apart. The reported ratio is the median of the rounds' own
    ratios (of the rounds' median views), so that a slow spell of a shared machine, which hits the scenes of a
    round alike, does not move it; the rounds' ratios of total time (what the run of views costs) come second."""
    times: dict[str, list[float]] = {name: [] for name in scenes}
    round_ratios: dict[str, list[float]] = {name: [] for name in scenes}
    total_ratios: dict[str, list[float]] = {name: [] for name in scenes}
    stats: dict[str, dict] = {name: {} for name in scenes}
    for scene in scenes.values():
        hsw.render(scene, cameras[0], **settings)  # warm-up: classification and run-length encoding
    for _ in range(repeats):
        for first in range(0, len(cameras), chunk):
            run = cameras[first:first + chunk]
            medians, totals = {}, {}
            for name, scene in scenes.items():
                hsw.render(scene, run[0], **settings)  # untimed: brings the scene's data back into the caches
                ms = []
                for camera in run:
                    start = time.perf_counter()
                    hsw.render(scene, camera, stats=stats[name], **settings)
                    ms.append((time.perf_counter() - start) * 1000)
                times[name] += ms
                medians[name], totals[name] = float(np.median(ms)), float(np.sum(ms))
            reference, reference_total = next(iter(medians.values())), next(iter(totals.values()))
            for name in scenes:
                round_ratios[name].append(medians[name] / reference)
                total_ratios[name].append(totals[name] / reference_total)
    return {name: float(np.median(t)) for name, t in times.items()}, round_ratios, total_ratios, stats


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3, help="passes over the views (default 3)")
    parser.add_argument("--chunk", type=int, default=8, help="views per scene in a round (default 8)")
    parser.add_argument("--fov", type=float, default=None, help="perspective views with this field of view")
    args = parser.parse_args()
    if not paper_figures.BRAINSMALL.exists():
        print(f"brainsmall.den not found at {paper_figures.BRAINSMALL}: nothing to benchmark")
        return 0
    data, upright, transfer, _ = paper_figures.head_data()
    volume_only = hsw.Scene(volume=paper_figures.centred(data, upright), transfer=transfer,
                            lights=[hsw.Light((0.3, -1.0, 0.6))])
    figure4 = paper_figures.figure4(data, upright, transfer); figure4 = hsw.Scene(volume=volume_only.volume, transfer=transfer, meshes=figure4.meshes, lights=volume_only.lights)
    dense = shapes.uv_sphere((0, 0, 5), 30, (0.4, 0.9, 1.0, 0.35), segments=317, rings=159)  # ~100k triangles
    hundred_k = hsw.Scene(volume=volume_only.volume, transfer=transfer, meshes=[dense], lights=volume_only.lights)
    extent = 1.3 * max(data.shape)
    cameras = []
    for n in range(args.frames):
        a = np.radians(360.0 * n / args.frames)
        eye = (4 * extent * np.sin(a), -4 * extent * np.cos(a), 0.6 * extent)
        cameras.append(hsw.Camera.look_at(eye, (0, 0, 0), width=args.size, height=args.size,
                                          ortho_scale=None if args.fov else extent, fov_degrees=args.fov))
    projection = f"perspective ({args.fov:g} degrees)" if args.fov else "orthographic"
    print(f"brainsmall at {args.size}x{args.size}, {args.frames} {projection} views around the head, "
          f"threads={args.threads}, "
          "VolPack's classification (min voxel opacity 0.05, max ray opacity 0.95);\n"
          f"median ms per frame over {args.repeats} passes; rounds of {args.chunk} views per scene in turn, ratio ="
          " median of the rounds' ratios")
    print(f"{'scene':34} {'triangles':>9} | {'sampling_rate=1':>15} {'ratio':>6} | {'default':>8} {'ratio':>6} |"
          f" {'zlist nodes':>11}")
    scenes = {"volume alone": volume_only, "Fig. 4 props (2 planes + sphere)": figure4,
              "100k-triangle translucent sphere": hundred_k}
    rows: dict[str, list[float]] = {name: [] for name in scenes}
    spreads: dict[str, list[str]] = {name: [] for name in scenes}
    turntables: dict[str, list[float]] = {name: [] for name in scenes}
    nodes = dict.fromkeys(scenes, 0)
    for rate in (1.0, None):
        ms, ratios, totals, stats = median_ms(scenes, cameras, args.repeats, args.chunk, threads=args.threads,
                                              sampling_rate=rate, min_voxel_opacity=0.05, max_ray_opacity=0.95)
        for name in scenes:
            rows[name] += [ms[name], float(np.median(ratios[name]))]
            turntables[name].append(float(np.median(totals[name])))
            low, high = np.percentile(ratios[name], [25, 75])
            spreads[name].append(f"{low:.2f}-{high:.2f}x")
            nodes[name] = max(nodes[name], int(stats[name].get("zlist_nodes", 0)))
    for name, scene in scenes.items():
        row = rows[name]
        triangles = sum(len(m.triangles) for m in scene.meshes)
        print(f"{name:34} {triangles:>9} | {row[0]:>15.1f} {row[1]:>5.2f}x | {row[2]:>8.1f} {row[3]:>5.2f}x |"
              f" {nodes[name]:>11}")
    rounds = len(next(iter(ratios.values())))
    print(f"the middle half of the rounds' ratios ({rounds} rounds per sampling rate): how far the machine moves them")
    for name in list(scenes)[1:]:
        print(f"  {name:32} sampling_rate=1 {spreads[name][0]}, default {spreads[name][1]}")
    print(f"the rounds' total time (each round's {args.chunk} views end to end) against the volume alone's, median:")
    for name in list(scenes)[1:]:
        print(f"  {name:32} sampling_rate=1 {turntables[name][0]:.2f}x, default {turntables[name][1]:.2f}x")
    print("targets (sampling_rate=1): Fig. 4 props <= 1.25x the volume alone, 100k-triangle prop <= 3x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
