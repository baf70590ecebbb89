#pragma once
// Classification at the voxels (pre-classification, as VolPack and the paper): a piecewise-linear transfer
// function of the value times an optional gradient-magnitude ramp gives each voxel a straight colour and an
// opacity per unit length; the gradient gives the shading normal.
#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "hsw/dense_array.h"
#include "hsw/parallel.h"
#include "hsw/volume.h"

namespace hsw {

struct TransferFunction {
    std::vector<std::array<double, 5>> points;    // (value, r, g, b, alpha), increasing value
    std::vector<std::array<double, 2>> gradient;  // (gradient magnitude, factor); empty = no gradient term
    double min_voxel_opacity = 0.0;               // voxels at or below it are transparent

    bool operator==(const TransferFunction& o) const {
        return points == o.points && gradient == o.gradient && min_voxel_opacity == o.min_voxel_opacity;
    }
    void validate() const;
    // Colour and alpha at a value (clamped at the ends).
    std::array<float, 4> evaluate(double value) const;
};

// One classified, non-transparent voxel, packed into 10 bytes because the compositor streams millions of them
// per frame (half the size of floats, so a head's run-length volume stays in the L2 cache): straight colour in
// units of the classification's colour_scale / 65535, opacity per unit length in units of 1 / 65535, and the
// world-space normal as an octahedral code (see shade.h; kNoNormal where the gradient vanishes). The colour
// and opacity come first, so that one 8-byte load fetches all four.
struct ClassifiedVoxel {
    std::uint16_t r, g, b, alpha;
    std::uint16_t normal;
};
constexpr float kPackedUnit = 1.0f / 65535.0f;

struct RleVolume;  // rle.h

struct VoxelRun {
    std::uint32_t start, length;  // a run of non-transparent voxels along a row
};

// Per-grid cache for one transfer function: dense opacities and normal codes, a colour table for integer data,
// and the run-length volumes built so far.
struct ClassificationCache {
    TransferFunction transfer;
    DenseArray<float> alpha;             // per voxel, grid order; 0 where transparent
    DenseArray<std::uint16_t> normal;    // per voxel, shading normal code (valid where alpha > 0)
    // The non-transparent voxels as runs along x, per grid row z * ny + y: run-length builds visit only these.
    std::vector<std::size_t> row_run_begin;  // ny * nz + 1 offsets into runs
    std::vector<VoxelRun> runs;
    // The runs' voxels, packed once for the run-length builds of all three axes: grid row r's start at
    // row_voxel_begin[r], in run order.
    std::vector<std::size_t> row_voxel_begin;  // ny * nz + 1 offsets into packed
    std::vector<ClassifiedVoxel> packed;
    std::vector<std::array<float, 3>> color_table;  // integer data: colour of value v at v + color_offset
    std::vector<std::array<std::uint16_t, 3>> packed_color_table;  // the same, packed (see ClassifiedVoxel)
    double color_offset = 0;
    float color_scale = 1;  // the largest straight colour component (> 0): the packed colours' full scale
    std::size_t nontransparent = 0;
    std::array<std::shared_ptr<const RleVolume>, 3> rle;
};

// Classifies every voxel of `grid`. Throws std::invalid_argument when it would not fit.
std::shared_ptr<ClassificationCache> classify_volume(const VolumeGrid& grid, const TransferFunction& transfer,
                                                     Workers& workers);

// The straight colour of the voxel at grid index `index`, unquantised.
std::array<float, 3> voxel_color(const VolumeGrid& grid, const ClassificationCache& classes, std::size_t index);

// The cached run-length volume for `axis` under `transfer`, building what is missing (thread safe).
std::shared_ptr<const RleVolume> classified_rle(const VolumeGrid& grid, const TransferFunction& transfer, int axis,
                                                Workers& workers, double* seconds_spent);

// Bytes of physical memory, for refusing work that cannot fit.
std::size_t physical_memory_bytes();

}  // namespace hsw
