"""What props cost: brainsmall alone vs with the paper's Fig. 4 props vs with a 100k-triangle translucent prop
inside (not a test; prints a side-by-side table with ratios measured in one run).

    python examples/benchmark_hybrid.py [--size 512] [--frames 24] [--threads 1]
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


def median_ms(scene: hsw.Scene, cameras: list[hsw.Camera], **settings: object) -> tuple[float, dict]:
    """Median over the views (robust to the spikes of a shared machine), after a warm-up render."""
    stats: dict = {}
    hsw.render(scene, cameras[0], **settings)  # warm-up: classification and run-length encoding
    times = []
    for camera in cameras:
        start = time.perf_counter()
        hsw.render(scene, camera, stats=stats, **settings)
        times.append((time.perf_counter() - start) * 1000)
    return float(np.median(times)), stats


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if not paper_figures.BRAINSMALL.exists():
        print(f"brainsmall.den not found at {paper_figures.BRAINSMALL}: nothing to benchmark")
        return 0
    data, upright, transfer, _ = paper_figures.head_data()
    volume_only = hsw.Scene(volume=paper_figures.centred(data, upright), transfer=transfer,
                            lights=[hsw.Light((0.3, -1.0, 0.6))])
    figure4 = paper_figures.figure4(data, upright, transfer)
    dense = shapes.uv_sphere((0, 0, 5), 30, (0.4, 0.9, 1.0, 0.35), segments=317, rings=159)  # ~100k triangles
    hundred_k = hsw.Scene(volume=volume_only.volume, transfer=transfer, meshes=[dense], lights=volume_only.lights)
    extent = 1.3 * max(data.shape)
    cameras = []
    for n in range(args.frames):
        a = np.radians(360.0 * n / args.frames)
        eye = (4 * extent * np.sin(a), -4 * extent * np.cos(a), 0.6 * extent)
        cameras.append(hsw.Camera.look_at(eye, (0, 0, 0), width=args.size, height=args.size, ortho_scale=extent))
    print(f"brainsmall at {args.size}x{args.size}, {args.frames} views around the head, threads={args.threads}, "
          f"VolPack's classification (min voxel opacity 0.05, max ray opacity 0.95); median ms per frame")
    print(f"{'scene':34} {'triangles':>9} | {'sampling_rate=1':>15} {'ratio':>6} | {'default':>8} {'ratio':>6} |"
          f" {'zlist nodes':>11}")
    base: dict[str, float] = {}
    for name, scene in (("volume alone", volume_only), ("Fig. 4 props (2 planes + sphere)", figure4),
                        ("100k-triangle translucent sphere", hundred_k)):
        row = []
        nodes = 0
        for rate in (1.0, None):
            ms, stats = median_ms(scene, cameras, threads=args.threads, sampling_rate=rate, min_voxel_opacity=0.05,
                                max_ray_opacity=0.95)
            key = str(rate)
            base.setdefault(key, ms)
            row += [ms, ms / base[key]]
            nodes = max(nodes, int(stats.get("zlist_nodes", 0)))
        triangles = sum(len(m.triangles) for m in scene.meshes)
        print(f"{name:34} {triangles:>9} | {row[0]:>15.1f} {row[1]:>5.2f}x | {row[2]:>8.1f} {row[3]:>5.2f}x |"
              f" {nodes:>11}")
    print("targets (sampling_rate=1): Fig. 4 props <= 1.25x the volume alone, 100k-triangle prop <= 3x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
