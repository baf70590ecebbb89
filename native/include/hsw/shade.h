#pragma once
// Lighting shared by the volume (gradient normals, per voxel) and lit meshes (per fragment), and by both
// renderers: two-sided Blinn-Phong with directional lights.
#include <array>
#include <cstdint>
#include <cstring>
#include <vector>

#include "hsw/parallel.h"
#include "hsw/scene.h"

namespace hsw {

struct Shader {
    bool enabled = true;
    MaterialData material;
    std::vector<LightData> lights;
    // Half vectors of the lights for the camera's own view direction (every orthographic fragment uses it).
    Vec3 usual_to_eye;
    std::vector<Vec3> usual_half;

    // Lighting is affine in the colour: lit = c * gain + highlight, per channel, for a unit normal `n` (zero: no
    // orientation, lit as if facing each light) seen from the unit direction `to_eye`.
    void affine(Vec3 n, Vec3 to_eye, float gain[3], float highlight[3]) const;
    // Lights the straight colour `c`.
    void shade(const float c[3], Vec3 n, Vec3 to_eye, float out[3]) const {
        float gain[3], highlight[3];
        affine(n, to_eye, gain, highlight);
        for (int ch = 0; ch < 3; ++ch) out[ch] = c[ch] * gain[ch] + highlight[ch];
    }
};

// The scene's lights, or a white headlight from the camera when shading is on and it has none.
Shader make_shader(const SceneData& scene, bool enabled, Vec3 camera_forward);

}  // namespace hsw

#include "hsw/factor.h"
#include "hsw/rle.h"

namespace hsw {

// Octahedral normal codes on a kNormalGrid x kNormalGrid grid (about 2 degrees apart, like VolPack's 13-bit codes), plus one code for
// "no orientation". Voxels are lit through per-render tables indexed by code, as VolPack does.
constexpr std::uint32_t kNormalGrid = 64;
constexpr std::uint32_t kNoNormal = kNormalGrid * kNormalGrid;
std::uint32_t encode_normal(Vec3 normal);  // any length: the code depends on the direction only
Vec3 decode_normal(std::uint32_t code);

// Per render: for every normal code, the factors that light a straight colour c into c * gain + highlight.
// The view direction for highlights is the camera's (constant for orthographic cameras; for perspective the
// central one, as for a distant viewer).
struct VoxelShading {
    struct Entry {
        Float4 gain, highlight;  // rgb; fourth lanes 0 and 1, so that the lit colour's fourth lane is 1
    };
    std::vector<Entry> table;
    Float4 unpack;  // packed (r, g, b, alpha) -> straight colour and opacity, see ClassifiedVoxel

    // `color_scale`: that of the packed voxels to be shaded (RleVolume::color_scale).
    VoxelShading(const Shader& shader, Vec3 to_eye, float color_scale, Workers& workers);
    // Lit and premultiplied: a straight colour (any fourth lane) of opacity a with normal code `normal`.
    Float4 shade(Float4 straight, std::uint32_t normal, float a) const {
        const Entry& e = table[normal];
        return (straight * e.gain + e.highlight) * splat(a);
    }
    Float4 shade(const ClassifiedVoxel& v) const {
        typedef std::uint16_t Packed4 __attribute__((vector_size(8)));
        Packed4 packed;
        std::memcpy(&packed, &v, sizeof packed);  // r, g, b, alpha
        const Float4 rgba = __builtin_convertvector(packed, Float4) * unpack;
        return shade(rgba, v.normal, rgba[3]);
    }
};

}  // namespace hsw
