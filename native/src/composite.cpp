#include "hsw/composite.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>

#include "hsw/dense_array.h"
#include "hsw/parallel.h"

namespace hsw {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();


inline float bits_to_float(std::int32_t i) {
    float f;
    std::memcpy(&f, &i, sizeof f);
    return f;
}

// log2(x) for x in (0, 1], in double precision at compile time (for the table below).
constexpr double log2_of(double x) {
    int exponent = 0;
    for (; x < 1.0; x *= 2.0) --exponent;  // x in [1, 2)
    // log2(x) = 2 / ln 2 * atanh(z), z = (x - 1) / (x + 1) in [0, 1/3): 20 odd terms reach double precision.
    const double z = (x - 1.0) / (x + 1.0), z2 = z * z;
    double sum = 0.0, power = z;
    for (int k = 1; k < 40; k += 2, power *= z2) sum += power / k;
    return exponent + sum * 2.8853900817779268;
}

// log2(1 - a) at a = n * kLogStep, n = 0 .. kLogSize + 1, for linear interpolation on [0, kLogTop]. Samples'
// opacities per unit length are mostly well under 0.9; there a lookup replaces the series' division, the longest
// step of a perspective sample's correction (compositing -5.5% at the default rate). The curve is steep near
// a = 1, so higher opacities take the series.
constexpr int kLogSize = 1024;
constexpr float kLogTop = 0.9f;
constexpr double kLogStep = double(kLogTop) / kLogSize;
constexpr std::array<float, kLogSize + 2> log2_transmittance_table() {
    std::array<float, kLogSize + 2> table{};
    for (int n = 0; n <= kLogSize + 1; ++n) table[n] = static_cast<float>(log2_of(1.0 - n * kLogStep));
    return table;
}
constexpr std::array<float, kLogSize + 2> kLog2Transmittance = log2_transmittance_table();

// log2(1 - a) for a in [0, 1): from the table for a <= kLogTop (1 - (1 - a) ** e then within 1.6e-6 of exact for
// e up to 8, against 1e-5 with the series alone), else by the series.
inline float log2_transmittance(float a) {
    if (a <= kLogTop) {
        const float x = a * float(1.0 / kLogStep);
        const int n = static_cast<int>(x);
        return kLog2Transmittance[n] + (x - float(n)) * (kLog2Transmittance[n + 1] - kLog2Transmittance[n]);
    }
    const float x = 1.0f - a;  // in [2^-24, 0.1)
    std::int32_t bits;
    std::memcpy(&bits, &x, sizeof bits);
    const float exponent = static_cast<float>(((bits >> 23) & 255) - 127);
    const float m = bits_to_float((bits & 0x007FFFFF) | 0x3F800000);  // mantissa in [1, 2)
    // log2(m) = 2 / ln 2 * atanh(z), z = (m - 1) / (m + 1) in [0, 1/3): odd series to z^9.
    const float z = (m - 1.0f) / (m + 1.0f), z2 = z * z;
    return exponent + z * (2.8853900818f + z2 * (0.9617966939f + z2 * (0.5770780164f + z2 * (0.4121985831f + z2 * 0.3205988980f))));
}

// 2^y for y in [-125, 0]: 2^n 2^f with n = round(y) and f in [-0.5, 0.5]. Adding 1.5 * 2^23 rounds y to a whole
// number held in the low bits of the sum. 2^f: degree 5 (a Chebyshev fit, relative error 2.3e-7), its terms
// paired to keep the chain short (in perspective every sample takes this path: -3% of a frame against Taylor to
// f^7).
inline float fast_exp2(float y) {
    const float shifted = y + 12582912.0f;
    const float f = y - (shifted - 12582912.0f);
    std::int32_t whole;
    std::memcpy(&whole, &shifted, sizeof whole);
    whole -= 0x4B400000;  // the bits of 1.5 * 2^23
    const float f2 = f * f;
    const float p = (1.0f + f * 0.6931471825f) + f2 * ((0.2402221113f + f * 0.0555034056f) +
                                                        f2 * (0.0096707633f + f * 0.0013395280f));
    return p * bits_to_float((whole + 127) << 23);
}

// 1 - (1 - a) ** e for a in [0, 1] and e > 0, to about 2e-6, with no libm call in the innermost loop (exact for
// e == 1).
inline float fast_opacity(float a, float e) {
    if (a >= 1.0f) return 1.0f;
    if (e == 1.0f) return a;
    const float y = e * log2_transmittance(a);  // log2 of the transmittance, <= 0
    if (y < -125.0f) return 1.0f;
    return 1.0f - fast_exp2(y);
}

// A sample whose opacity is per unit length, made to stand for `e` unit lengths.
inline Float4 corrected(Float4 sample, float e) {
    if (e == 1.0f) return sample;
    return sample * splat(fast_opacity(sample[3], e) / sample[3]);
}

// The factor (1 - (1 - a) ** e) / a that corrects a premultiplied sample of opacity a, tabulated for one e
// (orthographic cameras have one per render); high opacities, where the curve is steep for e < 1, are
// computed exactly.
class OpacityTable {
public:
    explicit OpacityTable(float e) : e_(e) {
        for (int n = 0; n <= kSize; ++n) {
            float a = float(n) / kSize;
            factor_[n] = n == 0 ? e : fast_opacity(a, e) / a;
        }
    }
    // Exactly 1 for e == 1 (every entry is, and fast_opacity(a, 1) is a), with no test for it.
    float factor(float a) const {
        if (a > 0.99f) return fast_opacity(a, e_) / a;
        const float x = a * kSize;
        const int n = static_cast<int>(x);
        return factor_[n] + (x - float(n)) * (factor_[n + 1] - factor_[n]);
    }

private:
    static constexpr int kSize = 1024;
    float e_;
    std::array<float, kSize + 1> factor_;
};

// Composites the part [a, b] of a sample that stands for `step` keys (`e` unit lengths), clipped to [lo, hi].
inline void volume_piece(Float4& acc, Float4 sample, float a, float b, float lo, float hi, float step, float e) {
    float length = (std::min(b, hi) - std::max(a, lo)) / step;
    if (!(length > 0)) return;
    composite_over(acc, corrected(sample, length >= 1.0f ? e : e * length));
}

inline void fragment_over(Float4& acc, const ZNode& n) {
    Float4 colour;  // premultiplied
    std::memcpy(&colour, &n.r, sizeof colour);
    composite_over(acc, colour);
}

struct Interval {
    int lo, hi;
};

// One voxel row as the compositor reads it. Early ray termination leaves most voxels of a row unseen, so
// nothing is decoded up front: a cursor walks the row's runs as columns increase along a scanline, and each
// voxel is lit on first use. Column c is voxel i = c - 1 (one column of padding on each side).
class RowCache {
public:
    void resize(std::size_t columns) {
        value_.assign(columns, Float4{0, 0, 0, 0});
        stamp_.assign(columns, 0);
    }
    void load(const RleVolume& rle, std::size_t row, const VoxelShading& shading) {
        const std::size_t first = rle.row_span_begin[row];
        spans_ = rle.spans.data() + first;
        span_count_ = rle.row_span_begin[row + 1] - first;
        voxels_ = rle.voxels.data() + rle.row_voxel_begin[row];
        shading_ = &shading;
        ++now_;  // forget what was lit for the previous row
        rewind();
        // The row is read from here on, left to right: ask for all of it at once rather than line by line.
        const char* begin = reinterpret_cast<const char*>(voxels_);
        const char* end = reinterpret_cast<const char*>(rle.voxels.data() + rle.row_voxel_begin[row + 1]);
        for (const char* line = begin; line < end; line += 64) __builtin_prefetch(line);
    }
    // Voxels are read by column, and the column must not decrease between rewinds (one scanline reads left to
    // right).
    void rewind() {
        cursor_ = 0, cursor_voxel_ = 0;
        enter_run();
    }
    // The lit voxel at column c, zero where transparent.
    Float4 voxel(std::size_t c) {
        const long long i = static_cast<long long>(c) - 1;
        while (run_end_ <= i) {
            cursor_voxel_ += spans_[cursor_++].length;
            enter_run();
        }
        return i >= run_start_ ? lit(c, static_cast<std::size_t>(i - run_start_)) : Float4{0, 0, 0, 0};
    }
    // A bilinear sample's two taps, the voxels at columns c and c + 1.
    void taps(std::size_t c, Float4& left, Float4& right) {
        left = voxel(c);
        right = voxel(c + 1);
    }

private:
    // The bounds of the run at the cursor, kept at hand for the taps; past the row's last run, beyond any column.
    void enter_run() {
        if (cursor_ < span_count_) {
            run_start_ = spans_[cursor_].start, run_end_ = run_start_ + spans_[cursor_].length;
        } else {
            run_start_ = run_end_ = std::numeric_limits<long long>::max();
        }
    }
    Float4 lit(std::size_t c, std::size_t index_in_run) {
        if (stamp_[c] != now_) {
            value_[c] = shading_->shade(voxels_[cursor_voxel_ + index_in_run]);
            stamp_[c] = now_;
        }
        return value_[c];
    }

    std::vector<Float4> value_;
    std::vector<std::uint32_t> stamp_;  // value_[c] is valid when stamp_[c] == now_
    std::uint32_t now_ = 0;
    const RleSpan* spans_ = nullptr;
    std::size_t span_count_ = 0, cursor_ = 0, cursor_voxel_ = 0;
    long long run_start_ = 0, run_end_ = 0;
    const ClassifiedVoxel* voxels_ = nullptr;
    const VoxelShading* shading_ = nullptr;
};

// Per worker; cache-line aligned because the cursors and interval lists change in the innermost loops.
struct alignas(64) Scratch {
    RowCache rows[2], zero;
    long long tag[2] = {-1, -1};
    std::vector<Interval> a, merged, other;
};

class Compositor {
public:
    Compositor(const CompositeInput& in, CompositeBuffers& st)
        : in_(in), f_(*in.factor), st_(st), max_opacity_(in.max_ray_opacity), samples_(in.depth_samples),
          step_(1.0f / static_cast<float>(in.depth_samples)) {
        if (in.clip && !in.clip->empty()) clip_ = in.clip;
        exponent_ = static_cast<float>(f_.length_per_k({0, 0, 0}) / (in.unit_length * in.depth_samples));
        table_ = std::make_unique<OpacityTable>(exponent_);
        if (in.rle) {
            const double first = f_.key(0.0), last = f_.key(double(in.rle->nk - 1));
            key_lo_ = static_cast<float>(std::min(first, last)), key_hi_ = static_cast<float>(std::max(first, last));
        }
    }

    void block(int y_begin, int y_end, Scratch& s) {
        if (in_.rle) {
            if (clip_ || in_.zlists)
                slices<true>(y_begin, y_end, s);
            else
                slices<false>(y_begin, y_end, s);
        }
        if (in_.zlists) remaining_fragments(y_begin, y_end);
    }

private:
    const CompositeInput& in_;
    const Factorization& f_;
    CompositeBuffers& st_;
    const KeyIntervals* clip_ = nullptr;
    float exponent_ = 1;  // orthographic: unit lengths one sample stands for
    std::unique_ptr<OpacityTable> table_;
    const float max_opacity_;
    const int samples_;    // per slice spacing along the ray
    const float step_;     // key units per sample
    float key_lo_ = 0, key_hi_ = 0;  // the volume's extent in keys

    // One scanline of one slice, as the scanline kernels read it.
    struct Scanline {
        int y;
        std::size_t n;         // the slice's place in compositing order
        const SliceMap* m;
        bool here;             // the slice has voxel rows under the scanline (else only the previous one has)
        RowCache *row0, *row1;
        Float4 w0, w1;         // the weights of the two rows
        const std::vector<Interval>* intervals;  // the pixels the voxels reach
        float key;
        // Per pixel of the row, where it holds fragments (else null): the next fragment to composite and its key
        // (+inf: none), checked first on the fast path (the zlist-buffer's heads, advanced in place).
        NodeIndex* cursor;
        float* next_key;
    };

    // The row's fragment state (see Scanline), or nulls where the row holds no fragment.
    void fragments_of_row(int y, NodeIndex*& cursor, float*& next_key) const {
        const bool any = in_.zlists && in_.zlists->row_first_key(y) < kInf;
        cursor = any ? in_.zlists->consumed_heads(y) : nullptr;
        next_key = any ? in_.zlists->consumed_head_keys(y) : nullptr;
    }

    RowCache* decode(long long row, Scratch& s, int slot) {
        if (row < 0) return &s.zero;
        if (s.tag[slot] != row) {
            s.rows[slot].load(*in_.rle, static_cast<std::size_t>(row), *in_.shading);
            s.tag[slot] = row;
        }
        return &s.rows[slot];
    }

    // Rows j0 and j0 + 1, reusing what the previous scanline decoded.
    void rows_for(long long r0, long long r1, Scratch& s, RowCache*& p0, RowCache*& p1) {
        if (r0 >= 0 && s.tag[1] == r0 && s.tag[0] != r0) {
            std::swap(s.rows[0], s.rows[1]);
            std::swap(s.tag[0], s.tag[1]);
        }
        p0 = decode(r0, s, 0);
        p1 = decode(r1, s, 1);
        p0->rewind();
        p1->rewind();
    }

    // Intermediate pixels of a scanline that rows r and r + 1 reach (r: the upper row; -1: none).
    void reach_intervals(long long row, const SliceMap& m, std::vector<Interval>& out) const {
        out.clear();
        if (row < 0) return;
        const RleVolume& rle = *in_.rle;
        for (std::size_t n = rle.row_reach_begin[row]; n < rle.row_reach_begin[row + 1]; ++n) {
            const RleReach r = rle.reach[n];
            const double lo = m.a_i * double(r.lo) + m.c_i, hi = m.a_i * double(r.hi) + m.c_i;
            const int x0 = clamped_int(std::floor(lo) + 1, 0, f_.width);
            const int x1 = clamped_int(std::ceil(hi) - 1, -1, f_.width - 1);
            if (x0 <= x1) out.push_back({x0, x1});
        }
    }

    static void merge(const std::vector<Interval>& a, const std::vector<Interval>& b, std::vector<Interval>& out) {
        out.clear();
        std::size_t i = 0, j = 0;
        while (i < a.size() || j < b.size()) {
            Interval next = (j == b.size() || (i < a.size() && a[i].lo <= b[j].lo)) ? a[i++] : b[j++];
            if (!out.empty() && next.lo <= out.back().hi + 1)
                out.back().hi = std::max(out.back().hi, next.hi);
            else
                out.push_back(next);
        }
    }

    bool slice_usable(std::size_t k) const {
        const RleVolume& rle = *in_.rle;
        if (f_.depth_from_eye(double(k)) <= 1e-6) return false;  // at or behind the eye
        std::size_t first_row = rle.row(0, k);
        return rle.row_span_begin[first_row] != rle.row_span_begin[first_row + rle.nj];
    }

    // Rows j0, j0 + 1 of slice k under scanline y (-1: none), and the bilinear weight between them; false
    // where the scanline lies outside the volume box.
    bool slice_rows(std::size_t k, const SliceMap& m, int y, long long& r0, long long& r1, float& wj) const {
        const RleVolume& rle = *in_.rle;
        double jf = (y - m.c_j) / m.a_j;
        const long long nj = static_cast<long long>(rle.nj);
        if (!(jf >= 0.0 && jf <= double(nj - 1))) return false;  // outside the box the volume is empty
        long long j0 = static_cast<long long>(std::floor(jf));
        wj = static_cast<float>(jf - double(j0));
        r0 = j0 >= 0 ? static_cast<long long>(rle.row(static_cast<std::size_t>(j0), k)) : -1;
        r1 = j0 + 1 < nj ? static_cast<long long>(rle.row(static_cast<std::size_t>(j0 + 1), k)) : -1;
        return true;
    }

    template <bool Split>
    void slices(int y_begin, int y_end, Scratch& s) {
        const RleVolume& rle = *in_.rle;
        auto order = [&](std::size_t n) { return f_.sign > 0 ? n : rle.nk - 1 - n; };
        for (std::size_t n = 0; n < rle.nk; ++n) {
            const std::size_t k = order(n);
            const bool current = slice_usable(k);
            // With depth samples, the stretch from the previous slice to this one needs the previous slice too.
            const bool previous = samples_ > 1 && n > 0 && slice_usable(order(n - 1));
            if (!current && !previous) continue;
            const SliceMap m = f_.slice_map(double(k));
            const SliceMap mp = previous ? f_.slice_map(double(order(n - 1))) : m;
            const float key = static_cast<float>(f_.key(double(k)));
            int ya = y_end, yb = y_begin - 1;
            for (const SliceMap* sm : {current ? &m : nullptr, previous ? &mp : nullptr}) {
                if (!sm) continue;
                ya = std::min(ya, clamped_int(std::floor(sm->c_j - sm->a_j) + 1, y_begin, y_end));
                yb = std::max(yb, clamped_int(std::ceil(sm->a_j * double(rle.nj) + sm->c_j) - 1, y_begin - 1, y_end - 1));
            }
            for (int y = ya; y <= yb; ++y) {
                int* const skip = st_.skip_row(y);
                long long r0 = -1, r1 = -1, q0 = -1, q1 = -1;
                float wj = 0, unused;
                const bool here = current && slice_rows(k, m, y, r0, r1, wj);
                reach_intervals(here ? r0 : -1, m, s.merged);
                if (previous && slice_rows(order(n - 1), mp, y, q0, q1, unused)) {
                    reach_intervals(q0, mp, s.other);
                    s.a.swap(s.merged);
                    merge(s.a, s.other, s.merged);
                }
                // Nothing to do where every pixel the voxels reach is already opaque (early ray termination):
                // skip the decoding too.
                bool open = false;
                for (const Interval& iv : s.merged)
                    if (st_.find(skip, iv.lo) <= iv.hi) {
                        open = true;
                        break;
                    }
                if (!open) continue;
                Scanline line{y, n, &m, here, nullptr, nullptr, splat(1.0f - wj), splat(wj), &s.merged, key,
                              nullptr, nullptr};
                fragments_of_row(y, line.cursor, line.next_key);
                rows_for(here ? r0 : -1, here ? r1 : -1, s, line.row0, line.row1);
                // A row whose fragments all lie beyond this slice's samples, and no clipping: composited as if
                // there were no fragments (every sample of slice k ends at or before key + 0.5, and the keys
                // along a list only grow), so that its samples need no test.
                if (Split && !clip_ && !(in_.zlists->row_first_key(y) < key + 0.5f))
                    scanline<false>(line);
                else
                    scanline<Split>(line);
                if (!st_.half_key.empty()) record_depth(y, s.merged, key);
            }
        }
    }

    // The pixels of scanline y that the slice at `key` has just made at least kDepthOpacity opaque: their depth is
    // placed where, absorbing evenly over the keys the slice's samples stand for (half a spacing either side of
    // it; with depth samples, from the previous slice on), the opacity reached it. Pixels a fragment made so have
    // its key already (split_sample).
    void record_depth(int y, const std::vector<Interval>& reached, float key) {
        const std::size_t row_start = static_cast<std::size_t>(y) * f_.width;
        const Float4* const image_row = &st_.image[row_start];
        float* const half_key = &st_.half_key[row_start];
        float* const before = &st_.depth_opacity[row_start];
        const float first = samples_ > 1 ? key - 1.0f + 0.5f * step_ : key - 0.5f;  // the keys sampled: [first, first + 1]
        for (const Interval& iv : reached)
            for (int x = iv.lo; x <= iv.hi; ++x) {
                const float a0 = before[x], a1 = image_row[x][3];
                before[x] = a1;
                if (!(a1 >= kDepthOpacity) || half_key[x] < kInf) continue;
                // Transmittance falls from 1 - a0 to 1 - a1 geometrically across the keys: where it is 1/2.
                const float t = a0 < a1 && a1 < 1.0f ? std::log((1.0f - kDepthOpacity) / (1.0f - a0)) /
                                                           std::log((1.0f - a1) / (1.0f - a0))
                                                     : 0.5f;
                half_key[x] = first + std::clamp(t, 0.0f, 1.0f);
            }
    }

    // Composites one scanline of one slice, splitting samples at fragments and clipping bounds (Split) or not.
    template <bool Split>
    void scanline(const Scanline& line) {
        if (samples_ == 1 && st_.exponent.empty() && line.m->a_i == 1.0 && line.here && line.key - 0.5f >= key_lo_ &&
            line.key + 0.5f <= key_hi_)
            unit_scale_scanline<Split>(line);
        else
            magnified_scanline<Split>(line);
    }

    // The general case: magnified slices, depth samples between slices, perspective, partial slices at the
    // volume's ends. Magnified slices put many pixels between the same two voxels: their rows are blended once
    // per voxel.
    template <bool Split>
    void magnified_scanline(const Scanline& line) {
        const SliceMap& m = *line.m;
        const double inv_ai = 1.0 / m.a_i;
        const long long ni = static_cast<long long>(in_.rle->ni);
        const float key = line.key;
        const bool whole_slice = key - 0.5f >= key_lo_ && key + 0.5f <= key_hi_;
        const std::size_t row_start = static_cast<std::size_t>(line.y) * f_.width;
        Float4* const image_row = &st_.image[row_start];
        int* const skip = st_.skip_row(line.y);
        long long cached_i0 = -2;
        Float4 left{0, 0, 0, 0}, right{0, 0, 0, 0};
        for (const Interval& iv : *line.intervals) {
            for (int x = st_.find(skip, iv.lo); x <= iv.hi; x = st_.find(skip, x + 1)) {
                Float4 sample{0, 0, 0, 0};
                double fi = (x - m.c_i) * inv_ai;
                long long i0 = static_cast<long long>(std::floor(fi));
                if (line.here && fi >= 0.0 && fi <= double(ni - 1)) {
                    if (i0 != cached_i0) {
                        const std::size_t c = static_cast<std::size_t>(i0 + 1);
                        Float4 a0, a1, b0, b1;
                        line.row0->taps(c, a0, a1);
                        line.row1->taps(c, b0, b1);
                        left = line.w0 * a0 + line.w1 * b0, right = line.w0 * a1 + line.w1 * b1;
                        cached_i0 = i0;
                    }
                    const Float4 wi = splat(static_cast<float>(fi - double(i0)));
                    sample = left + wi * (right - left);
                }
                const std::size_t p = row_start + static_cast<std::size_t>(x);
                Float4& acc = image_row[x];
                if (samples_ > 1) {
                    // Between the previous slice and this one: interpolate the two along the ray.
                    const std::size_t n = line.n;
                    const Float4 before = st_.last_slice[p] == n - 1 && n > 0 ? st_.last_sample[p] : Float4{0, 0, 0, 0};
                    st_.last_sample[p] = sample;
                    st_.last_slice[p] = n;
                    for (int q = 1; q < samples_ && acc[3] < max_opacity_; ++q) {
                        const float t = q * step_;
                        composite_sample<Split>(acc, before + (sample - before) * splat(t), key - 1.0f + t, step_,
                                                key_lo_, key_hi_, line, x, p, max_opacity_);
                    }
                }
                if (whole_slice && samples_ == 1) {
                    // The usual sample: the slice's whole unit segment, so no segment bounds to work out.
                    if (!(sample[3] > 0)) continue;
                    const bool plain = !Split || ((!line.next_key || line.next_key[x] >= key + 0.5f) &&
                                                  (!clip_ || (clip_->lo[p] <= key - 0.5f && clip_->hi[p] >= key + 0.5f)));
                    if (plain)
                        composite_over(acc, st_.exponent.empty() ? sample * splat(table_->factor(sample[3]))
                                                                 : corrected(sample, st_.exponent[p]));
                    else
                        composite_sample<Split>(acc, sample, key, step_, key_lo_, key_hi_, line, x, p, max_opacity_);
                } else if (acc[3] < max_opacity_) {
                    composite_sample<Split>(acc, sample, key, step_, key_lo_, key_hi_, line, x, p, max_opacity_);
                }
                if (acc[3] >= max_opacity_) st_.mark_opaque(skip, x);
            }
        }
    }

    // The common case of classic shear-warp (one intermediate pixel per voxel, orthographic, a whole slice):
    // every pixel of the scanline has the same bilinear weights and the voxel under pixel x is x + offset.
    template <bool Split>
    void unit_scale_scanline(const Scanline& line) {
        const SliceMap& m = *line.m;
        RowCache& row0 = *line.row0;
        RowCache& row1 = *line.row1;
        const Float4 w0 = line.w0, w1 = line.w1;
        const float max_opacity = max_opacity_;
        const float s0 = line.key - 0.5f, s1 = line.key + 0.5f;
        const std::size_t row_start = static_cast<std::size_t>(line.y) * f_.width;
        Float4* const image_row = &st_.image[row_start];
        int* const skip = st_.skip_row(line.y);
        const double shift = std::floor(-m.c_i);
        const long long offset = static_cast<long long>(shift);  // voxel i0 = x + offset
        const float wi = static_cast<float>(-m.c_i - shift);
        const Float4 u0 = splat(1.0f - wi), u1 = splat(wi);
        // Samples lie in the box where 0 <= x + offset + wi <= ni - 1.
        const long long ni = static_cast<long long>(in_.rle->ni);
        const long long x_first = -offset, x_last = ni - 1 - offset - (wi > 0 ? 1 : 0);
        const Float4 c00 = w0 * u0, c01 = w0 * u1, c10 = w1 * u0, c11 = w1 * u1;
        const OpacityTable& table = *table_;
        // What the split test reads, at hand for every sample: the row's next keys (none without props) and clip.
        const float* const next_key = line.next_key;
        const KeyIntervals* const clip = clip_;
        for (const Interval& iv : *line.intervals) {
            const int lo = static_cast<int>(std::max<long long>(iv.lo, x_first));
            const int hi = static_cast<int>(std::min<long long>(iv.hi, x_last));
            // Pixel x's right-hand taps are pixel x + 1's left-hand ones: carried over while x steps by one.
            int carried = lo - 2;
            Float4 a0{}, a1{}, b0{}, b1{};
            for (int x = st_.find(skip, lo); x <= hi; x = st_.find(skip, x + 1)) {
                const std::size_t c = static_cast<std::size_t>(x + offset + 1);
                if (x == carried + 1) {
                    a0 = a1, b0 = b1;
                } else {
                    a0 = row0.voxel(c), b0 = row1.voxel(c);
                }
                a1 = row0.voxel(c + 1), b1 = row1.voxel(c + 1);
                carried = x;
                const Float4 sample = c00 * a0 + c01 * a1 + c10 * b0 + c11 * b1;
                if (!(sample[3] > 0)) continue;
                Float4& acc = image_row[x];
                if constexpr (Split) {
                    // Pixels whose segment holds a fragment or a clipping boundary take the general path.
                    const std::size_t p = row_start + static_cast<std::size_t>(x);
                    const bool fragment = next_key && next_key[x] < s1;
                    const bool clipped = clip && (clip->lo[p] > s0 || clip->hi[p] < s1);
                    if (fragment || clipped) {
                        split_sample(acc, sample, s0, s1, 1.0f, exponent_, line, x, p, max_opacity);
                        if (acc[3] >= max_opacity) st_.mark_opaque(skip, x);
                        continue;
                    }
                }
                composite_over(acc, sample * splat(table.factor(sample[3])));
                if (acc[3] >= max_opacity) st_.mark_opaque(skip, x);
            }
        }
    }

    // One sample standing for keys [centre - step / 2, centre + step / 2] within the volume's [lo, hi].
    template <bool Split>
    void composite_sample(Float4& acc, Float4 sample, float centre, float step, float lo, float hi,
                          const Scanline& line, int x, std::size_t p, float max_opacity) {
        const bool per_pixel = !st_.exponent.empty();
        const float e = per_pixel ? st_.exponent[p] : exponent_;
        if (!(sample[3] > 0)) return;
        const float a = std::max(centre - 0.5f * step, lo), b = std::min(centre + 0.5f * step, hi);
        if (!(b > a)) return;
        const bool full = b - a >= step;
        if constexpr (Split) {
            const bool fragment_inside = line.next_key && line.next_key[x] < b;
            if (full && !fragment_inside && !clip_)
                composite_over(acc, per_pixel ? corrected(sample, e) : sample * splat(table_->factor(sample[3])));
            else
                split_sample(acc, sample, a, b, step, e, line, x, p, max_opacity);
        } else {
            if (full)
                composite_over(acc, per_pixel ? corrected(sample, e) : sample * splat(table_->factor(sample[3])));
            else
                volume_piece(acc, sample, a, b, -kInf, kInf, step, e);
        }
    }

    // A sample whose segment [s0, s1] holds fragments or a clipping boundary: composite the pieces in order.
    // Pixel x of the scanline, p of the image.
    void split_sample(Float4& acc, Float4 sample, float s0, float s1, float step, float e, const Scanline& line, int x,
                      std::size_t p, float max_opacity) {
        const float lo = clip_ ? clip_->lo[p] : -kInf, hi = clip_ ? clip_->hi[p] : kInf;
        float start = s0;
        while (line.next_key && line.next_key[x] < s1) {
            const ZNode& node = in_.zlists->node(line.cursor[x]);
            if (node.key > start) {
                volume_piece(acc, sample, start, node.key, lo, hi, step, e);
                start = node.key;
            }
            fragment_over(acc, node);
            if (!st_.half_key.empty() && acc[3] >= kDepthOpacity && !(st_.half_key[p] < kInf)) st_.half_key[p] = node.key;
            line.cursor[x] = node.next;
            line.next_key[x] = node.next != kNoNode ? in_.zlists->node(node.next).key : kInf;
            if (acc[3] >= max_opacity) return;
        }
        volume_piece(acc, sample, start, s1, lo, hi, step, e);
    }

    // Fragments behind the last volume sample of their pixel (or in pixels the volume never reached); with depth,
    // their keys where they make a pixel half opaque (a loop of its own: the pass runs for every prop).
    void remaining_fragments(int y_begin, int y_end) {
        if (st_.half_key.empty())
            remaining_fragments<false>(y_begin, y_end);
        else
            remaining_fragments<true>(y_begin, y_end);
    }

    template <bool Depth>
    void remaining_fragments(int y_begin, int y_end) {
        const float max_opacity = max_opacity_;
        const int width = f_.width;
        for (int y = y_begin; y < y_end; ++y) {
            if (!(in_.zlists->row_first_key(y) < kInf)) continue;  // a row without fragments
            const std::size_t row_start = static_cast<std::size_t>(y) * width;
            const ZNodeArena& arena = in_.zlists->row_arena(y);
            const NodeIndex* const cursor = in_.zlists->consumed_heads(y);
            Float4* const image_row = &st_.image[row_start];
            const auto [x_begin, x_end] = in_.zlists->row_pixels(y);
            float* const half_key = Depth ? &st_.half_key[row_start] : nullptr;
            for (int x = x_begin; x < x_end; ++x) {
                NodeIndex n = cursor[x];
                if (n == kNoNode) continue;
                Float4 acc = image_row[x];  // in a register while the list is walked
                for (; n != kNoNode && acc[3] < max_opacity; n = arena.at(n).next) {
                    fragment_over(acc, arena.at(n));
                    if (Depth && acc[3] >= kDepthOpacity && !(half_key[x] < kInf)) half_key[x] = arena.at(n).key;
                }
                image_row[x] = acc;
            }
        }
    }
};

// A block of scanlines through every slice, with all the compositor's kernels inlined into it (flatten), so that
// the build the CPU picks (HSW_CPU_CLONES) covers them.
HSW_CPU_CLONES __attribute__((flatten)) void composite_block(Compositor& compositor, int y_begin, int y_end,
                                                             Scratch& scratch) {
    compositor.block(y_begin, y_end, scratch);
}

}  // namespace

const std::vector<Float4>& composite(const CompositeInput& in, Workers& workers, CompositeBuffers& st) {
    const Factorization& f = *in.factor;
    st.width = f.width;
    const std::size_t pixels = static_cast<std::size_t>(f.width) * f.height;
    hold_at_least(st.image, pixels);  // both are set up row by row below
    // Buffers may come from an earlier render: what this one does not use must be empty (paths test for it).
    st.exponent.clear(), st.last_sample.clear(), st.last_slice.clear(), st.half_key.clear(), st.depth_opacity.clear();
    if (pixels == 0) return st.image;
    if (in.rle) hold_at_least(st.skip, static_cast<std::size_t>(f.width + 1) * f.height);
    // Per-pixel state, row by row in parallel: a hybrid frame's intermediate image is the output's size.
    workers.parallel_for(static_cast<std::size_t>(f.height), [&](std::size_t y, int) {
        const std::size_t row = y * static_cast<std::size_t>(f.width);
        std::fill_n(st.image.begin() + static_cast<std::ptrdiff_t>(row), f.width, Float4{0, 0, 0, 0});
        const int width = f.width;  // a local: the stores below could alias f.width for the compiler
        if (in.rle) {
            int* const skip = st.skip_row(static_cast<int>(y));
            for (int x = 0; x <= width; ++x) skip[x] = x;
        }
    }, 8);
    if (in.rle && f.perspective) {
        st.exponent.resize(pixels);
        const double per_sample = 1.0 / (in.unit_length * in.depth_samples);
        workers.parallel_for(static_cast<std::size_t>(f.height), [&](std::size_t y, int) {
            // Rays of a row cross the plane k_ref on a line, so their world step per k is affine in x.
            const Vec3 start = f.world_per_k(f.ray_point(0, double(y), f.k_ref));
            const Vec3 step = f.world_per_k(f.ray_point(1, double(y), f.k_ref)) - start;
            for (int x = 0; x < f.width; ++x)
                st.exponent[y * f.width + x] = static_cast<float>(length(start + step * double(x)) * per_sample);
        });
    }
    if (in.depth) st.half_key.assign(pixels, kInf), st.depth_opacity.assign(pixels, 0.0f);
    if (in.rle && in.depth_samples > 1) {
        st.last_sample.resize(pixels);
        st.last_slice.assign(pixels, static_cast<std::size_t>(-1));
    }
    Compositor compositor(in, st);
    const std::size_t ni = in.rle ? in.rle->ni : 0;
    std::vector<Scratch> scratch(static_cast<std::size_t>(workers.size()));
    for (Scratch& s : scratch)
        for (RowCache* row : {&s.rows[0], &s.rows[1], &s.zero}) row->resize(ni + 2);
    // Each block of scanlines runs through every slice; within a slice it reads consecutive voxel rows, one
    // stretch of memory per block and slice. Tall blocks make those stretches long (streamed, not waited for:
    // 4-row blocks were 1.3x slower on a 256x256x168 head); with several threads, eight blocks each keep them
    // balanced (a head's middle rows cost far more than its top and bottom).
    // Blocks do not change the image: every pixel is composited on its own.
    const int block_rows = workers.size() == 1 ? 64 : std::clamp(f.height / (8 * workers.size()), 8, 64);
    const std::size_t blocks = (static_cast<std::size_t>(f.height) + block_rows - 1) / block_rows;
    workers.parallel_for(blocks, [&](std::size_t b, int worker) {
        int y0 = static_cast<int>(b) * block_rows;
        composite_block(compositor, y0, std::min(f.height, y0 + block_rows), scratch[static_cast<std::size_t>(worker)]);
    });
    return st.image;
}

}  // namespace hsw
