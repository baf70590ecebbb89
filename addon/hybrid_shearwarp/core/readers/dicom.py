"""DICOM series through pydicom: one single-frame file per slice, as CT and MR scanners write them, or
multi-frame (enhanced) images whose frames are the slices (their geometry in the per-frame and shared functional
groups), or both in one series.

Geometry, as DICOM defines it (PS3.3 C.7.6.2): ImageOrientationPatient holds the direction of a row (the way
the column index i grows) and of a column (the way the row index j grows) in patient LPS; PixelSpacing is
(spacing between rows, spacing between columns), i.e. (along j, along i). Slices are sorted by their
ImagePositionPatient projected on the slice normal (row x column), and the step between them comes from the
positions themselves (so a gantry tilt shears the grid as it should), checked to be uniform.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .common import Source, VolumeReadError, reading, require

DICOM_OPTIONS = ("series_uid",)
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
# Tolerances for "the same" orientation (direction cosines), pixel spacing (relative) and slice step (mm).
_ORIENTATION_TOL = 1e-4
_SPACING_TOLERANCE = 1e-4
_STEP_TOLERANCE_MM = 0.02
_STEP_TOLERANCE_RELATIVE = 0.01
# Names of files meant to be DICOM: one that is not (cut short, damaged) is reported rather than ignored.
_DICOM_SUFFIXES = (".dcm", ".dicom", ".ima")


def is_dicom_file(path: Path) -> bool:
    """A DICOM Part 10 file: 'DICM' after the 128-byte preamble."""
    try:
        with open(path, "rb") as f:
            return f.read(132)[128:] == b"DICM"
    except OSError:
        return False


class _Frame:
    """One frame of a multi-frame (enhanced) image, with the attributes a single-frame slice has at its top
    level (ImagePositionPatient, ImageOrientationPatient, PixelSpacing, rescale...), read from the frame's own
    functional groups, else the shared ones, else the image's top level."""

    _MACROS = (("PlanePositionSequence", ("ImagePositionPatient",)),
               ("PlaneOrientationSequence", ("ImageOrientationPatient",)),
               ("PixelMeasuresSequence", ("PixelSpacing", "SliceThickness", "SpacingBetweenSlices")),
               ("PixelValueTransformationSequence", ("RescaleSlope", "RescaleIntercept")))

    def __init__(self, ds: Any, frame: int) -> None:
        self.frame = frame
        self._image = ds
        per_frame = ds.get("PerFrameFunctionalGroupsSequence") or []
        shared = ds.get("SharedFunctionalGroupsSequence") or []
        groups = ([per_frame[frame]] if frame < len(per_frame) else []) + list(shared[:1])
        self._values: dict[str, Any] = {}
        for sequence, keywords in self._MACROS:
            for keyword in keywords:
                for group in groups:
                    items = group.get(sequence)
                    if items and keyword in items[0]:
                        self._values[keyword] = items[0].get(keyword)
                        break

    def get(self, keyword: str, default: Any = None) -> Any:
        return self._values[keyword] if keyword in self._values else self._image.get(keyword, default)

    def __getattr__(self, keyword: str) -> Any:
        value = self.get(keyword)
        if value is None:
            raise AttributeError(keyword)
        return value


def _frames(ds: Any) -> list[Any]:
    """A classic single-frame image as it is; an enhanced (multi-frame) one as its frames."""
    count = int(ds.get("NumberOfFrames", 1) or 1)
    if count <= 1 and "PerFrameFunctionalGroupsSequence" not in ds:
        return [ds]
    return [_Frame(ds, frame) for frame in range(count)]


def _where(entry: tuple[Path, Any], full: bool = True) -> str:
    """A slice for messages: its file (path or name), and its frame in a multi-frame image."""
    file, header = entry
    name = str(file) if full else file.name
    return f"{name} (frame {header.frame + 1})" if isinstance(header, _Frame) else name


@dataclass(frozen=True)
class DicomSeries:
    """One series of image files found in a folder."""

    uid: str
    description: str
    modality: str
    files: tuple[Path, ...]

    def __str__(self) -> str:
        label = " ".join(x for x in (self.modality, repr(self.description) if self.description else "") if x)
        return f"{self.uid} ({label + ', ' if label else ''}{len(self.files)} image(s))"


def _root(path: Path) -> Path:
    """A DICOMDIR (the index of a CD or an export) stands for its whole folder."""
    return path.parent if path.is_file() and path.name.upper() == "DICOMDIR" else path


def _candidate_files(path: Path) -> list[Path]:
    if path.is_file():
        folders = [(path.parent, [p.name for p in path.parent.iterdir()])]
    else:
        folders = [(Path(root), names) for root, _, names in sorted(os.walk(path))]
    return [folder / name for folder, names in folders for name in sorted(names)
            if not name.startswith(".") and name.upper() != "DICOMDIR" and (folder / name).is_file()]


def _scan(path: Path) -> dict[str, list[tuple[Path, Any]]]:
    """Image headers (no pixels) grouped by SeriesInstanceUID, largest series first."""
    pydicom = require("pydicom", "pydicom", path)
    series: dict[str, list[tuple[Path, Any]]] = {}
    unreadable: list[str] = []
    for file in _candidate_files(path):
        if not is_dicom_file(file):
            # Other files are ignored (folders hold reports, thumbnails, XML...), but one named as DICOM is
            # likely a truncated slice: the series would lose it with no word.
            if file.suffix.lower() in _DICOM_SUFFIXES:
                unreadable.append(file.name)
            continue
        with reading(file, "the DICOM header"):  # pydicom parses lazily: elements are read as they are used
            ds = pydicom.dcmread(file, stop_before_pixels=True)
            if "Rows" in ds:  # image objects only (not reports, structure sets, presentation states...)
                uid = str(ds.get("SeriesInstanceUID", ""))
                series.setdefault(uid, []).extend((file, frame) for frame in _frames(ds))
    if unreadable:
        listed = ", ".join(unreadable[:5]) + (f" and {len(unreadable) - 5} more" if len(unreadable) > 5 else "")
        warnings.warn(f"{path}: skipped {len(unreadable)} file(s) named as DICOM that are not DICOM files "
                      f"(truncated or damaged?): {listed}", stacklevel=4)
    return dict(sorted(series.items(), key=lambda item: -len(item[1])))


def _summary(uid: str, headers: list[tuple[Path, Any]]) -> DicomSeries:
    file, ds = headers[0]
    with reading(file, "the DICOM header"):
        description, modality = str(ds.get("SeriesDescription", "")), str(ds.get("Modality", ""))
    return DicomSeries(uid, description, modality, tuple(dict.fromkeys(f for f, _ in headers)))


def find_series(path: Path) -> list[DicomSeries]:
    """The image series of a DICOM folder (or of the folder of one file), largest first."""
    return [_summary(uid, headers) for uid, headers in _scan(_root(path)).items()]


def _choose(path: Path, series: dict[str, list[tuple[Path, Any]]], series_uid: str | None) -> str:
    own = next((uid for uid, headers in series.items() if any(f == path for f, _ in headers)), None)
    if path.is_file() and own is None:
        raise VolumeReadError(f"{path}: not a DICOM image (no pixel rows and columns: a report, or damaged?)")
    if not series:
        raise VolumeReadError(f"{path}: no DICOM images in the folder")
    if series_uid is not None and series_uid not in series:
        listing = "; ".join(str(_summary(uid, h)) for uid, h in series.items())
        raise VolumeReadError(f"{path}: no series has SeriesInstanceUID {series_uid!r}; found {listing}")
    chosen = series_uid or own or next(iter(series))
    if len(series) > 1:
        others = "; ".join(str(_summary(uid, h)) for uid, h in series.items() if uid != chosen)
        warnings.warn(
            f"{path}: {len(series)} DICOM series; reading {_summary(chosen, series[chosen])}; the others: "
            f"{others}. Choose one with series_uid=", stacklevel=4,
        )
    return chosen


def _vector(ds: Any, keyword: str, count: int, file: Path) -> np.ndarray:
    value = ds.get(keyword)
    try:
        v = np.array([float(x) for x in value], dtype=np.float64)
    except (TypeError, ValueError):
        v = np.array([])
    if v.shape != (count,) or not np.isfinite(v).all():
        raise VolumeReadError(
            f"{file}: {keyword} is missing or malformed ({value!r}): not a slice of a 3D series"
        )
    return v


def _rescale(ds: Any) -> tuple[float, float]:
    slope, intercept = ds.get("RescaleSlope"), ds.get("RescaleIntercept")
    return (float(slope) if slope not in (None, "") else 1.0,
            float(intercept) if intercept not in (None, "") else 0.0)


def _slice_position(file: Path, ds: Any, first_file: Path, size: tuple[int, int], orientation: np.ndarray,
                    spacing: np.ndarray) -> np.ndarray:
    """A slice's ImagePositionPatient, once it is checked to be a greyscale slice like the series' first."""
    if int(ds.get("SamplesPerPixel", 1) or 1) != 1:
        raise VolumeReadError(f"{file}: colour DICOM images are not supported (CT and MR are greyscale)")
    rows, cols = size
    mismatch = ""
    if (int(ds.Rows), int(ds.Columns)) != (rows, cols):
        mismatch = f"{ds.Columns}x{ds.Rows} pixels, but {first_file.name} has {cols}x{rows}"
    elif np.abs(_vector(ds, "ImageOrientationPatient", 6, file) - orientation).max() > _ORIENTATION_TOL:
        mismatch = f"ImageOrientationPatient differs from {first_file.name}'s"
    elif (np.abs(_vector(ds, "PixelSpacing", 2, file) - spacing) > _SPACING_TOLERANCE * spacing).any():
        mismatch = f"PixelSpacing differs from {first_file.name}'s"
    if mismatch:
        raise VolumeReadError(f"{file}: inconsistent slices in one series: {mismatch}")
    return _vector(ds, "ImagePositionPatient", 3, file)


def _geometry(headers: list[tuple[Path, Any]]) -> tuple[list[tuple[Path, Any]], np.ndarray]:
    """Slices sorted along the normal, and the index-to-LPS matrix."""
    first_file, first = headers[0]
    with reading(first_file, "the DICOM header"):
        rows, cols = int(first.Rows), int(first.Columns)
        orientation = _vector(first, "ImageOrientationPatient", 6, first_file)
        spacing = _vector(first, "PixelSpacing", 2, first_file)
    positions = []
    for file, ds in headers:
        with reading(file, "the DICOM header"):  # pydicom parses lazily: a damaged element fails here
            positions.append(_slice_position(file, ds, first_file, (rows, cols), orientation, spacing))
    row_dir, col_dir = orientation[:3], orientation[3:]
    normal = np.cross(row_dir, col_dir)
    if np.linalg.norm(row_dir) < 0.5 or np.linalg.norm(col_dir) < 0.5 or np.linalg.norm(normal) < 0.5:
        raise VolumeReadError(f"{first_file}: degenerate ImageOrientationPatient {orientation.tolist()}")
    row_dir, col_dir = row_dir / np.linalg.norm(row_dir), col_dir / np.linalg.norm(col_dir)
    normal /= np.linalg.norm(normal)
    order = np.argsort(np.array(positions) @ normal, kind="stable")
    headers = [headers[n] for n in order]
    p = np.array(positions)[order]
    if len(p) > 1:
        step = (p[-1] - p[0]) / (len(p) - 1)
        steps = np.diff(p, axis=0)
        along = steps @ normal
        if along.min() < _STEP_TOLERANCE_MM:
            n = int(np.argmin(along))
            raise VolumeReadError(
                f"{_where(headers[n + 1])}: at the same position as {_where(headers[n], full=False)}, and "
                f"{int((along < _STEP_TOLERANCE_MM).sum())} slice(s) in all share a position with another "
                "(several acquisitions or echoes in one series?)"
            )
        deviation = np.linalg.norm(steps - step, axis=1)
        tolerance = _STEP_TOLERANCE_MM + _STEP_TOLERANCE_RELATIVE * np.linalg.norm(step)
        if deviation.max() > tolerance:
            n = int(np.argmax(deviation))
            raise VolumeReadError(
                f"{_where(headers[n + 1])}: uneven slice spacing: {np.linalg.norm(steps[n]):.4g} mm from "
                f"{_where(headers[n], full=False)}, while the series averages {np.linalg.norm(step):.4g} mm "
                "(a missing slice, or slices of several stacks in one series?)"
            )
    else:
        thickness = first.get("SpacingBetweenSlices") or first.get("SliceThickness") or 1.0
        step = normal * float(thickness)
    matrix = np.eye(4)
    matrix[:3, 0] = row_dir * spacing[1]
    matrix[:3, 1] = col_dir * spacing[0]
    matrix[:3, 2] = step
    matrix[:3, 3] = p[0]
    return headers, matrix


@contextmanager
def open_dicom(path: Path, series_uid: str | None = None) -> Iterator[Source]:
    pydicom = require("pydicom", "pydicom", path)
    path = _root(path)
    series = _scan(path)
    headers, lps = _geometry(series[_choose(path, series, series_uid)])
    rows, cols = int(headers[0][1].Rows), int(headers[0][1].Columns)

    decoded: dict[Path, np.ndarray] = {}  # the last multi-frame image's frames, read once for all of them

    def read_slab(k0: int, k1: int) -> np.ndarray:
        slices = []
        for file, header in headers[k0:k1]:
            with reading(file, "the DICOM pixel data"):
                if isinstance(header, _Frame):
                    if file not in decoded:
                        decoded.clear()
                        decoded[file] = pydicom.dcmread(file).pixel_array
                    frames = decoded[file]  # (frames, rows, columns), or (rows, columns) for a single frame
                    pixels = frames if frames.ndim == 2 else frames[header.frame]
                else:
                    pixels = pydicom.dcmread(file).pixel_array
            if pixels.shape != (rows, cols):
                raise VolumeReadError(f"{file}: pixel data of shape {pixels.shape}, expected {(rows, cols)}")
            with reading(file, "the DICOM header"):
                slope, intercept = _rescale(header)
            if (slope, intercept) == (1.0, 0.0):
                slices.append(pixels)
            elif slope.is_integer() and intercept.is_integer():  # integer HU stay integers (int16 storage)
                slices.append(pixels.astype(np.int64) * int(slope) + int(intercept))
            else:
                slices.append(pixels * slope + intercept)
        return np.stack(slices)

    yield Source(path, (len(headers), rows, cols), LPS_TO_RAS @ lps, read_slab)
