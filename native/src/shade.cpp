#include "hsw/shade.h"

#include "hsw/parallel.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace hsw {

Shader make_shader(const SceneData& scene, const MaterialData& m, bool enabled, Vec3 camera_forward) {
    Shader s;
    s.enabled = enabled;
    std::vector<LightData> lights = scene.lights;
    if (lights.empty()) lights.push_back({normalized(camera_forward * -1.0), {1, 1, 1}});
    s.usual_to_eye = camera_forward * -1.0;  // exactly what CameraView::to_eye gives orthographic cameras
    for (const LightData& light : lights) {
        const Vec3 half = normalized(light.to_light + s.usual_to_eye);
        auto lanes = [](Vec3 v) {
            return Float4{static_cast<float>(v.x), static_cast<float>(v.y), static_cast<float>(v.z), 0};
        };
        s.light_terms.push_back({lanes(light.to_light), lanes(light.color), lanes(half)});
    }
    s.ambient = static_cast<float>(m.ambient), s.diffuse = static_cast<float>(m.diffuse);
    s.specular = static_cast<float>(m.specular), s.shininess = static_cast<float>(m.shininess);
    s.metallic = static_cast<float>(m.metallic);
    if (m.shininess >= 0 && m.shininess <= 256 && m.shininess == std::floor(m.shininess))
        s.whole_shininess = static_cast<int>(m.shininess);
    return s;
}

}  // namespace hsw

namespace hsw {

std::uint32_t encode_normal(Vec3 n) {
    double l1 = std::fabs(n.x) + std::fabs(n.y) + std::fabs(n.z);
    if (!(l1 > 0) || !std::isfinite(l1)) return kNoNormal;  // no direction (the scale does not matter)
    double u = n.x / l1, v = n.y / l1;
    if (n.z < 0) {
        double fu = (1 - std::fabs(v)) * (u >= 0 ? 1 : -1), fv = (1 - std::fabs(u)) * (v >= 0 ? 1 : -1);
        u = fu, v = fv;
    }
    const double top = kNormalGrid - 1;
    auto cell = [&](double t) { return static_cast<std::uint32_t>((t * 0.5 + 0.5) * top + 0.5); };
    return cell(v) * kNormalGrid + cell(u);
}

Vec3 decode_normal(std::uint32_t code) {
    if (code >= kNoNormal) return {0, 0, 0};
    const double top = kNormalGrid - 1;
    double u = (code % kNormalGrid) / top * 2 - 1, v = (code / kNormalGrid) / top * 2 - 1;
    Vec3 n{u, v, 1 - std::fabs(u) - std::fabs(v)};
    if (n.z < 0) {
        double fu = (1 - std::fabs(v)) * (u >= 0 ? 1 : -1), fv = (1 - std::fabs(u)) * (v >= 0 ? 1 : -1);
        n.x = fu, n.y = fv;
    }
    return normalized(n);
}

namespace {

// Every code's unit normal in single precision, as Shader::affine takes it: decoded once per process (the
// encoding is fixed), not for every render's table.
const std::vector<float>& decoded_normals() {
    static const std::vector<float> normals = [] {
        std::vector<float> out(3 * (kNoNormal + 1));
        for (std::uint32_t code = 0; code <= kNoNormal; ++code) {
            const Vec3 n = decode_normal(code);
            out[3 * code] = static_cast<float>(n.x), out[3 * code + 1] = static_cast<float>(n.y);
            out[3 * code + 2] = static_cast<float>(n.z);
        }
        return out;
    }();
    return normals;
}

}  // namespace

VoxelShading::VoxelShading(const Shader& shader, Vec3 to_eye, float color_scale, Workers& workers)
    : unpack{color_scale * kPackedUnit, color_scale * kPackedUnit, color_scale * kPackedUnit, kPackedUnit} {
    constexpr std::size_t kCodes = kNoNormal + 1;
    table.allocate(kCodes);
    const std::vector<float>& normals = decoded_normals();
    // Four codes at a time, each lit exactly as Shader::affine lights one.
    const bool usual = shader.usual(to_eye);
    const Float4 eye[3] = {splat(static_cast<float>(to_eye.x)), splat(static_cast<float>(to_eye.y)),
                           splat(static_cast<float>(to_eye.z))};
    workers.parallel_for((kCodes + 3) / 4, [&](std::size_t group, int) {
        Float4 n[3];
        for (std::size_t lane = 0; lane < 4; ++lane) {
            const std::size_t code = std::min(4 * group + lane, kCodes - 1);  // the last group is padded
            for (int q = 0; q < 3; ++q) n[q][lane] = normals[3 * code + static_cast<std::size_t>(q)];
        }
        Float4 gain[4], highlight[4];
        shader.lighting4(n, usual ? nullptr : eye, gain, highlight);
        for (std::size_t lane = 0; lane < 4 && 4 * group + lane < kCodes; ++lane) {
            Entry& entry = table[4 * group + lane];
            entry.gain = gain[lane], entry.highlight = highlight[lane];
            entry.highlight[3] = 1;
        }
    }, 64);
}

void VoxelShading::paint(float grey) {
    for (std::size_t code = 0; code <= kNoNormal; ++code) table[code] = {Float4{0, 0, 0, 0}, Float4{grey, grey, grey, 1}};
}

}  // namespace hsw
