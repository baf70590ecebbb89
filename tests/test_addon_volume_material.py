"""The From Material transfer function: a Volume object's material, evaluated per grid value with real headless
Blender nodes, against the formulas of Cycles' volume shaders written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_helpers import image_pixels  # noqa: E402
from hybrid_shearwarp.blender.export import export_scene  # noqa: E402

SPACING = 0.06  # the demo blob's voxel size (examples/blender_scene.py)
TOLERANCE = 1.5e-3  # the sampled function is simplified to within 1e-3 (volume_material.SIMPLIFY_TOLERANCE)


def _export():
    return export_scene(bpy.context.evaluated_depsgraph_get())


def _at(transfer, values):
    """The transfer function's straight colour and opacity at ``values`` (piecewise linear in value)."""
    points = np.array(transfer.points)
    return np.column_stack([np.interp(values, points[:, 0], points[:, k]) for k in range(1, 5)])


def _by_id(sockets, identifier: str):
    return next(s for s in sockets if s.identifier == identifier)


def _volume_material(volume_object, shader: str = "ShaderNodeVolumePrincipled"):
    """A fresh material on the Volume object with ``shader`` at its output; returns (tree, shader node)."""
    material = bpy.data.materials.new("Fog")
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new(shader)
    tree.links.new(node.outputs[0], tree.get_output_node("ALL").inputs["Volume"])
    volume_object.data.materials[0] = material
    volume_object.hybrid_shearwarp.volume.transfer_preset = "MATERIAL"
    return tree, node


def test_the_default_principled_volume_scales_its_density_by_the_density_grid(demo):
    """The demo's material is a Principled Volume at Blender's defaults: colour 0.5, density 1 x grid 'density'."""
    demo.volume.hybrid_shearwarp.volume.transfer_preset = "MATERIAL"
    exported = _export()
    transfer = exported.scene.transfer
    assert transfer.unit_length == pytest.approx(SPACING)
    values = np.linspace(0.0, exported.scene.volume.value_range()[1], 50)
    expected = np.column_stack([np.full((50, 3), 0.5), 1 - np.exp(-values * SPACING)])
    np.testing.assert_allclose(_at(transfer, values), expected, atol=TOLERANCE)
    assert len(transfer.points) < 10 and exported.warnings == []


def test_a_colour_ramp_and_map_range_on_the_density_attribute(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Density Attribute"].default_value = ""  # the density comes from the nodes alone
    attribute = tree.nodes.new("ShaderNodeAttribute")
    attribute.attribute_name = "density"
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (1.0, 0.0, 0.0, 1.0)
    ramp.color_ramp.elements[1].color = (0.0, 0.0, 1.0, 1.0)
    ramp.color_ramp.elements[0].position, ramp.color_ramp.elements[1].position = 0.2, 0.8
    map_range = tree.nodes.new("ShaderNodeMapRange")
    map_range.inputs["From Min"].default_value, map_range.inputs["To Max"].default_value = 0.3, 40.0
    half = tree.nodes.new("ShaderNodeMath")
    half.operation = "MULTIPLY"
    half.inputs[1].default_value = 0.5
    reroute = tree.nodes.new("NodeReroute")
    tree.links.new(attribute.outputs["Factor"], reroute.inputs[0])
    tree.links.new(reroute.outputs[0], ramp.inputs["Fac"])
    tree.links.new(ramp.outputs["Color"], principled.inputs["Color"])
    tree.links.new(reroute.outputs[0], map_range.inputs["Value"])
    tree.links.new(map_range.outputs["Result"], half.inputs[0])
    tree.links.new(half.outputs[0], principled.inputs["Density"])
    exported = _export()
    values = np.linspace(0.0, exported.scene.volume.value_range()[1], 200)
    f = np.clip((values - 0.2) / 0.6, 0, 1)  # the ramp, linear between its stops
    density = 0.5 * 40.0 * np.clip((values - 0.3) / 0.7, 0, 1)  # Map Range clamps by default
    # Principled Volume with a black Absorption Color: extinction = density in every channel, albedo = Color.
    expected = np.column_stack([1 - f, np.zeros_like(f), f, 1 - np.exp(-density * SPACING)])
    np.testing.assert_allclose(_at(exported.scene.transfer, values), expected, atol=TOLERANCE)


def test_absorption_colour_scatter_and_absorption_shaders(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Color"].default_value = (0.8, 0.4, 0.2, 1.0)
    principled.inputs["Absorption Color"].default_value = (0.25, 0.25, 0.25, 1.0)
    principled.inputs["Density"].default_value = 3.0
    high = _export().scene.volume.value_range()[1]
    values = np.linspace(0.0, high, 20)
    colour = np.array([0.8, 0.4, 0.2])
    scattering, absorbing = colour, (1 - colour) * (1 - math.sqrt(0.25))  # Cycles' Principled Volume
    extinction = scattering + absorbing
    expected = np.column_stack([np.tile(scattering / extinction.max(), (20, 1)),
                                1 - np.exp(-3.0 * values * extinction.mean() * SPACING)])
    np.testing.assert_allclose(_at(_export().scene.transfer, values), expected, atol=TOLERANCE)

    tree, scatter = _volume_material(demo.volume, "ShaderNodeVolumeScatter")
    scatter.inputs["Color"].default_value = (1.0, 0.5, 0.0, 1.0)
    scatter.inputs["Density"].default_value = 2.0  # no density attribute: uniform
    expected = [1.0, 0.5, 0.0, 1 - math.exp(-2.0 * 0.5 * SPACING)]  # albedo 1 where it scatters; mean extinction
    np.testing.assert_allclose(_at(_export().scene.transfer, [0.0, high / 2, high]), [expected] * 3, atol=1e-6)

    tree, absorption = _volume_material(demo.volume, "ShaderNodeVolumeAbsorption")
    absorption.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    np.testing.assert_allclose(_at(_export().scene.transfer, [high]), [[0, 0, 0, 1 - math.exp(-0.5 * SPACING)]],
                               atol=1e-6)


def test_mix_clamp_float_curve_and_muted_nodes(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Density Attribute"].default_value = ""
    info = tree.nodes.new("ShaderNodeVolumeInfo")
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    _by_id(mix.inputs, "A_Color").default_value = (0.0, 1.0, 0.0, 1.0)
    _by_id(mix.inputs, "B_Color").default_value = (1.0, 1.0, 1.0, 1.0)
    tree.links.new(info.outputs["Density"], _by_id(mix.inputs, "Factor_Float"))
    tree.links.new(_by_id(mix.outputs, "Result_Color"), principled.inputs["Color"])
    curve = tree.nodes.new("ShaderNodeFloatCurve")  # the identity at its defaults
    power = tree.nodes.new("ShaderNodeMath")
    power.operation, power.inputs[1].default_value = "POWER", 2.0
    clamp = tree.nodes.new("ShaderNodeClamp")
    clamp.inputs["Max"].default_value = 0.5
    muted = tree.nodes.new("ShaderNodeMath")  # muted: passes its first input through
    muted.operation, muted.mute = "ADD", True
    muted.inputs[1].default_value = 100.0
    tree.links.new(info.outputs["Density"], curve.inputs["Value"])
    tree.links.new(curve.outputs[0], power.inputs[0])
    tree.links.new(power.outputs[0], clamp.inputs["Value"])
    tree.links.new(clamp.outputs[0], muted.inputs[0])
    tree.links.new(muted.outputs[0], principled.inputs["Density"])
    exported = _export()
    values = np.linspace(0.0, exported.scene.volume.value_range()[1], 100)
    density = np.minimum(values ** 2, 0.5)
    expected = np.column_stack([values, np.ones_like(values), values, 1 - np.exp(-density * SPACING)])
    np.testing.assert_allclose(_at(exported.scene.transfer, values), expected, atol=TOLERANCE)


def test_what_it_cannot_read_is_an_error_naming_the_node_and_what_to_do(demo):
    tree, principled = _volume_material(demo.volume)
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.name = "Clouds"
    tree.links.new(noise.outputs["Fac"], principled.inputs["Density"])
    with pytest.raises(RuntimeError, match="Volume object 'Blob', material 'Fog': its 'Clouds' node "
                                           r"\(ShaderNodeTexNoise\) feeds the volume's shader.*choose another "
                                           "transfer function"):
        bpy.ops.hybrid_shearwarp.render_image()
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(mix.outputs[0], tree.get_output_node("ALL").inputs["Volume"])
    with pytest.raises(RuntimeError, match="its Volume shader is a 'Mix Shader' node"):
        bpy.ops.hybrid_shearwarp.render_image()
    tree.links.remove(tree.get_output_node("ALL").inputs["Volume"].links[0])
    with pytest.raises(RuntimeError, match="material 'Fog': it has no Volume shader"):
        bpy.ops.hybrid_shearwarp.render_image()


def test_emission_and_missing_grids_are_reported(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Emission Strength"].default_value = 2.0
    principled.inputs["Density Attribute"].default_value = "smoke"
    warnings = _export().warnings
    assert any("Emission Strength is not rendered" in w for w in warnings)
    assert any("Density Attribute 'smoke' names no grid of the object, so its density is uniform" in w
               for w in warnings)
    demo.volume.data.materials[0] = None
    exported = _export()  # no material: Blender's default volume, as the demo's own material is
    assert exported.scene.transfer.points[0][1:4] == (0.5, 0.5, 0.5) and exported.warnings == []


def test_a_material_transfer_copies_to_points_and_renders_as_its_opacity_says(demo, blender_scene):
    settings = demo.volume.hybrid_shearwarp.volume
    settings.transfer_preset = "MATERIAL"
    demo.volume.data.materials[0].node_tree.nodes["Principled Volume"].inputs["Density"].default_value = 30.0
    material_transfer = _export().scene.transfer
    bpy.context.view_layer.objects.active = demo.volume
    assert bpy.ops.hybrid_shearwarp.transfer_points_from_preset() == {"FINISHED"}
    assert settings.transfer_preset == "CUSTOM"
    np.testing.assert_allclose(_export().scene.transfer.points, material_transfer.points, rtol=1e-6, atol=1e-7)
    # A slab of constant value 0.5, seen straight through: its opacity is Cycles' 1 - exp(-density x length).
    n = 20
    blender_scene.write_vdb(demo.volume.data.filepath, np.full((n, n, n), 0.5, np.float32), voxel_size=SPACING)
    for obj in (demo.plane, demo.sphere):
        bpy.data.objects.remove(obj)
    demo.camera.location, demo.camera.rotation_euler = (0.0, -10.0, 0.0), (math.pi / 2, 0.0, 0.0)
    demo.camera.data.type, demo.camera.data.ortho_scale = "ORTHO", 3.0
    settings.transfer_preset = "MATERIAL"
    for density in (2.0, 8.0):
        demo.volume.data.materials[0].node_tree.nodes["Principled Volume"].inputs["Density"].default_value = density
        bpy.ops.hybrid_shearwarp.render_image()
        length = (n - 1) * SPACING  # a volume spans its voxel centres
        # Measured 4.5e-5 and 1.3e-6 off (the simplified points' 1e-3 bounds what the sampling may add).
        assert image_pixels()[24, 32, 3] == pytest.approx(1 - math.exp(-density * 0.5 * length), abs=2e-3)


def test_muted_nodes_loops_and_unused_sockets_are_read_as_blender_reads_them(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Density Attribute"].default_value = ""
    principled.inputs["Density"].default_value = 5.0
    value = tree.nodes.new("ShaderNodeValue")  # muted, with no internal link: Density keeps its own 5
    value.outputs[0].default_value, value.mute = 0.25, True
    tree.links.new(value.outputs[0], principled.inputs["Density"])
    np.testing.assert_allclose(_at(_export().scene.transfer, [0.0])[0, 3], 1 - math.exp(-5.0 * SPACING), atol=1e-6)

    # Two Math nodes feeding each other: Blender marks a link of the loop invalid and ignores it.
    first, second = tree.nodes.new("ShaderNodeMath"), tree.nodes.new("ShaderNodeMath")
    first.inputs[1].default_value = second.inputs[1].default_value = 1.0
    tree.links.new(first.outputs[0], second.inputs[0])
    tree.links.new(second.outputs[0], first.inputs[0])
    tree.links.new(second.outputs[0], principled.inputs["Density"])
    assert np.isfinite(_export().scene.transfer.points).all()

    # Map Range in Float mode keeps a Vector output that is not in use: a link from it counts for nothing.
    map_range = tree.nodes.new("ShaderNodeMapRange")
    tree.links.new(_by_id(map_range.outputs, "Vector"), principled.inputs["Density"])
    np.testing.assert_allclose(_at(_export().scene.transfer, [0.0])[0, 3], 1 - math.exp(-5.0 * SPACING), atol=1e-6)

    principled.mute = True  # a muted shader without an internal link: no volume, as in Blender
    exported = _export()
    assert np.all(np.array(exported.scene.transfer.points)[:, 4] == 0)
    assert any("Volume shader 'Principled Volume' is muted, so the volume is invisible" in w
               for w in exported.warnings)


def test_map_range_interpolations_and_steps(demo):
    tree, principled = _volume_material(demo.volume)
    principled.inputs["Density Attribute"].default_value = ""
    attribute = tree.nodes.new("ShaderNodeAttribute")
    attribute.attribute_name = "density"
    map_range = tree.nodes.new("ShaderNodeMapRange")
    map_range.inputs["From Min"].default_value, map_range.inputs["From Max"].default_value = 0.8, 0.2  # falling
    map_range.inputs["To Max"].default_value = 10.0
    tree.links.new(attribute.outputs["Factor"], map_range.inputs["Value"])
    tree.links.new(map_range.outputs["Result"], principled.inputs["Density"])
    high = _export().scene.volume.value_range()[1]
    values = np.linspace(0.0, high, 60)
    t = np.clip((values - 0.2) / 0.6, 0, 1)
    expected = {"SMOOTHSTEP": 1 - t * t * (3 - 2 * t), "SMOOTHERSTEP": 1 - t ** 3 * (t * (6 * t - 15) + 10),
                "STEPPED": np.clip(np.floor((values - 0.8) / -0.6 * 5) / 4, 0, 1)}  # 4 steps, clamped
    _by_id(map_range.inputs, "Steps").default_value = 4.0
    for interpolation, factor in expected.items():
        map_range.interpolation_type = interpolation
        alpha = _at(_export().scene.transfer, values)[:, 3]
        # Steps are sampled 257 times across the range and joined by straight lines: near a step, a sample apart.
        near_step = np.zeros_like(values, bool)
        if interpolation == "STEPPED":
            for edge in 0.8 - 0.6 * np.arange(1, 5) / 5:
                near_step |= np.abs(values - edge) < 2 * high / 256
        np.testing.assert_allclose(alpha[~near_step], (1 - np.exp(-10 * factor * SPACING))[~near_step],
                                   atol=TOLERANCE, err_msg=interpolation)
