#pragma once
// Lighting shared by the volume (gradient normals, per voxel) and lit meshes (per fragment), and by both
// renderers: two-sided Blinn-Phong with directional lights.
#include <vector>

#include "hsw/scene.h"

namespace hsw {

struct Shader {
    bool enabled = true;
    MaterialData material;
    std::vector<LightData> lights;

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

// Per render: lights every stored voxel of `rle` (premultiplied RGBA in the order of rle.voxels; opacity per
// unit length, corrected per sample by the compositor).
std::vector<Float4> shade_voxels(const RleVolume& rle, const Factorization& f, const Shader& shader,
                                 const CameraView& view, int threads);

// Premultiplied, lit, uncorrected RGBA of one classified voxel at world position p.
Float4 shade_voxel(const ClassifiedVoxel& v, const Shader& shader, const CameraView& view, Vec3 p);

}  // namespace hsw
