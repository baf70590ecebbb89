#include "hsw/classify.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

#include "hsw/parallel.h"
#include "hsw/rle.h"
#include "hsw/shade.h"

namespace hsw {

namespace {

template <std::size_t N>
std::size_t segment_of(const std::vector<std::array<double, N>>& pts, double x) {
    // Index of the last point with value <= x (caller handles the clamped ends).
    auto it = std::upper_bound(pts.begin(), pts.end(), x,
                               [](double v, const std::array<double, N>& p) { return v < p[0]; });
    return static_cast<std::size_t>(it - pts.begin()) - 1;
}

// Value of voxel `index` as float, for each storage type.
template <class T>
struct Reader {
    const T* data;
    float operator()(std::size_t index) const { return static_cast<float>(data[index]); }
};
struct AlphaReader {
    const float* data;
    float operator()(std::size_t index) const { return data[index * 4 + 3]; }
};

// Central differences in index space, one-sided at the faces (value units per voxel step).
// `inner_row`: the voxel's row (j, k) is off the volume's faces, so only i decides whether it is interior.
template <class R>
Vec3 gradient_at(const R& read, const std::array<std::size_t, 3>& dims, std::size_t i, std::size_t j,
                 std::size_t k, bool inner_row) {
    const std::size_t stride[3] = {1, dims[0], dims[0] * dims[1]};
    const std::size_t pos[3] = {i, j, k};
    const std::size_t base = i + j * stride[1] + k * stride[2];
    if (inner_row && i > 0 && i + 1 < dims[0])
        return {0.5 * (read(base + 1) - read(base - 1)), 0.5 * (read(base + stride[1]) - read(base - stride[1])),
                0.5 * (read(base + stride[2]) - read(base - stride[2]))};
    Vec3 g;
    for (int a = 0; a < 3; ++a) {
        std::size_t lo = pos[a] > 0 ? 1 : 0, hi = pos[a] + 1 < dims[a] ? 1 : 0;
        if (lo + hi == 0) continue;
        g[a] = (read(base + hi * stride[a]) - read(base - lo * stride[a])) / static_cast<double>(lo + hi);
    }
    return g;
}

// Dispatch point: calls f(reader) with the reader for the grid's storage type.
template <class F>
void with_reader(const VolumeGrid& grid, F&& f) {
    switch (grid.type()) {
        case VoxelType::U8: f(Reader<std::uint8_t>{static_cast<const std::uint8_t*>(grid.data())}); break;
        case VoxelType::U16: f(Reader<std::uint16_t>{static_cast<const std::uint16_t*>(grid.data())}); break;
        case VoxelType::I16: f(Reader<std::int16_t>{static_cast<const std::int16_t*>(grid.data())}); break;
        case VoxelType::F32: f(Reader<float>{static_cast<const float*>(grid.data())}); break;
        case VoxelType::RGBA32F: f(AlphaReader{static_cast<const float*>(grid.data())}); break;
    }
}

std::string gib(double bytes) { return std::to_string(bytes / (1024.0 * 1024.0 * 1024.0)).substr(0, 5) + " GiB"; }

void require_memory(double bytes, const char* what) {
    double limit = 0.6 * static_cast<double>(physical_memory_bytes());
    if (bytes > limit)
        throw std::invalid_argument(std::string("the volume is too large: ") + what + " needs " + gib(bytes) +
                                    " but this machine has " + gib(limit / 0.6) +
                                    " of memory; downsample or crop it (e.g. data[::2, ::2, ::2])");
}

}  // namespace

std::size_t physical_memory_bytes() {
    long pages = sysconf(_SC_PHYS_PAGES), size = sysconf(_SC_PAGE_SIZE);
    if (pages <= 0 || size <= 0) return std::size_t(1) << 34;
    return static_cast<std::size_t>(pages) * static_cast<std::size_t>(size);
}

void TransferFunction::validate() const {
    if (points.empty()) throw std::invalid_argument("transfer function has no points");
    for (std::size_t n = 0; n < points.size(); ++n) {
        for (double v : points[n])
            if (!std::isfinite(v)) throw std::invalid_argument("transfer function point is not finite");
        if (n && points[n][0] < points[n - 1][0])
            throw std::invalid_argument("transfer function values must increase");
        if (points[n][4] < 0 || points[n][4] > 1) throw std::invalid_argument("transfer alpha must be in [0, 1]");
    }
    for (std::size_t n = 0; n < gradient.size(); ++n) {
        if (!std::isfinite(gradient[n][0]) || !std::isfinite(gradient[n][1]) || gradient[n][1] < 0)
            throw std::invalid_argument("gradient opacity points must be finite with factors >= 0");
        if (n && gradient[n][0] < gradient[n - 1][0])
            throw std::invalid_argument("gradient opacity magnitudes must increase");
    }
}

std::array<float, 4> TransferFunction::evaluate(double value) const {
    const auto* p = &points.front();
    if (value <= points.front()[0]) {
    } else if (value >= points.back()[0]) {
        p = &points.back();
    } else {
        std::size_t s = segment_of(points, value);
        const auto &a = points[s], &b = points[s + 1];
        double t = b[0] > a[0] ? (value - a[0]) / (b[0] - a[0]) : 1.0;
        return {static_cast<float>(a[1] + t * (b[1] - a[1])), static_cast<float>(a[2] + t * (b[2] - a[2])),
                static_cast<float>(a[3] + t * (b[3] - a[3])), static_cast<float>(a[4] + t * (b[4] - a[4]))};
    }
    return {static_cast<float>((*p)[1]), static_cast<float>((*p)[2]), static_cast<float>((*p)[3]),
            static_cast<float>((*p)[4])};
}

namespace {

// The gradient-magnitude opacity factor, piecewise linear through the points (constant beyond the ends),
// evaluated on squared magnitudes: most voxels fall where the ramp is flat and need neither the square root
// nor the interpolation. Built once per classification.
class GradientRamp {
public:
    explicit GradientRamp(const std::vector<std::array<double, 2>>& points) {
        if (points.empty()) return;
        // Magnitudes are >= 0: the ramp from 0 on, so that squaring keeps the points in order.
        add(0.0, value_at(points, 0.0));
        for (const auto& p : points)
            if (p[0] > 0) add(p[0], p[1]);
    }
    double operator()(double magnitude_squared) const {
        if (x_.empty()) return 1.0;
        if (magnitude_squared >= x2_.back()) return y_.back();
        std::size_t s = 0;  // ramps have a handful of points: a linear scan beats a binary search
        while (x2_[s + 1] <= magnitude_squared) ++s;
        if (y_[s] == y_[s + 1]) return y_[s];
        return y_[s] + (std::sqrt(magnitude_squared) - x_[s]) * slope_[s];
    }

private:
    void add(double x, double y) {
        if (!x_.empty()) slope_.push_back(x > x_.back() ? (y - y_.back()) / (x - x_.back()) : 0.0);
        x_.push_back(x), x2_.push_back(x * x), y_.push_back(y);
    }
    static double value_at(const std::vector<std::array<double, 2>>& p, double m) {
        if (m <= p.front()[0]) return p.front()[1];
        if (m >= p.back()[0]) return p.back()[1];
        std::size_t s = 0;
        while (p[s + 1][0] <= m) ++s;
        return p[s][1] + (m - p[s][0]) / (p[s + 1][0] - p[s][0]) * (p[s + 1][1] - p[s][1]);
    }

    std::vector<double> x_, x2_, y_, slope_;
};

// [0, 1] -> 0..65535, to nearest.
std::uint16_t pack_unit(float v) { return static_cast<std::uint16_t>(std::clamp(v, 0.0f, 1.0f) * 65535.0f + 0.5f); }

// The classified voxel at grid index `index` (which must be non-transparent), packed.
ClassifiedVoxel classified_voxel(const VolumeGrid& grid, const ClassificationCache& classes, std::size_t index) {
    ClassifiedVoxel out{};
    if (!classes.packed_color_table.empty()) {
        const auto& c = classes.packed_color_table[static_cast<std::size_t>(grid.value(index) + classes.color_offset)];
        out.r = c[0], out.g = c[1], out.b = c[2];
    } else {
        const auto c = voxel_color(grid, classes, index);
        const float to_unit = 1.0f / classes.color_scale;
        out.r = pack_unit(c[0] * to_unit), out.g = pack_unit(c[1] * to_unit), out.b = pack_unit(c[2] * to_unit);
    }
    // A stored voxel keeps some opacity, however little.
    out.alpha = std::max<std::uint16_t>(pack_unit(classes.alpha[index]), 1);
    out.normal = classes.normal[index];
    return out;
}

}  // namespace

std::shared_ptr<ClassificationCache> classify_volume(const VolumeGrid& grid, const TransferFunction& transfer,
                                                     Workers& workers) {
    if (!grid.is_rgba()) transfer.validate();
    const std::size_t n = grid.voxel_count();
    require_memory(6.0 * static_cast<double>(n), "classification");
    auto cache = std::make_shared<ClassificationCache>();
    cache->transfer = transfer;
    cache->alpha.allocate(n);
    cache->normal.allocate(n);
    const auto& dims = grid.dims();
    const bool use_gradient = !grid.is_rgba() && !transfer.gradient.empty();
    const GradientRamp gradient_ramp(transfer.gradient);
    const float threshold = static_cast<float>(transfer.min_voxel_opacity);
    const Mat4& normal_matrix = grid.normal_matrix();
    std::vector<std::size_t> counts(dims[2], 0);
    std::vector<float> brightest(dims[2], 0.0f);  // per slice: the largest colour component of a kept voxel
    std::vector<std::vector<VoxelRun>> slice_runs(dims[2]);
    const std::size_t grid_rows = dims[1] * dims[2];
    cache->row_run_begin.assign(grid_rows + 1, 0);
    cache->row_voxel_begin.assign(grid_rows + 1, 0);

    // Integer data: tabulate the transfer function once per possible value.
    std::vector<float> alpha_table;
    const bool integer = grid.type() == VoxelType::U8 || grid.type() == VoxelType::U16 || grid.type() == VoxelType::I16;
    if (integer) {
        const std::size_t size = grid.type() == VoxelType::U8 ? 256 : 65536;
        cache->color_offset = grid.type() == VoxelType::I16 ? 32768.0 : 0.0;
        alpha_table.resize(size);
        cache->color_table.resize(size);
        for (std::size_t v = 0; v < size; ++v) {
            auto c = transfer.evaluate(static_cast<double>(v) - cache->color_offset);
            alpha_table[v] = c[3];
            cache->color_table[v] = {c[0], c[1], c[2]};
        }
    }
    // The packed colours' full scale: transfer functions interpolate their points, so the points bound them;
    // pre-classified colours are bounded after the pass below.
    if (!grid.is_rgba()) {
        float scale = 0;
        for (const auto& p : transfer.points) scale = std::max({scale, float(p[1]), float(p[2]), float(p[3])});
        cache->color_scale = scale > 0 ? scale : 1.0f;
        const float to_unit = 1.0f / cache->color_scale;
        for (const auto& c : cache->color_table)
            cache->packed_color_table.push_back({pack_unit(c[0] * to_unit), pack_unit(c[1] * to_unit), pack_unit(c[2] * to_unit)});
    }
    const float offset = static_cast<float>(cache->color_offset);
    with_reader(grid, [&](auto read) {
        workers.parallel_for(dims[2], [&](std::size_t k, int) {
            std::size_t count = 0;
            std::vector<VoxelRun> runs;  // stored once at the end: neighbouring slices' vectors share cache lines
            for (std::size_t j = 0; j < dims[1]; ++j) {
                const std::size_t runs_before = runs.size(), count_before = count;
                const std::size_t row_start = grid.linear_index(0, j, k);
                const bool inner_row = j > 0 && k > 0 && j + 1 < dims[1] && k + 1 < dims[2];
                for (std::size_t i = 0; i < dims[0]; ++i) {
                    const std::size_t idx = row_start + i;
                    const float v = read(idx);
                    float a = grid.is_rgba() ? std::clamp(v, 0.0f, 1.0f)
                              : integer      ? alpha_table[static_cast<std::size_t>(v + offset)]
                                             : transfer.evaluate(v)[3];
                    std::uint16_t code = static_cast<std::uint16_t>(kNoNormal);
                    if (a > 0) {
                        const Vec3 g = gradient_at(read, dims, i, j, k, inner_row);
                        if (use_gradient) a *= static_cast<float>(gradient_ramp(dot(g, g)));
                        a = std::min(a, 1.0f);
                        if (a > threshold)
                            code = static_cast<std::uint16_t>(encode_normal(normal_matrix.vector(g)));
                    }
                    if (a <= threshold || !(a > 0)) a = 0;
                    count += a > 0;
                    if (a > 0 && grid.is_rgba()) {
                        const float* c = static_cast<const float*>(grid.data()) + idx * 4;
                        brightest[k] = std::max({brightest[k], c[0], c[1], c[2]});
                    }
                    cache->alpha[idx] = a;
                    cache->normal[idx] = code;
                    if (a > 0) {
                        if (runs.size() > runs_before && runs.back().start + runs.back().length == i)
                            ++runs.back().length;
                        else
                            runs.push_back({static_cast<std::uint32_t>(i), 1});
                    }
                }
                // Counts, summed into offsets below.
                cache->row_run_begin[k * dims[1] + j + 1] = runs.size() - runs_before;
                cache->row_voxel_begin[k * dims[1] + j + 1] = count - count_before;
            }
            counts[k] = count;
            slice_runs[k] = std::move(runs);
        });
    });
    for (std::size_t c : counts) cache->nontransparent += c;
    for (std::size_t row = 0; row < grid_rows; ++row) {
        cache->row_run_begin[row + 1] += cache->row_run_begin[row];
        cache->row_voxel_begin[row + 1] += cache->row_voxel_begin[row];
    }
    cache->runs.reserve(cache->row_run_begin.back());
    for (auto& runs : slice_runs) {
        cache->runs.insert(cache->runs.end(), runs.begin(), runs.end());
        std::vector<VoxelRun>().swap(runs);
    }
    if (grid.is_rgba()) {
        float scale = 0;
        for (float b : brightest) scale = std::max(scale, b);
        cache->color_scale = std::isfinite(scale) && scale > 0 ? scale : 1.0f;
    }
    require_memory(static_cast<double>(cache->nontransparent) * sizeof(ClassifiedVoxel) * 2.5 + 6.0 * n,
                   "the run-length encoded volume");
    cache->packed.resize(cache->row_voxel_begin.back());
    workers.parallel_for(grid_rows, [&](std::size_t row, int) {
        std::size_t out = cache->row_voxel_begin[row];
        for (std::size_t r = cache->row_run_begin[row]; r < cache->row_run_begin[row + 1]; ++r)
            for (std::size_t i = cache->runs[r].start; i < cache->runs[r].start + cache->runs[r].length; ++i)
                cache->packed[out++] = classified_voxel(grid, *cache, row * dims[0] + i);
    }, 64);
    return cache;
}

std::array<float, 3> voxel_color(const VolumeGrid& grid, const ClassificationCache& classes, std::size_t index) {
    if (grid.is_rgba()) {
        const float* c = static_cast<const float*>(grid.data()) + index * 4;
        return {std::max(c[0], 0.0f), std::max(c[1], 0.0f), std::max(c[2], 0.0f)};
    }
    if (!classes.color_table.empty())
        return classes.color_table[static_cast<std::size_t>(grid.value(index) + classes.color_offset)];
    auto c = classes.transfer.evaluate(grid.value(index));
    return {std::max(c[0], 0.0f), std::max(c[1], 0.0f), std::max(c[2], 0.0f)};
}

std::shared_ptr<const RleVolume> classified_rle(const VolumeGrid& grid, const TransferFunction& transfer, int axis,
                                                Workers& workers, double* seconds_spent) {
    auto start = std::chrono::steady_clock::now();
    std::lock_guard<std::mutex> lock(grid.cache_mutex());
    auto& cache = grid.cache();
    if (!cache || !(cache->transfer == transfer)) {
        cache.reset();  // free the old classification before building the new one
        cache = classify_volume(grid, transfer, workers);
    }
    if (!cache->rle[axis]) cache->rle[axis] = std::make_shared<const RleVolume>(build_rle(grid, *cache, axis, workers));
    if (seconds_spent)
        *seconds_spent = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return cache->rle[axis];
}

}  // namespace hsw
