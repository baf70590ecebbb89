#pragma once
// Run-length encoded classified volume for one principal axis: slices along k, scanlines along j, voxels
// along i (the permuted "standard object" order of Lacroute). Only non-transparent voxels are stored.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "hsw/parallel.h"
#include "hsw/classify.h"

namespace hsw {

using RleSpan = VoxelRun;  // along i

// Where a pair of adjacent rows can contribute: bilinear samples at i in the open interval (lo, hi).
struct RleReach {
    std::int32_t lo, hi;
};

// Axis permutation: permuted (i, j, k) are original axes ((c+1)%3, (c+2)%3, c), which keeps handedness.
inline int permuted_axis(int principal, int which) { return (principal + 1 + which) % 3; }

struct RleVolume {
    int axis = 2;
    std::size_t ni = 0, nj = 0, nk = 0;
    std::vector<std::size_t> row_span_begin;   // nk * nj + 1 offsets into spans
    std::vector<std::size_t> row_voxel_begin;  // nk * nj + 1 offsets into voxels
    std::vector<RleSpan> spans;
    std::vector<ClassifiedVoxel> voxels;
    float color_scale = 1;  // what a packed colour of 65535 stands for (ClassificationCache::color_scale)
    // For row j of slice k: the reach of rows j and j + 1 together, merged (view independent, so built once).
    std::vector<std::size_t> row_reach_begin;  // nk * nj + 1 offsets into reach
    std::vector<RleReach> reach;

    std::size_t row(std::size_t j, std::size_t k) const { return k * nj + j; }
};

RleVolume build_rle(const VolumeGrid& grid, const ClassificationCache& classes, int axis, Workers& workers);

}  // namespace hsw
