"""Image stacks through OpenImageIO: a multi-page TIFF (one page per slice) or a folder of slice images.

Slices are taken in page order, or in the natural order of the file names (``s2.png`` before ``s10.png``);
greyscale, or the first channel of colour images, in the file's own pixel type. Images store no geometry:
``spacing=(sx, sy, sz)`` gives the voxel size (default 1 mm). Image row 0 is the top of the picture, so j runs
towards -y: looking down the world's -Z axis (Blender's top view) shows every slice as an image viewer does.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from .common import Source, VolumeReadError, require, spacing_matrix

IMAGE_OPTIONS = ("spacing",)
IMAGE_EXTENSIONS = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")


def _natural_key(path: Path) -> list[Any]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def image_files(folder: Path) -> list[Path]:
    """The slice images of a folder, in natural order of their names."""
    files = [p for p in folder.iterdir()
             if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS]
    return sorted(files, key=_natural_key)


class _Slices:
    """Reads slice ``k`` as page ``page`` of ``file``, keeping the last file open for the next page."""

    def __init__(self, oiio: ModuleType, slices: list[tuple[Path, int]], size: tuple[int, int]) -> None:
        self.oiio, self.slices, self.size = oiio, slices, size
        self.file: Path | None = None
        self.input: Any = None

    def open(self, file: Path) -> Any:
        if file != self.file:
            self.close()
            self.input = self.oiio.ImageInput.open(str(file))
            if self.input is None:
                raise VolumeReadError(f"{file}: cannot open the image: {self.oiio.geterror()}")
            self.file = file
        return self.input

    def close(self) -> None:
        if self.input is not None:
            self.input.close()
        self.file, self.input = None, None

    def spec(self, file: Path, page: int) -> tuple[int, int, int]:
        """(width, height, depth) of one page."""
        image = self.open(file)
        if not image.seek_subimage(page, 0):
            raise VolumeReadError(f"{file}: cannot read page {page}: {image.geterror()}")
        spec = image.spec()
        return spec.width, spec.height, spec.depth

    def __call__(self, k0: int, k1: int) -> np.ndarray:
        width, height = self.size
        out = []
        for file, page in self.slices[k0:k1]:
            pixels = self.open(file).read_image(page, 0, 0, 1, self.oiio.UNKNOWN)
            if pixels is None:
                raise VolumeReadError(f"{file}: truncated or malformed page {page}: {self.input.geterror()}")
            out.append(np.asarray(pixels).reshape(height, width))
        return np.stack(out)


def _page_count(slices: _Slices, file: Path) -> int:
    image = slices.open(file)
    pages = 0
    while image.seek_subimage(pages, 0):
        pages += 1
    # The end of the pages is silent or names the file; a page directory that cannot be read is damage.
    error = image.geterror()
    if pages == 0 or "directory" in error.lower():
        raise VolumeReadError(f"{file}: truncated or malformed image after {pages} page(s): {error}")
    return pages


@contextmanager
def open_images(path: Path, spacing: object = (1.0, 1.0, 1.0)) -> Iterator[Source]:
    oiio = require("OpenImageIO", "OpenImageIO", path)
    matrix = spacing_matrix(spacing, f"{path}: spacing")
    reader = _Slices(oiio, [], (0, 0))
    try:
        if path.is_dir():
            files = image_files(path)
            if not files:
                raise VolumeReadError(f"{path}: no slice images ({' '.join(IMAGE_EXTENSIONS)}) in the folder")
            reader.slices = [(f, 0) for f in files]
        else:
            reader.slices = [(path, page) for page in range(_page_count(reader, path))]
        first = reader.spec(*reader.slices[0])
        for file, page in reader.slices:
            size = reader.spec(file, page)
            if size != first or size[2] != 1:
                where = f"page {page}" if file == path else "it"
                raise VolumeReadError(
                    f"{file}: {where} is {size[0]}x{size[1]}x{size[2]} pixels but slice 0 is "
                    f"{first[0]}x{first[1]}x{first[2]}: every slice must be one 2D image of the same size"
                )
        width, height = first[:2]
        reader.size = (width, height)
        matrix[1, 1] *= -1.0
        matrix[1, 3] = (height - 1) * -matrix[1, 1]
        yield Source(path, (len(reader.slices), height, width), matrix, reader)
    finally:
        reader.close()
