"""The hybrid shear-warp paper's three scenes (Zakaria & Selvanathan, Figs. 4-6), rendered through the Python API.

    python examples/paper_figures.py --output-dir examples/images [--size 384] [--antialiasing 1]

On the paper's own MRI head (../shared/data/brainsmall.den, 128x128x84) when it is there, else on the
procedural phantom. Fig. 4: two perpendicular translucent planes and a polygonal sphere in the head. Fig. 5: a
two-sided visible cutting plane, and the head cropped by it. Fig. 6: the head resampled to 256x256x168, rotated
60 degrees about Y and -15 degrees about Z, with a hat and a pair of sunglasses. Prints each render time next
to the paper's (0.6 s for Fig. 4 and about 2 s for Fig. 6 on a Pentium 133), at one sample a pixel as the paper
rendered unless ``--antialiasing`` asks for n x n (the README's images: ``--size 320 --antialiasing 2``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.imageio import save_image
from hybrid_shearwarp.core.phantom import head_phantom_array

BRAINSMALL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "brainsmall.den"
BACKGROUND = (0.0, 0.0, 0.0)


# brainsmall's index axes: +x posterior, +y inferior, z across; this turns it upright, facing -y, top +z.
BRAINSMALL_UPRIGHT = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def head_data() -> tuple[np.ndarray, np.ndarray, hsw.TransferFunction, str]:
    """The head's voxels, the rotation that stands it upright (face -y, top +z), its transfer function."""
    if BRAINSMALL.exists():
        volume = hsw.load_volume(str(BRAINSMALL))
        return np.asarray(volume.data), BRAINSMALL_UPRIGHT, hsw.TransferFunction.volpack_brain(), "brainsmall.den"
    data = head_phantom_array((128, 128, 112))  # already upright, face towards -y
    return data, np.eye(3), hsw.TransferFunction.ct_skin(0.6), "procedural phantom"


def upsample(data: np.ndarray, factor: int = 2) -> np.ndarray:
    """Separable linear resampling by ``factor`` per axis (the paper used a Gaussian filter)."""
    out = data.astype(np.float32)
    for axis in range(3):
        n = out.shape[axis]
        x = (np.arange(n * factor) + 0.5) / factor - 0.5
        lo = np.clip(np.floor(x).astype(int), 0, n - 1)
        hi = np.clip(lo + 1, 0, n - 1)
        w = np.clip(x - lo, 0, 1).reshape([-1 if a == axis else 1 for a in range(3)])
        out = np.take(out, lo, axis=axis) * (1 - w) + np.take(out, hi, axis=axis) * w
    return np.round(out).astype(data.dtype)


def centred(data: np.ndarray, rotation: np.ndarray | None = None) -> hsw.Volume:
    """A volume of unit voxels centred at the origin (optionally rotated about it), z up."""
    nz, ny, nx = data.shape
    matrix = np.eye(4)
    if rotation is not None:
        matrix[:3, :3] = rotation
    matrix[:3, 3] = -matrix[:3, :3] @ np.array([(nx - 1) / 2, (ny - 1) / 2, (nz - 1) / 2])
    return hsw.Volume(np.ascontiguousarray(data), matrix)


def rotation(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def camera(size: int, extent: float) -> hsw.Camera:
    # Looking at the face from the front (-y), slightly from above: the paper's figures are parallel projections.
    return hsw.Camera.look_at((0, -4 * extent, 0.6 * extent), (0, 0, 0), width=size, height=size, ortho_scale=extent)


def figure4(data: np.ndarray, upright: np.ndarray, transfer: hsw.TransferFunction) -> hsw.Scene:
    """Two perpendicular translucent planes through the head and a polygonal sphere (258 polygons in all)."""
    size = 64.0
    props = [
        shapes.quad((0, 0, 0), (size, 0, 0), (0, 0, size), (0.3, 0.6, 1.0, 0.45), name="coronal plane"),
        shapes.quad((0, 0, 0), (0, size, 0), (0, 0, size), (1.0, 0.7, 0.3, 0.45), name="sagittal plane"),
        shapes.uv_sphere((-28, -45, 25), 18, (0.9, 0.15, 0.1, 1.0), segments=16, rings=16),
    ]
    return hsw.Scene(volume=centred(data, upright), transfer=transfer, meshes=props,
                     lights=[hsw.Light((0.3, -1.0, 0.6))])


def figure5(data: np.ndarray, upright: np.ndarray, transfer: hsw.TransferFunction, cropped: bool) -> hsw.Scene:
    """a) the two-sided cutting plane shown across the head; b) the head cropped by it."""
    plane = hsw.CuttingPlane((0, -20, 0), (0.35, -1.0, 0.25), show=not cropped,
                             outer_color=(0.2, 0.8, 1.0, 0.55), inner_color=(1.0, 0.85, 0.2, 0.55))
    planes = [plane] if cropped else []
    meshes = [] if cropped else [_plane_polygon(plane, data.shape)]
    return hsw.Scene(volume=centred(data, upright), transfer=transfer, cutting_planes=planes, meshes=meshes,
                     lights=[hsw.Light((0.3, -1.0, 0.6))])


def _plane_polygon(plane: hsw.CuttingPlane, shape: tuple[int, ...]) -> hsw.Mesh:
    """The visible plane of Fig. 5a, placed across the head without cropping it yet."""
    n = np.asarray(plane.normal)
    u = np.cross(n, (0.0, 0.0, 1.0))
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    half = 0.55 * max(shape)
    return shapes.quad(plane.point, half * u, half * v, plane.outer_color, lit=False, name="cutting plane")


def figure6(data: np.ndarray, upright: np.ndarray, transfer: hsw.TransferFunction) -> hsw.Scene:
    """The head resampled to twice the size, turned 60 degrees about the vertical and tilted 15, hat and glasses."""
    big = upsample(data)  # 256 x 256 x 168
    turn = rotation("y", -15) @ rotation("z", 60)  # the paper's Y is our vertical Z, its Z our depth Y
    hat = shapes.merge([
        shapes.cylinder((0, 4, 50), (0, 0, 6), 95, (0.15, 0.12, 0.3, 1.0), segments=48),
        shapes.cylinder((0, 4, 50), (0, 0, 62), 58, (0.2, 0.15, 0.4, 1.0), segments=48),
    ], name="hat")
    # Sized for brainsmall at twice its size: face front at y = -62 at eye level, top of the head at z = 70.
    lenses = [shapes.cylinder((sx * 25, -70, 12), (0, -3, 0), 17, (0.05, 0.05, 0.08, 0.8), segments=32)
              for sx in (-1, 1)]
    bridge = shapes.box((-8, -73, 15), (8, -70, 18), (0.1, 0.1, 0.1, 1.0))
    glasses = shapes.merge([*lenses, bridge], name="sunglasses")
    props = [hsw.Mesh(m.vertices @ turn.T, m.triangles, m.colors, name=m.name) for m in (hat, glasses)]
    return hsw.Scene(volume=centred(big, turn @ upright), transfer=transfer, meshes=props,
                     lights=[hsw.Light((0.3, -1.0, 0.6)), hsw.Light((-1, -0.2, 0.3), intensity=0.4)])


def timed_render(scene: hsw.Scene, cam: hsw.Camera, antialiasing: int = 1) -> tuple[np.ndarray, float, float]:
    start = time.perf_counter()
    hsw.render(scene, cam, antialiasing=antialiasing)  # first render: classification and run-length encoding
    first = time.perf_counter() - start
    start = time.perf_counter()
    image = hsw.render(scene, cam, antialiasing=antialiasing)
    return image, first, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=Path("examples/images"))
    parser.add_argument("--size", type=int, default=384)
    parser.add_argument("--antialiasing", type=int, default=1, help="samples per pixel along each axis")
    args = parser.parse_args()
    data, upright, transfer, source = head_data()
    print(f"head: {source} {data.shape[::-1]}")
    extent = 1.3 * max(data.shape)
    jobs = [
        ("figure4.png", figure4(data, upright, transfer), camera(args.size, extent), "0.6 s"),
        ("figure5a.png", figure5(data, upright, transfer, cropped=False), camera(args.size, extent), "-"),
        ("figure5b.png", figure5(data, upright, transfer, cropped=True), camera(args.size, extent), "-"),
        ("figure6.png", figure6(data, upright, transfer), camera(args.size, 2.2 * extent), "about 2 s"),
    ]
    print(f"{'image':14} {'first render':>13} {'next render':>12}   paper (Pentium 133)")
    for name, scene, cam, paper in jobs:
        image, first, again = timed_render(scene, cam, args.antialiasing)
        save_image(args.output_dir / name, image, background=BACKGROUND)
        print(f"{name:14} {first * 1000:10.0f} ms {again * 1000:9.0f} ms   {paper}")


if __name__ == "__main__":
    main()
