#pragma once
// Compositing in sheared object space: slices front to back, each resampled bilinearly into the intermediate
// image, skipping transparent voxel runs and opaque pixels; samples that contain zlist fragments (or a
// clipping boundary) are split there. Every sample's opacity is corrected for the world length it stands for,
// 1 - (1 - a) ** (t / unit_length) (per pixel in perspective), and so is each split piece.
// With depth_samples > 1, samples between two slices interpolate the two slices' bilinear samples (kept per
// pixel from the previous slice), which is trilinear sampling at a finer step along the ray.
#include <vector>

#include "hsw/parallel.h"
#include "hsw/clip.h"
#include "hsw/rle.h"
#include "hsw/shade.h"
#include "hsw/zlist.h"

namespace hsw {

struct CompositeInput {
    const Factorization* factor = nullptr;
    const RleVolume* rle = nullptr;             // null: no volume
    const VoxelShading* shading = nullptr;      // lights the stored voxels as rows are decoded
    ZlistBuffer* zlists = nullptr;              // null: no fragments; its lists are consumed
    const KeyIntervals* clip = nullptr;         // null or empty: nothing clipped
    float max_ray_opacity = 1.0f;
    // Samples per slice spacing: 1 is classic shear-warp; more adds samples between consecutive slices,
    // linearly interpolated along the ray.
    int depth_samples = 1;
    double unit_length = 1;  // world length the voxel opacities refer to
    bool depth = false;      // record where each pixel's opacity first reaches kDepthOpacity (half_key)
};

// The opacity at which a pixel's depth is taken: where its accumulated opacity first reaches it (half covered).
constexpr float kDepthOpacity = 0.5f;

// Per-pixel working memory of the compositor. A caller that renders repeatedly keeps one, so that frames reuse
// its pages instead of faulting fresh ones in.
struct CompositeBuffers {
    std::vector<Float4> image;
    std::vector<int> skip;  // per row (width + 1 entries): next pixel that may still be non-opaque
    std::vector<float> exponent;       // perspective: unit lengths one sample stands for, per pixel
    std::vector<Float4> last_sample;   // depth samples: the pixel's sample of the slice last composited...
    std::vector<std::size_t> last_slice;  // ...and that slice's position in compositing order
    // With CompositeInput::depth, per pixel: the key where its opacity first reached kDepthOpacity (+inf: never),
    // inside the volume where the slice's samples' absorption puts it, exactly at fragments; and the pixel's opacity
    // when its scanline last took samples (from which a slice's crossing is placed).
    std::vector<float> half_key, depth_opacity;
    int width = 0;

    // Row `row` of the skip lists: s[x] == x where pixel x may still take samples, else a later pixel to try.
    int* skip_row(int row) { return skip.data() + static_cast<std::size_t>(row) * (width + 1); }
    static int find(int* s, int x) {
        while (s[x] != x) {
            s[x] = s[s[x]];
            x = s[x];
        }
        return x;
    }
    static void mark_opaque(int* s, int x) { s[x] = x + 1; }
};

// Returns the intermediate image (premultiplied RGBA, factor->width x factor->height), held in `buffers`.
const std::vector<Float4>& composite(const CompositeInput& in, Workers& workers, CompositeBuffers& buffers);

}  // namespace hsw
