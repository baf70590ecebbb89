#include "hsw/shade.h"

#include "hsw/parallel.h"

#include <cmath>

namespace hsw {

namespace {

// x ** e, by squaring for the usual whole exponents (the shading tables evaluate thousands per render).
double power(double x, double e) {
    if (e >= 0 && e <= 256 && e == std::floor(e)) {
        double result = 1, base = x;
        for (unsigned n = static_cast<unsigned>(e); n; n >>= 1, base *= base)
            if (n & 1) result *= base;
        return result;
    }
    return std::pow(x, e);
}

}  // namespace

void Shader::affine(Vec3 n, Vec3 to_eye, float gain[3], float highlight[3]) const {
    if (!enabled) {
        for (int ch = 0; ch < 3; ++ch) gain[ch] = 1, highlight[ch] = 0;
        return;
    }
    const bool oriented = dot(n, n) > 0.25;
    const bool usual = to_eye.x == usual_to_eye.x && to_eye.y == usual_to_eye.y && to_eye.z == usual_to_eye.z;
    double diffuse[3] = {0, 0, 0}, specular[3] = {0, 0, 0};
    for (std::size_t l = 0; l < lights.size(); ++l) {
        const LightData& light = lights[l];
        double lambert = oriented ? std::fabs(dot(n, light.to_light)) : 1.0;
        double highlight = 0;
        if (oriented && material.specular > 0) {
            Vec3 half = usual ? usual_half[l] : normalized(light.to_light + to_eye);
            highlight = power(std::fabs(dot(n, half)), material.shininess);
        }
        for (int ch = 0; ch < 3; ++ch) {
            diffuse[ch] += light.color[ch] * lambert;
            specular[ch] += light.color[ch] * highlight;
        }
    }
    for (int ch = 0; ch < 3; ++ch) {
        gain[ch] = static_cast<float>(material.ambient + material.diffuse * diffuse[ch]);
        highlight[ch] = static_cast<float>(material.specular * specular[ch]);
    }
}

Shader make_shader(const SceneData& scene, bool enabled, Vec3 camera_forward) {
    Shader s;
    s.enabled = enabled;
    s.material = scene.material;
    s.lights = scene.lights;
    if (s.lights.empty()) s.lights.push_back({normalized(camera_forward * -1.0), {1, 1, 1}});
    s.usual_to_eye = camera_forward * -1.0;  // exactly what CameraView::to_eye gives orthographic cameras
    for (const LightData& light : s.lights) s.usual_half.push_back(normalized(light.to_light + s.usual_to_eye));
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
    : table(kNoNormal + 1),
      unpack{color_scale * kPackedUnit, color_scale * kPackedUnit, color_scale * kPackedUnit, kPackedUnit} {
    workers.parallel_for(kNoNormal + 1, [&](std::size_t index, int) {
        float gain[3], highlight[3];
        shader.affine(decode_normal(static_cast<std::uint32_t>(index)), to_eye, gain, highlight);
        table[index].gain = Float4{gain[0], gain[1], gain[2], 0};
        table[index].highlight = Float4{highlight[0], highlight[1], highlight[2], 1};
    }, 256);
}

}  // namespace hsw
