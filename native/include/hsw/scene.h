#pragma once
// What a render receives: the scene as validated by the bindings, the camera and the settings.
#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "hsw/classify.h"
#include "hsw/math.h"
#include "hsw/texture.h"

namespace hsw {

// Blinn-Phong coefficients of lit surfaces (and of the volume's gradient shading).
struct MaterialData {
    double ambient = 0.25, diffuse = 0.7, specular = 0.25, shininess = 20.0;
    double metallic = 0;  // in [0, 1]: see Shader::metallic
    // Throws std::invalid_argument naming `which` unless the coefficients are finite and >= 0, metallic at most 1.
    void validate(const std::string& which) const;
};

struct MeshData {
    std::vector<float> vertices;       // N * 3, world space
    std::vector<std::int32_t> triangles;  // M * 3
    std::vector<float> colors;         // (M or N) * 4 straight RGBA
    bool per_vertex_colors = false;
    std::vector<float> normals;        // N * 3 or empty (flat shading)
    bool lit = true;
    // M * 3 linear RGB added to each triangle's shaded colour (light it gives off, as Blender's Principled
    // Emission), before its opacity premultiplies it; empty for none.
    std::vector<float> emission;
    // Its own lighting coefficients (a shiny instrument, a matte implant), else the scene's material.
    bool has_material = false;
    MaterialData material;
    // An image whose colour multiplies the colours above, at texture coordinates given per vertex (N * 2); both
    // empty for none. Shared: meshes made with one Python Texture hold one copy of its texels.
    std::shared_ptr<const Texture> texture;
    std::vector<float> uvs;
    // Per vertex, or empty: the point of the surface it stands for (a flat-shaded, split-normal or UV-seamed mesh
    // gives each triangle corner a vertex of its own; corners of one point share its number), so that such a mesh
    // too is recognised as a closed solid.
    std::vector<std::uint32_t> points;
    // Set by validate(): the bounding box of the vertices; whether every colour is the first (most props have one
    // colour, and a drawn triangle then reads no colour of its own).
    Vec3 lower, upper;
    bool uniform_color = false;
    // Also set by validate(), per triangle: +1 where its connected part of the mesh is opaque and closed with
    // outward winding (a solid), -1 the same wound inward, else 0; empty when no part is a solid. A solid seen
    // from outside hides its triangles facing away from the eye.
    std::vector<std::int8_t> solid_orientation;
    // With it, per triangle: its part (a triangle index naming it), so that a render can tell the solids a clip
    // plane cuts (their inside may show) from the others.
    std::vector<std::uint32_t> triangle_part;

    std::size_t vertex_count() const { return vertices.size() / 3; }
    std::size_t triangle_count() const { return triangles.size() / 3; }
    Vec3 vertex(std::size_t v) const { return {vertices[3 * v], vertices[3 * v + 1], vertices[3 * v + 2]}; }
    // Throws std::invalid_argument naming the problem; records what renders need of the mesh every frame.
    void validate();
    const float* color(std::size_t triangle, std::size_t vertex) const {
        return uniform_color ? colors.data() : per_vertex_colors ? &colors[4 * vertex] : &colors[4 * triangle];
    }
    // Triangle t's emission as (r, g, b, 0): zero without any.
    Float4 emitted(std::size_t t) const {
        if (emission.empty()) return Float4{0, 0, 0, 0};
        return Float4{emission[3 * t], emission[3 * t + 1], emission[3 * t + 2], 0};
    }
};

struct LightData {
    Vec3 to_light;  // unit, world space
    Vec3 color;     // colour times intensity
};

struct CuttingPlaneData {
    Vec3 point, normal;  // removes the volume where dot(x - point, normal) > 0
    bool show = false;
    std::array<float, 4> outer_color{}, inner_color{};
};

struct SceneData {
    std::shared_ptr<const VolumeGrid> volume;
    TransferFunction transfer;  // ignored for RGBA volumes
    double unit_length = 0;     // 0: the volume's smallest voxel spacing
    std::vector<std::shared_ptr<const MeshData>> meshes;  // shared with the Python Mesh objects
    std::vector<LightData> lights;
    std::vector<CuttingPlaneData> cutting_planes;
    bool shading = true;
    // >= 0: every voxel unlit in this straight grey, with its own opacity (the volume as a matte, in one of a
    // holdout render's two passes); negative: the volume as its transfer function and shading make it.
    float volume_matte = -1;
    MaterialData material;
    Mat4 world_to_camera = Mat4::identity(), projection = Mat4::identity();
    int width = 0, height = 0;
    // The larger frame the image is a part of (a render border, a tile): its top-left pixel at (frame_x, frame_y)
    // of a frame_width x frame_height frame, rows from the top; 0 x 0: the image is the whole frame.
    int frame_x = 0, frame_y = 0, frame_width = 0, frame_height = 0;
};

struct RenderSettings {
    int threads = 0;
    double max_ray_opacity = 0.99;
    double zlist_opacity_threshold = 0.99;
    double sampling_rate = 0;  // 0: match the output resolution
    double min_voxel_opacity = 0;
    // Samples per slice spacing along the ray; 0: automatic (with automatic sampling_rate: 1 for cubic voxels,
    // more for slices thicker than their in-plane spacing, up to 8; 1, classic shear-warp, with an explicit
    // sampling_rate).
    int depth_samples = 0;
    // Also make the image's depth (Image::depth).
    bool depth = false;
    // Samples per output pixel along each axis: the image of a frame n times as fine, each n x n block of it
    // averaged (a box filter); 1: one sample at each pixel's centre.
    int antialiasing = 1;
};

// The depth of pixels that never become half opaque: Blender's background depth.
constexpr float kNoDepth = 1e10f;

// Numbers a render reports back (timings in seconds, counts).
using RenderStats = std::map<std::string, double>;

struct Image {
    int width = 0, height = 0;
    std::unique_ptr<float[]> rgba;  // width * height * 4, row 0 = top, premultiplied; every pixel is written
    // With RenderSettings::depth, width * height: per pixel the distance along the camera's view direction to where
    // its opacity first reaches one half (the nearest of its samples), kNoDepth where it never does.
    std::vector<float> depth;

    Image() = default;
    Image(int w, int h) : width(w), height(h), rgba(new float[static_cast<std::size_t>(w) * h * 4]) {}
    float* row(int y) { return rgba.get() + static_cast<std::size_t>(y) * width * 4; }
};

}  // namespace hsw
