#pragma once
// Compositing in sheared object space: slices front to back, each resampled bilinearly into the intermediate
// image, skipping transparent voxel runs and opaque pixels; samples that contain zlist fragments (or a
// clipping boundary) are split there, each piece's opacity corrected with 1 - (1 - a) ** (t_n / t_o).
#include <vector>

#include "hsw/clip.h"
#include "hsw/rle.h"
#include "hsw/zlist.h"

namespace hsw {

struct CompositeInput {
    const Factorization* factor = nullptr;
    const RleVolume* rle = nullptr;             // null: no volume
    const std::vector<Float4>* shaded = nullptr;  // per stored voxel, premultiplied and corrected
    const ZlistBuffer* zlists = nullptr;        // null: no fragments
    const KeyIntervals* clip = nullptr;         // null or empty: nothing clipped
    float max_ray_opacity = 1.0f;
};

// Returns the intermediate image (premultiplied RGBA, factor->width x factor->height).
std::vector<Float4> composite(const CompositeInput& in, int threads);

}  // namespace hsw
