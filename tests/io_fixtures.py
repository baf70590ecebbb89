"""Writers of small volume files with known geometry for tests/test_io.py (each test writes its own)."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from pydicom.dataset import Dataset, FileDataset, FileMetaDataset
from pydicom.sequence import Sequence as DicomSequence
from pydicom.uid import CTImageStorage, EnhancedCTImageStorage, ExplicitVRLittleEndian, generate_uid

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])


def rotation(x_deg: float, y_deg: float, z_deg: float) -> np.ndarray:
    """Rotation matrix Rz @ Ry @ Rx (columns are the rotated axes)."""
    ax, ay, az = np.radians([x_deg, y_deg, z_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _ds(values: Sequence[float]) -> list[str]:
    """Decimal strings that fit DICOM's 16 characters."""
    return [f"{v:.7g}" for v in values]


def _ct_image(path: Path, sop_class: str, pixels: np.ndarray, series_uid: str, description: str) -> FileDataset:
    """A CT image's file with its pixels, ``pixels`` (..., rows, columns) uint16 or int16; geometry to be added."""
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = "1.2.826.0.1.3680043.8.498.1"
    ds.SeriesInstanceUID = series_uid
    ds.SeriesDescription = description
    ds.Modality = "CT"
    ds.Rows, ds.Columns = pixels.shape[-2:]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1 if pixels.dtype == np.int16 else 0
    ds.PixelData = np.ascontiguousarray(pixels.astype(pixels.dtype.newbyteorder("<"))).tobytes()
    return ds


def write_dicom_slice(path: Path, pixels: np.ndarray, *, position: Sequence[float],
                      orientation: Sequence[float], pixel_spacing: Sequence[float], series_uid: str,
                      instance: int, slope: float = 1.0, intercept: float = 0.0,
                      description: str = "") -> Path:
    """One single-frame CT image: ``pixels`` is (rows, columns) uint16 or int16."""
    ds = _ct_image(path, CTImageStorage, pixels, series_uid, description)
    ds.InstanceNumber = instance
    ds.ImagePositionPatient = _ds(position)
    ds.ImageOrientationPatient = _ds(orientation)
    ds.PixelSpacing = _ds(pixel_spacing)
    ds.SliceThickness = "1"
    ds.RescaleSlope = f"{slope:.7g}"
    ds.RescaleIntercept = f"{intercept:.7g}"
    ds.save_as(path, enforce_file_format=True)
    return path


def _item(**attributes: object) -> DicomSequence:
    """A sequence of one item holding these attributes (a functional group macro)."""
    item = Dataset()
    for keyword, value in attributes.items():
        setattr(item, keyword, value)
    return DicomSequence([item])


def write_enhanced_dicom(path: Path, stored: np.ndarray, *, origin: Sequence[float], axes: np.ndarray,
                         pixel_spacing: Sequence[float], slice_step: float, series_uid: str, slope: float = 1.0,
                         intercept: float = 0.0, frame_order: Sequence[int] | None = None) -> Path:
    """One multi-frame (enhanced) CT image of ``stored`` (nz, rows, cols), the geometry of write_dicom_series:
    frame n holds slice ``frame_order[n]``, its position in its per-frame functional group; orientation, pixel
    spacing and rescale in the shared one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    order = list(range(len(stored))) if frame_order is None else list(frame_order)
    ds = _ct_image(path, EnhancedCTImageStorage, stored[order], series_uid, "")
    ds.NumberOfFrames = len(order)
    shared = Dataset()
    shared.PlaneOrientationSequence = _item(ImageOrientationPatient=_ds([*axes[:, 0], *axes[:, 1]]))
    shared.PixelMeasuresSequence = _item(PixelSpacing=_ds(pixel_spacing), SliceThickness="1")
    shared.PixelValueTransformationSequence = _item(RescaleSlope=f"{slope:.7g}", RescaleIntercept=f"{intercept:.7g}",
                                                    RescaleType="HU")
    ds.SharedFunctionalGroupsSequence = DicomSequence([shared])
    frames = []
    for k in order:
        frame = Dataset()
        position = np.asarray(origin, dtype=np.float64) + k * slice_step * axes[:, 2]
        frame.PlanePositionSequence = _item(ImagePositionPatient=_ds(position))
        frames.append(frame)
    ds.PerFrameFunctionalGroupsSequence = DicomSequence(frames)
    ds.save_as(path, enforce_file_format=True)
    return path


def write_dicom_series(folder: Path, stored: np.ndarray, *, origin: Sequence[float], axes: np.ndarray,
                       pixel_spacing: Sequence[float], slice_step: float, series_uid: str, slope: float = 1.0,
                       intercept: float = 0.0, description: str = "", prefix: str = "im",
                       positions: Sequence[float] | None = None) -> list[Path]:
    """Slice k of ``stored`` (nz, rows, cols) at ``origin + offset_k * axes[:, 2]`` (LPS), with rows along
    ``axes[:, 0]`` and columns along ``axes[:, 1]``; offset_k is ``positions[k]`` or ``k * slice_step``.
    Files are written in a scrambled order under names and instance numbers that do not follow k."""
    folder.mkdir(parents=True, exist_ok=True)
    nz = stored.shape[0]
    offsets = [k * slice_step for k in range(nz)] if positions is None else list(positions)
    orientation = [*axes[:, 0], *axes[:, 1]]
    paths = []
    for n, k in enumerate(np.random.default_rng(nz).permutation(nz)):
        position = np.asarray(origin, dtype=np.float64) + offsets[k] * axes[:, 2]
        paths.append(write_dicom_slice(
            folder / f"{prefix}{n:03d}.dcm", stored[k], position=position, orientation=orientation,
            pixel_spacing=pixel_spacing, series_uid=series_uid, instance=nz - n, slope=slope,
            intercept=intercept, description=description,
        ))
    return paths


def write_image_pages(path: Path, slices: np.ndarray) -> Path:
    """A multi-page image (TIFF) of ``slices`` (nz, height, width[, channels]) through OpenImageIO."""
    pixels = slices if slices.ndim == 4 else slices[..., None]
    nz, height, width, channels = pixels.shape
    specs = [oiio.ImageSpec(width, height, channels, str(pixels.dtype)) for _ in range(nz)]
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), specs), oiio.geterror()
    for k in range(nz):
        if k:
            assert out.open(str(path), specs[k], "AppendSubimage"), out.geterror()
        assert out.write_image(np.ascontiguousarray(pixels[k])), out.geterror()
    out.close()
    return path


def write_image(path: Path, pixels: np.ndarray) -> Path:
    """One image file (PNG, TIFF...) of ``pixels`` (height, width[, channels])."""
    return write_image_pages(path, pixels[None])


def write_den(path: Path, volume: np.ndarray, *, byteorder: str = "<",
              claimed: Sequence[int] | None = None) -> Path:
    """A VolPack .den file of a uint8 ``volume`` (nz, ny, nx); ``claimed`` overrides the header's map size."""
    nz, ny, nx = volume.shape
    dims = tuple(claimed) if claimed is not None else (nx, ny, nz)
    box = [0, 0, 0, nx - 1, ny - 1, nz - 1, nx, ny, nz]
    boxes = box * 2 + [0, 0, 0, dims[0] - 1, dims[1] - 1, dims[2] - 1, *dims]
    header = struct.pack(byteorder + "29hi", 1, *boxes, 0, dims[0] * dims[1] * dims[2])
    path.write_bytes(header + volume.astype(np.uint8).tobytes())
    return path
