"""Scene export from the evaluated depsgraph: meshes, instances, materials, lights, cuts, volumes."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from mathutils import Matrix

import hybrid_shearwarp as hsw
from addon_helpers import image_pixels
from hybrid_shearwarp.blender import export, volumes
from hybrid_shearwarp.blender.export import export_scene
from hybrid_shearwarp.blender.meshes import triangulate
from hybrid_shearwarp.core.imageio import srgb_to_linear


def _export():
    return export_scene(bpy.context.evaluated_depsgraph_get())


def _triangle_count(exported) -> int:
    return sum(len(mesh.triangles) for mesh in exported.scene.meshes)


def _add_camera():
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.0, -10.0, 0.0)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera


def _volume_object(name: str, path: str):
    data = bpy.data.volumes.new(name)
    data.filepath = path
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def test_meshes_are_triangulated_in_world_space_with_corner_normals(demo):
    exported = _export()
    (mesh,) = exported.scene.meshes  # plane and sphere merge into one lit mesh
    sphere_triangles = 32 * 16 * 2 - 2 * 32
    assert len(mesh.triangles) == sphere_triangles + 2
    # The sphere's vertices are at its radius around its world location; its smooth normals point outwards.
    centre = np.array(demo.sphere.location)
    distance = np.linalg.norm(mesh.vertices - centre, axis=1)
    on_sphere = np.abs(distance - 0.3) < 1e-5
    assert on_sphere.sum() > 0.9 * (len(mesh.vertices) - 4)
    outward = (mesh.vertices[on_sphere] - centre) / 0.3
    np.testing.assert_allclose(np.sum(outward * mesh.normals[on_sphere], axis=1), 1.0, atol=1e-3)


def test_smooth_objects_index_their_vertices_and_solids_lose_their_back_faces(demo):
    exported = _export()
    (mesh,) = exported.scene.meshes
    # The smooth sphere's triangles index its 32 x 15 + 2 vertices, the flat plane's its 4 corners.
    assert len(mesh.vertices) == 32 * 15 + 2 + 4
    stats: dict = {}
    image = hsw.render(exported.scene, exported.camera, stats=stats, **exported.settings)
    assert stats["triangles_culled"] > 0  # the opaque sphere is a closed solid; the glass plane is not
    corners = mesh.triangles.reshape(-1)
    unshared = hsw.Mesh(mesh.vertices[corners], np.arange(len(corners)).reshape(-1, 3), mesh.colors,
                        normals=mesh.normals[corners], lit=mesh.lit)
    scene = exported.scene
    drawn = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, meshes=[unshared],
                                 lights=scene.lights, material=scene.material, shading=scene.shading),
                       exported.camera, **exported.settings)
    np.testing.assert_array_equal(image, drawn)
    # Flat shading: every face's corners have normals of their own, so the sphere's triangles index its corners.
    for polygon in demo.sphere.data.polygons:
        polygon.use_smooth = False
    (mesh,) = _export().scene.meshes
    assert len(mesh.vertices) == len(demo.sphere.data.loops) + 4


def test_per_triangle_colours_survive_as_many_vertices_as_triangles(empty_blender):
    """A smooth tetrahedron has 4 vertices and 4 triangles: its faces' colours must still read per triangle."""
    from hybrid_shearwarp.blender.meshes import MeshCollector, TriangleMesh

    positions = np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    triangles = np.int32([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    corner_verts = triangles.reshape(-1)
    normals = positions[corner_verts] - 0.25
    tetrahedron = TriangleMesh(positions, corner_verts, normals / np.linalg.norm(normals, axis=1, keepdims=True),
                               np.arange(12, dtype=np.int32).reshape(4, 3), np.int32([0, 1, 0, 1]))
    materials = [_material("ShaderNodeBsdfDiffuse", Color=(1, 0, 0, 1)),
                 _material("ShaderNodeBsdfDiffuse", Color=(0, 0, 1, 1))]
    for material in materials:
        material.diffuse_color[3] = 1.0
    collector = MeshCollector()
    collector.add("Tetrahedron", tetrahedron, np.eye(4), materials)
    (mesh,) = collector.meshes()
    assert not mesh.per_vertex_colors
    np.testing.assert_array_equal(mesh.colors[:, :3], [[1, 0, 0], [0, 0, 1], [1, 0, 0], [0, 0, 1]])


@pytest.mark.parametrize("shading", ["smooth", "flat"])
def test_instances_filed_together_equal_instances_filed_one_by_one(demo, shading, monkeypatch):
    """A scatter's instances of one mesh are filed in one call (5,041 instances: export 2.1 -> 0.31 s): the merged
    renderer meshes hold what filing them one at a time gives, in the same order (normals to a rounding: the
    normal matrices are computed for all instances at once)."""
    from hybrid_shearwarp.blender import meshes
    from hybrid_shearwarp.blender.meshes import MeshCollector, triangulate, with_attributes

    sphere = demo.sphere.data
    if shading == "flat":
        sphere.shade_flat()
    painted = sphere.color_attributes.new("Paint", "FLOAT_COLOR", "CORNER")
    painted.data.foreach_set("color", np.random.default_rng(5).uniform(0, 1, 4 * len(painted.data)).astype(np.float32))
    # Every other face takes the second material, which reads the painted colours.
    faces = (np.arange(len(sphere.polygons)) % 2).astype(np.int32)
    sphere.attributes.new("material_index", "INT", "FACE").data.foreach_set("value", faces)
    mesh = with_attributes(sphere, triangulate(sphere), ("Paint",), ())
    plain, attributed = _material("ShaderNodeBsdfDiffuse", Color=(1, 0, 0, 1)), _colour_attribute_material("Paint")
    rng = np.random.default_rng(3)
    matrices = []
    for n in range(7):
        matrix = np.eye(4)
        matrix[:3, :3] = rng.normal(size=(3, 3)) if n != 3 else np.diag([1.0, 0.0, 2.0])  # one scaled to 0 on y
        matrix[:3, 3] = rng.normal(size=3)
        matrices.append(matrix)
    together, one_by_one = MeshCollector(), MeshCollector()
    together.add("Scatter", mesh, np.stack(matrices), [plain, attributed])
    # and in batches of three instances, as a scatter too large for one batch is filed
    monkeypatch.setattr(meshes, "_BATCH_VERTICES", 3 * len(mesh.corner_verts))
    batched = MeshCollector()
    batched.add("Scatter", mesh, np.stack(matrices), [plain, attributed])
    for matrix in matrices:
        one_by_one.add("Scatter", mesh, matrix, [plain, attributed])
    expected = one_by_one.meshes()
    assert len(expected) == 2
    for got, want in [*zip(together.meshes(), expected, strict=True), *zip(batched.meshes(), expected, strict=True)]:
        for field in ("vertices", "triangles", "colors", "points"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
        np.testing.assert_allclose(got.normals, want.normals, atol=1e-6)
    np.testing.assert_array_equal(together.bounds_min, one_by_one.bounds_min)


def test_modifiers_and_collection_instances_are_exported(demo):
    modifier = demo.sphere.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = modifier.render_levels = 1
    base = _triangle_count(_export())
    instances = bpy.data.collections.new("Instanced")
    instances.objects.link(demo.sphere)
    for offset in (1.0, 2.0):
        empty = bpy.data.objects.new(f"Instance {offset}", None)
        empty.instance_type, empty.instance_collection = "COLLECTION", instances
        empty.location = (offset, 0.0, 0.0)
        demo.scene.collection.objects.link(empty)
    exported = _export()
    sphere_triangles = base - 2
    assert _triangle_count(exported) == base + 2 * sphere_triangles
    assert exported.scene.meshes[0].vertices[:, 0].max() > 2.0 + 0.3 - 1e-3


def _instance_of(collection, name: str = "Instancer"):
    empty = bpy.data.objects.new(name, None)
    empty.instance_type, empty.instance_collection = "COLLECTION", collection
    bpy.context.scene.collection.objects.link(empty)
    return empty


def test_an_instancers_camera_visibility_applies_to_what_it_instances(demo):
    base = _triangle_count(_export())
    instanced = bpy.data.collections.new("Instanced")
    instanced.objects.link(demo.sphere)
    instancer = _instance_of(instanced)
    sphere_triangles = base - 2
    assert _triangle_count(_export()) == base + sphere_triangles
    instancer.visible_camera = False  # Cycles then shows none of the instances
    assert _triangle_count(_export()) == base


def test_the_operator_skips_collections_hidden_from_renders_inside_instanced_ones(demo):
    base = _triangle_count(_export())
    instanced = bpy.data.collections.new("Instanced")
    inner = bpy.data.collections.new("Inner")
    instanced.children.link(inner)
    inner.objects.link(demo.sphere)
    _instance_of(instanced)
    sphere_triangles = base - 2
    assert _triangle_count(_export()) == base + sphere_triangles
    inner.hide_render = True  # F12 hides the instance; the viewport depsgraph still holds it
    assert _triangle_count(_export()) == base
    inner.hide_render = False
    instanced.hide_render = True
    assert _triangle_count(_export()) == base
    instanced.hide_render = False
    nested = bpy.data.collections.new("Nested")  # an instancer inside the instanced collection
    instanced.objects.link(_instance_of(nested, "Inner instancer"))
    demo.scene.collection.objects.unlink(bpy.data.objects["Inner instancer"])
    nested.objects.link(demo.plane)
    assert _triangle_count(_export()) == base + sphere_triangles + 2


def test_text_and_curves_come_through_their_evaluated_mesh_once(empty_blender, blender_scene, tmp_path):
    demo = blender_scene.build_demo_scene(str(tmp_path))
    base = _triangle_count(_export())
    text = bpy.data.objects.new("Text", bpy.data.curves.new("Text", "FONT"))
    text.data.body = "Hi"
    demo.scene.collection.objects.link(text)
    assert _triangle_count(_export()) > base


def test_meshes_without_faces_draw_nothing_and_stop_nothing(demo):
    # An empty mesh has no position attribute and a mesh of loose edges no corners: reading either failed the
    # whole render.
    bpy.ops.hybrid_shearwarp.render_image()
    before = image_pixels()
    base = _triangle_count(_export())
    loose = bpy.data.meshes.new("Loose")
    loose.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1), (1, 2)], [])
    for name, mesh in (("Empty", bpy.data.meshes.new("Empty")), ("Loose", loose)):
        demo.scene.collection.objects.link(bpy.data.objects.new(name, mesh))
    assert _triangle_count(_export()) == base
    bpy.ops.hybrid_shearwarp.render_image()
    np.testing.assert_array_equal(image_pixels(), before)


def test_objects_hidden_from_renders_are_skipped_by_the_operator(demo):
    base = _triangle_count(_export())
    demo.sphere.hide_render = True
    assert _triangle_count(_export()) == 2
    demo.sphere.hide_render = False
    collection = bpy.data.collections.new("Hidden")
    demo.scene.collection.children.link(collection)
    demo.scene.collection.objects.unlink(demo.sphere)
    collection.objects.link(demo.sphere)
    collection.hide_render = True
    assert _triangle_count(_export()) == 2
    collection.hide_render = False
    assert _triangle_count(_export()) == base


def _material(shader_type: str | None, **inputs):
    material = bpy.data.materials.new(shader_type or "viewport")
    material.diffuse_color = (0.1, 0.6, 0.2, 0.7)
    tree = material.node_tree
    if shader_type is not None:
        tree.nodes.remove(tree.nodes["Principled BSDF"])
        shader = tree.nodes.new(shader_type)
        tree.links.new(shader.outputs[0], tree.get_output_node("ALL").inputs["Surface"])
    else:
        shader = tree.nodes["Principled BSDF"]
        texture = tree.nodes.new("ShaderNodeTexNoise")
        tree.links.new(texture.outputs["Color"], shader.inputs["Base Color"])
        tree.links.new(texture.outputs["Fac"], shader.inputs["Alpha"])
    for name, value in inputs.items():
        shader.inputs[name].default_value = value
    return material


PRINCIPLED = "ShaderNodeBsdfPrincipled"


@pytest.mark.parametrize(("shader", "inputs", "rgba", "lit"), [
    (PRINCIPLED, {"Base Color": (0.9, 0.5, 0.1, 1.0), "Alpha": 0.4}, (0.9, 0.5, 0.1, 0.4), True),
    (PRINCIPLED, {"Base Color": (1, 1, 1, 1), "Transmission Weight": 1.0}, (1, 1, 1, 0.1), True),
    ("ShaderNodeBsdfDiffuse", {"Color": (0.2, 0.3, 0.4, 1.0)}, (0.2, 0.3, 0.4, 0.7), True),
    ("ShaderNodeEmission", {"Color": (1.0, 0.5, 0.0, 1.0), "Strength": 2.0}, (2.0, 1.0, 0.0, 1.0), False),
    (None, {}, (0.1, 0.6, 0.2, 0.7), True),  # a texture-driven Principled falls back to the viewport colour
])
def test_material_colours(demo, shader, inputs, rgba, lit):
    demo.sphere.data.materials[0] = _material(shader, **inputs)
    demo.plane.hide_render = True
    (mesh,) = _export().scene.meshes
    np.testing.assert_allclose(mesh.colors, np.broadcast_to(rgba, mesh.colors.shape), atol=1e-6)
    assert mesh.lit == lit


def test_a_volume_shader_without_a_surface_shader_is_invisible_and_reported(demo):
    material = bpy.data.materials.new("Smoke")
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    volume = tree.nodes.new("ShaderNodeVolumePrincipled")
    tree.links.new(volume.outputs[0], tree.get_output_node("ALL").inputs["Volume"])
    demo.sphere.data.materials[0] = material
    exported = _export()
    assert _triangle_count(exported) == 2  # the plane alone
    assert exported.warnings == [f"Object '{demo.sphere.name}': material 'Smoke': its Volume shader is not rendered "
                                 "(meshes render as surfaces only) and it has no Surface shader, so the object is "
                                 "invisible"]


def test_principled_emission_is_exported_per_triangle(demo):
    """A Principled BSDF's Emission Color x Strength is the light its triangles give off (none at strength 0,
    Blender's default); from a texture it is reported as not rendered."""
    principled = "ShaderNodeBsdfPrincipled"
    demo.plane.hide_render = True
    mesh = demo.sphere.data
    mesh.materials[0] = _material(principled, **{"Emission Strength": 2.0, "Emission Color": (1.0, 0.5, 0.0, 1.0)})
    mesh.materials.append(_material(principled))  # the default: strength 0
    faces = np.zeros(len(mesh.polygons), np.int32)
    faces[: len(faces) // 2] = 1
    mesh.attributes.new("material_index", "INT", "FACE").data.foreach_set("value", faces)
    exported = _export()
    (sphere,) = exported.scene.meshes
    # The triangles of the first slot's faces (half of them) glow, the others give off nothing.
    glowing = np.all(sphere.emission == (2.0, 1.0, 0.0), axis=1)
    dark = ~sphere.emission.any(axis=1)
    assert np.all(glowing | dark) and 0.4 < glowing.mean() < 0.6 and exported.warnings == []
    # A texture on the strength may emit anywhere: reported, not guessed.
    material = mesh.materials[0]
    shader = next(node for node in material.node_tree.nodes if node.bl_idname == principled)
    material.node_tree.links.new(material.node_tree.nodes.new("ShaderNodeTexNoise").outputs["Fac"],
                                 shader.inputs["Emission Strength"])
    exported = _export()
    assert exported.scene.meshes[0].emission is None
    assert exported.warnings == [f"Object '{demo.sphere.name}': material '{material.name}': its Principled Emission "
                                 "comes from nodes the renderer does not read (a texture or another shader node): it "
                                 "is not rendered"]
    shader.inputs["Emission Color"].default_value = (0.0, 0.0, 0.0, 1.0)  # black: nothing to emit, nothing said
    assert _export().warnings == []


def test_principled_roughness_and_specular_level_set_the_highlight(demo):
    """Roughness r gives the shininess 1.25 / r^4 (the renderer's 20 at Blender's default 0.5, at most 256) and
    Specular IOR Level s the specular coefficient 0.5 s; objects lit alike share a mesh, and a shinier one renders
    a brighter highlight."""
    demo.plane.hide_render = True
    (sphere,) = _export().scene.meshes
    assert sphere.material is None  # Blender's defaults: the scene's material, the renderer's default
    dull = _export()
    principled = demo.sphere.data.materials[0].node_tree.nodes["Principled BSDF"]
    for roughness, level, expected in ((0.25, 1.0, hsw.Material(specular=0.5, shininess=256)),
                                       (0.7, 0.5, hsw.Material(specular=0.25, shininess=5)),
                                       (0.5, 0.0, hsw.Material(specular=0.0, shininess=20))):
        principled.inputs["Roughness"].default_value = roughness
        principled.inputs["Specular IOR Level"].default_value = level
        (sphere,) = _export().scene.meshes
        assert sphere.material == expected, (roughness, level)
    principled.inputs["Roughness"].default_value = 0.5
    principled.inputs["Specular IOR Level"].default_value = 1.0  # twice the default highlight, as wide
    shiny = _export()
    brighter = hsw.render(shiny.scene, shiny.camera, **shiny.settings) - hsw.render(dull.scene, dull.camera,
                                                                                     **dull.settings)
    assert brighter[..., :3].min() >= 0 and brighter[..., :3].max() > 0.1, brighter[..., :3].max()  # measured 0.40
    # Metallic is the renderer's: the metal sphere keeps only its highlight, so the frame (the sphere on the head)
    # renders darker than with the dull one.
    principled.inputs["Specular IOR Level"].default_value = 0.5
    principled.inputs["Metallic"].default_value = 1.0
    metal = _export()
    assert metal.scene.meshes[0].material == hsw.Material(metallic=1.0)
    metal_image = hsw.render(metal.scene, metal.camera, **metal.settings)
    dull_image = hsw.render(dull.scene, dull.camera, **dull.settings)
    darker = dull_image[..., :3].sum() - metal_image[..., :3].sum()
    assert darker > 0.1 * dull_image[..., :3].sum()  # measured 0.18 of the frame's light
    principled.inputs["Metallic"].default_value = 0.0
    # Roughness from a texture is not read: Blender's default, and a warning.
    principled.inputs["Specular IOR Level"].default_value = 1.0
    tree = demo.sphere.data.materials[0].node_tree
    tree.links.new(tree.nodes.new("ShaderNodeTexNoise").outputs["Fac"], principled.inputs["Roughness"])
    exported = _export()
    assert exported.scene.meshes[0].material == hsw.Material(specular=0.5, shininess=20)
    assert any("its Roughness comes from nodes the renderer does not read" in w for w in exported.warnings)
    # A second sphere of the default material joins the plane's default mesh, not the shiny one's.
    demo.plane.hide_render = False
    assert sorted(m.material is None for m in _export().scene.meshes) == [False, True]


def test_a_textured_label_keeps_its_emission(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    label = _labelled_quad(_two_row_image())
    principled = label.data.materials[0].node_tree.nodes["Principled BSDF"]
    principled.inputs["Emission Strength"].default_value = 0.5
    principled.inputs["Emission Color"].default_value = (0.2, 1.0, 0.4, 1.0)
    (textured,) = _textured(_export())
    np.testing.assert_allclose(textured.emission, np.broadcast_to((0.1, 0.5, 0.2), (2, 3)), rtol=1e-6)


def test_faces_pick_their_material_slot_and_no_material_is_grey(demo):
    demo.plane.hide_render = True
    mesh = demo.sphere.data
    mesh.materials.append(_material("ShaderNodeBsdfDiffuse", Color=(0.0, 0.0, 1.0, 1.0)))
    faces = np.zeros(len(mesh.polygons), np.int32)
    faces[: len(faces) // 2] = 1
    mesh.attributes.new("material_index", "INT", "FACE").data.foreach_set("value", faces)
    meshes = {mesh.name: mesh for mesh in _export().scene.meshes}
    distinct = {tuple(round(float(x), 3) for x in c) for c in np.vstack([m.colors for m in meshes.values()])}
    assert distinct == {(1.0, 0.05, 0.02, 1.0), (0.0, 0.0, 1.0, 0.7)}
    assert meshes[DIFFUSE_MESH].material == hsw.Material(specular=0.0)  # a Diffuse BSDF has no highlight
    mesh.materials.clear()
    np.testing.assert_allclose(_export().scene.meshes[0].colors[:, :3], 0.8)


# The export's mesh of the triangles with Diffuse BSDF materials (lit, without a highlight).
DIFFUSE_MESH = "lit surfaces (specular 0, shininess 20)"


def _colour_attribute_material(layer_name: str = "", alpha: float = 1.0):
    """Principled BSDF with its Base Color from a Color Attribute node (as vertex painting or an import sets up)."""
    material = _material(PRINCIPLED, Alpha=alpha)
    tree = material.node_tree
    node = tree.nodes.new("ShaderNodeVertexColor")
    node.layer_name = layer_name
    tree.links.new(node.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    return material


def _coloured_quad(domain: str, data_type: str, name: str = "Col"):
    """A quad in the XZ plane, x in [-1, 1], whose colour attribute is red at x < 0 and blue at x > 0 (corners
    and points alike), with a third flat-grey face beside it using a second material slot."""
    mesh = bpy.data.meshes.new("Painted")
    mesh.from_pydata([(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1), (2, 0, -1), (3, 0, -1), (3, 0, 1)], [],
                     [(0, 1, 2, 3), (4, 5, 6)])
    attribute = mesh.color_attributes.new(name, data_type, domain)
    xs = [mesh.vertices[v].co.x for v in (range(len(mesh.vertices)) if domain == "POINT" else
                                         (loop.vertex_index for loop in mesh.loops))]
    colours = np.array([(1.0, 0.0, 0.0, 1.0) if x < 0 else (0.0, 0.0, 1.0, 1.0) for x in xs], np.float32)
    attribute.data.foreach_set("color", colours.ravel())
    obj = bpy.data.objects.new("Painted", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@pytest.mark.parametrize(("domain", "data_type"), [("POINT", "FLOAT_COLOR"), ("CORNER", "BYTE_COLOR")])
def test_colour_attributes_colour_each_corner(demo, domain, data_type):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _coloured_quad(domain, data_type)
    obj.data.materials.append(_colour_attribute_material(alpha=0.5))
    obj.data.materials.append(_material("ShaderNodeBsdfDiffuse", Color=(0.5, 0.5, 0.5, 1.0)))
    obj.data.polygons[1].material_index = 1
    meshes = {mesh.name: mesh for mesh in _export().scene.meshes}
    assert len(meshes[DIFFUSE_MESH].triangles) == 1  # the grey face keeps its flat colour
    painted = meshes["lit surfaces, colour attributes"]
    assert painted.per_vertex_colors and len(painted.triangles) == 2
    used = np.unique(painted.triangles)
    for vertex, rgba in zip(painted.vertices[used], painted.colors[used], strict=True):
        expected = (1.0, 0.0, 0.0, 0.5) if vertex[0] < 0 else (0.0, 0.0, 1.0, 0.5)
        np.testing.assert_allclose(rgba, expected, atol=1e-6)
    # A Color Attribute node naming an attribute the mesh lacks reads black, as in Blender.
    obj.data.materials[0] = _colour_attribute_material("Missing")
    missing = {mesh.name: mesh for mesh in _export().scene.meshes}["lit surfaces, colour attributes"]
    np.testing.assert_allclose(missing.colors[np.unique(missing.triangles)], [(0.0, 0.0, 0.0, 1.0)] * 4)


def test_a_colour_attribute_node_reads_the_attribute_it_names(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _coloured_quad("CORNER", "FLOAT_COLOR", name="Paint")
    grey = obj.data.color_attributes.new("Grey", "FLOAT_COLOR", "CORNER")
    grey.data.foreach_set("color", np.full(4 * len(obj.data.loops), 0.5, np.float32))
    obj.data.color_attributes.default_color_name = "Grey"
    obj.data.materials.append(_colour_attribute_material("Paint"))
    painted = _export().scene.meshes[0]
    used = np.unique(painted.triangles)
    assert {tuple(c) for c in painted.colors[used]} == {(1.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 1.0)}
    obj.data.materials[0] = _colour_attribute_material()  # no name: the default attribute
    painted = _export().scene.meshes[0]
    np.testing.assert_allclose(painted.colors[np.unique(painted.triangles), :3], 0.5)


def test_objects_sharing_a_mesh_read_what_their_own_materials_need(demo, monkeypatch):
    # One mesh, two objects: the second's object-linked material reads the colour attribute, the first's does not.
    triangulated = []
    monkeypatch.setattr(export, "triangulate", lambda mesh: triangulated.append(mesh.name) or triangulate(mesh))
    demo.sphere.hide_render = demo.plane.hide_render = True
    plain = _coloured_quad("CORNER", "FLOAT_COLOR")
    plain.data.materials.append(_material("ShaderNodeBsdfDiffuse", Color=(0.5, 0.5, 0.5, 1.0)))
    painted = bpy.data.objects.new("Painted too", plain.data)
    bpy.context.scene.collection.objects.link(painted)
    painted.location = (0.0, 0.0, 3.0)
    painted.material_slots[0].link = "OBJECT"
    painted.material_slots[0].material = _colour_attribute_material()
    meshes = {mesh.name: mesh for mesh in _export().scene.meshes}
    colours = meshes["lit surfaces, colour attributes"]
    used = np.unique(colours.triangles)
    assert {tuple(c) for c in colours.colors[used]} == {(1.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 1.0)}
    assert len(meshes[DIFFUSE_MESH].triangles) == 3  # the plain object, flat grey
    assert triangulated == ["Painted"]  # once for both objects


def test_byte_colour_attributes_are_read_scene_linear(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _coloured_quad("CORNER", "BYTE_COLOR")
    obj.data.color_attributes["Col"].data.foreach_set("color", np.full(4 * len(obj.data.loops), 0.5, np.float32))
    obj.data.materials.append(_colour_attribute_material())
    painted = {mesh.name: mesh for mesh in _export().scene.meshes}["lit surfaces, colour attributes"]
    # Stored as sRGB bytes: 0.5 comes back within a byte's step (an sRGB-encoded read would give about 0.74).
    np.testing.assert_allclose(painted.colors[np.unique(painted.triangles), :3], 0.5, atol=0.01)


def test_a_painted_smooth_solid_stays_a_solid(demo):
    demo.plane.hide_render = True
    sphere = demo.sphere.data
    attribute = sphere.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
    attribute.data.foreach_set("color", np.tile((0.2, 0.9, 0.3, 1.0), len(sphere.vertices)).astype(np.float32))
    sphere.materials[0] = _colour_attribute_material()
    exported = _export()
    (mesh,) = exported.scene.meshes
    assert mesh.per_vertex_colors and len(mesh.vertices) == len(sphere.vertices)  # indexed by vertex, not corner
    stats: dict = {}
    hsw.render(exported.scene, exported.camera, stats=stats, **exported.settings)
    assert stats["triangles_culled"] > 0


def test_flat_shaded_solids_are_culled_too(demo):
    demo.plane.hide_render = demo.sphere.hide_render = True
    # A flat cube (its triangles index corners) after 20 loose vertices, so that its points number past its corners.
    corners = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    cube_mesh = bpy.data.meshes.new("Cube")
    cube_mesh.from_pydata([(0.0, 0.0, 0.0)] * 20 + corners, [], [tuple(20 + i for i in f) for f in faces])
    cube_mesh.materials.append(_material(PRINCIPLED, **{"Base Color": (0.2, 0.4, 0.9, 1.0)}))
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Cube", cube_mesh))
    exported = _export()
    (cube,) = exported.scene.meshes
    assert len(cube.vertices) > 8 and cube.points is not None  # corners, each naming its point
    stats: dict = {}
    image = hsw.render(exported.scene, exported.camera, stats=stats, **exported.settings)
    assert stats["triangles_culled"] > 0
    whole = hsw.Mesh(cube.vertices, cube.triangles, cube.colors, normals=cube.normals, lit=cube.lit)
    scene = hsw.Scene(volume=exported.scene.volume, transfer=exported.scene.transfer, meshes=[whole],
                      lights=exported.scene.lights, shading=exported.scene.shading)
    np.testing.assert_array_equal(image, hsw.render(scene, exported.camera, **exported.settings))


def test_textured_solids_are_culled_too(demo):
    # A flat cube printed with an opaque image: its triangles index corners (they carry the UVs), each naming its
    # point, so it is still a closed solid and loses its back faces.
    demo.plane.hide_render = demo.sphere.hide_render = True
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube_object = bpy.context.active_object
    image = bpy.data.images.new("Print", 2, 2, alpha=False)
    image.pixels.foreach_set(np.tile((0.9, 0.5, 0.1, 1.0), 4).astype(np.float32))
    material = _material(PRINCIPLED)
    tree = material.node_tree
    node = tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    tree.links.new(node.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    cube_object.data.materials.append(material)
    exported = _export()
    (cube,) = _textured(exported)
    assert cube.points is not None
    stats: dict = {}
    image = hsw.render(exported.scene, exported.camera, stats=stats, **exported.settings)
    assert stats["triangles_culled"] > 0
    whole = hsw.Mesh(cube.vertices, cube.triangles, cube.colors, normals=cube.normals, lit=cube.lit, uvs=cube.uvs,
                     texture=cube.texture)
    scene = hsw.Scene(volume=exported.scene.volume, transfer=exported.scene.transfer, meshes=[whole],
                      lights=exported.scene.lights, shading=exported.scene.shading)
    np.testing.assert_array_equal(image, hsw.render(scene, exported.camera, **exported.settings))


def test_painted_colours_reach_the_image(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    demo.volume.hide_render = True
    obj = _coloured_quad("POINT", "FLOAT_COLOR")
    obj.data.materials.append(_colour_attribute_material())
    obj.location = (0.0, 0.0, 0.0)
    bpy.ops.hybrid_shearwarp.render_image()
    image = image_pixels()
    covered = image[..., 3] > 0.99
    reddish = covered & (image[..., 0] > 2 * image[..., 2])
    bluish = covered & (image[..., 2] > 2 * image[..., 0])
    assert reddish.sum() > 20 and bluish.sum() > 20
    columns = np.nonzero(covered)[1]
    left, right = np.nonzero(reddish)[1], np.nonzero(bluish)[1]
    assert left.mean() < columns.mean() < right.mean()  # red where x < 0, left in the image


def _labelled_quad(image, alpha_from_image: bool = False, uv_map: str | None = None):
    """A quad in the XZ plane, x and z in [-1, 1], UVs (0, 0) to (1, 1) across it, whose Principled Base Color
    (and Alpha, if asked) comes from an Image Texture node with `image` (through a UV Map node, if named)."""
    mesh = bpy.data.meshes.new("Label")
    mesh.from_pydata([(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)], [], [(0, 1, 2, 3)])
    layer = mesh.uv_layers.new(name=uv_map or "UVMap")
    corner_uvs = [((mesh.vertices[loop.vertex_index].co.x + 1) / 2, (mesh.vertices[loop.vertex_index].co.z + 1) / 2)
                  for loop in mesh.loops]
    layer.uv.foreach_set("vector", np.array(corner_uvs, np.float32).ravel())
    if uv_map:
        # Made the active render map, so that only reading the node's own map gives the label's UVs.
        mesh.uv_layers.new(name="Unused").active_render = True
    material = _material(PRINCIPLED)
    tree = material.node_tree
    node = tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    principled = tree.nodes["Principled BSDF"]
    tree.links.new(node.outputs["Color"], principled.inputs["Base Color"])
    if alpha_from_image:
        tree.links.new(node.outputs["Alpha"], principled.inputs["Alpha"])
    if uv_map:
        uv_node = tree.nodes.new("ShaderNodeUVMap")
        uv_node.uv_map = uv_map
        tree.links.new(uv_node.outputs["UV"], node.inputs["Vector"])
    mesh.materials.append(material)
    obj = bpy.data.objects.new("Label", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _image_node(obj):
    return next(n for n in obj.data.materials[0].node_tree.nodes if n.bl_idname == "ShaderNodeTexImage")


def _textured(exported):
    return [m for m in exported.scene.meshes if m.texture is not None]


def _two_row_image():
    """A float image of 4x2 texels: the bottom row red, red, blue, blue; the top row green at half opacity
    (Blender stores images bottom row first, and float ones premultiplied by their alpha)."""
    image = bpy.data.images.new("Label image", 4, 2, alpha=True, float_buffer=True)
    bottom = [(1, 0, 0, 1), (1, 0, 0, 1), (0, 0, 1, 1), (0, 0, 1, 1)]
    image.pixels.foreach_set(np.array(bottom + [(0, 0.5, 0, 0.5)] * 4, np.float32).ravel())
    return image


@pytest.mark.parametrize("alpha_from_image", [False, True])
def test_image_textures_are_exported_with_their_uv_coordinates(demo, alpha_from_image):
    demo.sphere.hide_render = demo.plane.hide_render = True
    _labelled_quad(_two_row_image(), alpha_from_image)
    exported = _export()
    (label,) = _textured(exported)
    assert label.name == "lit surfaces textured with 'Label image'"
    assert _triangle_count(exported) == 2  # drawn textured only, not also in its flat colour
    # Row 0 at the top, straight (Blender holds float images premultiplied). As the node hands it over: with its
    # Alpha linked (to the material's Alpha), the alpha is the opacity; else the colour goes out premultiplied.
    expected = np.array([[(0, 1, 0, 0.5)] * 4, [(1, 0, 0, 1), (1, 0, 0, 1), (0, 0, 1, 1), (0, 0, 1, 1)]], np.float32)
    np.testing.assert_allclose(label.texture.texels, expected, atol=1e-6)
    assert label.texture.alpha == ("opacity" if alpha_from_image else "premultiply")
    assert (label.texture.extension, label.texture.interpolation) == ("repeat", "linear")
    for vertex, uv in zip(label.vertices[np.unique(label.triangles)], label.uvs[np.unique(label.triangles)],
                          strict=True):
        np.testing.assert_allclose(uv, ((vertex[0] + 1) / 2, (vertex[2] + 1) / 2), atol=1e-6)
    np.testing.assert_allclose(label.colors[:, :3], 1.0)  # the texture is the colour


def test_image_textures_read_the_uv_map_their_node_names(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _labelled_quad(_two_row_image(), uv_map="Label UVs")
    obj.data.uv_layers["Unused"].uv.foreach_set("vector", np.zeros(8, np.float32))
    (label,) = _textured(_export())
    assert np.ptp(label.uvs[np.unique(label.triangles)], axis=0).min() == pytest.approx(1.0)


def test_byte_images_are_decoded_from_srgb_and_missing_ones_are_magenta(demo, tmp_path):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = bpy.data.images.new("Byte image", 2, 2, alpha=True, float_buffer=False)
    image.pixels.foreach_set(np.full(16, 0.5, np.float32))  # stored as 128 / 255, straight
    _labelled_quad(image)
    (label,) = _textured(_export())
    # Decoded, straight; premultiplied by the alpha the node's unlinked Alpha output leaves out.
    np.testing.assert_allclose(label.texture.texels, [[(*[srgb_to_linear(128 / 255)] * 3, 128 / 255)] * 2] * 2,
                               rtol=1e-5)
    assert label.texture.alpha == "premultiply"
    image.filepath = str(tmp_path / "gone.png")
    image.source = "FILE"
    image.reload()
    exported = _export()
    (label,) = _textured(exported)
    np.testing.assert_allclose(label.texture.texels, [[(1, 0, 1, 1)]])
    assert any("Byte image" in w and "magenta" in w for w in exported.warnings)


def test_image_texture_settings_and_what_is_read_differently_are_reported(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _labelled_quad(_two_row_image())
    tree = obj.data.materials[0].node_tree
    node = _image_node(obj)
    node.extension, node.interpolation = "CLIP", "Closest"
    mapping = tree.nodes.new("ShaderNodeMapping")
    tree.links.new(mapping.outputs["Vector"], node.inputs["Vector"])
    exported = _export()
    (label,) = _textured(exported)
    assert (label.texture.extension, label.texture.interpolation) == ("clip", "closest")
    assert any("Mapping node" in w and "'Label'" in w for w in exported.warnings)
    # A mesh without UV maps reads (0, 0), as Blender does, and says so.
    tree.links.remove(mapping.outputs["Vector"].links[0])
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    obj.data.update()
    exported = _export()
    (label,) = _textured(exported)
    np.testing.assert_allclose(label.uvs, 0.0)
    assert any("no active render UV map" in w and "'Label'" in w for w in exported.warnings)


def test_an_alpha_link_counts_only_when_it_reaches_the_material(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _labelled_quad(_two_row_image(), alpha_from_image=True)
    (label,) = _textured(_export())
    assert label.texture.alpha == "opacity"
    obj.data.materials[0].node_tree.links.remove(_image_node(obj).outputs["Alpha"].links[0])
    tree = obj.data.materials[0].node_tree
    dangling = tree.nodes.new("ShaderNodeMath")  # linked, but to a node nothing reads
    tree.links.new(_image_node(obj).outputs["Alpha"], dangling.inputs[0])
    (label,) = _textured(_export())
    assert label.texture.alpha == "premultiply"
    # Into something the material reads (here the Emission Strength), though not its Alpha: straight, opaque.
    tree.links.new(dangling.outputs[0], tree.nodes["Principled BSDF"].inputs["Emission Strength"])
    (label,) = _textured(_export())
    assert label.texture.alpha == "ignore"
    tree.links[-1].is_muted = True
    (label,) = _textured(_export())
    assert label.texture.alpha == "premultiply"


def test_one_image_makes_one_texture_for_lit_and_unlit_meshes_and_any_uv_map(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = _two_row_image()
    first = _labelled_quad(image)
    second = _labelled_quad(image, uv_map="Second UVs")
    second.location = (3.0, 0.0, 0.0)
    (lit,) = _textured(_export())
    assert len(lit.triangles) == 4  # both quads in one mesh, though they read different UV maps
    emission = _material("ShaderNodeEmission")
    node = emission.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    emission.node_tree.links.new(node.outputs["Color"], emission.node_tree.nodes["Emission"].inputs["Color"])
    first.data.materials[0] = emission
    meshes = _textured(_export())
    assert sorted(m.lit for m in meshes) == [False, True] and meshes[0].texture is meshes[1].texture


def test_images_larger_than_the_renderer_takes_are_strided(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    side = hsw.Texture.MAX_SIDE + 1  # every second texel of it fits
    image = bpy.data.images.new("Wide image", side, 1, float_buffer=True)
    ramp = np.zeros((side, 4), np.float32)
    ramp[:, 0], ramp[:, 3] = np.arange(side) / side, 1.0
    image.pixels.foreach_set(ramp.ravel())
    _labelled_quad(image)
    exported = _export()
    (label,) = _textured(exported)
    np.testing.assert_allclose(label.texture.texels[0, :, 0], ramp[::2, 0])
    assert any("'Wide image'" in w and "one texel in 2" in w for w in exported.warnings)


def test_an_image_two_nodes_use_differently_is_read_and_reported_once(demo, tmp_path):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = bpy.data.images.new("Gone image", 2, 2)
    image.filepath = str(tmp_path / "gone.png")
    image.source = "FILE"
    image.reload()  # no pixels: magenta, with a warning
    _labelled_quad(image)
    closest = _labelled_quad(image)
    closest.location = (3.0, 0.0, 0.0)
    _image_node(closest).interpolation = "Closest"
    exported = _export()
    meshes = _textured(exported)
    assert sorted(m.texture.interpolation for m in meshes) == ["closest", "linear"]  # two textures
    for mesh in meshes:
        np.testing.assert_allclose(mesh.texture.texels, [[(1, 0, 1, 1)]])
    assert sum("'Gone image'" in w for w in exported.warnings) == 1


def test_point_domain_uvs_from_geometry_nodes_are_read(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _labelled_quad(_two_row_image(), uv_map="Point UVs")
    mesh = obj.data
    mesh.uv_layers.remove(mesh.uv_layers["Point UVs"])
    attribute = mesh.attributes.new("Point UVs", "FLOAT2", "POINT")
    attribute.data.foreach_set("vector", np.array([((v.co.x + 1) / 2, (v.co.z + 1) / 2) for v in mesh.vertices],
                                                  np.float32).ravel())
    mesh.update()
    (label,) = _textured(_export())
    for vertex, uv in zip(label.vertices, label.uvs, strict=True):
        np.testing.assert_allclose(uv, ((vertex[0] + 1) / 2, (vertex[2] + 1) / 2), atol=1e-6)


@pytest.mark.parametrize("colour_space, alpha_mode, texel, alpha", [
    ("Non-Color", "STRAIGHT", (128 / 255, 128 / 255), "ignore"),  # data: neither decoded nor premultiplied
    ("sRGB", "NONE", (srgb_to_linear(128 / 255), 1.0), "premultiply"),  # alpha ignored
    ("sRGB", "CHANNEL_PACKED", (srgb_to_linear(128 / 255), 128 / 255), "ignore"),  # colour as it is
    ("Linear Rec.709", "STRAIGHT", (128 / 255, 128 / 255), "premultiply"),
])
def test_byte_images_by_colour_space_and_alpha_mode(demo, colour_space, alpha_mode, texel, alpha):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = bpy.data.images.new("Byte image", 2, 2, alpha=True, float_buffer=False)
    image.colorspace_settings.name = colour_space  # before the pixels: a generated image is made again
    image.alpha_mode = alpha_mode
    image.pixels.foreach_set(np.full(16, 0.5, np.float32))  # stored as 128 / 255
    _labelled_quad(image)
    (label,) = _textured(_export())
    np.testing.assert_allclose(label.texture.texels[0, 0], (*[texel[0]] * 3, texel[1]), rtol=1e-5)
    assert label.texture.alpha == alpha


def test_projections_are_reported(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    obj = _labelled_quad(_two_row_image())
    _image_node(obj).projection = "BOX"
    warnings = _export().warnings
    assert any("box projection is read as flat" in w for w in warnings)


def test_udim_tiles_and_other_vectors_are_reported(demo):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = bpy.data.images.new("Tiled image", 2, 2, float_buffer=True, tiled=True)
    image.pixels.foreach_set(np.tile(np.float32((0.2, 0.4, 0.6, 1.0)), 4))  # the first tile's pixels
    obj = _labelled_quad(image)
    exported = _export()
    (label,) = _textured(exported)
    np.testing.assert_allclose(label.texture.texels, np.broadcast_to((0.2, 0.4, 0.6, 1.0), (2, 2, 4)), rtol=1e-6)
    assert any("'Label'" in w and "'Tiled image'" in w and "UDIM tiles are read as the first tile" in w
               for w in exported.warnings), exported.warnings
    tree = obj.data.materials[0].node_tree
    coordinates = tree.nodes.new("ShaderNodeTexCoord")
    tree.links.new(coordinates.outputs["Generated"], _image_node(obj).inputs["Vector"])
    assert any("Vector comes from a Texture Coordinate node, read as the plain UV map" in w
               for w in _export().warnings)
    tree.links.new(coordinates.outputs["UV"], _image_node(obj).inputs["Vector"])  # the UV output is the UV map
    assert not any("Vector comes from" in w for w in _export().warnings)


@pytest.mark.parametrize("colour_space", ["Filmic Log", "AgX Log", "ACEScct", "Rec.2100-PQ", "Rec.2100-HLG", "sRGB"])
def test_byte_images_in_log_and_hdr_encodings_are_decoded_as_srgb_and_reported(demo, colour_space):
    demo.sphere.hide_render = demo.plane.hide_render = True
    image = bpy.data.images.new("Encoded image", 2, 2, float_buffer=False)
    image.colorspace_settings.name = colour_space  # before the pixels, as above
    image.pixels.foreach_set(np.full(16, 0.5, np.float32))  # stored as 128 / 255
    _labelled_quad(image)
    exported = _export()
    (label,) = _textured(exported)
    np.testing.assert_allclose(label.texture.texels[0, 0, :3], srgb_to_linear(128 / 255), rtol=1e-5)
    reported = [w for w in exported.warnings if "decoded as sRGB" in w]
    assert reported == ([] if colour_space == "sRGB" else
                        [f"Image 'Encoded image': its {colour_space} encoding is decoded as sRGB"])


def test_image_textures_reach_the_image(demo):
    demo.sphere.hide_render = demo.plane.hide_render = demo.volume.hide_render = True
    _labelled_quad(_two_row_image())
    bpy.ops.hybrid_shearwarp.render_image()
    image = image_pixels()
    covered = image[..., 3] > 0.99
    rows, columns = np.nonzero(covered)
    top, bottom = rows.min(), rows.max()
    left, right = columns.min(), columns.max()
    low_row = bottom - (bottom - top) // 3  # v about 1/3: mostly the bottom row's texels
    at = lambda fraction: image[low_row, int(left + fraction * (right - left))]  # noqa: E731
    assert at(0.3)[0] > 2 * at(0.3)[2] and at(0.7)[2] > 2 * at(0.7)[0]  # red on the left, blue on the right
    assert image[top + 1, (left + right) // 2][1] > image[bottom - 1, (left + right) // 2][1]  # green on top


def test_lights(demo):
    (sun,) = _export().scene.lights
    np.testing.assert_allclose(sun.to_light, np.array(demo.sun.matrix_world.col[2][:3]), atol=1e-9)
    assert sun.intensity == 2.0
    point = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    point.data.energy = 1000.0
    point.location = (0.0, -4.0, 3.0)
    demo.scene.collection.objects.link(point)
    lamp = next(light for light in _export().scene.lights if light.intensity != 2.0)
    exported = _export()
    low, high = exported.scene.meshes[0].vertices.min(0), exported.scene.meshes[0].vertices.max(0)
    nx, ny, nz = exported.scene.volume.shape
    corners = exported.scene.volume.index_to_world @ np.array([[0, nx - 1], [0, ny - 1], [0, nz - 1], [1, 1]])
    centre = (np.minimum(low, corners[:3].min(1)) + np.maximum(high, corners[:3].max(1))) / 2
    offset = np.array(point.location) - centre
    np.testing.assert_allclose(lamp.to_light, offset / np.linalg.norm(offset), atol=1e-6)
    assert lamp.intensity == pytest.approx(1000.0 / (4 * math.pi * offset @ offset))


def test_without_lights_the_renderer_lights_from_the_camera(demo, blender_scene):
    from addon_helpers import image_pixels

    bpy.data.objects.remove(demo.sun)
    assert _export().scene.lights == ()
    bpy.ops.hybrid_shearwarp.render_image()
    x, y = blender_scene.pixel_of(demo.scene, demo.camera, blender_scene.SPHERE_CENTRE)
    assert image_pixels()[y, x, 0] > 0.5  # the sphere faces the camera: lit, not black


def test_lights_at_zero_energy_leave_the_scene_dark(demo, blender_scene):
    x, y = blender_scene.pixel_of(demo.scene, demo.camera, blender_scene.SPHERE_CENTRE)
    demo.sun.data.energy = 0.0  # a light faded out: dark, not the headlight of a scene without lights
    (sun,) = _export().scene.lights
    assert sun.intensity == 0.0
    bpy.ops.hybrid_shearwarp.render_image()
    dark = image_pixels()[y, x, 0]
    bpy.data.objects.remove(demo.sun)
    bpy.ops.hybrid_shearwarp.render_image()
    headlit = image_pixels()[y, x, 0]
    assert dark < 0.5 * headlit, (dark, headlit)


def test_negative_light_energy_renders_as_zero_and_is_reported(demo):
    demo.sun.data.energy = -3.0
    exported = _export()
    assert [light.intensity for light in exported.scene.lights] == [0.0]
    assert exported.warnings == ["Light 'Sun': negative energy (-3) is not supported; rendered as 0"]


def test_cutting_plane_objects_cut_and_are_not_drawn(demo, blender_scene):
    demo.plane.hybrid_shearwarp.is_cutting_plane = True
    demo.plane.rotation_euler = (0.0, math.radians(90), 0.0)  # normal along +x
    exported = _export()
    (plane,) = exported.scene.cutting_planes
    np.testing.assert_allclose(plane.normal, (1.0, 0.0, 0.0), atol=1e-7)
    assert _triangle_count(exported) == 32 * 16 * 2 - 2 * 32
    demo.plane.hybrid_shearwarp.flip_cutting_plane = True
    np.testing.assert_allclose(_export().scene.cutting_planes[0].normal, (-1.0, 0.0, 0.0), atol=1e-7)

    from addon_helpers import image_pixels

    demo.plane.hide_render = True  # the uncut volume, without the plane
    bpy.ops.hybrid_shearwarp.render_image()
    uncut = image_pixels()
    demo.plane.hide_render = False
    bpy.ops.hybrid_shearwarp.render_image()
    cut = image_pixels()
    # The flipped cut removes x < 0; x > 0 is kept (right of the sphere, which hides the volume behind).
    for point, removed in (((-0.5, 0.0, 0.0), True), ((0.75, 0.0, 0.1), False)):
        x, y = blender_scene.pixel_of(demo.scene, demo.camera, point)
        window = (slice(y - 1, y + 2), slice(x - 1, x + 2))
        assert uncut[window][..., 3].min() > 0.2
        if removed:
            assert cut[window][..., 3].max() < 0.01
        else:
            np.testing.assert_allclose(cut[window], uncut[window], atol=0.05)


def test_volume_honours_grid_and_object_transforms_and_axis_order(empty_blender, blender_scene, tmp_path):
    values = np.zeros((5, 4, 3), np.float32)
    values[1:4, 1:3, 1:2] = 1.0
    values[3, 2, 1] = 7.0  # one distinct voxel: x = 3, y = 2, z = 1
    vdb = blender_scene.openvdb_module()
    grid = vdb.FloatGrid()
    grid.copyFromArray(values, ijk=(10, -4, 2))
    grid.name = "density"
    grid_matrix = np.array([[0.0, -0.2, 0.0, 1.0], [0.1, 0.0, 0.0, 2.0], [0.0, 0.0, 0.3, -1.0], [0, 0, 0, 1]])
    grid.transform = vdb.createLinearTransform(grid_matrix.T.tolist())
    path = str(tmp_path / "rotated.vdb")
    vdb.write(path, grids=[grid])
    del grid
    obj = _volume_object("Rotated", path)
    obj.matrix_world = Matrix.Translation((0.5, 0, 0)) @ Matrix.Rotation(0.3, 4, "Z") @ Matrix.Scale(2.0, 4)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    volume = volumes.dense_grid_of(obj.evaluated_get(depsgraph), False, "density", obj.name)[1].volume(
        np.array(obj.matrix_world))
    assert volume.shape == (3, 2, 1)  # the active voxels only
    k, j, i = np.argwhere(volume.data == 7.0)[0]
    # Blender's own grid transform, independently: index (13, -2, 3) of the file's grid.
    blender_grid = obj.evaluated_get(depsgraph).data.grids["density"]
    expected = np.array(obj.matrix_world) @ np.array(blender_grid.matrix_object) @ (13, -2, 3, 1.0)
    np.testing.assert_allclose(volume.index_to_world @ (i, j, k, 1.0), expected, atol=1e-6)


def test_vdb_sequence_follows_the_frame_and_grids_are_cached(empty_blender, blender_scene, tmp_path):
    for frame, level in ((1, 0.25), (2, 0.75)):
        values = np.zeros((6, 6, 6), np.float32)
        values[1:5, 1:5, 1:5] = level
        blender_scene.write_vdb(str(tmp_path / f"smoke_{frame:04d}.vdb"), values)
    obj = _volume_object("Smoke", str(tmp_path / "smoke_0001.vdb"))
    obj.data.is_sequence, obj.data.frame_duration, obj.data.frame_start = True, 2, 1
    _add_camera()
    volumes.grid_cache.clear()
    scene = bpy.context.scene
    maxima = []
    for frame in (1, 2, 1, 2):
        scene.frame_set(frame)
        maxima.append(_export().scene.volume.data.max())
    assert maxima == [0.25, 0.75, 0.25, 0.75]
    assert (volumes.grid_cache.misses, volumes.grid_cache.hits) == (2, 2)
    scene.frame_set(5)  # past the sequence, which by default shows nothing there
    exported = _export()
    assert exported.scene.volume is None and "absent at this frame" in exported.warnings[0]
    obj.data.frame_duration = 3  # a gap: frame 3's file is missing, and the message names that frame
    scene.frame_set(3)
    with pytest.raises(export.SceneError, match=r"'Smoke': cannot load frame 3 of the VDB sequence '.*smoke_0001"
                                                r"\.vdb': smoke_0003\.vdb not found"):
        _export()


def test_grids_made_by_geometry_nodes_are_exported(empty_blender, blender_scene, tmp_path):
    demo = blender_scene.build_demo_scene(str(tmp_path))
    bpy.data.objects.remove(demo.volume)
    import bmesh  # exists only once bpy is imported

    cube_mesh = bpy.data.meshes.new("Cube")
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bm.to_mesh(cube_mesh)
    bm.free()
    cube = bpy.data.objects.new("Fog", cube_mesh)
    demo.scene.collection.objects.link(cube)
    tree = bpy.data.node_groups.new("Mesh to Volume", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    to_volume = tree.nodes.new("GeometryNodeMeshToVolume")
    to_volume.inputs["Density"].default_value = 2.0
    tree.links.new(tree.nodes.new("NodeGroupInput").outputs[0], to_volume.inputs["Mesh"])
    tree.links.new(to_volume.outputs[0], tree.nodes.new("NodeGroupOutput").inputs[0])
    cube.modifiers.new("To Volume", "NODES").node_group = tree
    exported = _export()
    assert exported.volume_object == "Fog"
    assert exported.scene.volume.data.max() == pytest.approx(2.0)
    assert exported.scene.transfer == hsw.TransferFunction.fit(*exported.scene.volume.value_range())
    bpy.ops.hybrid_shearwarp.render_image()


def test_several_volumes_render_the_first_by_name_and_report_the_others(demo, blender_scene):
    _volume_object("Another", demo.vdb_path)
    _volume_object("Zebra", demo.vdb_path)
    exported = _export()
    assert exported.volume_object == "Another"
    assert exported.warnings == ["only one volume is rendered: 'Another'; skipped 'Blob', 'Zebra'"]
    bpy.ops.render.render()  # a warning, not an error


def test_a_grid_one_voxel_thick_is_reported(demo, blender_scene, tmp_path):
    path = str(tmp_path / "slab.vdb")
    blender_scene.write_vdb(path, np.ones((5, 4, 1), np.float32))
    demo.volume.data.filepath = path
    assert _export().warnings == ["Volume object 'Blob': grid 'density' is one voxel thick along z (its active "
                                  "voxels): a volume spans its voxel centres, so it has no depth there and renders "
                                  "invisible"]


def test_a_volume_scaled_to_zero_is_left_out_and_reported(demo):
    demo.volume.scale = (1.0, 0.0, 1.0)  # a scale keyed in from 0: nothing to see at that frame
    exported = _export()
    assert exported.scene.volume is None
    assert exported.warnings == ["Volume object 'Blob': its scale is 0 along some axis (on it or a parent); rendered "
                                 "without it"]
    assert bpy.ops.render.render() == {"FINISHED"}


def test_default_transfer_fits_any_value_range(empty_blender, blender_scene, tmp_path):
    demo = blender_scene.build_demo_scene(str(tmp_path))
    demo.volume.data.filepath = str(tmp_path / "offset.vdb")
    blender_scene.write_vdb(demo.volume.data.filepath, 1000.0 + 2000.0 * blender_scene.blob_density())
    bpy.data.objects.remove(demo.plane)
    bpy.data.objects.remove(demo.sphere)
    exported = _export()
    low, high = exported.scene.volume.value_range()
    assert exported.scene.transfer == hsw.TransferFunction.fit(low, high) and high > 2900
    bpy.ops.hybrid_shearwarp.render_image()
    from addon_helpers import image_pixels

    assert image_pixels()[24, 32, 3] > 0.5


def test_transfer_settings(demo):
    settings = demo.volume.hybrid_shearwarp.volume
    settings.transfer_preset = "CT_BONE"
    assert _export().scene.transfer == hsw.TransferFunction.ct_bone()
    settings.transfer_preset, settings.window_width, settings.window_level = "WINDOW_LEVEL", 0.5, 0.5
    settings.opacity_scale = 0.5
    assert _export().scene.transfer.points == ((0.25, 0, 0, 0, 0), (0.75, 1, 1, 1, 0.25))
    settings.use_gradient_opacity, settings.gradient_low, settings.gradient_high = True, 0.01, 0.1
    gradient = _export().scene.transfer.gradient_opacity
    np.testing.assert_allclose(gradient, ((0.01, 0.0), (0.1, 1.0)), rtol=1e-6)
    settings.shading = False
    assert _export().scene.shading is False

    settings.opacity_scale, settings.use_gradient_opacity, settings.transfer_preset = 1.0, False, "FIT"
    bpy.context.view_layer.objects.active = demo.volume
    assert bpy.ops.hybrid_shearwarp.transfer_points_from_preset() == {"FINISHED"}
    assert settings.transfer_preset == "CUSTOM"
    exported = _export()
    fitted = hsw.TransferFunction.fit(*exported.scene.volume.value_range())
    np.testing.assert_allclose(exported.scene.transfer.points, fitted.points, rtol=1e-6)  # float32 settings
    bpy.ops.hybrid_shearwarp.transfer_point_add()
    assert len(settings.points) == 5
    bpy.ops.hybrid_shearwarp.transfer_point_remove()
    settings.points.clear()
    for value, grey in ((0.75, 1.0), (0.5, 1.0), (0.5, 0.0)):  # a step down from white to black at 0.5, typed so
        point = settings.points.add()
        point.value, point.color, point.alpha = value, (grey, grey, grey), grey
    assert _export().scene.transfer.points == ((0.5, 1, 1, 1, 1), (0.5, 0, 0, 0, 0), (0.75, 1, 1, 1, 1))
    settings.points.clear()
    with pytest.raises(RuntimeError, match="'Blob': the Custom Points transfer function has no points"):
        bpy.ops.hybrid_shearwarp.render_image()


def test_render_settings_reach_the_renderer(demo):
    settings = demo.scene.hybrid_shearwarp
    assert _export().settings["antialiasing"] == 2  # anti-aliased by default, as Cycles' and EEVEE's renders are
    settings.max_ray_opacity, settings.zlist_opacity_threshold, settings.threads = 0.9, 0.8, 1
    settings.auto_sampling_rate, settings.sampling_rate, settings.antialiasing = False, 1.0, 3
    assert _export().settings == pytest.approx(
        {"threads": 1, "max_ray_opacity": 0.9, "zlist_opacity_threshold": 0.8, "sampling_rate": 1.0,
         "antialiasing": 3})
    settings.threads = 0
    demo.scene.render.threads_mode, demo.scene.render.threads = "FIXED", 3
    assert _export().settings["threads"] == 3
