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
    const std::size_t stride[3] = {1, dims[0], dims[0] * dims[1]};

    struct SliceRuns {
        std::vector<RleSpan> spans;
        std::vector<ClassifiedVoxel> voxels;
        std::vector<std::uint32_t> spans_per_row, voxels_per_row;
    };
    std::vector<SliceRuns> slices(rle.nk);
    workers.parallel_for(rle.nk, [&](std::size_t k, int) {
        SliceRuns& out = slices[k];
        out.voxels.reserve(classes.nontransparent / std::max<std::size_t>(rle.nk, 1) * 2);
        out.spans_per_row.assign(rle.nj, 0);
        out.voxels_per_row.assign(rle.nj, 0);
        for (std::size_t j = 0; j < rle.nj; ++j) {
            const std::size_t row_base = j * stride[aj] + k * stride[axis];
            std::size_t i = 0;
            while (i < rle.ni) {
                while (i < rle.ni && classes.alpha[row_base + i * stride[ai]] == 0) ++i;
                if (i == rle.ni) break;
                std::size_t start = i;
                for (; i < rle.ni; ++i) {
                    float a = classes.alpha[row_base + i * stride[ai]];
                    if (a == 0) break;
                    out.voxels.push_back(classified_voxel(grid, classes, row_base + i * stride[ai]));
                }
                out.spans.push_back({static_cast<std::uint32_t>(start), static_cast<std::uint32_t>(i - start)});
                out.spans_per_row[j] += 1;
                out.voxels_per_row[j] += static_cast<std::uint32_t>(i - start);
            }
        }
    });

    const std::size_t rows = rle.nk * rle.nj;
    rle.row_span_begin.resize(rows + 1);
    rle.row_voxel_begin.resize(rows + 1);
    std::size_t span_total = 0, voxel_total = 0;
    for (std::size_t k = 0; k < rle.nk; ++k)
        for (std::size_t j = 0; j < rle.nj; ++j) {
            rle.row_span_begin[rle.row(j, k)] = span_total;
            rle.row_voxel_begin[rle.row(j, k)] = voxel_total;
            span_total += slices[k].spans_per_row[j];
            voxel_total += slices[k].voxels_per_row[j];
        }
    rle.row_span_begin[rows] = span_total;
    rle.row_voxel_begin[rows] = voxel_total;
    rle.spans.reserve(span_total);
    rle.voxels.reserve(voxel_total);
    for (auto& s : slices) {
        rle.spans.insert(rle.spans.end(), s.spans.begin(), s.spans.end());
        rle.voxels.insert(rle.voxels.end(), s.voxels.begin(), s.voxels.end());
        s = SliceRuns{};
    }
    build_reach(rle);
    return rle;
}

}  // namespace hsw
