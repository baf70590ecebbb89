#pragma once
// Clipping of the volume by cutting planes and the camera's near and far planes: per intermediate pixel the
// interval of keys along its ray where the volume is kept; and the visible cutting planes as two-sided polygons.
#include <vector>

#include "hsw/parallel.h"
#include "hsw/factor.h"

namespace hsw {

// World-space planes that remove volume: the cutting planes, plus the near and far planes where they cut the
// volume.
std::vector<ClipPlane> volume_clip_planes(const SceneData& scene, const CameraView& view);

// Expresses a world-space plane in the factorisation's permuted index space.
ClipPlane to_permuted(const ClipPlane& world, const Factorization& f);

// Kept key interval [lo, hi] per intermediate pixel (lo > hi: nothing kept), or empty vectors without planes.
struct KeyIntervals {
    std::vector<float> lo, hi;
    bool empty() const { return lo.empty(); }
};
KeyIntervals clip_intervals(const std::vector<ClipPlane>& world_planes, const Factorization& f, Workers& workers);

// Section of each visible cutting plane with the volume box, coloured by the side the camera sees.
std::vector<MeshData> cutting_plane_polygons(const SceneData& scene, const CameraView& view);

}  // namespace hsw
