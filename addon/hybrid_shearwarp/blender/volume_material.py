"""A Volume object's material as a transfer function (the "From Material" preset), so that a volume set up for
EEVEE and Cycles keeps its colour and opacity per grid value: its Principled Volume, Volume Scatter or Volume
Absorption shader, whose inputs may be driven by the rendered grid through Attribute, Volume Info, Color Ramp,
Float Curve, Map Range, Math, Clamp, Mix, RGB and Value nodes (and reroutes), evaluated at values across the grid's
range.

Cycles' volume model maps to the renderer's as follows: the extinction per world unit (scattering plus absorption,
averaged over the colour channels) sets the opacity of a segment, 1 - exp(-extinction * length), and the scattered
fraction of it (the albedo) the colour, which the renderer then lights. Emission is not rendered (reported).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import bpy
import numpy as np

from ..core.scene import TransferFunction
from .errors import SceneError
from .materials import output_node, source_output

SAMPLES = 257  # values across the grid's range at which the material is evaluated
# Points the simplified transfer function may leave out: those it interpolates to within this, in colour and
# opacity (0..1), from the points kept around them.
SIMPLIFY_TOLERANCE = 1e-3
# Blender's luminance of a colour read as a float, per working colour space of the file (Rec. 709 the default).
LUMINANCE = {"Linear Rec.709": (0.2126, 0.7152, 0.0722), "Linear Rec.2020": (0.2627, 0.6780, 0.0593),
             "ACEScg": (0.2722, 0.6741, 0.0537)}
# What a Volume object without a material renders as in Blender: a Principled Volume at its defaults.
DEFAULT_VOLUME = {"Color": (0.5, 0.5, 0.5), "Color Attribute": "", "Density": 1.0, "Density Attribute": "density",
                  "Absorption Color": (0.0, 0.0, 0.0)}
# Volume Info's outputs and the grids they read.
VOLUME_INFO_GRIDS = {"Density": "density", "Color": "color", "Flame": "flame", "Temperature": "temperature"}


def material_transfer(material: Any, grid_name: str, grid_names: tuple[str, ...], value_range: tuple[float, float],
                      unit_length: float, object_name: str, warnings: list[str]) -> TransferFunction:
    """The transfer function of ``material`` (None: Blender's default volume material) for grid ``grid_name`` of
    the Volume object (whose grids are ``grid_names``), over the grid's ``value_range``, for segments of
    ``unit_length`` world units (the volume's smallest voxel spacing). Raises SceneError for what it cannot read."""
    low, high = value_range
    values = np.linspace(low, high, SAMPLES) if high > low else np.array([low, low + 1.0])
    evaluator = _Evaluator(values, grid_name, grid_names, object_name, material, warnings)
    with np.errstate(all="ignore"):
        scattering, absorption, density = evaluator.volume_shader()
    if not (np.isfinite(scattering).all() and np.isfinite(absorption).all() and np.isfinite(density).all()):
        raise evaluator.fail("its nodes give non-finite values (a division or power out of range) for some grid "
                             "values")
    extinction = scattering + absorption
    strongest = np.max(extinction, axis=1, keepdims=True)
    # The colour where the density is 0 too (it is the shader's colour there, and a point fewer).
    albedo = np.divide(scattering, strongest, out=np.zeros_like(scattering), where=strongest > 0)
    alpha = -np.expm1(-np.maximum(density * np.mean(extinction, axis=1), 0.0) * unit_length)
    points = np.column_stack([values, np.clip(albedo, 0.0, 1.0), np.clip(alpha, 0.0, 1.0)])
    return TransferFunction([tuple(map(float, p)) for p in _simplified(points)], unit_length=unit_length)


def _simplified(points: np.ndarray) -> np.ndarray:
    """The points whose neighbours' straight line does not reproduce them within SIMPLIFY_TOLERANCE (the first
    and last always kept): a material of a few linear stops gives a few points, as a user would type them."""
    kept = [0]
    anchor = 0
    for end in range(2, len(points)):
        between = points[anchor + 1:end]
        t = (between[:, 0] - points[anchor, 0]) / (points[end, 0] - points[anchor, 0])
        line = points[anchor, 1:] + t[:, None] * (points[end, 1:] - points[anchor, 1:])
        if np.max(np.abs(line - between[:, 1:])) > SIMPLIFY_TOLERANCE:
            anchor = end - 1
            kept.append(anchor)
    kept.append(len(points) - 1)
    return points[kept]


def _grey(values: np.ndarray) -> np.ndarray:
    """Float values as colours (n, 3), as Blender converts them."""
    return np.repeat(values[:, None], 3, axis=1)


def _passed_through(node: Any, output: Any) -> Any:
    """The input socket a muted node passes on to ``output`` (its internal link), or None."""
    return next((link.from_socket for link in node.internal_links if link.to_socket == output), None)


def _safe_divide(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b != 0, a / np.where(b != 0, b, 1.0), 0.0)


def _safe_power(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Blender's: 0 for a negative base and a fractional exponent."""
    fractional = np.floor(b) != b
    with np.errstate(all="ignore"):
        result = np.power(np.where((a < 0) & fractional, 0.0, a), b)
    return np.where(((a < 0) & fractional) | ~np.isfinite(result), 0.0, result)


def _safe_log(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        result = np.log(np.where(a > 0, a, 1.0)) / np.log(np.where(b > 0, b, 2.0))
    return np.where((a > 0) & (b > 0) & np.isfinite(result), result, 0.0)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _smootherstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


# Math node operations of one to three inputs, as Blender computes them (its safe division, power and logarithm).
MATH: dict[str, Callable[..., np.ndarray]] = {
    "ADD": lambda a, b, c: a + b,
    "SUBTRACT": lambda a, b, c: a - b,
    "MULTIPLY": lambda a, b, c: a * b,
    "DIVIDE": lambda a, b, c: _safe_divide(a, b),
    "MULTIPLY_ADD": lambda a, b, c: a * b + c,
    "POWER": lambda a, b, c: _safe_power(a, b),
    "LOGARITHM": lambda a, b, c: _safe_log(a, b),
    "SQRT": lambda a, b, c: np.sqrt(np.maximum(a, 0.0)),
    "INVERSE_SQRT": lambda a, b, c: _safe_divide(np.ones_like(a), np.sqrt(np.maximum(a, 0.0))),
    "ABSOLUTE": lambda a, b, c: np.abs(a),
    "EXPONENT": lambda a, b, c: np.exp(a),
    "MINIMUM": lambda a, b, c: np.minimum(a, b),
    "MAXIMUM": lambda a, b, c: np.maximum(a, b),
    "LESS_THAN": lambda a, b, c: (a < b).astype(float),
    "GREATER_THAN": lambda a, b, c: (a > b).astype(float),
    "SIGN": lambda a, b, c: np.sign(a),
    "COMPARE": lambda a, b, c: (np.abs(a - b) <= np.maximum(c, 1e-5)).astype(float),
    "ROUND": lambda a, b, c: np.floor(a + 0.5),
    "FLOOR": lambda a, b, c: np.floor(a),
    "CEIL": lambda a, b, c: np.ceil(a),
    "TRUNC": lambda a, b, c: np.trunc(a),
    "FRACT": lambda a, b, c: a - np.floor(a),
    "MODULO": lambda a, b, c: np.where(b != 0, np.fmod(a, np.where(b != 0, b, 1.0)), 0.0),
    "FLOORED_MODULO": lambda a, b, c: np.where(b != 0, a - np.floor(_safe_divide(a, b)) * b, 0.0),
    "SNAP": lambda a, b, c: np.floor(_safe_divide(a, b)) * b,
}


class _Evaluator:
    """Sockets of a material's node tree evaluated at every sample value at once: floats as arrays (n,), colours
    as arrays (n, 3)."""

    def __init__(self, values: np.ndarray, grid_name: str, grid_names: tuple[str, ...], object_name: str,
                 material: Any, warnings: list[str]) -> None:
        self.values, self.grid_name, self.grid_names = values, grid_name, grid_names
        self.material, self.warnings = material, warnings
        self.owner = (f"Volume object '{object_name}'" if material is None
                      else f"Volume object '{object_name}', material '{material.name}'")
        self.cache: dict[tuple[str, str], np.ndarray] = {}
        self.visiting: set[str] = set()  # nodes being evaluated: one of them again is a loop
        space = getattr(getattr(bpy.data, "colorspace", None), "working_space", "Linear Rec.709")
        self.luminance = np.array(LUMINANCE.get(space, LUMINANCE["Linear Rec.709"]))

    def fail(self, what: str) -> SceneError:
        return SceneError(f"{self.owner}: {what}; choose another transfer function in Object Properties > "
                          "Hybrid Shear-Warp Volume, or edit the material")

    # The shader at the material's output.
    def volume_shader(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scattering and absorption coefficients per unit of density, (n, 3) each, and the density per world unit,
        (n,)."""
        if self.material is None:
            return self._principled(None)
        tree = self.material.node_tree
        output = output_node(tree) if tree is not None else None
        source = source_output(output.inputs["Volume"]) if output is not None and "Volume" in output.inputs else None
        while source is not None and source[0].mute:  # a muted shader passes on what its internal link takes
            node = source[0]
            passed = _passed_through(node, source[1])
            if passed is None:
                self.warnings.append(f"{self.owner}: its Volume shader '{node.name}' is muted, so the volume is "
                                     "invisible, as in Blender")
                nothing = np.zeros((len(self.values), 3))
                return nothing, nothing, np.zeros(len(self.values))
            source = source_output(passed)
        if source is None:
            raise self.fail("it has no Volume shader")
        node = source[0]
        kind = node.bl_idname
        if kind == "ShaderNodeVolumePrincipled":
            return self._principled(node)
        if kind in ("ShaderNodeVolumeScatter", "ShaderNodeVolumeAbsorption"):
            colour = np.clip(self.colour(node.inputs["Color"]), 0.0, None)
            density = np.maximum(self.float(node.inputs["Density"]), 0.0)
            if kind == "ShaderNodeVolumeScatter":
                return colour, np.zeros_like(colour), density
            return np.zeros_like(colour), np.clip(1.0 - colour, 0.0, None), density
        raise self.fail(f"its Volume shader is a '{node.name}' node ({kind}), which the renderer does not read "
                        "(it reads Principled Volume, Volume Scatter and Volume Absorption)")

    def _principled(self, node: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cycles' Principled Volume: the Density (at least 0) times the Density Attribute's grid where there is
        one, scattering Color times the Color Attribute's, absorbing (1 - Color) (1 - sqrt(Absorption Color))."""
        def read(name: str, colour: bool = False) -> np.ndarray:
            if node is None:
                default = DEFAULT_VOLUME[name]
                return np.tile(default, (len(self.values), 1)) if colour else np.full(len(self.values), default)
            return self.colour(node.inputs[name]) if colour else self.float(node.inputs[name])

        def attribute(name: str) -> str:
            return DEFAULT_VOLUME[name] if node is None else node.inputs[name].default_value

        density = np.maximum(read("Density"), 0.0)
        density_grid = attribute("Density Attribute")
        scale = self.grid(density_grid, "its Principled Volume's Density Attribute") if density_grid else None
        if scale is not None:
            density = density * scale
        elif density_grid:
            self.warnings.append(f"{self.owner}: its Principled Volume's Density Attribute '{density_grid}' names "
                                 "no grid of the object, so its density is uniform, as in Cycles")
        colour = np.clip(read("Color", colour=True), 0.0, None)
        colour_grid = attribute("Color Attribute")
        if colour_grid:
            tint = self.grid(colour_grid, "", required=False)
            if tint is not None:
                colour = colour * tint[:, None]
            elif colour_grid in self.grid_names:
                self.warnings.append(f"{self.owner}: its Principled Volume's Color Attribute '{colour_grid}' is "
                                     "not rendered (the renderer renders one scalar grid)")
        if node is not None:
            self._warn_emission(node)
        absorption = np.clip(read("Absorption Color", colour=True), 0.0, None)
        absorbing = np.clip(1.0 - colour, 0.0, None) * np.clip(1.0 - np.sqrt(absorption), 0.0, None)
        return colour, absorbing, density

    def _warn_emission(self, node: Any) -> None:
        for name in ("Emission Strength", "Blackbody Intensity"):
            socket = node.inputs[name]
            if socket.is_linked or socket.default_value > 0:
                self.warnings.append(f"{self.owner}: its Principled Volume's {name} is not rendered (the renderer's "
                                     "volumes reflect light and do not emit it)")

    def grid(self, name: str, what: str, required: bool = True) -> np.ndarray | None:
        """The sample values where ``name`` is the rendered grid; None where the object has no such grid (a
        missing attribute: Cycles reads none). Another of the object's grids cannot be read (raises, unless not
        ``required``: then None)."""
        if name == self.grid_name:
            return self.values
        if name in self.grid_names and required:
            raise self.fail(f"{what} reads grid '{name}', but grid '{self.grid_name}' is rendered (set the Grid to "
                            f"'{name}')")
        return None

    # Sockets.
    def float(self, socket: Any) -> np.ndarray:
        value = self._socket(socket)
        return value @ self.luminance if value.ndim == 2 else value

    def colour(self, socket: Any) -> np.ndarray:
        value = self._socket(socket)
        return value if value.ndim == 2 else _grey(value)

    def _socket(self, socket: Any) -> np.ndarray:
        source = source_output(socket)
        if source is None:
            return self._constant(socket.default_value)
        node, output = source
        if node.mute:  # passes on what its internal link takes; without one, the link is dropped
            passed = _passed_through(node, output)
            return self._socket(passed) if passed is not None else self._constant(socket.default_value)
        key = (node.name, output.identifier)
        if key not in self.cache:
            if node.name in self.visiting:
                raise self.fail(f"its '{node.name}' node feeds itself through a loop of links")
            self.visiting.add(node.name)
            self.cache[key] = self._output(node, output)
            self.visiting.discard(node.name)
        return self.cache[key]

    def _constant(self, value: Any) -> np.ndarray:
        n = len(self.values)
        if hasattr(value, "__len__"):
            return np.tile(np.asarray(value[:3], dtype=float), (n, 1))
        return np.full(n, float(value))

    def _input(self, node: Any, identifier: str) -> Any:
        return next(s for s in node.inputs if s.identifier == identifier)

    def _output(self, node: Any, output: Any) -> np.ndarray:
        kind = node.bl_idname
        if kind in ("ShaderNodeValue", "ShaderNodeRGB"):
            return self._constant(output.default_value)
        if kind == "ShaderNodeAttribute":
            return self._attribute(node, output)
        if kind == "ShaderNodeVolumeInfo":
            values = self._grid_value(VOLUME_INFO_GRIDS[output.name], f"its Volume Info node's {output.name}")
            return values if output.name != "Color" else _grey(values)
        if kind == "ShaderNodeValToRGB":
            factor = np.nan_to_num(self.float(node.inputs["Fac"]), nan=0.0)  # Blender clamps NaN to 0
            ramp = np.array([node.color_ramp.evaluate(float(f)) for f in factor])
            return ramp[:, :3] if output.name == "Color" else ramp[:, 3]
        if kind == "ShaderNodeFloatCurve":
            factor, value = self.float(node.inputs["Factor"]), self.float(node.inputs["Value"])
            mapping = node.mapping
            mapping.initialize()
            curved = np.array([mapping.evaluate(mapping.curves[0], float(v)) for v in value])
            return value + factor * (curved - value)
        if kind == "ShaderNodeMapRange":
            return self._map_range(node)
        if kind == "ShaderNodeMath":
            return self._math(node)
        if kind == "ShaderNodeClamp":
            value, low, high = (self.float(node.inputs[n]) for n in ("Value", "Min", "Max"))
            if node.clamp_type == "RANGE":
                low, high = np.minimum(low, high), np.maximum(low, high)
            return np.minimum(np.maximum(value, low), high)
        if kind in ("ShaderNodeMix", "ShaderNodeMixRGB"):
            return self._mix(node)
        raise self.fail(f"its '{node.name}' node ({kind}) feeds the volume's shader, and the renderer does not "
                        "read it")

    def _grid_value(self, grid_name: str, what: str) -> np.ndarray:
        values = self.grid(grid_name, what)
        if values is None:
            self.warnings.append(f"{self.owner}: {what} reads grid '{grid_name}', which the object does not have: "
                                 "0, as in Cycles")
            return np.zeros(len(self.values))
        return values

    def _attribute(self, node: Any, output: Any) -> np.ndarray:
        if node.attribute_type != "GEOMETRY":
            raise self.fail(f"its Attribute node '{node.name}' reads a {node.attribute_type.lower()} attribute "
                            "(the renderer reads geometry attributes, the volume's grids)")
        values = self._grid_value(node.attribute_name, f"its Attribute node '{node.name}'")
        if output.name == "Alpha":
            return np.ones(len(self.values))
        return _grey(values) if output.name in ("Color", "Vector") else values

    def _map_range(self, node: Any) -> np.ndarray:
        if node.data_type != "FLOAT":
            raise self.fail(f"its Map Range node '{node.name}' maps vectors (the renderer reads Float ones)")
        value, from_min, from_max, to_min, to_max = (
            self.float(self._input(node, name)) for name in ("Value", "From Min", "From Max", "To Min", "To Max"))
        factor = _safe_divide(value - from_min, from_max - from_min)
        interpolation = node.interpolation_type
        if interpolation == "STEPPED":
            steps = self.float(self._input(node, "Steps"))
            factor = np.where(steps > 0, _safe_divide(np.floor(factor * (steps + 1.0)), steps), 0.0)
        elif interpolation in ("SMOOTHSTEP", "SMOOTHERSTEP"):
            smooth = _smoothstep if interpolation == "SMOOTHSTEP" else _smootherstep
            # Blender's: from the smaller end of the range to the larger, and mirrored for a falling range; a
            # smoothstep over no range is a step there (a smootherstep's is 0).
            low = np.minimum(from_min, from_max)
            t = _safe_divide(value - low, np.abs(from_max - from_min))
            factor = np.where(from_min > from_max, 1.0 - smooth(t), smooth(t))
            if interpolation == "SMOOTHSTEP":
                factor = np.where(from_min == from_max, (value >= low).astype(float), factor)
        result = to_min + factor * (to_max - to_min)
        if node.clamp and interpolation in ("LINEAR", "STEPPED"):
            result = np.clip(result, np.minimum(to_min, to_max), np.maximum(to_min, to_max))
        return result

    def _math(self, node: Any) -> np.ndarray:
        operation = MATH.get(node.operation)
        if operation is None:
            raise self.fail(f"its Math node '{node.name}' computes {node.operation.replace('_', ' ').lower()}, "
                            "which the renderer does not read")
        a, b, c = (self.float(node.inputs[i]) for i in range(3))
        result = operation(a, b, c)
        return np.clip(result, 0.0, 1.0) if node.use_clamp else result

    def _mix(self, node: Any) -> np.ndarray:
        if node.bl_idname == "ShaderNodeMixRGB":
            colour, blend = True, node.blend_type
            factor, a, b = self.float(node.inputs["Fac"]), node.inputs["Color1"], node.inputs["Color2"]
            clamp_result = node.use_clamp
            factor = np.clip(factor, 0.0, 1.0)
        else:
            if node.data_type not in ("FLOAT", "RGBA"):
                raise self.fail(f"its Mix node '{node.name}' mixes {node.data_type.lower()}s (the renderer reads "
                                "Float and Color mixes)")
            colour, blend = node.data_type == "RGBA", node.blend_type if node.data_type == "RGBA" else "MIX"
            suffix = "Color" if colour else "Float"
            factor = self.float(self._input(node, "Factor_Float"))
            a, b = self._input(node, f"A_{suffix}"), self._input(node, f"B_{suffix}")
            clamp_result = colour and node.clamp_result
            if node.clamp_factor:
                factor = np.clip(factor, 0.0, 1.0)
        if blend != "MIX":
            raise self.fail(f"its Mix node '{node.name}' blends by {blend.replace('_', ' ').lower()} (the renderer "
                            "reads Mix)")
        read = self.colour if colour else self.float
        low, high = read(a), read(b)
        weight = factor[:, None] if colour else factor
        result = low + weight * (high - low)
        return np.clip(result, 0.0, 1.0) if clamp_result else result
