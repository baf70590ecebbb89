#include "hsw/rle.h"

#include <algorithm>

#include "hsw/parallel.h"

namespace hsw {

namespace {

// Voxels [start, end) reach bilinear samples at i in (start - 1, end); the two rows' reaches, merged in order.
void build_reach(RleVolume& rle) {
    const std::size_t rows = rle.nk * rle.nj;
    rle.row_reach_begin.assign(rows + 1, 0);
    rle.reach.clear();
    for (std::size_t k = 0; k < rle.nk; ++k)
        for (std::size_t j = 0; j < rle.nj; ++j) {
            const std::size_t row = rle.row(j, k);
            rle.row_reach_begin[row] = rle.reach.size();
            std::size_t a = rle.row_span_begin[row], a_end = rle.row_span_begin[row + 1];
            std::size_t b = a_end, b_end = a_end;
            if (j + 1 < rle.nj) b = rle.row_span_begin[row + 1], b_end = rle.row_span_begin[row + 2];
            const std::size_t first = rle.reach.size();
            while (a < a_end || b < b_end) {
                const bool from_a = b == b_end || (a < a_end && rle.spans[a].start <= rle.spans[b].start);
                const RleSpan span = rle.spans[from_a ? a++ : b++];
                const RleReach next{static_cast<std::int32_t>(span.start) - 1,
                                    static_cast<std::int32_t>(span.start + span.length)};
                if (rle.reach.size() > first && next.lo <= rle.reach.back().hi)
                    rle.reach.back().hi = std::max(rle.reach.back().hi, next.hi);
                else
                    rle.reach.push_back(next);
            }
        }
    rle.row_reach_begin[rows] = rle.reach.size();
}

}  // namespace

RleVolume build_rle(const VolumeGrid& grid, const ClassificationCache& classes, int axis, Workers& workers) {
    const auto& dims = grid.dims();
    const int ai = permuted_axis(axis, 0), aj = permuted_axis(axis, 1);
    RleVolume rle;
    rle.axis = axis;
    rle.ni = dims[ai], rle.nj = dims[aj], rle.nk = dims[axis];
    const std::size_t rows = rle.nk * rle.nj;

    // The grid is read in memory order (x fastest), where every row's voxels still arrive in increasing i, and
    // split into slabs along an axis that each row lies in (z, or y when rows run along z), so slabs own their
    // rows. Two passes: count spans and voxels per row, then fill them in place.
    const int slab_axis = axis == 1 ? 1 : 2;
    const std::size_t slabs = dims[slab_axis];
    auto row_of = [&](const std::size_t pos[3]) { return pos[axis] * rle.nj + pos[aj]; };
    // Neighbouring slabs own neighbouring rows' counters (for the x axis, rows x * nj + z for slab z): slabs go
    // to threads in long consecutive stretches, so that threads do not share those cache lines.
    const std::size_t slab_grain = std::max<std::size_t>(1, slabs / (4 * static_cast<std::size_t>(workers.size())));
    std::vector<std::uint32_t> row_spans(rows, 0), row_voxels(rows, 0);
    std::vector<std::int64_t> last_i(rows, -2);  // i of the row's last non-transparent voxel
    auto traverse = [&](std::size_t slab, auto&& visit) {
        std::size_t pos[3];
        const std::size_t z0 = slab_axis == 2 ? slab : 0, z1 = slab_axis == 2 ? slab + 1 : dims[2];
        const std::size_t y0 = slab_axis == 1 ? slab : 0, y1 = slab_axis == 1 ? slab + 1 : dims[1];
        for (pos[2] = z0; pos[2] < z1; ++pos[2])
            for (pos[1] = y0; pos[1] < y1; ++pos[1]) {
                const std::size_t grid_row = pos[2] * dims[1] + pos[1];
                std::size_t packed = classes.row_voxel_begin[grid_row];
                for (std::size_t n = classes.row_run_begin[grid_row]; n < classes.row_run_begin[grid_row + 1]; ++n) {
                    const VoxelRun run = classes.runs[n];
                    for (pos[0] = run.start; pos[0] < run.start + run.length; ++pos[0]) visit(pos, packed++);
                }
            }
    };
    workers.parallel_for(slabs, [&](std::size_t slab, int) {
        traverse(slab, [&](const std::size_t pos[3], std::size_t) {
            const std::size_t row = row_of(pos);
            const auto i = static_cast<std::int64_t>(pos[ai]);
            if (last_i[row] != i - 1) ++row_spans[row];
            ++row_voxels[row];
            last_i[row] = i;
        });
    }, slab_grain);
    rle.row_span_begin.resize(rows + 1);
    rle.row_voxel_begin.resize(rows + 1);
    std::size_t span_total = 0, voxel_total = 0;
    for (std::size_t row = 0; row < rows; ++row) {
        rle.row_span_begin[row] = span_total, rle.row_voxel_begin[row] = voxel_total;
        span_total += row_spans[row], voxel_total += row_voxels[row];
    }
    rle.row_span_begin[rows] = span_total, rle.row_voxel_begin[rows] = voxel_total;
    rle.spans.resize(span_total);
    rle.voxels.resize(voxel_total);
    rle.color_scale = classes.color_scale;
    std::fill(last_i.begin(), last_i.end(), -2);
    std::fill(row_spans.begin(), row_spans.end(), 0);
    std::fill(row_voxels.begin(), row_voxels.end(), 0);
    workers.parallel_for(slabs, [&](std::size_t slab, int) {
        traverse(slab, [&](const std::size_t pos[3], std::size_t packed) {
            const std::size_t row = row_of(pos);
            const auto i = static_cast<std::int64_t>(pos[ai]);
            if (last_i[row] != i - 1)
                rle.spans[rle.row_span_begin[row] + row_spans[row]++] = {static_cast<std::uint32_t>(i), 0};
            ++rle.spans[rle.row_span_begin[row] + row_spans[row] - 1].length;
            rle.voxels[rle.row_voxel_begin[row] + row_voxels[row]++] = classes.packed[packed];
            last_i[row] = i;
        });
    }, slab_grain);
    build_reach(rle);
    return rle;
}

}  // namespace hsw
