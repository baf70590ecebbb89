"""Volume file readers: every format on files written here with known geometry; bad input of every kind."""

from __future__ import annotations

import bz2
import gzip
import time
import tracemalloc
from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
import pytest

from hybrid_shearwarp.core.io import (
    VolumeReadError,
    detect_format,
    find_dicom_series,
    load_volume,
    read_volume_arrays,
    suggest_transfer,
)
from io_fixtures import (
    LPS_TO_RAS,
    rotation,
    write_den,
    write_dicom_series,
    write_dicom_slice,
    write_enhanced_dicom,
    write_image,
    write_image_pages,
)

BRAINSMALL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "brainsmall.den"


def world(matrix: np.ndarray, i: float, j: float, k: float) -> np.ndarray:
    return (matrix @ np.array([i, j, k, 1.0]))[:3]


def corners_and_inside(shape: tuple[int, int, int]) -> list[tuple[int, int, int]]:
    """Voxel indices (i, j, k) to check: the eight corners and one inside."""
    nz, ny, nx = shape
    corners = [(i, j, k) for i in (0, nx - 1) for j in (0, ny - 1) for k in (0, nz - 1)]
    return [*corners, (nx // 2, ny // 3, nz // 2)]


def ramp(shape: tuple[int, ...], dtype: type = np.uint16, start: int = 0) -> np.ndarray:
    """Distinct values, so that any axis mix-up shows."""
    return (start + np.arange(int(np.prod(shape)))).reshape(shape).astype(dtype)


def assert_raises_quickly(match: str, path: Path, **options: object) -> None:
    """Bad input is refused within a second and without allocating anything big."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(ValueError, match=match) as info:
            read_volume_arrays(path, **options)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - start < 1.0
    assert peak < 32 << 20, f"{peak} bytes allocated while refusing {path}"
    assert path.name in str(info.value)


# ---------------------------------------------------------------------------------------------------- DICOM


def test_dicom_axial_series_in_hounsfield_units(tmp_path: Path) -> None:
    stored = ramp((5, 6, 7), np.uint16, start=10)  # (slices, rows, columns)
    origin = np.array([-100.0, -80.0, 30.0])
    write_dicom_series(tmp_path / "ct", stored, origin=origin, axes=np.eye(3), pixel_spacing=(0.8, 0.6),
                       slice_step=2.5, series_uid="1.2.3.1", intercept=-1024.0)
    data, matrix = read_volume_arrays(tmp_path / "ct")
    assert data.shape == (5, 6, 7) and data.dtype == np.int16
    np.testing.assert_array_equal(data, stored.astype(np.int32) - 1024)
    for i, j, k in corners_and_inside(data.shape):
        lps = origin + (0.6 * i, 0.8 * j, 2.5 * k)  # PixelSpacing is (between rows, between columns)
        np.testing.assert_allclose(world(matrix, i, j, k), LPS_TO_RAS @ lps, atol=1e-4)
    assert matrix.dtype == np.float64 and matrix.shape == (4, 4)
    (tmp_path / "ct" / "DICOMDIR").write_bytes(b"\0" * 128 + b"DICM")  # the index of a CD: read its folder
    np.testing.assert_array_equal(read_volume_arrays(tmp_path / "ct" / "DICOMDIR")[1], matrix)
    half, _ = read_volume_arrays(tmp_path / "ct", downsample=2)  # integer HU stay integers
    assert half.shape == (2, 3, 3) and half.dtype == np.int16
    assert half[1, 2, 0] == np.rint(data[2:4, 4:6, 0:2].mean())


def test_dicom_oblique_series_with_fractional_rescale(tmp_path: Path) -> None:
    axes = rotation(20.0, -35.0, 60.0)
    stored = ramp((4, 5, 3), np.int16, start=-7)
    origin = np.array([12.5, -40.0, 88.0])
    files = write_dicom_series(tmp_path, stored, origin=origin, axes=axes, pixel_spacing=(1.25, 0.7),
                               slice_step=3.0, series_uid="1.2.3.2", slope=0.5, intercept=-1000.25)
    data, matrix = read_volume_arrays(files[2])  # any file of the series
    assert data.shape == (4, 5, 3) and data.dtype == np.float32
    np.testing.assert_array_equal(data, stored * 0.5 - 1000.25)
    for i, j, k in corners_and_inside(data.shape):
        lps = origin + 0.7 * i * axes[:, 0] + 1.25 * j * axes[:, 1] + 3.0 * k * axes[:, 2]
        np.testing.assert_allclose(world(matrix, i, j, k), LPS_TO_RAS @ lps, atol=1e-4)


def test_dicom_slices_stacked_against_the_normal_are_sorted_along_it(tmp_path: Path) -> None:
    axes = rotation(0.0, 0.0, 180.0)  # rows towards -x: the normal still points +z in LPS
    stored = ramp((3, 2, 2), np.uint16)
    write_dicom_series(tmp_path, stored, origin=(0.0, 0.0, 0.0), axes=axes, pixel_spacing=(1.0, 1.0),
                       slice_step=0.0, positions=[-4.0, -6.0, -8.0], series_uid="1.2.3.3")
    data, matrix = read_volume_arrays(tmp_path)
    np.testing.assert_array_equal(data, stored[::-1])  # lowest along the normal first
    np.testing.assert_allclose(world(matrix, 0, 0, 0), LPS_TO_RAS @ (axes[:, 2] * -8.0), atol=1e-5)
    np.testing.assert_allclose(matrix[:3, 2], LPS_TO_RAS @ (axes[:, 2] * 2.0), atol=1e-5)


def test_dicom_folder_with_several_series(tmp_path: Path) -> None:
    small = write_dicom_series(tmp_path, ramp((3, 4, 4)), origin=(0, 0, 0), axes=np.eye(3),
                               pixel_spacing=(1, 1), slice_step=1.0, series_uid="1.2.3.10",
                               description="scout", prefix="a")
    write_dicom_series(tmp_path / "sub", ramp((6, 4, 4)), origin=(0, 0, 0), axes=np.eye(3),
                       pixel_spacing=(1, 1), slice_step=1.0, series_uid="1.2.3.20", description="main",
                       prefix="b")
    (tmp_path / "notes.txt").write_text("not DICOM")
    assert [(s.uid, len(s.files)) for s in find_dicom_series(tmp_path)] == [("1.2.3.20", 6), ("1.2.3.10", 3)]
    reported = r"2 DICOM series; reading 1\.2\.3\.20 .* the others: 1\.2\.3\.10 \(CT 'scout', 3 image"
    with pytest.warns(UserWarning, match=reported):
        data, _ = read_volume_arrays(tmp_path)
    assert data.shape[0] == 6
    with pytest.warns(UserWarning, match="2 DICOM series"):
        data, _ = read_volume_arrays(tmp_path, series_uid="1.2.3.10")
    assert data.shape[0] == 3
    data, _ = read_volume_arrays(small[0])  # a file: its own series (its folder holds only that one)
    assert data.shape[0] == 3
    with pytest.raises(ValueError, match=r"no series has SeriesInstanceUID '9\.9'.*1\.2\.3\.20"):
        read_volume_arrays(tmp_path, series_uid="9.9")


@pytest.mark.parametrize("case, match", [
    ("gap", "uneven slice spacing"),
    ("duplicate", "at the same position"),
    ("size", "inconsistent slices.*pixels"),
    ("orientation", "inconsistent slices.*ImageOrientationPatient"),
])
def test_dicom_inconsistent_series(tmp_path: Path, case: str, match: str) -> None:
    positions = {"gap": [0, 1, 2, 4], "duplicate": [0, 1, 1, 2]}.get(case)
    write_dicom_series(tmp_path, ramp((4, 3, 3)), origin=(0, 0, 0), axes=np.eye(3), pixel_spacing=(1, 1),
                       slice_step=1.0, positions=positions, series_uid="1.2.3.4")
    if case in ("size", "orientation"):
        pixels = ramp((4, 3) if case == "size" else (3, 3))
        write_dicom_slice(tmp_path / "odd.dcm", pixels, position=(0, 0, 9),
                          orientation=(1, 0, 0, 0, 1, 0) if case == "size" else (0, 1, 0, 1, 0, 0),
                          pixel_spacing=(1, 1), series_uid="1.2.3.4", instance=9)
    with pytest.raises(ValueError, match=match) as info:
        read_volume_arrays(tmp_path)
    assert str(tmp_path) in str(info.value)


@pytest.mark.filterwarnings("ignore:Expected explicit VR", "ignore:Invalid value for VR")
def test_dicom_truncated_and_malformed_files(tmp_path: Path) -> None:
    files = write_dicom_series(tmp_path / "t", ramp((3, 16, 16)), origin=(0, 0, 0), axes=np.eye(3),
                               pixel_spacing=(1, 1), slice_step=1.0, series_uid="1.2.3.5")
    files[1].write_bytes(files[1].read_bytes()[:-100])
    with pytest.raises(ValueError, match=files[1].name):
        read_volume_arrays(tmp_path / "t")
    bad = tmp_path / "bad.dcm"
    bad.write_bytes(b"\0" * 128 + b"DICM" + b"\x02\x00\x10\x00garbage" * 5)
    with pytest.raises(ValueError, match="bad.dcm: not a DICOM image"):
        read_volume_arrays(bad)
    (tmp_path / "n").mkdir()
    write_dicom_slice(tmp_path / "n" / "x.dcm", ramp((3, 3)), position=(0, 0, float("nan")),
                      orientation=(1, 0, 0, 0, 1, 0), pixel_spacing=(1, 1), series_uid="1.2.3.6", instance=1)
    with pytest.raises(ValueError, match=r"x\.dcm: ImagePositionPatient is missing or malformed"):
        read_volume_arrays(tmp_path / "n")


def test_dicom_enhanced_multi_frame_image_reads_as_its_classic_series(tmp_path: Path) -> None:
    stored = ramp((5, 6, 7), np.int16)
    geometry = dict(origin=(3.0, -4.0, 5.0), axes=rotation(10.0, 20.0, 30.0), pixel_spacing=(0.8, 0.9),
                    slice_step=1.5, slope=2.0, intercept=-1024.0)
    classic = read_volume_arrays(write_dicom_series(tmp_path / "classic", stored, series_uid="1.2.3.30",
                                                    **geometry)[0].parent)
    # Frames out of order along the normal: sorted by their positions, as single-frame slices are.
    enhanced = read_volume_arrays(write_enhanced_dicom(tmp_path / "enhanced" / "multi.dcm", stored,
                                                       series_uid="1.2.3.31", frame_order=[3, 0, 4, 1, 2],
                                                       **geometry))
    np.testing.assert_array_equal(enhanced[0], classic[0])
    np.testing.assert_allclose(enhanced[1], classic[1], atol=1e-9)
    # Two frames at one position are reported with their frame numbers.
    write_enhanced_dicom(tmp_path / "twice" / "multi.dcm", stored, series_uid="1.2.3.32", frame_order=[0, 1, 1, 2],
                         **geometry)
    with pytest.raises(ValueError, match=r"multi\.dcm \(frame 3\): at the same position as multi\.dcm \(frame 2\)"):
        read_volume_arrays(tmp_path / "twice")


def test_dicom_enhanced_image_with_a_damaged_functional_group(tmp_path: Path) -> None:
    # pydicom converts elements when they are first used, after the file is opened: the failure must still come
    # out as a ValueError naming the file.
    path = write_enhanced_dicom(tmp_path / "e" / "multi.dcm", ramp((3, 4, 5), np.int16), origin=(0, 0, 0),
                                axes=np.eye(3), pixel_spacing=(1, 1), slice_step=1.0, series_uid="1.2.3.33")
    data = path.read_bytes()
    pixel_measures = b"\x28\x00\x10\x91SQ"  # (0028,9110) PixelMeasuresSequence, explicit VR little endian
    assert pixel_measures in data
    path.write_bytes(data.replace(pixel_measures, b"\x28\x00\x10\x91S\x1e"))
    with pytest.raises(ValueError, match=r"multi\.dcm: cannot read the DICOM header"):
        read_volume_arrays(tmp_path / "e")


def test_dicom_file_named_as_dicom_but_cut_short_is_reported(tmp_path: Path) -> None:
    # Shorter than the DICOM preamble it is not a DICOM file, and other files of a folder are ignored: without a
    # word the series would silently lose its last slice.
    pydicom = pytest.importorskip("pydicom")
    files = write_dicom_series(tmp_path / "s", ramp((4, 8, 8)), origin=(0, 0, 0), axes=np.eye(3),
                               pixel_spacing=(1, 1), slice_step=1.0, series_uid="1.2.3.7")
    last = max(files, key=lambda f: float(pydicom.dcmread(f).ImagePositionPatient[2]))
    last.write_bytes(last.read_bytes()[:60])
    (tmp_path / "s" / "notes.txt").write_text("not DICOM, and not named so: ignored")
    with pytest.warns(UserWarning, match=rf"skipped 1 file\(s\) named as DICOM .*: {last.name}$"):
        data, _ = read_volume_arrays(tmp_path / "s")
    assert data.shape[0] == 3


# ---------------------------------------------------------------------------------------------------- NIfTI


def nifti_affine() -> np.ndarray:
    affine = np.eye(4)
    affine[:3, :3] = rotation(10.0, 25.0, -40.0) @ np.diag([0.9, 1.1, 2.5])
    affine[:3, 3] = (-60.0, 15.0, 42.0)
    return affine


@pytest.mark.parametrize("name", ["v.nii", "v.nii.gz"])
def test_nifti_with_affine(tmp_path: Path, name: str) -> None:
    ijk = ramp((7, 5, 3), np.int16, start=-50)  # nibabel's order: [i, j, k]
    affine = nifti_affine()
    nib.save(nib.Nifti1Image(ijk, affine), tmp_path / name)
    data, matrix = read_volume_arrays(tmp_path / name)
    assert data.shape == (3, 5, 7) and data.dtype == np.int16
    for i, j, k in corners_and_inside(data.shape):
        assert data[k, j, i] == ijk[i, j, k]
        np.testing.assert_allclose(world(matrix, i, j, k), world(affine, i, j, k), atol=1e-4)


def test_nifti_scaled_and_4d(tmp_path: Path) -> None:
    img = nib.Nifti1Image(ramp((4, 3, 2, 2), np.int16), nifti_affine())
    img.header.set_slope_inter(0.25, 3.0)
    nib.save(img, tmp_path / "s.nii")
    with pytest.warns(UserWarning, match="holds 2 volumes"):
        data, _ = read_volume_arrays(tmp_path / "s.nii")
    assert data.shape == (2, 3, 4) and data.dtype == np.float32
    np.testing.assert_allclose(data, ramp((4, 3, 2, 2), np.int16)[..., 0].transpose(2, 1, 0) * 0.25 + 3.0)


def test_nifti_bad_files(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(ramp((40, 40, 40), np.int16), nifti_affine()), tmp_path / "t.nii")
    truncated = tmp_path / "t.nii"
    truncated.write_bytes(truncated.read_bytes()[:-1000])
    assert_raises_quickly("t.nii: truncated", truncated)
    nib.save(nib.Nifti1Image(ramp((40, 40, 40), np.int16), nifti_affine()), tmp_path / "t.nii.gz")
    compressed = tmp_path / "t.nii.gz"
    compressed.write_bytes(compressed.read_bytes()[:-200])
    with pytest.raises(ValueError, match="t.nii.gz: truncated"):
        read_volume_arrays(compressed)
    img = nib.Nifti1Image(ramp((3, 3, 3), np.int16), None)
    nan_affine = np.eye(4)
    nan_affine[0, 0] = np.nan
    img.header.set_sform(nan_affine, code=1)
    nib.save(img, tmp_path / "nan.nii")
    with pytest.raises(ValueError, match="nan.nii: the file's voxel-to-patient matrix is unusable"):
        read_volume_arrays(tmp_path / "nan.nii")
    (tmp_path / "junk.nii").write_bytes(b"\x01" * 400)
    with pytest.raises(ValueError, match="junk.nii: cannot read the NIfTI header"):
        read_volume_arrays(tmp_path / "junk.nii")
    huge = nib.Nifti1Image(np.zeros((2, 2, 2), np.float32), nifti_affine())
    huge.header.set_data_shape((30000, 30000, 30000))  # NIfTI-1 dimensions are 16-bit
    nib.save(nib.Nifti1Image(np.zeros((2, 2, 2), np.float32), nifti_affine()), tmp_path / "huge.nii")
    raw = bytearray((tmp_path / "huge.nii").read_bytes())
    raw[:348] = huge.header.binaryblock
    (tmp_path / "huge.nii").write_bytes(bytes(raw))
    assert_raises_quickly("huge.nii: truncated", tmp_path / "huge.nii")


# ---------------------------------------------------------------------------------------------------- NRRD


def nrrd_header(space: str = "left-posterior-superior") -> tuple[dict[str, object], np.ndarray, np.ndarray]:
    directions = (rotation(-15.0, 5.0, 30.0) @ np.diag([0.5, 0.75, 1.5])).T  # one row per axis
    origin = np.array([20.0, -10.0, 5.0])
    return {"space": space, "space directions": directions, "space origin": origin}, directions, origin


@pytest.mark.parametrize("encoding, detached", [("raw", False), ("gzip", False), ("bzip2", False),
                                                ("ascii", False), ("raw", True)])
def test_nrrd_space_directions_lps(tmp_path: Path, encoding: str, detached: bool) -> None:
    xyz = ramp((6, 4, 3), np.int16, start=-300)  # pynrrd's default order: [x, y, z]
    header, directions, origin = nrrd_header()
    header["encoding"] = encoding
    path = tmp_path / ("v.nhdr" if detached else "v.nrrd")
    nrrd.write(str(path), xyz, header, detached_header=detached)
    data, matrix = read_volume_arrays(path)
    assert data.shape == (3, 4, 6) and data.dtype == np.int16
    for i, j, k in corners_and_inside(data.shape):
        assert data[k, j, i] == xyz[i, j, k]
        lps = origin + i * directions[0] + j * directions[1] + k * directions[2]
        np.testing.assert_allclose(world(matrix, i, j, k), LPS_TO_RAS @ lps, atol=1e-9)


def test_nrrd_ras_space_big_endian_and_spacings(tmp_path: Path) -> None:
    xyz = ramp((3, 4, 5), np.float32) / 7
    header, directions, origin = nrrd_header("RAS")
    header["endian"] = "big"
    nrrd.write(str(tmp_path / "ras.nrrd"), xyz, header)
    data, matrix = read_volume_arrays(tmp_path / "ras.nrrd")
    np.testing.assert_array_equal(data, xyz.transpose(2, 1, 0))
    np.testing.assert_allclose(world(matrix, 2, 3, 4), origin + 2 * directions[0] + 3 * directions[1]
                               + 4 * directions[2], atol=1e-9)
    nrrd.write(str(tmp_path / "plain.nrrd"), xyz, {"spacings": [0.5, 2.0, 3.0]})
    _, matrix = read_volume_arrays(tmp_path / "plain.nrrd")
    np.testing.assert_allclose(matrix, np.diag([0.5, 2.0, 3.0, 1.0]))


def test_nrrd_bad_files(tmp_path: Path) -> None:
    header, _, _ = nrrd_header()
    header["encoding"] = "raw"
    nrrd.write(str(tmp_path / "t.nrrd"), ramp((30, 30, 30), np.int16), header)
    truncated = tmp_path / "t.nrrd"
    truncated.write_bytes(truncated.read_bytes()[:-500])
    assert_raises_quickly("t.nrrd: truncated", truncated)
    header["encoding"] = "gzip"
    nrrd.write(str(tmp_path / "t.gz.nrrd"), ramp((30, 30, 30), np.int16), header)
    cut = tmp_path / "t.gz.nrrd"
    cut.write_bytes(cut.read_bytes()[:-300])
    with pytest.raises(ValueError, match="t.gz.nrrd: truncated"):
        read_volume_arrays(cut)
    huge = "NRRD0004\ntype: float\ndimension: 3\nsizes: 100000 100000 100000\nencoding: {}\nendian: big\n\n"
    (tmp_path / "huge.nrrd").write_bytes(huge.format("raw").encode() + b"\0" * 4096)
    assert_raises_quickly("huge.nrrd: truncated", tmp_path / "huge.nrrd")
    (tmp_path / "huge_gz.nrrd").write_bytes(huge.format("gzip").encode() + gzip.compress(b"\0" * 4096))
    assert_raises_quickly("huge_gz.nrrd: the header claims .* compression", tmp_path / "huge_gz.nrrd")
    (tmp_path / "huge_bz.nrrd").write_bytes(huge.format("bzip2").encode() + bz2.compress(b"\0" * 4096))
    assert_raises_quickly("huge_bz.nrrd", tmp_path / "huge_bz.nrrd")
    (tmp_path / "lost.nhdr").write_text("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                                        "data file: lost.raw\n\n")
    with pytest.raises(ValueError, match=r"lost\.nhdr: its data file .*lost\.raw does not exist"):
        read_volume_arrays(tmp_path / "lost.nhdr")
    (tmp_path / "bad.nrrd").write_bytes(b"NRRD0004\ntype: float\nsizes: 1 two 3\n\n")
    with pytest.raises(ValueError, match="bad.nrrd: cannot read the NRRD header"):
        read_volume_arrays(tmp_path / "bad.nrrd")
    (tmp_path / "vector.nrrd").write_bytes(
        b"NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 2 2 2\nkinds: vector domain domain domain\n"
        b"encoding: raw\n\n" + bytes(24))
    with pytest.raises(ValueError, match="vector.nrrd: only scalar 2D/3D NRRD volumes are supported"):
        read_volume_arrays(tmp_path / "vector.nrrd")
    header = {"space": "LPS", "space directions": np.diag([1.0, np.inf, 1.0]), "space origin": np.zeros(3)}
    nrrd.write(str(tmp_path / "inf.nrrd"), ramp((2, 2, 2), np.uint8), header)
    with pytest.raises(ValueError, match="inf.nrrd: the file's voxel-to-patient matrix is unusable"):
        read_volume_arrays(tmp_path / "inf.nrrd")


# ---------------------------------------------------------------------------------------------------- images


def test_multipage_tiff_with_spacing(tmp_path: Path) -> None:
    slices = ramp((4, 5, 6), np.uint16, start=1000)  # (pages, rows from the top, columns)
    path = write_image_pages(tmp_path / "stack.tif", slices)
    data, matrix = read_volume_arrays(path, spacing=(0.5, 0.25, 2.0))
    assert data.dtype == np.uint16
    np.testing.assert_array_equal(data, slices)
    for i, j, k in corners_and_inside(data.shape):
        # Row 0 is the top of the picture: the highest y, so a top view shows each slice as a viewer does.
        np.testing.assert_allclose(world(matrix, i, j, k), (0.5 * i, 0.25 * (4 - j), 2.0 * k))


def test_folder_of_png_slices_in_natural_order(tmp_path: Path) -> None:
    slices = ramp((11, 3, 4), np.uint8)
    for k in range(11):
        colour = np.stack([slices[k], 255 - slices[k], np.zeros_like(slices[k])], axis=-1)
        write_image(tmp_path / f"slice_{k + 1}.png", colour if k % 2 else slices[k])
    (tmp_path / "readme.txt").write_text("slices 1..11")
    assert detect_format(tmp_path) == "images"
    data, matrix = read_volume_arrays(tmp_path)
    np.testing.assert_array_equal(data, slices)  # slice_2 before slice_10; the first channel of colour ones
    np.testing.assert_allclose(world(matrix, 3, 2, 10), (3.0, 0.0, 10.0))


def test_bad_images(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    write_image(tmp_path / "a" / "s1.png", ramp((3, 4), np.uint8))
    write_image(tmp_path / "a" / "s2.png", ramp((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"s2\.png: it is 4x4x1 pixels but slice 0 is 4x3x1"):
        read_volume_arrays(tmp_path / "a")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 50)
    with pytest.raises(ValueError, match="junk.png"):
        read_volume_arrays(tmp_path / "junk.png")
    path = write_image_pages(tmp_path / "t.tif", ramp((3, 64, 64), np.uint16))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="t.tif: truncated or malformed"):
        read_volume_arrays(path)
    with pytest.raises(ValueError, match=r"ok\.png: spacing must be 3 positive"):
        read_volume_arrays(write_image(tmp_path / "ok.png", ramp((2, 2), np.uint8)), spacing=(1, 0, 1))


# -------------------------------------------------------------------------------------------------- raw, den


def test_raw_big_endian_with_header(tmp_path: Path) -> None:
    volume = ramp((3, 4, 5), np.int16, start=-20)
    path = tmp_path / "v.raw"
    path.write_bytes(b"H" * 16 + volume.astype(">i2").tobytes())
    data, matrix = read_volume_arrays(path, shape=(5, 4, 3), dtype="int16", byteorder=">", spacing=(1, 2, 3),
                                      offset=16)
    np.testing.assert_array_equal(data, volume)
    assert data.dtype == np.int16 and data.dtype.isnative
    np.testing.assert_allclose(matrix, np.diag([1.0, 2.0, 3.0, 1.0]))


def test_raw_bad_layouts(tmp_path: Path) -> None:
    path = tmp_path / "v.raw"
    ramp((3, 4, 5), np.uint8).tofile(path)
    with pytest.raises(ValueError, match=r"v\.raw: shape \(5, 4, 4\) of uint8 needs 80 bytes .* 60 bytes"):
        read_volume_arrays(path, shape=(5, 4, 4), dtype="uint8")
    with pytest.raises(ValueError, match="if the file has a 20-byte header, pass offset=20"):
        read_volume_arrays(path, shape=(5, 4, 2), dtype="uint8")
    with pytest.raises(ValueError, match=r"v\.raw: a raw file needs shape="):
        read_volume_arrays(path, format="raw")
    with pytest.raises(ValueError, match="is not a numpy dtype"):
        read_volume_arrays(path, shape=(5, 4, 3), dtype="voxel")
    assert_raises_quickly("needs 8,000,000,000,000,000 bytes", path, shape=(100000,) * 3, dtype="float64")


def test_a_volume_one_voxel_thick_is_reported(tmp_path: Path) -> None:
    # It spans the voxel centres (the API's model): a single slice has no depth and renders invisible.
    with pytest.warns(UserWarning, match=r"one voxel thick along z \(3 x 2 x 1 voxels\).*renders invisible"):
        data, _ = read_volume_arrays(write_image(tmp_path / "one.png", ramp((2, 3), np.uint8)))
    assert data.shape == (1, 2, 3)


@pytest.mark.filterwarnings("ignore:.*one voxel thick")
def test_raw_dtypes_are_narrowed_to_the_renderers(tmp_path: Path) -> None:
    path = tmp_path / "v.raw"
    (ramp((2, 3, 4), np.float64) - 5).tofile(path)
    data, _ = read_volume_arrays(path, shape=(4, 3, 2), dtype="float64")
    assert data.dtype == np.int16 and data.min() == -5
    np.array([0, 1, 70000, 3], np.int32).tofile(path)
    data, _ = read_volume_arrays(path, shape=(4, 1, 1), dtype="int32")
    assert data.dtype == np.float32 and data[0, 0, 2] == 70000
    np.array([0.5, np.nan, -2.0, np.inf], np.float32).tofile(path)
    with pytest.warns(UserWarning, match="2 NaN or infinite voxel"):
        data, _ = read_volume_arrays(path, shape=(4, 1, 1), dtype="float32")
    np.testing.assert_array_equal(data.ravel(), [0.5, -2.0, -2.0, -2.0])


def test_den_written_here(tmp_path: Path) -> None:
    volume = ramp((3, 4, 5), np.uint8)
    for order in "<>":
        data, matrix = read_volume_arrays(write_den(tmp_path / "v.den", volume, byteorder=order),
                                          spacing=(1, 1, 2))
        np.testing.assert_array_equal(data, volume)
        np.testing.assert_allclose(world(matrix, 4, 3, 2), (4.0, 3.0, 4.0))
    path = write_den(tmp_path / "t.den", volume)
    path.write_bytes(path.read_bytes()[:-1])
    assert_raises_quickly("t.den: truncated", path)
    assert_raises_quickly("big.den: truncated", write_den(tmp_path / "big.den", volume, claimed=(1000,) * 3))
    (tmp_path / "x.den").write_bytes(b"\x07" * 100)
    with pytest.raises(ValueError, match="x.den: not a VolPack .den file"):
        read_volume_arrays(tmp_path / "x.den")


def test_brainsmall_den() -> None:
    if not BRAINSMALL.is_file():
        pytest.skip(f"{BRAINSMALL} is absent (the shared data folder is not mounted)")
    data, matrix = read_volume_arrays(BRAINSMALL)
    assert data.shape == (84, 128, 128) and data.dtype == np.uint8
    np.testing.assert_array_equal(matrix, np.eye(4))
    expected = np.frombuffer(BRAINSMALL.read_bytes()[-128 * 128 * 84:], np.uint8).reshape(84, 128, 128)
    np.testing.assert_array_equal(data, expected)
    assert suggest_transfer(data) == "mr"


# ---------------------------------------------------------------------------------------------------- options


def test_downsample_averages_blocks_and_moves_the_centres(tmp_path: Path) -> None:
    volume = ramp((5, 6, 8), np.float32) / 3  # nz = 5: the last slice is dropped
    path = tmp_path / "v.raw"
    volume.tofile(path)
    full, full_matrix = read_volume_arrays(path, shape=(8, 6, 5), dtype="float32", spacing=(1, 2, 3))
    data, matrix = read_volume_arrays(path, shape=(8, 6, 5), dtype="float32", spacing=(1, 2, 3), downsample=2)
    assert data.shape == (2, 3, 4)
    np.testing.assert_allclose(data[1, 2, 3], full[2:4, 4:6, 6:8].mean(), rtol=1e-6)
    block = [world(full_matrix, i, j, k) for i in (6, 7) for j in (4, 5) for k in (2, 3)]
    np.testing.assert_allclose(world(matrix, 3, 2, 1), np.mean(block, axis=0))


def test_size_limit_suggests_a_downsampling_that_fits(tmp_path: Path) -> None:
    path = tmp_path / "v.raw"
    ramp((8, 8, 8), np.uint8).tofile(path)
    layout = {"shape": (8, 8, 8), "dtype": "uint8"}
    with pytest.raises(ValueError, match=r"v\.raw: 8x8x8 voxels = 512 is more .*downsample=3 \(2x2x2 voxels"):
        read_volume_arrays(path, max_voxels=10, **layout)
    data, _ = read_volume_arrays(path, max_voxels=10, downsample=3, **layout)
    assert data.shape == (2, 2, 2) and data.dtype == np.uint8


@pytest.mark.parametrize("nx, ny, nz, dtype", [(512, 512, 2000, "int16"), (2048, 1216, 409, "uint8")])
def test_volumes_of_the_issue_are_refused_with_a_fitting_suggestion(tmp_path: Path, nx: int, ny: int, nz: int,
                                                                    dtype: str) -> None:
    path = tmp_path / "big.raw"
    with open(path, "wb") as f:  # sparse: no disk space used
        f.truncate(nx * ny * nz * np.dtype(dtype).itemsize)
    assert_raises_quickly(rf"big\.raw: {nx}x{ny}x{nz} voxels = .* is more than max_voxels=268,435,456; "
                          r"load it with downsample=2 \(", path, shape=(nx, ny, nz), dtype=dtype)


def test_downsampling_never_holds_the_whole_file(tmp_path: Path) -> None:
    path = tmp_path / "big.raw"
    with open(path, "wb") as f:
        f.truncate(1024 * 1024 * 64)
        f.seek(1024 * 1024 * 63 + 4)
        f.write(b"\x80" * 5)  # in the last slice, row 0, columns 4..8
    tracemalloc.start()
    try:
        data, _ = read_volume_arrays(path, shape=(1024, 1024, 64), dtype="uint8", downsample=4)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 32 << 20, f"{peak} bytes allocated for a 64 MB file"
    assert data.shape == (16, 256, 256) and data.dtype == np.uint8
    assert (data[15, 0, 1], data[15, 0, 2], data.sum()) == (8, 2, 10)  # 128 * 4 / 4**3, 128 / 4**3


def test_scale_and_option_errors(tmp_path: Path) -> None:
    path = write_den(tmp_path / "v.den", ramp((2, 2, 2), np.uint8))
    _, matrix = read_volume_arrays(path, spacing=(2, 2, 2), scale=0.001, downsample=None)
    np.testing.assert_allclose(matrix, np.diag([0.002, 0.002, 0.002, 1.0]))
    with pytest.raises(ValueError, match=r"v\.den: option\(s\) series_uid do not apply to den files"):
        read_volume_arrays(path, series_uid="1.2")
    with pytest.raises(ValueError, match="downsample must be a positive integer"):
        read_volume_arrays(path, downsample=1.5)
    with pytest.raises(ValueError, match="scale must be a positive number"):
        read_volume_arrays(path, scale=float("nan"))


def test_missing_and_unknown_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="nothing.nii: no such file or folder"):
        read_volume_arrays(tmp_path / "nothing.nii")
    (tmp_path / "data.xyz").write_bytes(b"\x01\x02" * 300)
    with pytest.raises(ValueError, match="data.xyz: unknown volume format"):
        read_volume_arrays(tmp_path / "data.xyz")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: the folder holds no DICOM files and no slice images"):
        read_volume_arrays(tmp_path / "empty")
    with pytest.raises(ValueError, match="unknown format='vdb'"):
        read_volume_arrays(tmp_path / "data.xyz", format="vdb")


def test_format_detected_from_content(tmp_path: Path) -> None:
    write_dicom_slice(tmp_path / "IM0001", ramp((2, 2)), position=(0, 0, 0), orientation=(1, 0, 0, 0, 1, 0),
                      pixel_spacing=(1, 1), series_uid="1.2.3.7", instance=1)
    nrrd.write(str(tmp_path / "volume"), ramp((2, 2, 2), np.uint8))
    assert detect_format(tmp_path / "IM0001") == "dicom"
    assert detect_format(tmp_path / "volume") == "nrrd"
    assert detect_format(tmp_path) == "dicom"


def test_suggest_transfer() -> None:
    ct = np.full((4, 4, 4), -1000, np.int16)
    ct[1:3, 1:3, 1:3] = 1200
    assert suggest_transfer(ct) == "ct"
    ct[0] = -3024  # padding outside the scanner's field of view
    assert suggest_transfer(ct) == "ct"
    assert suggest_transfer(np.linspace(0, 900, 64, dtype=np.float32).reshape(4, 4, 4)) == "mr"
    assert suggest_transfer(ramp((4, 4, 4), np.uint8)) == "mr"


@pytest.mark.parametrize("dtype", ["uint8", ">u2", ">i2", ">f4", "<f8"])
def test_load_volume_wraps_the_arrays(tmp_path: Path, dtype: str) -> None:
    path = tmp_path / "v.raw"
    (ramp((3, 4, 5), np.uint8) / 2).astype(dtype).tofile(path)
    layout = {"shape": (5, 4, 3), "dtype": dtype.strip("<>"), "byteorder": ">" if dtype[0] == ">" else "<"}
    volume = load_volume(path, spacing=(0.5, 0.5, 1.0), **layout)
    data, matrix = read_volume_arrays(path, spacing=(0.5, 0.5, 1.0), **layout)
    np.testing.assert_array_equal(volume.data, data)
    np.testing.assert_array_equal(volume.index_to_world, matrix)
    assert volume.data.dtype.isnative and issubclass(VolumeReadError, ValueError)
