"""Scene description types of the public API (see docs: the API contract).

Pure Python + numpy: every constructor validates and normalises its input here, at the boundary, so that
errors name the offending argument. The native module re-checks invariants and never trusts Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .. import _core
from .imageio import decode_srgb_levels
from .linalg import determinant3

SCALAR_DTYPES = (np.uint8, np.uint16, np.int16, np.float32)


def _matrix4(value: object, name: str) -> np.ndarray:
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 4x4 matrix of numbers: {exc}") from None
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{name} contains NaN or infinite entries")
    return m


def _vector3(value: object, name: str, *, unit: bool = False) -> np.ndarray:
    try:
        v = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 3 numbers: {exc}") from None
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if unit:
        length = float(np.linalg.norm(v))
        if length < 1e-12:
            raise ValueError(f"{name} must not be the zero vector")
        v = v / length
    return v


def _finite_number(value: object, name: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    return number


def _color(value: object, name: str, channels: int) -> tuple[float, ...]:
    v = np.array(value, dtype=np.float64).reshape(-1)
    if v.shape != (channels,) or not np.isfinite(v).all():
        raise ValueError(f"{name} must be {channels} finite numbers, got {value!r}")
    return tuple(float(x) for x in v)


class Volume:
    """A scalar or pre-classified RGBA voxel grid with its index-to-world affine matrix.

    ``data[k, j, i]`` is voxel ``(i, j, k)``, centred at ``index_to_world @ (i, j, k, 1)``. A contiguous array is
    referenced, not copied: do not modify it afterwards (classification caches depend on it).
    """

    def __init__(self, data: np.ndarray, index_to_world: object) -> None:
        if not isinstance(data, np.ndarray):
            raise ValueError(f"Volume data must be a numpy array, got {type(data).__name__}")
        if data.ndim == 4:
            if data.shape[3] != 4 or data.dtype != np.float32:
                raise ValueError(
                    f"an RGBA volume must be (nz, ny, nx, 4) float32, got shape {data.shape} dtype {data.dtype}"
                )
        elif data.ndim == 3:
            if data.dtype.type not in SCALAR_DTYPES:
                raise ValueError(
                    f"scalar volume dtype must be uint8, uint16, int16 or float32, got {data.dtype}"
                    " (convert with data.astype(np.float32))"
                )
        else:
            raise ValueError(f"Volume data must be (nz, ny, nx) or (nz, ny, nx, 4), got shape {data.shape}")
        if min(data.shape[:3]) < 1:
            raise ValueError(f"Volume data has a zero-size axis: shape {data.shape}")
        if not data.dtype.isnative:
            data = data.astype(data.dtype.newbyteorder("="))
        data = np.ascontiguousarray(data)
        matrix = _matrix4(index_to_world, "index_to_world")
        if not np.allclose(matrix[3], (0.0, 0.0, 0.0, 1.0)):
            raise ValueError(f"index_to_world must be affine (last row 0 0 0 1), got last row {matrix[3]}")
        # The native grid checks the data for NaN/inf and the matrix for singularity.
        self._grid = _core.VolumeGrid(data, matrix)
        self._data = data.view()
        self._data.flags.writeable = False
        self._matrix = matrix
        self._matrix.flags.writeable = False

    @property
    def data(self) -> np.ndarray:
        return self._data

    @property
    def index_to_world(self) -> np.ndarray:
        return self._matrix

    @property
    def is_rgba(self) -> bool:
        return self._data.ndim == 4

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz): the number of voxels along i, j, k."""
        nz, ny, nx = self._data.shape[:3]
        return nx, ny, nz

    @property
    def spacing(self) -> np.ndarray:
        """World length of one index step along i, j, k."""
        return np.linalg.norm(self._matrix[:3, :3], axis=0)

    def value_range(self) -> tuple[float, float]:
        if self.is_rgba:
            return 0.0, 1.0
        return float(self._data.min()), float(self._data.max())

    def __repr__(self) -> str:
        kind = "RGBA" if self.is_rgba else str(self._data.dtype)
        nx, ny, nz = self.shape
        return f"Volume({nx}x{ny}x{nz} {kind}, spacing={tuple(np.round(self.spacing, 6))})"


@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear colour and opacity by value, optionally times a gradient-magnitude opacity ramp.

    ``points`` are ``(value, r, g, b, alpha)`` with straight colour; ``alpha`` is the opacity of a segment of
    ``unit_length`` world units (default: the volume's smallest voxel spacing).
    """

    points: tuple[tuple[float, float, float, float, float], ...]
    gradient_opacity: tuple[tuple[float, float], ...] | None = None
    unit_length: float | None = None

    def __init__(
        self,
        points: Sequence[Sequence[float]],
        gradient_opacity: Sequence[Sequence[float]] | None = None,
        unit_length: float | None = None,
    ) -> None:
        pts = np.array(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 5 or len(pts) < 1:
            raise ValueError("TransferFunction points must be a non-empty sequence of (value, r, g, b, alpha)")
        if not np.isfinite(pts).all():
            raise ValueError("TransferFunction points contain NaN or infinite values")
        if np.any(np.diff(pts[:, 0]) < 0):
            raise ValueError("TransferFunction point values must be in increasing order")
        if np.any(pts[:, 1:] < 0) or np.any(pts[:, 4] > 1):
            raise ValueError("TransferFunction colours must be >= 0 and alpha in [0, 1]")
        object.__setattr__(self, "points", tuple(tuple(float(x) for x in p) for p in pts))
        if gradient_opacity is not None:
            g = np.array(gradient_opacity, dtype=np.float64)
            if g.ndim != 2 or g.shape[1] != 2 or len(g) < 1 or not np.isfinite(g).all():
                raise ValueError("gradient_opacity must be a non-empty sequence of (gradient_magnitude, factor)")
            if np.any(np.diff(g[:, 0]) < 0) or np.any(g[:, 1] < 0):
                raise ValueError("gradient_opacity magnitudes must increase and factors be >= 0")
            gradient_opacity = tuple(tuple(float(x) for x in p) for p in g)
        object.__setattr__(self, "gradient_opacity", gradient_opacity)
        if unit_length is not None:
            unit_length = float(unit_length)
            if not np.isfinite(unit_length) or unit_length <= 0:
                raise ValueError(f"unit_length must be a positive length, got {unit_length}")
        object.__setattr__(self, "unit_length", unit_length)

    # Presets. Values are Hounsfield units for CT, normalised intensity (0..1 of the range) for MR.
    @classmethod
    def ct_bone(cls, opacity: float = 0.9) -> TransferFunction:
        return cls(
            [(150, 0.9, 0.75, 0.6, 0.0), (300, 0.95, 0.85, 0.75, 0.4 * opacity),
             (700, 1.0, 0.97, 0.9, opacity), (3000, 1.0, 1.0, 1.0, opacity)]
        )

    @classmethod
    def ct_soft_tissue(cls, opacity: float = 0.25) -> TransferFunction:
        return cls(
            [(-200, 0.8, 0.4, 0.3, 0.0), (-50, 0.85, 0.45, 0.35, 0.2 * opacity), (60, 0.9, 0.55, 0.45, opacity),
             (150, 0.95, 0.8, 0.7, 0.5 * opacity), (300, 1.0, 0.95, 0.9, 1.0), (3000, 1.0, 1.0, 1.0, 1.0)]
        )

    @classmethod
    def ct_skin(cls, opacity: float = 0.6) -> TransferFunction:
        return cls(
            [(-600, 0.9, 0.65, 0.5, 0.0), (-300, 0.95, 0.7, 0.55, opacity), (100, 0.95, 0.72, 0.6, opacity),
             (300, 1.0, 0.95, 0.9, 1.0), (3000, 1.0, 1.0, 1.0, 1.0)]
        )

    @classmethod
    def mr(cls, low: float = 0.0, high: float = 1.0, opacity: float = 0.5) -> TransferFunction:
        """A ramp over ``[low, high]`` (e.g. the data's value range) for MR or any unit-less scalar volume."""
        low, high = float(low), float(high)
        if not high > low:  # a constant volume: any ramp that makes its value visible
            low, high = low - 1.0, low + 0.5
        span = high - low
        return cls(
            [(low, 0.0, 0.0, 0.0, 0.0), (low + 0.1 * span, 0.8, 0.6, 0.5, 0.0),
             (low + 0.3 * span, 0.95, 0.8, 0.7, opacity), (high, 1.0, 1.0, 1.0, opacity)]
        )

    @classmethod
    def fit(cls, low: float, high: float, opacity: float = 0.5) -> TransferFunction:
        """The default for data of unknown meaning: a warm ramp fitted to the value range ``[low, high]``."""
        return cls.mr(low, high, opacity)

    @classmethod
    def volpack_brain(cls) -> TransferFunction:
        """VolPack's example classification for brainsmall.den (density ramp times gradient ramp)."""
        return cls(
            [(0, 1, 1, 1, 0.0), (24, 1, 1, 1, 1.0), (255, 1, 1, 1, 1.0)],
            gradient_opacity=[(0, 0.0), (5, 0.0), (20, 1.0), (221, 1.0)],
        )

    @classmethod
    def preset(cls, name: str, **kwargs: float) -> TransferFunction:
        presets = {"ct_bone": cls.ct_bone, "ct_soft_tissue": cls.ct_soft_tissue, "ct_skin": cls.ct_skin,
                   "mr": cls.mr, "volpack_brain": cls.volpack_brain}
        if name not in presets:
            raise ValueError(f"unknown transfer function preset {name!r}; choose one of {sorted(presets)}")
        return presets[name](**kwargs)


@dataclass(frozen=True)
class Light:
    """A directional light; ``to_light`` points from the scene towards the light."""

    to_light: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __init__(self, to_light: object, color: object = (1.0, 1.0, 1.0), intensity: float = 1.0) -> None:
        object.__setattr__(self, "to_light", tuple(_vector3(to_light, "Light.to_light", unit=True)))
        c = _color(color, "Light.color", 3)
        if min(c) < 0:
            raise ValueError(f"Light.color must be >= 0, got {c}")
        object.__setattr__(self, "color", c)
        intensity = _finite_number(intensity, "Light.intensity")
        if intensity < 0:
            raise ValueError(f"Light.intensity must be >= 0, got {intensity}")
        object.__setattr__(self, "intensity", intensity)


@dataclass(frozen=True)
class Material:
    """Phong coefficients used to light the volume (gradient normals) and lit meshes.

    ``metallic`` (0 to 1), as Principled's Metallic: a metal's share, whose ambient and diffuse light and white
    highlight are scaled by ``1 - metallic`` and which gains a highlight in the surface's own colour at full
    strength (whatever ``specular``): at 1 an instrument or implant is dark but for highlights of its colour, as in
    Cycles without an environment to reflect."""

    ambient: float = 0.25
    diffuse: float = 0.7
    specular: float = 0.25
    shininess: float = 20.0
    metallic: float = 0.0

    def __post_init__(self) -> None:
        for name in ("ambient", "diffuse", "specular", "shininess", "metallic"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"Material.{name} must be a finite number >= 0, got {value}")
        if self.metallic > 1:
            raise ValueError(f"Material.metallic must be in [0, 1], got {self.metallic}")

    def coefficients(self) -> tuple[float, float, float, float, float]:
        """What the native renderer takes."""
        return (self.ambient, self.diffuse, self.specular, self.shininess, self.metallic)


class Texture:
    """An image for textured meshes: ``(H, W, 4)`` or ``(H, W, 3)``, row 0 at the top. Float images are linear
    straight RGBA; 8- and 16-bit ones sRGB-encoded colour with linear alpha, as image files hold them.

    ``extension``: what lies beyond texture coordinates [0, 1], as Blender's Image Texture node has it:
    ``"repeat"`` (default), ``"extend"`` (the edge texels), ``"clip"`` (nothing) or ``"mirror"``.
    ``interpolation``: ``"linear"`` (bilinear between texel centres, of the texels premultiplied by their opacity,
    so transparent texels lend no colour to their neighbours) or ``"closest"`` (the nearest texel).
    ``alpha``: ``"opacity"`` (default: the mesh is as translucent as the texel), ``"ignore"`` (the mesh stays
    opaque, in the texels' straight colour; clipped coordinates black) or ``"premultiply"`` (the mesh stays
    opaque, in the colour premultiplied by the alpha: transparent texels black), the three ways Blender's Image
    Texture node hands an image to a material. Converted and validated once: meshes made with one Texture share it.
    """

    EXTENSIONS = ("repeat", "extend", "clip", "mirror")
    INTERPOLATIONS = ("linear", "closest")
    ALPHAS = ("opacity", "ignore", "premultiply")
    MAX_SIDE = int(_core.MAX_TEXTURE_SIDE)

    def __init__(self, image: object, extension: str = "repeat", interpolation: str = "linear",
                 alpha: str = "opacity", name: str = "texture") -> None:
        self.name = str(name)
        for option, value, allowed in (("extension", extension, self.EXTENSIONS),
                                       ("interpolation", interpolation, self.INTERPOLATIONS),
                                       ("alpha", alpha, self.ALPHAS)):
            if value not in allowed:
                raise ValueError(f"Texture {self.name!r}: {option} must be one of {allowed}, got {value!r}")
        pixels = np.asarray(image)
        if pixels.ndim != 3 or pixels.shape[2] not in (3, 4) or 0 in pixels.shape[:2]:
            raise ValueError(f"Texture {self.name!r}: must be an (H, W, 4) or (H, W, 3) image, got shape "
                             f"{pixels.shape}")
        if max(pixels.shape[:2]) > self.MAX_SIDE:
            raise ValueError(f"Texture {self.name!r}: {pixels.shape[1]}x{pixels.shape[0]} exceeds {self.MAX_SIDE} "
                             "per side: scale it down")
        texels = np.ones(pixels.shape[:2] + (4,), np.float32)  # its own copy; alpha 1 unless given
        if pixels.dtype in (np.uint8, np.uint16):
            texels[..., :3] = decode_srgb_levels(pixels[..., :3])
            if pixels.shape[2] == 4:
                texels[..., 3] = pixels[..., 3].astype(np.float32) / np.iinfo(pixels.dtype).max
        elif np.issubdtype(pixels.dtype, np.floating):
            texels[..., :pixels.shape[2]] = pixels
        else:
            raise ValueError(f"Texture {self.name!r}: must hold floats (linear) or 8/16-bit integers (sRGB), got "
                             f"{pixels.dtype}")
        if not np.isfinite(texels).all() or texels.min() < 0 or texels[..., 3].max() > 1:
            raise ValueError(f"Texture {self.name!r}: texels must be finite, >= 0, with alpha in [0, 1]")
        texels.flags.writeable = False
        self.texels, self.extension, self.interpolation, self.alpha = texels, extension, interpolation, alpha
        native = texels
        if alpha == "premultiply":  # opaque texels of the premultiplied colour; clipped coordinates opaque black
            native = np.concatenate([texels[..., :3] * texels[..., 3:], np.ones_like(texels[..., 3:])], axis=2)
        self._native = _core.Texture(native, extension, interpolation == "closest", alpha == "opacity",
                                     alpha == "premultiply")

    @property
    def shape(self) -> tuple[int, ...]:
        return self.texels.shape

    def __repr__(self) -> str:
        return (f"Texture({self.name!r}, {self.shape[1]}x{self.shape[0]}, {self.extension}, {self.interpolation}, "
                f"alpha {self.alpha})")


class Mesh:
    """A triangle mesh in world space with per-triangle ``(M, 4)`` or per-vertex ``(N, 4)`` straight RGBA.

    ``texture`` (a ``Texture``, or an image array made into one with its defaults) multiplies the colours at the
    texture coordinates ``uvs`` (``(N, 2)`` per vertex; (0, 0) is the image's bottom-left corner, (1, 1) its
    top-right): labels, decals, printed instruments.

    ``points`` (``(N,)`` integers in [0, N), optional): the point of the surface each vertex stands for, where
    several vertices sit at one point with different normals, colours or texture coordinates (flat shading, UV
    seams); a closed opaque mesh is then still recognised as a solid, whose triangles facing away are skipped.

    ``emission`` (``(M, 3)`` per triangle or one ``(3,)``, linear RGB >= 0, optional): light the surface gives off,
    added to its shaded colour whatever the lights (a glowing marker or label); its opacity scales it as it
    scales the colour.

    ``material`` (a ``Material``, optional): the lighting coefficients of this mesh (a shiny instrument, a matte
    implant), in place of the scene's ``material``.

    ``holdout=True`` makes the mesh a matte, as Blender's holdout objects are: where it is seen, whatever lies behind
    it is hidden as much as the mesh is opaque and the image left that transparent (only what lies in front of it
    shows), so that footage or another render can be composited there. Only its opacity is used (its colours' alpha
    and its texture's), not its colours or lighting.
    """

    MAX_TRIANGLES = 50_000_000

    def __init__(
        self,
        vertices: object,
        triangles: object,
        colors: object,
        normals: object | None = None,
        lit: bool = True,
        name: str = "mesh",
        uvs: object | None = None,
        texture: object | None = None,
        points: object | None = None,
        emission: object | None = None,
        material: Material | None = None,
        holdout: bool = False,
    ) -> None:
        self.name = str(name)
        self.holdout = bool(holdout)
        self._mattes: dict[float, Mesh] = {}  # see matte
        if material is not None and not isinstance(material, Material):
            raise ValueError(f"Mesh {self.name!r}: material must be a hybrid_shearwarp.Material or None, got "
                             f"{type(material).__name__}")
        self._material = material
        # Copies: the mesh keeps read-only arrays of its own, never the caller's.
        v = np.array(vertices, dtype=np.float32, order="C")
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"Mesh {self.name!r}: vertices must be (N, 3), got shape {v.shape}")
        t = np.asarray(triangles)
        if t.size == 0:
            t = t.reshape(0, 3)
        if t.ndim != 2 or t.shape[1] != 3 or not (np.issubdtype(t.dtype, np.integer) or t.size == 0):
            raise ValueError(f"Mesh {self.name!r}: triangles must be (M, 3) integers, got {t.shape} {t.dtype}")
        if len(t) > self.MAX_TRIANGLES:
            raise ValueError(f"Mesh {self.name!r}: {len(t)} triangles exceeds the limit of {self.MAX_TRIANGLES}")
        if len(t) and (t.min() < 0 or t.max() >= len(v)):
            raise ValueError(
                f"Mesh {self.name!r}: triangle indices must be in [0, {len(v) - 1}], got [{t.min()}, {t.max()}]"
            )
        t = np.array(t, dtype=np.int32, order="C")
        if not np.isfinite(v).all():
            raise ValueError(f"Mesh {self.name!r}: vertices contain NaN or infinite values")
        c = np.array(colors, dtype=np.float32, order="C")
        if c.ndim == 1 and c.shape == (4,):
            c = np.ascontiguousarray(np.broadcast_to(c, (len(t), 4)))
        if c.ndim != 2 or c.shape[1] != 4 or c.shape[0] not in (len(t), len(v)):
            raise ValueError(
                f"Mesh {self.name!r}: colors must be (M={len(t)}, 4) per triangle or (N={len(v)}, 4) per vertex,"
                f" got {c.shape}"
            )
        if not np.isfinite(c).all() or c.min(initial=0) < 0 or c[:, 3].max(initial=0) > 1:
            raise ValueError(f"Mesh {self.name!r}: colors must be finite, >= 0, with alpha in [0, 1]")
        per_vertex = c.shape[0] == len(v) and not (c.shape[0] == len(t) and len(t) != len(v))
        n = None
        if normals is not None:
            n = np.array(normals, dtype=np.float32, order="C")
            if n.shape != v.shape or not np.isfinite(n).all():
                raise ValueError(f"Mesh {self.name!r}: normals must be finite (N={len(v)}, 3), got {n.shape}")
        uv, image = self._texture(uvs, texture, len(v))
        p = None
        if points is not None:
            p = np.asarray(points)
            if (p.shape != (len(v),) or not np.issubdtype(p.dtype, np.integer)
                    or (len(p) and (p.min() < 0 or p.max() >= len(v)))):
                raise ValueError(f"Mesh {self.name!r}: points must be (N={len(v)},) integers in [0, N), got "
                                 f"{p.shape} {p.dtype}")
            p = np.array(p, dtype=np.uint32)
        e = None
        if emission is not None:
            e = np.array(emission, dtype=np.float32, order="C")
            if e.shape == (3,):
                e = np.ascontiguousarray(np.broadcast_to(e, (len(t), 3)))
            if e.shape != (len(t), 3) or not np.isfinite(e).all() or e.min(initial=0) < 0:
                raise ValueError(f"Mesh {self.name!r}: emission must be finite RGB >= 0, (M={len(t)}, 3) per triangle "
                                 f"or (3,), got {e.shape}")
        for array in (v, t, c, n, uv, p, e):
            if array is not None:
                array.flags.writeable = False  # the native copy below is what renders see
        self.vertices, self.triangles, self.colors, self.normals = v, t, c, n
        self.uvs, self.texture, self.points, self.emission = uv, image, p, e
        self.per_vertex_colors = bool(per_vertex)
        self.lit = bool(lit)
        native_texture = image._native if image is not None else None
        coefficients = None if material is None else material.coefficients()
        self._native = (_core.MeshData(v, t, c, self.per_vertex_colors, n, self.lit, uv, native_texture, p, e,
                                       coefficients) if len(t) else None)

    @property
    def material(self) -> Material | None:
        """The mesh's own lighting coefficients (None: the scene's). Given when the mesh is made, which hands it to
        the renderer then: a mesh with another material is another ``Mesh``."""
        return self._material

    def matte(self, grey: float) -> Mesh:
        """This mesh unlit and of one straight ``grey``, as opaque as it is (its colours' and its texture's
        opacity): what a holdout renders as in one of the two passes of ``render_passes``. Made once per grey."""
        mattes = self._mattes
        if grey not in mattes:
            colors = self.colors.copy()
            colors[:, :3] = grey
            texture = None
            if self.texture is not None and self.texture.alpha == "opacity":  # its alpha alone, on white
                texels = self.texture.texels.copy()
                texels[..., :3] = 1.0
                texture = Texture(texels, self.texture.extension, self.texture.interpolation, "opacity",
                                  name=self.texture.name)
            mattes[grey] = Mesh(self.vertices, self.triangles, colors, lit=False, name=self.name,
                                uvs=self.uvs if texture is not None else None, texture=texture, points=self.points)
        return mattes[grey]

    def _texture(self, uvs: object | None, texture: object | None,
                 vertex_count: int) -> tuple[np.ndarray | None, Texture | None]:
        """Validated texture coordinates and texture (None, None: untextured)."""
        if uvs is None and texture is None:
            return None, None
        if uvs is None or texture is None:
            raise ValueError(f"Mesh {self.name!r}: a texture needs texture coordinates (uvs, per vertex) and uvs "
                             "need a texture: give both or neither")
        uv = np.array(uvs, dtype=np.float32, order="C")
        if uv.shape != (vertex_count, 2) or not np.isfinite(uv).all():
            raise ValueError(f"Mesh {self.name!r}: uvs must be finite (N={vertex_count}, 2), got {uv.shape}")
        if not isinstance(texture, Texture):
            try:
                texture = Texture(texture)
            except ValueError as exc:
                raise ValueError(f"Mesh {self.name!r}: {exc}") from None
        return uv, texture

    def __repr__(self) -> str:
        return f"Mesh({self.name!r}, {len(self.vertices)} vertices, {len(self.triangles)} triangles)"


@dataclass(frozen=True)
class CuttingPlane:
    """Removes the volume on the side ``normal`` points to.

    With ``show=True`` the plane's section through the volume box is drawn as a two-sided polygon:
    ``outer_color`` seen from the removed side, ``inner_color`` from the kept side (straight RGBA).
    """

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    show: bool = False
    outer_color: tuple[float, float, float, float] = (0.2, 0.5, 1.0, 0.35)
    inner_color: tuple[float, float, float, float] = (1.0, 0.8, 0.2, 0.35)

    def __init__(
        self,
        point: object,
        normal: object,
        show: bool = False,
        outer_color: object = (0.2, 0.5, 1.0, 0.35),
        inner_color: object = (1.0, 0.8, 0.2, 0.35),
    ) -> None:
        object.__setattr__(self, "point", tuple(_vector3(point, "CuttingPlane.point")))
        object.__setattr__(self, "normal", tuple(_vector3(normal, "CuttingPlane.normal", unit=True)))
        object.__setattr__(self, "show", bool(show))
        for name, value in (("outer_color", outer_color), ("inner_color", inner_color)):
            c = _color(value, f"CuttingPlane.{name}", 4)
            if min(c) < 0 or c[3] > 1:
                raise ValueError(f"CuttingPlane.{name} must be >= 0 with alpha <= 1, got {c}")
            object.__setattr__(self, name, c)


MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 64 * 1024 * 1024


def _image_size(width: object, height: object) -> tuple[int, int]:
    try:
        w, h = int(width), int(height)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise ValueError(f"Camera width and height must be integers, got {width!r}, {height!r}") from None
    if not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE) or w * h > MAX_IMAGE_PIXELS:
        raise ValueError(f"Camera image size must be 1..{MAX_IMAGE_SIDE} pixels per side and at most"
                         f" {MAX_IMAGE_PIXELS // (1024 * 1024)} Mpixels, got {w}x{h}")
    return w, h


def _whole_numbers(values: object, count: int, name: str) -> tuple[int, ...]:
    try:
        numbers = tuple(values)  # type: ignore[call-overload]
        if len(numbers) != count or not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool)
                                            for n in numbers):
            raise TypeError
    except TypeError:
        raise ValueError(f"{name} must be {count} integers, got {values!r}") from None
    return tuple(int(n) for n in numbers)


def crop_projection(projection: np.ndarray, frame_width: int, frame_height: int, x: int, y: int, width: int,
                    height: int) -> np.ndarray:
    """The projection of the region of a ``frame_width`` x ``frame_height`` frame whose top-left pixel is
    (x, y) (rows from the top), ``width`` x ``height`` pixels: its clip space made to fill an image of its own."""
    centre_x = (2 * x + width) / frame_width - 1
    centre_y = 1 - (2 * y + height) / frame_height
    half_w, half_h = width / frame_width, height / frame_height
    crop = np.eye(4)
    crop[0, 0], crop[0, 3] = 1 / half_w, -centre_x / half_w
    crop[1, 1], crop[1, 3] = 1 / half_h, -centre_y / half_h
    return crop @ np.asarray(projection, np.float64)


class Camera:
    """World-to-camera matrix (camera looks down -Z, +Y up) and an OpenGL clip matrix, as Blender gives them.

    ``frame``: when the image is a region of a larger frame (a render border, a tile), ``(x, y, frame_width,
    frame_height)``, its top-left pixel's place in that frame (rows from the top) and the frame's size; the
    projection is then the region's (see ``region`` and ``crop_projection``). The render of a region is then the
    same pixels as the region of the whole frame's render: the automatic sampling rate is the whole frame's.
    """

    def __init__(self, world_to_camera: object, projection: object, width: int, height: int, *,
                 frame: object = None) -> None:
        self.width, self.height = _image_size(width, height)
        self.world_to_camera = _matrix4(world_to_camera, "Camera.world_to_camera")
        self.projection = _matrix4(projection, "Camera.projection")
        if abs(determinant3(self.world_to_camera)) < 1e-12:
            raise ValueError("Camera.world_to_camera is singular")
        if abs(np.linalg.det(self.projection)) < 1e-300:
            raise ValueError("Camera.projection is singular")
        self.frame: tuple[int, int, int, int] | None = None
        if frame is not None:
            x, y, frame_width, frame_height = _whole_numbers(frame, 4, "Camera.frame")
            if not (0 <= x <= frame_width - self.width and 0 <= y <= frame_height - self.height
                    and frame_width <= 1 << 24 and frame_height <= 1 << 24):
                raise ValueError(f"Camera.frame: the {self.width}x{self.height} image at ({x}, {y}) must lie inside "
                                 f"its frame, got a frame of {frame_width}x{frame_height}")
            self.frame = (x, y, frame_width, frame_height)

    def region(self, x: int, y: int, width: int, height: int) -> Camera:
        """Pixels ``x .. x + width - 1`` of rows ``y .. y + height - 1`` (from the top) of this camera's image, as
        a camera of their own that renders exactly those pixels of this camera's render."""
        x, y, width, height = _whole_numbers((x, y, width, height), 4, "Camera.region")
        if not (0 <= x < x + width <= self.width and 0 <= y < y + height <= self.height):
            raise ValueError(f"Camera.region: {width}x{height} pixels at ({x}, {y}) do not lie inside the "
                             f"{self.width}x{self.height} image")
        offset_x, offset_y, frame_width, frame_height = self.frame or (0, 0, self.width, self.height)
        projection = crop_projection(self.projection, self.width, self.height, x, y, width, height)
        return Camera(self.world_to_camera, projection, width, height,
                      frame=(offset_x + x, offset_y + y, frame_width, frame_height))

    def supersampled(self, factor: int) -> Camera:
        """The same view with ``factor`` x ``factor`` pixels for each of this camera's (its frame scaled alike,
        so that a region's samples are those of the whole frame's): the samples an anti-aliased render averages."""
        if not isinstance(factor, (int, np.integer)) or isinstance(factor, bool) or factor < 1:
            raise ValueError(f"Camera.supersampled: the factor must be a positive integer, got {factor!r}")
        n = int(factor)
        frame = None if self.frame is None else tuple(n * value for value in self.frame)
        return Camera(self.world_to_camera, self.projection, n * self.width, n * self.height, frame=frame)

    @property
    def is_perspective(self) -> bool:
        return abs(self.projection[3, 3]) < 1e-12

    @classmethod
    def look_at(
        cls,
        eye: object,
        target: object,
        up: object = (0.0, 0.0, 1.0),
        *,
        width: int = 256,
        height: int = 256,
        fov_degrees: float | None = 40.0,
        ortho_scale: float | None = None,
        near: float = 0.01,
        far: float | None = None,
    ) -> Camera:
        """A convenience camera: perspective with a horizontal ``fov_degrees``, or orthographic when
        ``ortho_scale`` (the width of the view in world units, as Blender's) is given.

        ``near`` and ``far`` are the clip distances: nothing nearer than ``near`` or beyond ``far`` renders. By
        default (``far=None``) a perspective camera has no far plane (the projection's limit as ``far`` grows
        without bound); an orthographic one, which has no such limit, ends ten times the eye-target distance plus
        ``ortho_scale`` beyond ``near`` (more would leave the matrix too ill-conditioned to invert for extreme
        ``ortho_scale``)."""
        width, height = _image_size(width, height)
        near = _finite_number(near, "look_at: near")
        if far is not None:
            far = _finite_number(far, "look_at: far")
            if not near < far:
                raise ValueError(f"look_at: near ({near}) must be less than far ({far})")
        if ortho_scale is not None:
            ortho_scale = _finite_number(ortho_scale, "look_at: ortho_scale")
            if ortho_scale <= 0:
                raise ValueError(f"look_at: ortho_scale (the view's width in world units) must be > 0, "
                                 f"got {ortho_scale}")
        elif fov_degrees is None:
            raise ValueError("look_at needs fov_degrees (a perspective camera) or ortho_scale (an orthographic one)")
        else:
            fov_degrees = _finite_number(fov_degrees, "look_at: fov_degrees")
            if not 0 < fov_degrees < 180:
                raise ValueError(f"look_at: fov_degrees must be between 0 and 180, got {fov_degrees}")
            if near <= 0:
                raise ValueError(f"look_at: a perspective camera's near distance must be > 0, got {near}")
        e, t = _vector3(eye, "eye"), _vector3(target, "target")
        u = _vector3(up, "up", unit=True)
        forward = t - e
        if np.linalg.norm(forward) < 1e-12:
            raise ValueError("look_at: eye and target coincide")
        f = forward / np.linalg.norm(forward)
        s = np.cross(f, u)
        if np.linalg.norm(s) < 1e-9:
            s = np.cross(f, (1.0, 0.0, 0.0) if abs(f[0]) < 0.9 else (0.0, 1.0, 0.0))
        s /= np.linalg.norm(s)
        up_cam = np.cross(s, f)
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = s, up_cam, -f
        view[:3, 3] = -view[:3, :3] @ e
        aspect = width / height
        proj = np.zeros((4, 4))
        if ortho_scale is not None:
            if far is None:
                far = near + 10 * (float(np.linalg.norm(forward)) + ortho_scale)
            half_w = ortho_scale / 2 if aspect >= 1 else ortho_scale / 2 * aspect
            half_h = half_w / aspect
            proj[0, 0], proj[1, 1] = 1 / half_w, 1 / half_h
            proj[2, 2], proj[2, 3], proj[3, 3] = -2 / (far - near), -(far + near) / (far - near), 1.0
        else:
            half = np.tan(np.radians(fov_degrees) / 2)
            half_w, half_h = (half, half / aspect) if aspect >= 1 else (half * aspect, half)
            proj[0, 0], proj[1, 1] = 1 / half_w, 1 / half_h
            if far is None:  # the limit of the rows below as far grows: NDC z = +1 at infinity
                proj[2, 2], proj[2, 3] = -1.0, -2 * near
            else:
                proj[2, 2], proj[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
            proj[3, 2] = -1.0
        return cls(view, proj, width, height)


@dataclass
class Scene:
    """What to render: an optional volume (with its transfer function), meshes, lights and cutting planes."""

    volume: Volume | None = None
    transfer: TransferFunction | None = None
    meshes: Sequence[Mesh] = ()
    lights: Sequence[Light] = ()
    cutting_planes: Sequence[CuttingPlane] = ()
    shading: bool = True
    material: Material = field(default_factory=Material)
    # The volume as a matte (see Mesh's holdout): meshes behind it are hidden by its opacity, and it adds none.
    volume_holdout: bool = False
    # The volume unlit in this one straight grey, with its own opacity (what a held-out volume renders as in one of
    # render_passes' two passes); None: as its transfer function and shading make it.
    volume_matte: float | None = None

    def __post_init__(self) -> None:
        if self.volume is not None and not isinstance(self.volume, Volume):
            raise ValueError(f"Scene.volume must be a hybrid_shearwarp.Volume, got {type(self.volume).__name__}")
        if self.transfer is not None and not isinstance(self.transfer, TransferFunction):
            raise ValueError("Scene.transfer must be a TransferFunction")
        self.meshes = tuple(self.meshes)
        self.lights = tuple(self.lights)
        self.cutting_planes = tuple(self.cutting_planes)
        for items, kind in ((self.meshes, Mesh), (self.lights, Light), (self.cutting_planes, CuttingPlane)):
            for item in items:
                if not isinstance(item, kind):
                    raise ValueError(f"Scene expects {kind.__name__} objects, got {type(item).__name__}")
        if not isinstance(self.material, Material):
            raise ValueError("Scene.material must be a Material")
        if self.volume_matte is not None and not (isinstance(self.volume_matte, (int, float, np.floating))
                                                  and 0 <= self.volume_matte <= 1):
            raise ValueError(f"Scene.volume_matte must be a grey in [0, 1] or None, got {self.volume_matte!r}")

    @property
    def has_holdouts(self) -> bool:
        return any(mesh.holdout for mesh in self.meshes) or (self.volume_holdout and self.volume is not None)

    def matte(self, grey: float) -> Scene:
        """This scene with its holdouts (meshes, and the volume if held out) unlit and of one straight ``grey``, as
        opaque as they were: two renders with different greys differ only where holdouts are seen, by how much of
        them is."""
        meshes = [mesh.matte(grey) if mesh.holdout else mesh for mesh in self.meshes]
        volume_matte = grey if self.volume_holdout and self.volume is not None else self.volume_matte
        return replace(self, meshes=meshes, volume_holdout=False, volume_matte=volume_matte)
