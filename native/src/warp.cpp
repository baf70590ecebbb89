#include "hsw/warp.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#if defined(__SSE4_1__)
#include <smmintrin.h>
#endif

#include "hsw/parallel.h"

namespace hsw {

namespace {

// Lane-wise floor: one instruction with SSE4.1 (x86-64-v2, which Blender itself requires on x86).
inline Float4 floor4(Float4 p) {
#if defined(__SSE4_1__)
    return _mm_floor_ps(p);
#else
    return Float4{std::floor(p[0]), std::floor(p[1]), std::floor(p[2]), std::floor(p[3])};
#endif
}

// Whether any lane differs.
inline bool differ(Float4 a, Float4 b) {
#if defined(__SSE4_1__)
    return _mm_movemask_ps(_mm_cmpneq_ps(a, b)) != 0;
#else
    return a[0] != b[0] || a[1] != b[1] || a[2] != b[2] || a[3] != b[3];
#endif
}

// One output row, each pixel written exactly once (no clearing pass first: the frame is large and the
// memory traffic is what a warp costs).
class RowWriter {
public:
    explicit RowWriter(float* row) : row_(row) {}
    void put(int px, Float4 v) { std::memcpy(row_ + 4 * px, &v, sizeof v); }
    // The same, asking first for the line a few pixels ahead, to be written: the frame is larger than the caches,
    // and an orthographic row's lookups are cheap enough to wait on their stores (the zeros are written by
    // memset, which needs no such help). Fig. 4 props on brainsmall: warp -0.04 to -0.07 ms, in-process A/B;
    // perspective rows, a division per pixel, gain nothing.
    void put_ahead(int px, Float4 v) {
        __builtin_prefetch(row_ + 4 * (px + kWriteAhead), 1);
        put(px, v);
    }
    void zeros(int begin, int end) {
        if (end > begin) std::memset(row_ + 4 * begin, 0, sizeof(float) * 4 * static_cast<std::size_t>(end - begin));
    }

private:
    static constexpr int kWriteAhead = 16;  // pixels: four cache lines
    float* row_;
};

// What every output row's resampling reads, as locals of the row kernel (so that the compiler need not reload
// them after every store).
struct WarpRows {
    const Factorization* factor;
    const Float4* image;  // the intermediate image, factor->width x factor->height
    float lo_x, hi_x, lo_y, hi_y;        // the open box lookups may land in
    int width;                           // of the output
};

// One output row. Compiled twice on x86-64 Linux, the CPU choosing when the module loads (see HSW_CPU_CLONES).
HSW_CPU_CLONES void warp_row(const WarpRows& rows, std::size_t row_index, float* out_row) {
    const Factorization& f = *rows.factor;
    const Float4* const image = rows.image;
    const int w = f.width, h = f.height, width = rows.width;
    const float lo_x = rows.lo_x, hi_x = rows.hi_x, lo_y = rows.lo_y, hi_y = rows.hi_y;
    auto texel = [&](int x, int y) {
        if (x < 0 || y < 0 || x >= w || y >= h) return Float4{0, 0, 0, 0};
        return image[static_cast<std::ptrdiff_t>(y) * w + x];
    };
    const double py = double(row_index);
    RowWriter row(out_row);
    // The map is a ratio of affine functions of the pixel: step them along the row (the denominator is
    // constant for orthographic cameras).
    double ni = f.warp_i(0, py), nj = f.warp_j(0, py), nw = f.warp_w(0, py), nv = f.warp_valid(0, py);
    const double di = f.warp_i.cx, dj = f.warp_j.cx, dw = f.warp_w.cx, dv = f.warp_valid.cx;
    // Orthographic: x and y are affine in px, so step them directly. A point is held as (x, y, 0, 0) in one
    // register: both coordinates are stepped, floored and compared with one instruction each.
    const Float4 start{static_cast<float>(f.scale_i * ni / nw - f.origin_x),
                       static_cast<float>(f.scale_j * nj / nw - f.origin_y), 0, 0};
    const Float4 step{static_cast<float>(f.scale_i * di / nw), static_cast<float>(f.scale_j * dj / nw), 0, 0};
    // Orthographic: the intermediate point of pixel px of this row (monotonic in px on each axis).
    auto at = [&](int px) { return start + step * splat(float(px)); };
    auto in_box = [&](Float4 p) { return p[0] > lo_x && p[1] > lo_y && p[0] < hi_x && p[1] < hi_y; };
    int px_begin = 0, px_end = width;
    if (!f.perspective) {
        // Pixels of this row whose lookup lands inside the box: an interval of px per axis.
        double first = 0, last = width - 1;
        auto clip = [&](double start, double step, double lo, double hi) {
            if (step == 0) {
                if (!(start > lo && start < hi)) last = -1;
                return;
            }
            double a = (lo - start) / step, b = (hi - start) / step;
            first = std::max(first, std::floor(std::min(a, b))), last = std::min(last, std::ceil(std::max(a, b)));
        };
        clip(start[0], step[0], lo_x, hi_x);
        clip(start[1], step[1], lo_y, hi_y);
        if (last < first) {
            row.zeros(0, width);
            return;
        }
        px_begin = static_cast<int>(first), px_end = static_cast<int>(last) + 1;
        // Made exact with the lookup's own arithmetic (the box test passes on an interval of px, as x and y
        // are monotonic in px), so that the loop below needs no test.
        while (px_begin < px_end && !in_box(at(px_begin))) ++px_begin;
        while (px_end > px_begin && !in_box(at(px_end - 1))) --px_end;
    } else {
        // Perspective: the row's line maps to a line, and the pixels whose point lies in the box, on the side of
        // the eye, to an interval of px on either side of where the denominator changes sign. Each condition is
        // a half-line in px once multiplied by the denominator (of sign s): solved in double, widened by two
        // pixels for rounding, and the loop below tests every pixel in it exactly.
        double first = std::numeric_limits<double>::infinity(), last = -first;
        for (const double s : {1.0, -1.0}) {
            double lo = -1.0, hi = double(width);
            auto keep = [&](double a, double b) {  // px where a + b px > 0
                if (b == 0) {
                    if (!(a > 0)) lo = hi + 1;
                } else if (b > 0) {
                    lo = std::max(lo, -a / b);
                } else {
                    hi = std::min(hi, -a / b);
                }
            };
            // box_lo < scale * n / w - origin < box_hi, for n = n0 + dn px and w = nw + dw px of sign s.
            auto within = [&](double n0, double dn, double scale, double origin, float box_lo, float box_hi) {
                const double below = double(box_lo) + origin, above = double(box_hi) + origin;
                keep(s * (scale * n0 - below * nw), s * (scale * dn - below * dw));
                keep(s * (above * nw - scale * n0), s * (above * dw - scale * dn));
            };
            keep(s * nw, s * dw);
            keep(nv, dv);
            within(ni, di, f.scale_i, f.origin_x, lo_x, hi_x);
            within(nj, dj, f.scale_j, f.origin_y, lo_y, hi_y);
            if (lo <= hi) first = std::min(first, lo), last = std::max(last, hi);
        }
        if (!(first <= last)) {
            row.zeros(0, width);
            return;
        }
        px_begin = clamped_int(std::floor(first) - 2, 0, width);
        px_end = clamped_int(std::ceil(last) + 3, px_begin, width);
    }
    row.zeros(0, px_begin);
    row.zeros(px_end, width);
    ni += di * px_begin, nj += dj * px_begin, nw += dw * px_begin, nv += dv * px_begin;
    // Magnified, neighbouring output pixels fall in the same cell of four texels: its bilinear form
    // v = a + fx (b - a) + fy ((c - a) + fx (a - b - c + d)) is set up once per cell (at `cell`). Empty cells
    // are set up like the others: their texels are in the caches, and a test for them cost more than it saved.
    Float4 cell{-2, -2, 0, 0};  // the floor of the point it was set up for
    Float4 base{}, along_x{}, along_y{}, cross{};
    // Bilinear lookup of a point (x, y, 0, 0) in the box.
    auto lookup = [&, w, h](Float4 point) -> Float4 {
        const Float4 floor = floor4(point);
        if (differ(floor, cell)) {
            cell = floor;
            const int x0 = static_cast<int>(floor[0]), y0 = static_cast<int>(floor[1]);  // in [-1, W - 1] x [-1, H - 1]
            Float4 a, b, c, d;
            if (static_cast<unsigned>(x0) < static_cast<unsigned>(w - 1) &&
                static_cast<unsigned>(y0) < static_cast<unsigned>(h - 1)) {
                const Float4* p = image + static_cast<std::ptrdiff_t>(y0) * w + x0;
                a = p[0], b = p[1], c = p[w], d = p[w + 1];
            } else {
                a = texel(x0, y0), b = texel(x0 + 1, y0), c = texel(x0, y0 + 1), d = texel(x0 + 1, y0 + 1);
            }
            base = a, along_x = b - a, along_y = c - a, cross = d - c - along_x;
        }
        const Float4 fraction = point - floor;
        const Float4 fx = __builtin_shuffle(fraction, Int4{0, 0, 0, 0});
        const Float4 fy = __builtin_shuffle(fraction, Int4{1, 1, 1, 1});
        return base + fx * along_x + fy * (along_y + fx * cross);
    };
    if (!f.perspective) {
        // px as a float, stepped by adding one (exact: images are at most 16384 wide): at(px) without a
        // conversion per pixel.
        Float4 column = splat(float(px_begin));
        for (int px = px_begin; px < px_end; ++px, column += splat(1.0f))
            row.put_ahead(px, lookup(start + step * column));
        return;
    }
    for (int px = px_begin; px < px_end; ++px, ni += di, nj += dj, nw += dw, nv += dv) {
        if (nv <= 0 || std::fabs(nw) < 1e-300) {
            row.put(px, Float4{0, 0, 0, 0});
            continue;
        }
        const double inv = 1.0 / nw;
        const Float4 point{static_cast<float>(f.scale_i * (ni * inv) - f.origin_x),
                           static_cast<float>(f.scale_j * (nj * inv) - f.origin_y), 0, 0};
        row.put(px, in_box(point) ? lookup(point) : Float4{0, 0, 0, 0});
    }
}

}  // namespace

Image warp(const Factorization& f, const std::vector<Float4>& intermediate, int width, int height, int samples,
           Workers& workers) {
    Image out(width, height);
    auto clear = [&] { std::memset(out.rgba.get(), 0, sizeof(float) * 4 * static_cast<std::size_t>(width) * height); };
    if (f.width == 0 || f.height == 0) {
        clear();
        return out;
    }
    const long long W = f.width, H = f.height;
    const Float4* image = intermediate.data();
    // Bounding box of the pixels that hold anything (alpha > 0: nothing is composited without opacity); output
    // pixels that map outside it stay zero.
    std::vector<long long> row_lo(static_cast<std::size_t>(H), W), row_hi(static_cast<std::size_t>(H), -1);
    workers.parallel_for(
        static_cast<std::size_t>(H),
        [&](std::size_t y, int) {
        const Float4* row = image + y * W;
        long long x = 0;
        while (x < W && !(row[x][3] > 0)) ++x;
        if (x == W) return;
        long long last = W - 1;
        while (!(row[last][3] > 0)) --last;
        row_lo[y] = x, row_hi[y] = last;
        },
        16);
    long long bx0 = W, bx1 = -1, by0 = H, by1 = -1;
    for (long long y = 0; y < H; ++y)
        if (row_hi[static_cast<std::size_t>(y)] >= 0) {
            const std::size_t row = static_cast<std::size_t>(y);
            bx0 = std::min(bx0, row_lo[row]), bx1 = std::max(bx1, row_hi[row]);
            by0 = std::min(by0, y), by1 = y;
        }
    if (bx1 < 0) {
        clear();
        return out;
    }
    // Bilinear lookups reach one pixel beyond: the open box (lo - 1, hi + 1) in intermediate coordinates.
    const float lo_x = float(bx0 - 1), hi_x = float(bx1 + 1), lo_y = float(by0 - 1), hi_y = float(by1 + 1);
    const WarpRows rows{&f, image, lo_x, hi_x, lo_y, hi_y, width * samples};
    if (samples == 1) {
        workers.parallel_for(
            static_cast<std::size_t>(height),
            [&](std::size_t row_index, int) { warp_row(rows, row_index, out.row(static_cast<int>(row_index))); }, 8);
        return out;
    }
    // Anti-aliased: each output row sums the `samples` rows of the fine frame it covers, resampled one at a time
    // into a worker's row of its own, and the blocks of `samples` pixels of each (the fine frame is never whole).
    const std::size_t fine_width = static_cast<std::size_t>(width) * samples;
    std::vector<std::vector<Float4>> fine_rows(static_cast<std::size_t>(workers.size()), std::vector<Float4>(fine_width));
    std::vector<std::vector<Float4>> sums(static_cast<std::size_t>(workers.size()), std::vector<Float4>(width));
    const Float4 mean = splat(1.0f / static_cast<float>(samples * samples));
    workers.parallel_for(static_cast<std::size_t>(height), [&](std::size_t y, int worker) {
        Float4* const fine = fine_rows[static_cast<std::size_t>(worker)].data();
        Float4* const sum = sums[static_cast<std::size_t>(worker)].data();
        std::fill_n(sum, width, Float4{0, 0, 0, 0});
        for (int j = 0; j < samples; ++j) {
            warp_row(rows, y * samples + static_cast<std::size_t>(j), reinterpret_cast<float*>(fine));
            for (int x = 0; x < width; ++x)
                for (int i = 0; i < samples; ++i) sum[x] += fine[static_cast<std::size_t>(x) * samples + i];
        }
        float* const row = out.row(static_cast<int>(y));
        for (int x = 0; x < width; ++x) {
            const Float4 v = sum[x] * mean;
            std::memcpy(row + 4 * x, &v, sizeof v);
        }
    }, 8);
    return out;
}

std::vector<float> warp_depth(const Factorization& f, const CameraView& view, const std::vector<float>& half_key,
                              int width, int height, int samples, Workers& workers) {
    std::vector<float> depth(static_cast<std::size_t>(width) * height, kNoDepth);
    if (f.width == 0 || f.height == 0) return depth;
    workers.parallel_for(static_cast<std::size_t>(height), [&](std::size_t y, int) {
        for (int x = 0; x < width; ++x) {
            double nearest = std::numeric_limits<double>::infinity();
            for (int j = 0; j < samples; ++j)
                for (int i = 0; i < samples; ++i) {
                    // The sample's intermediate point, as warp_row finds it (perspective: in front of the eye).
                    const double px = double(x) * samples + i, py = double(y) * samples + j;
                    const double w = f.warp_w(px, py);
                    if (f.perspective && (!(f.warp_valid(px, py) > 0) || !(std::fabs(w) >= 1e-300))) continue;
                    const double ux = f.scale_i * f.warp_i(px, py) / w - f.origin_x;
                    const double uy = f.scale_j * f.warp_j(px, py) / w - f.origin_y;
                    if (!(ux > -1 && uy > -1 && ux < f.width && uy < f.height)) continue;
                    // The keys of the four pixels the colour's bilinear lookup blends, blended alike over those that
                    // have one (where the lookup is half opaque, one of them has), and the point at that key on the
                    // sample's own ray.
                    const double x0 = std::floor(ux), y0 = std::floor(uy), fx = ux - x0, fy = uy - y0;
                    double weights = 0, keys = 0;
                    for (int c = 0; c < 4; ++c) {
                        const double cx = x0 + (c & 1), cy = y0 + (c >> 1);
                        const double weight = ((c & 1) ? fx : 1 - fx) * ((c >> 1) ? fy : 1 - fy);
                        if (!(cx >= 0 && cy >= 0 && cx < f.width && cy < f.height && weight > 0)) continue;
                        const float k = half_key[static_cast<std::size_t>(cy) * f.width + static_cast<std::size_t>(cx)];
                        if (k < std::numeric_limits<float>::infinity()) weights += weight, keys += weight * k;
                    }
                    if (!(weights > 0)) continue;
                    const Vec3 world = f.perm_to_world.point(f.ray_point(ux, uy, f.sign * keys / weights));  // key = sign * k
                    nearest = std::min(nearest, dot(world - view.eye, view.forward));
                }
            if (nearest < std::numeric_limits<double>::infinity())
                depth[y * static_cast<std::size_t>(width) + x] = static_cast<float>(nearest);
        }
    }, 8);
    return depth;
}

}  // namespace hsw
