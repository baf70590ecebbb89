#include "hsw/shade.h"

#include <cmath>

namespace hsw {

void Shader::shade(const float c[3], Vec3 n, Vec3 to_eye, float out[3]) const {
    if (!enabled) {
        out[0] = c[0], out[1] = c[1], out[2] = c[2];
        return;
    }
    const bool oriented = dot(n, n) > 0.25;
    double diffuse[3] = {0, 0, 0}, specular[3] = {0, 0, 0};
    for (const LightData& light : lights) {
        double lambert = oriented ? std::fabs(dot(n, light.to_light)) : 1.0;
        double highlight = 0;
        if (oriented && material.specular > 0) {
            Vec3 half = normalized(light.to_light + to_eye);
            highlight = std::pow(std::fabs(dot(n, half)), material.shininess);
        }
        for (int ch = 0; ch < 3; ++ch) {
            diffuse[ch] += light.color[ch] * lambert;
            specular[ch] += light.color[ch] * highlight;
        }
    }
    for (int ch = 0; ch < 3; ++ch)
        out[ch] = static_cast<float>(c[ch] * (material.ambient + material.diffuse * diffuse[ch]) +
                                     material.specular * specular[ch]);
}

Shader make_shader(const SceneData& scene, bool enabled, Vec3 camera_forward) {
    Shader s;
    s.enabled = enabled;
    s.material = scene.material;
    s.lights = scene.lights;
    if (s.lights.empty()) s.lights.push_back({normalized(camera_forward * -1.0), {1, 1, 1}});
    return s;
}

}  // namespace hsw

#include "hsw/parallel.h"

namespace hsw {

Float4 shade_voxel(const ClassifiedVoxel& v, const Shader& shader, const CameraView& view, Vec3 p) {
    const float c[3] = {v.r, v.g, v.b};
    float lit[3];
    Vec3 n{v.nx / 32767.0, v.ny / 32767.0, v.nz / 32767.0};
    shader.shade(c, n, view.to_eye(p), lit);
    return Float4{lit[0] * v.a, lit[1] * v.a, lit[2] * v.a, v.a};
}

std::vector<Float4> shade_voxels(const RleVolume& rle, const Factorization& f, const Shader& shader,
                                 const CameraView& view, int threads) {
    std::vector<Float4> out(rle.voxels.size());
    parallel_for(rle.nk, threads, [&](std::size_t k, int) {
        for (std::size_t j = 0; j < rle.nj; ++j) {
            std::size_t row = rle.row(j, k), voxel = rle.row_voxel_begin[row];
            for (std::size_t s = rle.row_span_begin[row]; s < rle.row_span_begin[row + 1]; ++s) {
                const RleSpan span = rle.spans[s];
                for (std::uint32_t t = 0; t < span.length; ++t, ++voxel) {
                    Vec3 p{double(span.start + t), double(j), double(k)};
                    out[voxel] = shade_voxel(rle.voxels[voxel], shader, view, f.perm_to_world.point(p));
                }
            }
        }
    });
    return out;
}

}  // namespace hsw
