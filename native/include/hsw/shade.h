#pragma once
// Lighting shared by the volume (gradient normals, per voxel) and lit meshes (per fragment), and by both
// renderers: two-sided Blinn-Phong with directional lights.
#include <array>
#include <cstdint>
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

    // Lights the straight colour `c` for a unit normal `n` (zero: no orientation, lit as if facing each light)
    // seen from the unit direction `to_eye`.
    void shade(const float c[3], Vec3 n, Vec3 to_eye, float out[3]) const;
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
std::uint32_t encode_normal(Vec3 unit_normal);
Vec3 decode_normal(std::uint32_t code);

// Per render: for every normal code, the factors that light a straight colour c into c * gain + highlight.
// The view direction for highlights is the camera's (constant for orthographic cameras; for perspective the
// central one, as for a distant viewer).
struct VoxelShading {
    struct Entry {
        Float4 gain, highlight;  // rgb, unused fourth lane 1 and 0 (so alpha passes through)
    };
    std::vector<Entry> table;
    VoxelShading(const Shader& shader, Vec3 to_eye, Workers& workers);
    Float4 shade(const ClassifiedVoxel& v) const {
        const Entry& e = table[v.normal];
        return (Float4{v.r, v.g, v.b, 1.0f} * e.gain + e.highlight) * splat(v.a);
    }
};

}  // namespace hsw
