"""Side-by-side benchmark of hybrid_shearwarp against VolPack on brainsmall.den (not a test).

Renders VolPack's example scene -- brainsmall.den with its classification (density ramp 0->0, 24->1, 255->1
times gradient-magnitude ramp 0->0, 5->0, 20->1, 221->1; min voxel opacity 0.05; max ray opacity 0.95), one
white directional light from (0.3, 0.3, 1), ambient 0.18, diffuse 0.35, specular 0.39, shininess 10 -- from
VolPack's example view (rotate 130 deg about Y, then -15 deg about X, parallel projection of the unit cube),
then N frames 5 degrees apart about the vertical axis, shaded, at several square image sizes, with both
renderers:

- VolPack (Debian's libvolpack1-dev): ``examples/volpack_harness.c`` is compiled with ``cc -O2`` into a
  temporary folder when ``volpack.h`` and ``libvolpack`` are present (the script says so, and carries on with
  our renderer alone, when they are not). VolPack is single-threaded.
- hybrid_shearwarp with ``threads=1`` and ``threads=0`` (all cores), at ``sampling_rate=1.0`` (classic
  shear-warp, one intermediate pixel per voxel, as VolPack) and at the default ``sampling_rate=None``.

Volumes: the original 128x128x84 and the same upsampled trilinearly to 256x256x168 (as the hybrid shear-warp
paper did for its Fig. 6). The harness upsamples and writes the voxels out, and exactly those bytes are fed to
our renderer (without VolPack, ``upsample_trilinear`` below computes the same bytes in numpy).

Matching the view: VolPack maps voxel index (i, j, k) into its unit cube by ``(i, j, k) / maxdim - dims /
(2 maxdim)``; that matrix is our Volume's ``index_to_world``, so our world is VolPack's object space.
VolPack's eye space is its model matrix applied to that (with VolPack's own rotation convention, see
``volpack_rotation``); its viewer is on the eye's -z side and its image, scanline 0 first as VolPack stores it
and as its example writes it, shows eye +x to the right and eye +y downwards. Our camera (looking down -Z, +Y
up, row 0 at the top) is therefore a half turn about x after the model matrix, then a step back;
orthographic, 1 world unit wide. VolPack samples pixel (x, y) at NDC (2x/w - 1, 2y/h - 1), ours at pixel
centres, so our projection is shifted by half a pixel and the two pixel grids coincide. VolPack's light is
fixed in eye space (vpShadeTable maps it into object space every frame): ours is a different Light every
frame (``light_in_world``). The script checks these matrices against the object-to-screen matrix that
VolPack reports for the saved frame.

Timings are wall-clock medians over the frames after one untimed warm-up frame. Shared machines are noisy, so
the frames are measured in rounds of ``--chunk`` frames, alternating: VolPack's run of a round's frames, then
ours of the same frames, a fraction of a second apart. Each time is the median over the rounds and each ratio
the median of the rounds' own ratios, so that a slow spell of the machine, which hits both renderers of a
round alike, does not move it.
Our renderer builds each principal axis's run-length encoding lazily: before the timed frames it renders one
frame per principal axis that the animation uses. Classification: VolPack's ``vpVolumeNormals`` (gradients +
encoded normals), ``vpClassifyVolume`` (classification + run-length encoding for all three axes) and
``vpClassifyScalars`` (both in one call) are timed separately; ours is three renders of a fresh Volume
looking down x, y and z, timed by the renderer's ``classify_seconds`` stat (else first minus cached render).

Usage::

    python examples/benchmark_volpack.py               # 72 frames, 256/512/1024 px, both volumes
    python examples/benchmark_volpack.py --frames 8 --sizes 512 --volumes 128x128x84 --chunk 8 --out out/volpack
"""

from __future__ import annotations

import argparse
import ctypes.util
import glob
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
PROJECT = HERE.parent
HARNESS_SOURCE = HERE / "volpack_harness.c"
DEFAULT_DATA = PROJECT.parent / "shared" / "data" / "brainsmall.den"
DEN_SHAPE = (84, 128, 128)  # (nz, ny, nx), x fastest
DEN_HEADER = 62
ORIGINAL = "128x128x84"
UPSAMPLED = "256x256x168"

START_Y_DEGREES = 130.0
START_X_DEGREES = -15.0
STEP_DEGREES = 5.0
LIGHT_EYE = (0.3, 0.3, 1.0)
MATERIAL = {"ambient": 0.18, "diffuse": 0.35, "specular": 0.39, "shininess": 10.0}
MAX_RAY_OPACITY = 0.95
MIN_VOXEL_OPACITY = 0.05
CAMERA_DISTANCE = 3.0  # the unit cube's corners are within 0.87 of the origin
# VolPack's eye space: its depth cueing and slice order put the front at z = -0.5 (vp_view.c: depth = 0.5 - z,
# depth 1 = front), so the viewer is on the -z side; the stored image has scanline y at eye y = y/h - 0.5.
# Our camera (x right, y up, looking down -Z, row 0 at the top) sees the same picture after a half turn
# about x -- a proper rotation, no mirroring needed.
EYE_TO_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])


# ----------------------------------------------------------------------------------------------------
# Data


def parse_dims(text: str) -> tuple[int, int, int]:
    try:
        nx, ny, nz = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"volume size must look like 256x256x168, got {text!r}") from None
    if min(nx, ny, nz) < 2:
        raise argparse.ArgumentTypeError(f"volume size must be at least 2 per axis, got {text!r}")
    return nx, ny, nz


def load_den(path: Path) -> np.ndarray:
    """brainsmall.den: the last 128*128*84 bytes (after a 62-byte header), x fastest -> (nz, ny, nx) uint8."""
    raw = path.read_bytes()
    count = int(np.prod(DEN_SHAPE))
    if len(raw) < count:
        raise ValueError(f"{path} holds {len(raw)} bytes, fewer than the {count} voxels of 128x128x84")
    return np.frombuffer(raw[len(raw) - count:], dtype=np.uint8).reshape(DEN_SHAPE)


def upsample_trilinear(data: np.ndarray, dims: tuple[int, int, int]) -> np.ndarray:
    """The harness's upsample() in numpy: destination voxel d samples source (d + 0.5) * n / N - 0.5
    (clamped), trilinear in float32 in the same order (x, then y, then z), rounded to nearest."""

    def axis(n_src: int, n_dst: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.clip((np.arange(n_dst) + 0.5) * (n_src / n_dst) - 0.5, 0, n_src - 1)
        i0 = np.floor(s).astype(np.intp)
        i1 = np.minimum(i0 + 1, n_src - 1)
        return i0, i1, (s - i0).astype(np.float32)

    nz, ny, nx = data.shape
    (xi0, xi1, xw), (yi0, yi1, yw), (zi0, zi1, zw) = axis(nx, dims[0]), axis(ny, dims[1]), axis(nz, dims[2])
    v = data.astype(np.float32)
    a, b = v[:, :, xi0], v[:, :, xi1]
    v = a + xw * (b - a)
    a, b = v[:, yi0, :], v[:, yi1, :]
    v = a + yw[:, None] * (b - a)
    a, b = v[zi0], v[zi1]
    v = a + zw[:, None, None] * (b - a)
    return np.floor(v + np.float32(0.5)).astype(np.uint8)


# ----------------------------------------------------------------------------------------------------
# VolPack's view, replicated


def volpack_rotation(axis: int, degrees: float) -> np.ndarray:
    """VolPack's VPLoadRotation (vp_linalg.c): note the signs -- it is the transpose of the usual rotation."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    m = np.eye(4)
    if axis == 0:
        m[1, 1], m[1, 2], m[2, 1], m[2, 2] = c, s, -s, c
    elif axis == 1:
        m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, -s, s, c
    else:
        m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, s, -s, c
    return m


def model_matrix(frame: int) -> np.ndarray:
    """VP_MODEL for a frame, with VP_CONCAT_LEFT: Ry(5 n) @ Rx(-15) @ Ry(130)."""
    start = volpack_rotation(0, START_X_DEGREES) @ volpack_rotation(1, START_Y_DEGREES)
    return volpack_rotation(1, STEP_DEGREES * frame) @ start


def principal_axis(frame: int) -> int:
    """VolPack's best_view_axis (FactorAffineView): the object axis most parallel to the view direction."""
    return int(np.argmax(np.abs(model_matrix(frame)[2, :3])))


def volpack_prematrix(dims: tuple[int, int, int]) -> np.ndarray:
    """VolPack's voxel-index -> unit-cube matrix (VPComputeViewTransform in vp_view.c)."""
    scale = 1.0 / max(dims)
    m = np.diag([scale, scale, scale, 1.0])
    m[:3, 3] = [-n * scale * 0.5 for n in dims]
    return m


def volpack_screen_matrix(dims: tuple[int, int, int], frame: int, size: int) -> np.ndarray:
    """Voxel index -> VolPack image coordinates (x right, y up from the bottom row, depth), as VP_SCREEN."""
    project = np.eye(4)  # vpWindow(VP_PARALLEL, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5)
    project[0, 0] = project[1, 1] = project[2, 2] = 2.0
    viewport = np.eye(4)
    viewport[0, 0] = viewport[0, 3] = viewport[1, 1] = viewport[1, 3] = 0.5 * size
    viewport[2, 2], viewport[2, 3] = -0.5, 0.5
    return viewport @ project @ model_matrix(frame) @ volpack_prematrix(dims)


def index_to_world(dims: tuple[int, int, int]) -> np.ndarray:
    """Our Volume's matrix: VolPack's voxel index -> unit cube (our world is VolPack's object space)."""
    return volpack_prematrix(dims)


def camera_matrices(model: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(world_to_camera, projection) for our Camera.

    VolPack's eye space e = model @ world has the viewer on the -z side (see EYE_TO_CAMERA) and its image,
    scanline 0 first as VolPack stores it and its example writes it, shows e_x to the right and e_y downwards.
    Our camera space, x right, y up, looking down -Z, is therefore (e_x, -e_y, -e_z): a half turn about x,
    then a step back."""
    step_back = np.eye(4)
    step_back[2, 3] = -CAMERA_DISTANCE
    world_to_camera = step_back @ EYE_TO_CAMERA @ model
    near, far = 0.01, 2 * CAMERA_DISTANCE + 10.0
    projection = np.zeros((4, 4))
    projection[0, 0] = projection[1, 1] = 2.0  # a view 1 world unit wide and high
    projection[2, 2] = -2 / (far - near)
    projection[2, 3] = -(far + near) / (far - near)
    projection[3, 3] = 1.0
    # VolPack samples pixel (x, y) at eye NDC (2x/w - 1, 2y/h - 1), our pixel centres are at camera NDC
    # ((x + 0.5) * 2/w - 1, 1 - (y + 0.5) * 2/h): shift by half a pixel so that the pixel grids coincide.
    projection[0, 3] += 1.0 / size
    projection[1, 3] -= 1.0 / size
    return world_to_camera, projection


def light_in_world(frame: int) -> np.ndarray:
    """Our Light.to_light for a frame.

    VolPack's light vector L is fixed in eye space. Its two-sided shading (the normal flipped towards
    V = (0, 0, 1); diffuse n.L; specular (n.H)^s with H = normalize(L + V), vp_shade.c) is unchanged when L
    and V are both negated, and the viewer really is on the -z side (V = (0, 0, -1)): the light is -L (as
    vpSetLight's manual says, L "points from the light source towards the object"). In world space:
    model^T @ -L."""
    eye = np.array(LIGHT_EYE) / np.linalg.norm(LIGHT_EYE)
    return model_matrix(frame)[:3, :3].T @ -eye


def check_camera(report: dict[str, Any], dims: tuple[int, int, int]) -> str:
    """Compare our replica of VolPack's matrices with the ones the harness printed for the saved frame."""
    model = np.array(report["model"]).reshape(4, 4)
    screen = np.array(report["screen"]).reshape(4, 4)
    frame, size = report["frame"], report["size"]
    ok_model = np.allclose(model, model_matrix(frame), atol=1e-9)
    ok_screen = np.allclose(screen, volpack_screen_matrix(dims, frame, size), atol=1e-7)
    # Our camera: voxel index -> our pixel coordinates (pixel centres at integers, x right, y down).
    world_to_camera, projection = camera_matrices(model_matrix(frame), size)
    corners = np.array([[i, j, k, 1.0] for i in (0, dims[0] - 1) for j in (0, dims[1] - 1)
                        for k in (0, dims[2] - 1)]).T
    camera = world_to_camera @ index_to_world(dims) @ corners
    ndc = projection @ camera
    ours_x = (ndc[0] + 1) / 2 * size - 0.5
    ours_row = (1 - ndc[1]) / 2 * size - 0.5
    vp = screen @ corners  # x, scanline, depth (1 = front)
    ok_pixels = np.allclose(ours_x, vp[0], atol=1e-6) and np.allclose(ours_row, vp[1], atol=1e-6)
    ok_depth = np.allclose(np.diff(camera[2]), np.diff(vp[2]), atol=1e-9)  # nearer = larger in both
    if ok_model and ok_screen and ok_pixels and ok_depth:
        return "camera check: VolPack's model and screen matrices match ours; pixel grids and depth agree"
    verdict = {True: "ok", False: "differs"}
    return (f"camera check FAILED: model {verdict[ok_model]}, screen {verdict[ok_screen]}, "
            f"pixel mapping {verdict[ok_pixels]}, depth order {verdict[ok_depth]}")


# ----------------------------------------------------------------------------------------------------
# VolPack harness


def find_volpack() -> tuple[bool, str]:
    header = Path("/usr/include/volpack.h")
    library = ctypes.util.find_library("volpack")
    if library is None:  # find_library needs ldconfig or gcc; look in the usual places
        candidates = [p for pattern in ("/usr/lib*/libvolpack.*", "/usr/lib*/*-linux-gnu/libvolpack.*",
                                        "/usr/local/lib*/libvolpack.*") for p in glob.glob(pattern)]
        library = next(iter(candidates), None)
    compiler = os.environ.get("CC", "cc")
    missing = []
    if not header.exists():
        missing.append(f"{header} (Debian/Ubuntu: apt install libvolpack1-dev)")
    if library is None:
        missing.append("libvolpack (Debian/Ubuntu: apt install libvolpack1-dev)")
    if shutil.which(compiler) is None:
        missing.append(f"a C compiler ({compiler!r}; set CC)")
    if missing:
        return False, "VolPack is ABSENT: missing " + "; ".join(missing) + " -- our renderer alone"
    return True, f"VolPack found: {header}, {library}"


def compile_harness(workdir: Path) -> Path:
    exe = workdir / "volpack_harness"
    compiler = os.environ.get("CC", "cc")
    cmd = [compiler, "-O2", "-o", str(exe), str(HARNESS_SOURCE), "-lvolpack", "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"compiling the VolPack harness failed ({' '.join(cmd)}):\n{result.stderr}")
    return exe


def run_harness(exe: Path, data_path: Path, dims: tuple[int, int, int], args: argparse.Namespace,
                workdir: Path, frames: range) -> tuple[dict[str, Any], Path | None]:
    tag = "x".join(map(str, dims))
    cmd = [str(exe), "-i", str(data_path), "-n", str(len(frames)), "-F", str(frames.start),
           "-s", ",".join(map(str, args.sizes)),
           "-c", args.volpack_color, "-o", str(workdir / f"volpack_{tag}"), "-f", str(args.save_frame)]
    raw_path = None
    if dims != parse_dims(ORIGINAL):
        raw_path = workdir / f"brain_{tag}.raw"
        cmd += ["-u", tag, "-W", str(raw_path)]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"the VolPack harness failed ({' '.join(cmd)}):\n{result.stderr}")
    out: dict[str, Any] = {"render": {}, "frame": {}}
    for line in result.stdout.splitlines():
        record = json.loads(line)
        kind = record.pop("type")
        if kind in ("render", "frame"):
            out[kind][record["size"]] = record
        else:
            out[kind] = record
    return out, raw_path


def read_pam(path: Path) -> np.ndarray:
    """The harness's PAM images (top row first) -> (h, w, channels) uint8."""
    blob = path.read_bytes()
    end = blob.index(b"ENDHDR\n") + len(b"ENDHDR\n")
    header = dict(line.split(" ", 1) for line in blob[:end].decode().splitlines()[1:-1])
    w, h, d = int(header["WIDTH"]), int(header["HEIGHT"]), int(header["DEPTH"])
    return np.frombuffer(blob[end:], dtype=np.uint8).reshape(h, w, d)


# ----------------------------------------------------------------------------------------------------
# Our renderer


@dataclass
class OurResult:
    ms_per_frame: float  # median over the frames
    min_ms: float
    image: np.ndarray | None = None  # the saved frame, (h, w, 4) float32 premultiplied
    stats: dict[str, float] = field(default_factory=dict)  # mean ms/frame of the renderer's *_seconds stats


def import_ours() -> tuple[Any, str]:
    try:
        import hybrid_shearwarp._core  # noqa: F401

        import hybrid_shearwarp as hsw
    except ImportError as exc:
        return None, (f"our renderer is NOT AVAILABLE: importing hybrid_shearwarp._core failed ({exc}); "
                      f"install it with `pip install --no-build-isolation -e {PROJECT}`")
    return hsw, f"our renderer: {Path(hsw.__file__).parent}"


class OurBenchmark:
    def __init__(self, hsw: Any, data: np.ndarray) -> None:
        self.hsw = hsw
        self.data = np.ascontiguousarray(data)
        nz, ny, nx = data.shape
        self.dims = (nx, ny, nz)
        self.matrix = index_to_world(self.dims)
        self.transfer = hsw.TransferFunction.volpack_brain()
        self.material = hsw.Material(**MATERIAL)
        self.volume = hsw.Volume(self.data, self.matrix)

    def scene(self, frame: int, volume: Any = None) -> Any:
        hsw = self.hsw
        return hsw.Scene(volume=volume or self.volume, transfer=self.transfer,
                         lights=[hsw.Light(light_in_world(frame))], material=self.material, shading=True)

    def camera(self, frame: int, size: int) -> Any:
        return self.camera_for_model(model_matrix(frame), size)

    def camera_for_model(self, model: np.ndarray, size: int) -> Any:
        world_to_camera, projection = camera_matrices(model, size)
        return self.hsw.Camera(world_to_camera, projection, size, size)

    def settings(self, threads: int, sampling_rate: float | None) -> dict[str, Any]:
        return {"threads": threads, "sampling_rate": sampling_rate, "max_ray_opacity": MAX_RAY_OPACITY,
                "min_voxel_opacity": MIN_VOXEL_OPACITY}

    def classify(self, threads: int) -> dict[str, Any]:
        """Classification + RLE build for a fresh Volume from its scalars (gradients, normals, classification and
        the run-length volumes of all three principal axes, like vpClassifyScalars): three small renders looking
        down x, y and z. Uses the renderer's ``classify_seconds`` stat when it reports one, else first renders
        minus cached renders."""
        hsw = self.hsw
        t0 = time.perf_counter()
        volume = hsw.Volume(self.data, self.matrix)
        setup_ms = (time.perf_counter() - t0) * 1e3
        settings = self.settings(threads, 1.0)
        half_turn_y, half_turn_x = volpack_rotation(1, 90.0), volpack_rotation(0, 90.0)
        jobs = [(self.scene(0, volume), self.camera_for_model(model, 64))
                for model in (np.eye(4), half_turn_y, half_turn_x)]  # down the z, x and y axes
        first_ms, reported = [], []
        for scene, camera in jobs:
            stats: dict[str, Any] = {}
            t0 = time.perf_counter()
            hsw.render(scene, camera, stats=stats, **settings)
            first_ms.append((time.perf_counter() - t0) * 1e3)
            reported.append(stats.get("classify_seconds"))
        cached_ms = []
        for scene, camera in jobs:
            t0 = time.perf_counter()
            hsw.render(scene, camera, **settings)
            cached_ms.append((time.perf_counter() - t0) * 1e3)
        if all(isinstance(v, (int, float)) for v in reported):
            per_axis = [float(v) * 1e3 for v in reported]
            method = "renderer's classify_seconds"
        else:
            per_axis = [max(f - c, 0.0) for f, c in zip(first_ms, cached_ms, strict=True)]
            method = "first render - cached render"
        return {"volume_setup_ms": setup_ms, "first_axis_ms": per_axis[0], "all_axes_ms": sum(per_axis),
                "per_axis_ms": per_axis, "method": method}

    def warm_up(self, size: int, frames: range, settings: dict[str, Any]) -> None:
        """One untimed render per principal axis the animation uses (VolPack has all three built before its
        timed frames; ours builds each axis's RLE lazily)."""
        seen: set[int] = set()
        for n in frames:
            axis = principal_axis(n)
            if axis not in seen:
                seen.add(axis)
                self.hsw.render(self.scene(n), self.camera(n, size), **settings)

    def run(self, size: int, frames: range, threads: int, sampling_rate: float | None,
            save_frame: int) -> OurResult:
        hsw = self.hsw
        settings = self.settings(threads, sampling_rate)
        jobs = {n: (self.scene(n), self.camera(n, size)) for n in frames}
        self.warm_up(size, frames, settings)
        times, image, sums = [], None, {}
        for n, (scene, camera) in jobs.items():
            stats: dict[str, Any] = {}
            t0 = time.perf_counter()
            img = hsw.render(scene, camera, stats=stats, **settings)
            times.append((time.perf_counter() - t0) * 1e3)
            if n == save_frame:
                image = img
            for key, value in stats.items():
                if key.endswith("_seconds") and isinstance(value, (int, float)):
                    name = key.removesuffix("_seconds") + "_ms"
                    sums[name] = sums.get(name, 0.0) + value
        breakdown = {key: total * 1e3 / len(frames) for key, total in sums.items()}
        return OurResult(float(np.median(times)), float(np.min(times)), image, breakdown)


# ----------------------------------------------------------------------------------------------------
# Images


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def volpack_rgb(image: np.ndarray) -> np.ndarray:
    """VolPack's premultiplied colour (i.e. over black) as (h, w, 3) uint8."""
    return np.repeat(image[..., :1], 3, axis=2) if image.shape[2] == 2 else image[..., :3]


def write_png(path: Path, rgb: np.ndarray) -> None:
    import OpenImageIO as oiio

    h, w, c = rgb.shape
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, c, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c), np.ascontiguousarray(rgb))
    if not buf.write(str(path)):
        raise RuntimeError(f"writing {path} failed: {buf.geterror()}")


# ----------------------------------------------------------------------------------------------------
# Main


def fmt_ms(value: float | None) -> str:
    return "-" if value is None else f"{value:8.2f}"


def fmt_ratio(value: float | None) -> str:
    return "     -" if value is None else f"{value:5.2f}x"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help="brainsmall.den (default: %(default)s)")
    parser.add_argument("--frames", type=int, default=72,
                        help="frames per size, 5 degrees apart (default 72)")
    parser.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")], default=[256, 512, 1024],
                        help="comma-separated square image sizes (default 256,512,1024)")
    parser.add_argument("--volumes", type=lambda s: [parse_dims(v) for v in s.split(",")],
                        default=[parse_dims(ORIGINAL), parse_dims(UPSAMPLED)],
                        help=f"comma-separated volume sizes: {ORIGINAL} and/or trilinear upsamplings such as "
                             f"{UPSAMPLED} (default both)")
    parser.add_argument("--out", type=Path, default=None,
                        help="write the saved frame of each renderer (composited over black) as PNG here")
    parser.add_argument("--save-frame", type=int, default=0, help="frame to save and compare (default 0)")
    parser.add_argument("--chunk", type=int, default=8,
                        help="frames per round: VolPack and ours alternate round by round (default 8)")
    parser.add_argument("--volpack-color", choices=("rgb", "gray"), default="rgb",
                        help="VolPack shader: rgb (3 channels, like ours; default) or gray (1 channel, as "
                             "the VolPack example; faster)")
    parser.add_argument("--no-ours", action="store_true", help="run VolPack only")
    parser.add_argument("--no-volpack", action="store_true", help="run our renderer only")
    parser.add_argument("--json", type=Path, default=None,
                        help="also write all measurements to this JSON file")
    args = parser.parse_args(argv)
    if args.frames < 1 or not 0 <= args.save_frame < args.frames or args.chunk < 1:
        parser.error("--frames and --chunk must be >= 1 and 0 <= --save-frame < --frames")

    if not args.data.exists():
        print(f"SKIP: {args.data} not found (brainsmall.den, see ../shared/data/README.md); "
              "nothing to benchmark.")
        return 0
    original = load_den(args.data)

    have_volpack, message = (False, "VolPack: skipped (--no-volpack)") if args.no_volpack else find_volpack()
    print(message)
    hsw, message = (None, "our renderer: skipped (--no-ours)") if args.no_ours else import_ours()
    print(message)
    if not have_volpack and hsw is None:
        print("Neither renderer is available: nothing to benchmark.")
        return 1
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    cores = os.cpu_count() or 1
    print(f"machine: {cores} logical cores, load average {os.getloadavg()[0]:.2f} "
          "(shared machines give noisy timings)")
    print(f"{args.frames} frames per size, {STEP_DEGREES:g} degrees apart about Y from VolPack's example "
          "view; untimed warm-up: 1 frame (VolPack), 1 frame per principal axis used (ours); "
          f"rounds of {args.chunk} frames alternating between the renderers, medians")

    results: dict[str, Any] = {"frames": args.frames, "sizes": args.sizes, "cores": cores, "volumes": {}}
    with tempfile.TemporaryDirectory(prefix="hsw_volpack_") as tmp:
        workdir = Path(tmp)
        exe = None
        if have_volpack:
            try:
                exe = compile_harness(workdir)
            except RuntimeError as exc:
                print(f"VolPack harness NOT BUILT: {exc}")
        for dims in args.volumes:
            tag = "x".join(map(str, dims))
            rounds = [measure_round(exe, hsw, original, dims, args, workdir,
                                    range(first, min(first + args.chunk, args.frames)))
                      for first in range(0, args.frames, args.chunk)]
            volpack, entry, rows = combine_rounds(rounds)
            results["volumes"][tag] = entry
            print_table(tag, rows, volpack, entry["ours"], cores, args, targets=dims == parse_dims(ORIGINAL))
            if volpack is not None and volpack["frame"]:
                print("  " + check_camera(next(iter(volpack["frame"].values())), dims))
    if args.out is not None:
        print(f"images (saved frame {args.save_frame}, premultiplied colour over black): {args.out}/")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0


def measure_round(exe: Path | None, hsw: Any, original: np.ndarray, dims: tuple[int, int, int],
                  args: argparse.Namespace, workdir: Path, frames: range) -> dict[str, Any]:
    """One round for one volume: VolPack's run of `frames` (classification and all sizes), then ours. Images
    are compared and written in the round that renders the saved frame."""
    last = args.save_frame in frames
    tag = "x".join(map(str, dims))
    entry: dict[str, Any] = {"volpack": None, "ours": {}}
    volpack = None
    data = original
    if exe is not None:
        volpack, raw_path = run_harness(exe, args.data, dims, args, workdir, frames)
        entry["volpack"] = dict(volpack)
        if raw_path is not None:  # the very bytes VolPack rendered
            data = np.fromfile(raw_path, dtype=np.uint8).reshape(dims[2], dims[1], dims[0])
    elif dims != parse_dims(ORIGINAL):
        data = upsample_trilinear(original, dims)
    if data.shape != (dims[2], dims[1], dims[0]):
        raise SystemExit(f"cannot make a {tag} volume (only {ORIGINAL} and upsamplings of it)")

    ours = OurBenchmark(hsw, data) if hsw is not None else None
    if ours is not None:
        entry["ours"]["classify"] = ours.classify(1)
        entry["ours"]["classify_all_cores"] = ours.classify(0)
        if volpack is not None:
            for key in ("classify", "classify_all_cores"):
                entry["ours"][key]["ratio"] = (entry["ours"][key]["all_axes_ms"] /
                                               volpack["classify"]["classify_scalars_ms"])
    rows = []
    for size in args.sizes:
        row: dict[str, Any] = {"size": size}
        if volpack is not None:
            row["volpack"] = volpack["render"][size]["median_ms"]
        vp_image = None
        if last and volpack is not None and size in volpack["frame"]:
            vp_image = read_pam(Path(volpack["frame"][size]["path"]))
            if args.out is not None:
                write_png(args.out / f"volpack_{tag}_{size}.png", volpack_rgb(vp_image))
        if ours is not None:
            for label, rate in (("sr1", 1.0), ("auto", None)):
                for threads in (1, 0):
                    res = ours.run(size, frames, threads, rate, args.save_frame)
                    row[f"{label}_t{threads}"] = res.ms_per_frame
                    if volpack is not None:
                        row[f"{label}_t{threads}_ratio"] = res.ms_per_frame / row["volpack"]
                    entry["ours"][f"{size}_{label}_t{threads}"] = {
                        "ms_per_frame": res.ms_per_frame, "min_ms": res.min_ms, "stats": res.stats}
                    if last and threads == 0 and res.image is not None:
                        ours_rgb = to_uint8(res.image[..., :3])
                        if vp_image is not None:
                            row[f"{label}_psnr"] = psnr(ours_rgb, volpack_rgb(vp_image))
                        if args.out is not None:
                            write_png(args.out / f"ours_{tag}_{size}_{label}.png", ours_rgb)
        rows.append(row)
    entry["rows"] = rows
    return {"volpack": volpack, "entry": entry}


def median_of(values: list[Any]) -> Any:
    """Numbers: their median; dicts: key by key (over the keys of all); lists of one length: item by item;
    anything else (paths, names): the last value."""
    if all(v == values[0] for v in values):
        return values[-1]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return float(np.median(values))
    if all(isinstance(v, dict) for v in values):
        keys = dict.fromkeys(k for v in values for k in v)
        return {k: median_of([v[k] for v in values if k in v]) for k in keys}
    if all(isinstance(v, list) for v in values) and len({len(v) for v in values}) == 1:
        return [median_of(list(items)) for items in zip(*values, strict=True)]
    return values[-1]


def combine_rounds(rounds: list[dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, Any], list[dict]]:
    """Medians over the rounds of every measurement (paths: of the round that wrote them)."""
    volpack = None if rounds[0]["volpack"] is None else median_of([r["volpack"] for r in rounds])
    entry = median_of([r["entry"] for r in rounds])
    entry["rounds"] = len(rounds)
    return volpack, entry, entry["rows"]


def print_table(tag: str, rows: list[dict[str, Any]], volpack: dict[str, Any] | None,
                ours: dict[str, Any], cores: int, args: argparse.Namespace, targets: bool) -> None:
    """`targets`: the issue's targets are for this volume (brainsmall itself); upsampled ones are
    reported against the same bounds for comparison."""
    print()
    who = f"VolPack {args.volpack_color} shader (1 thread)" if volpack is not None else "VolPack absent"
    print(f"brainsmall {tag}: {who} vs ours (1 thread / all {cores} cores); median ms/frame, "
          "ratio = ours / VolPack")
    print(f"{'':15}|{'sampling_rate=1.0':^44}|{'sampling_rate=None':^44}")
    cols = f" {'1 thread':>9} {'ratio':>6} {f'{cores} thr':>8} {'ratio':>6} {'PSNR':>8} "
    print(f"{'size':>5} {'VolPack':>8} |{cols}|{cols}")
    for row in rows:
        vp = row.get("volpack")
        line = f"{row['size']:>5} {fmt_ms(vp):>8} |"
        for label in ("sr1", "auto"):
            t1, t0 = row.get(f"{label}_t1"), row.get(f"{label}_t0")
            r1, r0 = row.get(f"{label}_t1_ratio"), row.get(f"{label}_t0_ratio")
            p = row.get(f"{label}_psnr")
            line += (f" {fmt_ms(t1):>9} {fmt_ratio(r1):>6} {fmt_ms(t0):>8} {fmt_ratio(r0):>6}"
                     f" {'-' if p is None else f'{p:5.1f} dB':>8} |")
        print(line.rstrip("|"))
    classify = ours.get("classify")
    if volpack is not None:
        c = volpack["classify"]
        print(f"  VolPack classify + RLE (all 3 axes): vpClassifyVolume {c['classify_ms']:.1f} ms, after "
              f"vpVolumeNormals {c['normals_ms']:.1f} ms (gradients + encoded normals; sum "
              f"{c['normals_ms'] + c['classify_ms']:.1f} ms); vpClassifyScalars (both in one) "
              f"{c['classify_scalars_ms']:.1f} ms")
    if classify is not None:
        every_core = ours.get("classify_all_cores", {}).get("all_axes_ms")
        line = (f"  ours classify + RLE from the scalars (all 3 axes): {classify['all_axes_ms']:.1f} ms on 1 thread"
                f" (first axis {classify['first_axis_ms']:.1f} ms; {classify['method']}), "
                f"{every_core:.1f} ms on {cores} cores")
        if volpack is not None:
            c = volpack["classify"]
            both = c["normals_ms"] + c["classify_ms"]
            line += (f": vpClassifyScalars x{classify['ratio']:.2f} on 1 thread, "
                     f"x{ours['classify_all_cores']['ratio']:.2f} on {cores} cores; "
                     f"1 thread {classify['all_axes_ms'] / both:.2f}x normals + classify, "
                     f"{classify['all_axes_ms'] / c['classify_ms']:.2f}x vpClassifyVolume alone")
        print(line)
    for size in (512,) if any(r["size"] == 512 for r in rows) else ():
        parts = []
        if volpack is not None:
            parts.append(f"VolPack shade table {volpack['render'][size]['shade_table_ms']:.2f} ms")
        breakdown = ours.get(f"{size}_sr1_t1", {}).get("stats", {})
        if breakdown:
            keys = [k for k in breakdown if k != "total_ms"]
            parts.append("ours " + ", ".join(f"{k[:-3]} {breakdown[k]:.2f}" for k in sorted(keys)) + " ms")
        if parts:
            print(f"  per frame at {size} px, 1 thread, sampling_rate=1: " + "; ".join(parts))
    for r in rows:
        if r["size"] != 512 or "volpack" not in r or "sr1_t1" not in r:
            continue
        one, all_ = r["sr1_t1_ratio"], r["sr1_t0_ratio"]
        heading = "targets" if targets else "for comparison (the targets are brainsmall's)"
        line = (f"  {heading} at 512 px, sampling_rate=1: 1 thread {one:.2f}x (<= 1.0x: "
                f"{'met' if one <= 1.0 else 'NOT met'}), all cores {all_:.2f}x (<= 0.6x: "
                f"{'met' if all_ <= 0.6 else 'NOT met'})")
        if classify is not None and volpack is not None:
            # VolPack's classification from the scalars is vpClassifyScalars (vpClassifyVolume alone starts from
            # the gradients and normals vpVolumeNormals made): that is the like-for-like call.
            for label, key in (("1 thread", "classify"), ("all cores", "classify_all_cores")):
                ratio = ours[key]["ratio"]
                line += (f", classify + RLE ({label}) {ratio:.2f}x vpClassifyScalars "
                         f"(<= 1.0x: {'met' if ratio <= 1 else 'NOT met'})")
        print(line)


if __name__ == "__main__":
    sys.exit(main())
