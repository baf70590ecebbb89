// Python bindings: convert and validate arguments, release the GIL, translate exceptions. No algorithms here.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <functional>
#include <stdexcept>

#include "hsw/reference.h"
#include "hsw/render.h"

namespace py = pybind11;
using namespace hsw;

namespace {

Mat4 to_mat4(const py::array& value, const char* name) {
    auto a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(value);
    if (!a || a.ndim() != 2 || a.shape(0) != 4 || a.shape(1) != 4)
        throw std::invalid_argument(std::string(name) + " must be a 4x4 matrix");
    Mat4 m;
    auto r = a.unchecked<2>();
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) m.m[i][j] = r(i, j);
    if (!m.finite()) throw std::invalid_argument(std::string(name) + " contains NaN or infinite entries");
    return m;
}

py::array_t<double> from_mat4(const Mat4& m) {
    py::array_t<double> a({4, 4});
    auto w = a.mutable_unchecked<2>();
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) w(i, j) = m.m[i][j];
    return a;
}

template <class T>
std::vector<T> to_vector(const py::array& value, std::size_t columns, const char* name) {
    auto a = py::array_t<T, py::array::c_style | py::array::forcecast>::ensure(value);
    if (!a) throw std::invalid_argument(std::string(name) + " must be a numeric array");
    if (a.size() == 0) return {};
    if (a.ndim() != 2 || static_cast<std::size_t>(a.shape(1)) != columns)
        throw std::invalid_argument(std::string(name) + " must have " + std::to_string(columns) + " columns");
    return std::vector<T>(a.data(), a.data() + a.size());
}

// Rows of N doubles, e.g. transfer-function points.
template <std::size_t N>
std::vector<std::array<double, N>> to_rows(const py::array& value, const char* name) {
    auto flat = to_vector<double>(value, N, name);
    std::vector<std::array<double, N>> rows(flat.size() / N);
    std::memcpy(rows.data(), flat.data(), flat.size() * sizeof(double));
    return rows;
}

Vec3 to_vec3(const py::sequence& s, const char* name) {
    if (py::len(s) != 3) throw std::invalid_argument(std::string(name) + " must have 3 components");
    return {s[0].cast<double>(), s[1].cast<double>(), s[2].cast<double>()};
}

std::array<float, 4> to_rgba(const py::sequence& s, const char* name) {
    if (py::len(s) != 4) throw std::invalid_argument(std::string(name) + " must have 4 components");
    return {s[0].cast<float>(), s[1].cast<float>(), s[2].cast<float>(), s[3].cast<float>()};
}

// Its values are checked where they are used (MaterialData::validate).
MaterialData to_material(const py::sequence& v, const char* name) {
    if (py::len(v) != 5)
        throw std::invalid_argument(std::string(name) + " must be (ambient, diffuse, specular, shininess, metallic)");
    return {v[0].cast<double>(), v[1].cast<double>(), v[2].cast<double>(), v[3].cast<double>(), v[4].cast<double>()};
}

std::shared_ptr<VolumeGrid> make_grid(const py::array& data, const py::array& matrix) {
    if (!(data.flags() & py::array::c_style)) throw std::invalid_argument("volume data must be C-contiguous");
    VoxelType type;
    auto dt = data.dtype();
    if (data.ndim() == 4 && data.shape(3) == 4 && dt.equal(py::dtype::of<float>()))
        type = VoxelType::RGBA32F;
    else if (data.ndim() != 3)
        throw std::invalid_argument("volume data must be (nz, ny, nx) scalars or (nz, ny, nx, 4) float32 RGBA");
    else if (dt.equal(py::dtype::of<std::uint8_t>()))
        type = VoxelType::U8;
    else if (dt.equal(py::dtype::of<std::uint16_t>()))
        type = VoxelType::U16;
    else if (dt.equal(py::dtype::of<std::int16_t>()))
        type = VoxelType::I16;
    else if (dt.equal(py::dtype::of<float>()))
        type = VoxelType::F32;
    else
        throw std::invalid_argument("volume dtype must be uint8, uint16, int16 or float32");
    std::array<std::size_t, 3> dims{static_cast<std::size_t>(data.shape(2)), static_cast<std::size_t>(data.shape(1)),
                                    static_cast<std::size_t>(data.shape(0))};
    // Keep the numpy array alive for as long as the grid (and any render using it) exists.
    auto* keep = new py::object(data);
    std::shared_ptr<const void> owner(keep, [](const void* p) {
        py::gil_scoped_acquire gil;
        delete static_cast<const py::object*>(p);
    });
    return std::make_shared<VolumeGrid>(data.data(), type, dims, to_mat4(matrix, "index_to_world"), owner);
}

// Hands the image's buffer to numpy without copying it.
py::array_t<float> to_numpy(Image&& image) {
    float* pixels = image.rgba.release();
    py::capsule owner(pixels, [](void* p) { delete[] static_cast<float*>(p); });
    return py::array_t<float>({image.height, image.width, 4}, pixels, owner);
}

}  // namespace

PYBIND11_MODULE(_core, m) {
    m.doc() = "Native hybrid shear-warp renderer (use the hybrid_shearwarp package, not this module directly)";
    m.attr("MAX_TEXTURE_SIDE") = Texture::kMaxSide;

    py::class_<VolumeGrid, std::shared_ptr<VolumeGrid>>(m, "VolumeGrid")
        .def(py::init(&make_grid), py::arg("data"), py::arg("index_to_world"))
        .def_property_readonly("dims", [](const VolumeGrid& g) { return g.dims(); })
        .def_property_readonly("index_to_world", [](const VolumeGrid& g) { return from_mat4(g.index_to_world()); })
        .def_property_readonly("min_spacing", &VolumeGrid::min_spacing);

    // Converted and validated once, when the Python Mesh is made; renders share it.
    py::class_<MeshData, std::shared_ptr<MeshData>>(m, "MeshData")
        .def(py::init([](const py::array& vertices, const py::array& triangles, const py::array& colors,
                         bool per_vertex, const py::object& normals, bool lit, const py::object& uvs,
                         const py::object& texture, const py::object& points, const py::object& emission,
                         const py::object& material) {
                 auto mesh = std::make_shared<MeshData>();
                 mesh->vertices = to_vector<float>(vertices, 3, "mesh vertices");
                 mesh->triangles = to_vector<std::int32_t>(triangles, 3, "mesh triangles");
                 mesh->colors = to_vector<float>(colors, 4, "mesh colors");
                 mesh->per_vertex_colors = per_vertex;
                 if (!normals.is_none()) mesh->normals = to_vector<float>(normals.cast<py::array>(), 3, "mesh normals");
                 mesh->lit = lit;
                 if (!uvs.is_none()) mesh->uvs = to_vector<float>(uvs.cast<py::array>(), 2, "mesh texture coordinates");
                 if (!texture.is_none()) mesh->texture = texture.cast<std::shared_ptr<Texture>>();
                 if (!emission.is_none()) mesh->emission = to_vector<float>(emission.cast<py::array>(), 3, "mesh emission");
                 if (!material.is_none()) {
                     mesh->has_material = true;
                     mesh->material = to_material(material.cast<py::sequence>(), "mesh material");
                 }
                 if (!points.is_none()) {
                     auto a = py::array_t<std::uint32_t, py::array::c_style | py::array::forcecast>::ensure(points);
                     if (!a || a.ndim() != 1) throw std::invalid_argument("mesh points must be a 1-D integer array");
                     mesh->points.assign(a.data(), a.data() + a.size());
                 }
                 mesh->validate();
                 return mesh;
             }),
             py::arg("vertices"), py::arg("triangles"), py::arg("colors"), py::arg("per_vertex_colors"),
             py::arg("normals"), py::arg("lit"), py::arg("uvs") = py::none(), py::arg("texture") = py::none(),
             py::arg("points") = py::none(), py::arg("emission") = py::none(), py::arg("material") = py::none());

    // An image for textured meshes, converted and validated once (meshes share it).
    py::class_<Texture, std::shared_ptr<Texture>>(m, "Texture")
        .def(py::init([](const py::array& rgba, const std::string& extension, bool nearest, bool opacity,
                         bool opaque_outside) {
                 auto a = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(rgba);
                 if (!a || a.ndim() != 3 || a.shape(2) != 4)
                     throw std::invalid_argument("mesh texture must be an (H, W, 4) array of straight RGBA");
                 auto texture = std::make_shared<Texture>();
                 // Clamped before the conversion (validate() names the size when it is out of range).
                 texture->height = static_cast<int>(std::min<py::ssize_t>(a.shape(0), Texture::kMaxSide + 1));
                 texture->width = static_cast<int>(std::min<py::ssize_t>(a.shape(1), Texture::kMaxSide + 1));
                 if (texture->height <= Texture::kMaxSide && texture->width <= Texture::kMaxSide)
                     texture->texels.assign(a.data(), a.data() + a.size());
                 const std::map<std::string, TextureExtension> extensions{
                     {"repeat", TextureExtension::Repeat}, {"extend", TextureExtension::Extend},
                     {"clip", TextureExtension::Clip}, {"mirror", TextureExtension::Mirror}};
                 const auto found = extensions.find(extension);
                 if (found == extensions.end())
                     throw std::invalid_argument("texture extension must be repeat, extend, clip or mirror, got '" +
                                                 extension + "'");
                 texture->extension = found->second;
                 texture->nearest = nearest;
                 texture->opacity = opacity;
                 if (opaque_outside) texture->outside = Float4{0, 0, 0, 1};
                 texture->validate();
                 return texture;
             }),
             py::arg("rgba"), py::arg("extension") = "repeat", py::arg("nearest") = false, py::arg("opacity") = true,
             py::arg("opaque_outside") = false);

    py::class_<RenderSettings>(m, "RenderSettings")
        .def(py::init<>())
        .def_readwrite("threads", &RenderSettings::threads)
        .def_readwrite("max_ray_opacity", &RenderSettings::max_ray_opacity)
        .def_readwrite("zlist_opacity_threshold", &RenderSettings::zlist_opacity_threshold)
        .def_readwrite("sampling_rate", &RenderSettings::sampling_rate)
        .def_readwrite("min_voxel_opacity", &RenderSettings::min_voxel_opacity)
        .def_readwrite("depth_samples", &RenderSettings::depth_samples)
        .def_readwrite("antialiasing", &RenderSettings::antialiasing)
        .def_readwrite("depth", &RenderSettings::depth);

    py::class_<SceneData>(m, "SceneData")
        .def(py::init<>())
        .def_property(
            "volume", [](const SceneData& s) { return std::const_pointer_cast<VolumeGrid>(s.volume); },
            [](SceneData& s, std::shared_ptr<VolumeGrid> g) { s.volume = std::move(g); })
        .def_property(
            "transfer_points", [](const SceneData& s) { return s.transfer.points; },
            [](SceneData& s, const py::array& a) { s.transfer.points = to_rows<5>(a, "transfer points"); })
        .def_property(
            "gradient_points", [](const SceneData& s) { return s.transfer.gradient; },
            [](SceneData& s, const py::array& a) { s.transfer.gradient = to_rows<2>(a, "gradient opacity points"); })
        .def_readwrite("unit_length", &SceneData::unit_length)
        .def_readwrite("shading", &SceneData::shading)
        .def_readwrite("volume_matte", &SceneData::volume_matte)
        .def_readwrite("width", &SceneData::width)
        .def_readwrite("height", &SceneData::height)
        .def_readwrite("frame_x", &SceneData::frame_x)
        .def_readwrite("frame_y", &SceneData::frame_y)
        .def_readwrite("frame_width", &SceneData::frame_width)
        .def_readwrite("frame_height", &SceneData::frame_height)
        .def_property(
            "material",
            [](const SceneData& s) {
                const MaterialData& m = s.material;
                return py::make_tuple(m.ambient, m.diffuse, m.specular, m.shininess, m.metallic);
            },
            [](SceneData& s, const py::sequence& v) { s.material = to_material(v, "material"); })
        .def_property(
            "world_to_camera", [](const SceneData& s) { return from_mat4(s.world_to_camera); },
            [](SceneData& s, const py::array& a) { s.world_to_camera = to_mat4(a, "world_to_camera"); })
        .def_property(
            "projection", [](const SceneData& s) { return from_mat4(s.projection); },
            [](SceneData& s, const py::array& a) { s.projection = to_mat4(a, "projection"); })
        .def(
            "add_mesh", [](SceneData& s, std::shared_ptr<MeshData> mesh) { s.meshes.push_back(std::move(mesh)); },
            py::arg("mesh"))
        .def(
            "add_light",
            [](SceneData& s, const py::sequence& to_light, const py::sequence& color, double intensity) {
                s.lights.push_back({normalized(to_vec3(to_light, "light direction")),
                                    to_vec3(color, "light colour") * intensity});
            },
            py::arg("to_light"), py::arg("color"), py::arg("intensity"))
        .def(
            "add_cutting_plane",
            [](SceneData& s, const py::sequence& point, const py::sequence& normal, bool show,
               const py::sequence& outer, const py::sequence& inner) {
                s.cutting_planes.push_back({to_vec3(point, "plane point"), normalized(to_vec3(normal, "plane normal")),
                                            show, to_rgba(outer, "outer colour"), to_rgba(inner, "inner colour")});
            },
            py::arg("point"), py::arg("normal"), py::arg("show"), py::arg("outer_color"), py::arg("inner_color"));

    py::class_<RenderBuffers, std::shared_ptr<RenderBuffers>>(m, "RenderBuffers",
                                                              "Working memory kept between renders of one thread")
        .def(py::init<>());

    py::register_exception<Cancelled>(m, "Cancelled");
    m.def(
        "render",
        [](const SceneData& scene, const RenderSettings& settings, std::shared_ptr<RenderBuffers> buffers,
           const py::object& cancelled) {
            // Asked with the GIL taken again, on this thread; what it raises ends the render as an error of ours
            // (a Python exception must not outlive the GIL in the native render's unwinding).
            const std::function<bool()> check = [&cancelled]() {
                py::gil_scoped_acquire gil;
                try {
                    return py::bool_(cancelled()).cast<bool>();
                } catch (const py::error_already_set& e) {
                    throw std::runtime_error(std::string("cancelled() raised ") + e.what());
                }
            };
            RenderStats stats;
            Image image;
            {
                py::gil_scoped_release release;
                image = render(scene, settings, stats, buffers.get(), cancelled.is_none() ? nullptr : &check);
            }
            py::dict info;
            for (const auto& [key, value] : stats) info[py::str(key)] = value;
            py::object depth = py::none();
            if (settings.depth)
                depth = py::array_t<float>({image.height, image.width}, image.depth.data());  // a copy
            return py::make_tuple(to_numpy(std::move(image)), info, depth);
        },
        py::arg("scene"), py::arg("settings"), py::arg("buffers") = nullptr, py::arg("cancelled") = py::none());

    m.def(
        "render_reference",
        [](const SceneData& scene, const RenderSettings& settings, double step) {
            Image image;
            {
                py::gil_scoped_release release;
                image = render_reference(scene, settings, step);
            }
            py::object depth = py::none();
            if (settings.depth)
                depth = py::array_t<float>({image.height, image.width}, image.depth.data());  // a copy
            return py::make_tuple(to_numpy(std::move(image)), depth);
        },
        py::arg("scene"), py::arg("settings"), py::arg("step"));
}
