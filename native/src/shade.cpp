#include "hsw/shade.h"

#include "hsw/parallel.h"

#include <cmath>

namespace hsw {

Shader make_shader(const SceneData& scene, bool enabled, Vec3 camera_forward) {
    Shader s;
    s.enabled = enabled;
    std::vector<LightData> lights = scene.lights;
    if (lights.empty()) lights.push_back({normalized(camera_forward * -1.0), {1, 1, 1}});
    s.usual_to_eye = camera_forward * -1.0;  // exactly what CameraView::to_eye gives orthographic cameras
    for (const LightData& light : lights) {
        const Vec3 half = normalized(light.to_light + s.usual_to_eye);
        auto lanes = [](Vec3 v) { return Float4{static_cast<float>(v.x), static_cast<float>(v.y), static_cast<float>(v.z), 0}; };
        s.light_terms.push_back({lanes(light.to_light), lanes(light.color), lanes(half)});
    }
    const MaterialData& m = scene.material;
    s.ambient = static_cast<float>(m.ambient), s.diffuse = static_cast<float>(m.diffuse);
    s.specular = static_cast<float>(m.specular), s.shininess = static_cast<float>(m.shininess);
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

VoxelShading::VoxelShading(const Shader& shader, Vec3 to_eye, float color_scale, Workers& workers)
    : unpack{color_scale * kPackedUnit, color_scale * kPackedUnit, color_scale * kPackedUnit, kPackedUnit} {
    table.allocate(kNoNormal + 1);
    workers.parallel_for(kNoNormal + 1, [&](std::size_t index, int) {
        Entry& entry = table[index];
        shader.affine(decode_normal(static_cast<std::uint32_t>(index)), to_eye, entry.gain, entry.highlight);
        entry.highlight[3] = 1;
    }, 256);
}

}  // namespace hsw
