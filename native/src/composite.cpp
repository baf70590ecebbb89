#include "hsw/composite.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>

#include "hsw/parallel.h"

namespace hsw {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr int kBlockRows = 8;

struct PixelState {
    std::vector<Float4> image;
    std::vector<int> skip;  // per row (width + 1 entries): next pixel that may still be non-opaque
    std::vector<const ZNode*> cursor;  // next fragment to composite
    std::vector<float> next_key;       // its key (+inf: none), checked first on the fast path
    std::vector<float> exponent;       // perspective: unit lengths one sample stands for, per pixel
    std::vector<Float4> last_sample;   // depth samples: the pixel's sample of the slice last composited...
    std::vector<std::size_t> last_slice;  // ...and that slice's position in compositing order
    int width = 0;

    int find(int row, int x) {
        int* s = &skip[static_cast<std::size_t>(row) * (width + 1)];
        while (s[x] != x) {
            s[x] = s[s[x]];
            x = s[x];
        }
        return x;
    }
    void mark_opaque(int row, int x) { skip[static_cast<std::size_t>(row) * (width + 1) + x] = x + 1; }
};

inline float bits_to_float(std::int32_t i) {
    float f;
    std::memcpy(&f, &i, sizeof f);
    return f;
}

// 1 - (1 - a) ** e for a in [0, 1] and e > 0, to about 2e-6, with polynomial log2 and exp2 (no libm call in
// the innermost loop; exact for e == 1).
inline float fast_opacity(float a, float e) {
    if (a >= 1.0f) return 1.0f;
    if (e == 1.0f) return a;
    const float x = 1.0f - a;  // in [2^-24, 1]
    std::int32_t bits;
    std::memcpy(&bits, &x, sizeof bits);
    const float exponent = static_cast<float>(((bits >> 23) & 255) - 127);
    const float m = bits_to_float((bits & 0x007FFFFF) | 0x3F800000);  // mantissa in [1, 2)
    // log2(m) = 2 / ln 2 * atanh(z), z = (m - 1) / (m + 1) in [0, 1/3): odd series to z^9.
    const float z = (m - 1.0f) / (m + 1.0f), z2 = z * z;
    const float log2m = z * (2.8853900818f + z2 * (0.9617966939f + z2 * (0.5770780164f + z2 * (0.4121985831f + z2 * 0.3205988980f))));
    const float y = e * (exponent + log2m);  // log2 of the transmittance, <= 0
    if (y < -125.0f) return 1.0f;
    const float whole = std::floor(y), f = y - whole;
    // 2^f on [0, 1): Taylor series to f^7.
    const float p = 1.0f + f * (0.6931471806f + f * (0.2402265070f + f * (0.0555041087f + f * (0.0096181291f +
                        f * (0.0013333558f + f * (0.0001540353f + f * 0.0000152527f))))));
    return 1.0f - p * bits_to_float((static_cast<std::int32_t>(whole) + 127) << 23);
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
    float factor(float a) const {
        if (e_ == 1.0f) return 1.0f;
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

inline void fragment_over(Float4& acc, const ZNode& n) { composite_over(acc, Float4{n.r * n.a, n.g * n.a, n.b * n.a, n.a}); }

struct Interval {
    int lo, hi;
};

struct Scratch {
    std::vector<Float4> rows[2], zero;
    long long tag[2] = {-1, -1};
    std::size_t written[2][2] = {{0, 0}, {0, 0}};  // [begin, end) of each row buffer that holds voxels
    std::vector<Interval> a, b, merged, other;
};

class Compositor {
public:
    Compositor(const CompositeInput& in, PixelState& st) : in_(in), f_(*in.factor), st_(st) {
        if (in.clip && !in.clip->empty()) clip_ = in.clip;
        exponent_ = static_cast<float>(f_.length_per_k({0, 0, 0}) / (in.unit_length * in.depth_samples));
        table_ = std::make_unique<OpacityTable>(exponent_);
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
    PixelState& st_;
    const KeyIntervals* clip_ = nullptr;
    float exponent_ = 1;  // orthographic: unit lengths one sample stands for
    std::unique_ptr<OpacityTable> table_;

    const Float4* decode(long long row, Scratch& s, int slot) {
        const RleVolume& rle = *in_.rle;
        if (row < 0) return s.zero.data();
        if (s.tag[slot] == row) return s.rows[slot].data();
        Float4* buf = s.rows[slot].data();
        // Only what the previous row wrote needs clearing; spans and the gaps between them are then written.
        std::size_t* written = s.written[slot];
        std::memset(static_cast<void*>(buf + written[0]), 0, sizeof(Float4) * (written[1] - written[0]));
        const std::size_t first = rle.row_span_begin[row], last = rle.row_span_begin[row + 1];
        written[0] = written[1] = 0;
        if (first < last) {
            written[0] = 1 + rle.spans[first].start;
            written[1] = 1 + rle.spans[last - 1].start + rle.spans[last - 1].length;
        }
        std::size_t voxel = rle.row_voxel_begin[row];
        const VoxelShading& shading = *in_.shading;
        for (std::size_t n = first; n < last; ++n) {
            const RleSpan span = rle.spans[n];
            Float4* out = buf + 1 + span.start;
            for (std::uint32_t t = 0; t < span.length; ++t) out[t] = shading.shade(rle.voxels[voxel + t]);
            voxel += span.length;
            if (n + 1 < last) {  // the gap up to the next span
                Float4* gap_end = buf + 1 + rle.spans[n + 1].start;
                std::fill(out + span.length, gap_end, Float4{0, 0, 0, 0});
            }
        }
        s.tag[slot] = row;
        return buf;
    }

    // Rows j0 and j0 + 1, reusing what the previous scanline decoded.
    void rows_for(long long r0, long long r1, Scratch& s, const Float4*& p0, const Float4*& p1) {
        if (r0 >= 0 && s.tag[1] == r0 && s.tag[0] != r0) {
            std::swap(s.rows[0], s.rows[1]);
            std::swap(s.tag[0], s.tag[1]);
            std::swap(s.written[0], s.written[1]);
        }
        p0 = decode(r0, s, 0);
        p1 = decode(r1, s, 1);
    }

    void intervals(long long row, const SliceMap& m, std::vector<Interval>& out) const {
        out.clear();
        if (row < 0) return;
        const RleVolume& rle = *in_.rle;
        for (std::size_t n = rle.row_span_begin[row]; n < rle.row_span_begin[row + 1]; ++n) {
            const RleSpan span = rle.spans[n];
            // Voxels [start, end) reach samples at i in (start - 1, end).
            double lo = m.a_i * (double(span.start) - 1.0) + m.c_i, hi = m.a_i * double(span.start + span.length) + m.c_i;
            int x0 = std::max(0, static_cast<int>(std::floor(lo)) + 1);
            int x1 = std::min(f_.width - 1, static_cast<int>(std::ceil(hi)) - 1);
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
        const float key_lo = static_cast<float>(std::min(f_.key(0.0), f_.key(double(rle.nk - 1))));
        const float key_hi = static_cast<float>(std::max(f_.key(0.0), f_.key(double(rle.nk - 1))));
        const float max_opacity = in_.max_ray_opacity;
        const int samples = in_.depth_samples;
        const float step = 1.0f / static_cast<float>(samples);  // key units per sample
        const int W = f_.width;
        auto order = [&](std::size_t n) { return f_.sign > 0 ? n : rle.nk - 1 - n; };
        for (std::size_t n = 0; n < rle.nk; ++n) {
            const std::size_t k = order(n);
            const bool current = slice_usable(k);
            // With depth samples, the stretch from the previous slice to this one needs the previous slice too.
            const bool previous = samples > 1 && n > 0 && slice_usable(order(n - 1));
            if (!current && !previous) continue;
            const SliceMap m = f_.slice_map(double(k));
            const SliceMap mp = previous ? f_.slice_map(double(order(n - 1))) : m;
            const double inv_ai = 1.0 / m.a_i;
            const float key = static_cast<float>(f_.key(double(k)));
            int ya = y_end, yb = y_begin - 1;
            for (const SliceMap* sm : {current ? &m : nullptr, previous ? &mp : nullptr}) {
                if (!sm) continue;
                ya = std::min(ya, std::max(y_begin, static_cast<int>(std::floor(sm->c_j - sm->a_j)) + 1));
                yb = std::max(yb, std::min(y_end - 1, static_cast<int>(std::ceil(sm->a_j * double(rle.nj) + sm->c_j)) - 1));
            }
            for (int y = ya; y <= yb; ++y) {
                long long r0 = -1, r1 = -1, q0 = -1, q1 = -1;
                float wj = 0, unused;
                const bool here = current && slice_rows(k, m, y, r0, r1, wj);
                intervals(here ? r0 : -1, m, s.a);
                intervals(here ? r1 : -1, m, s.b);
                merge(s.a, s.b, s.merged);
                if (previous && slice_rows(order(n - 1), mp, y, q0, q1, unused)) {
                    intervals(q0, mp, s.a);
                    intervals(q1, mp, s.b);
                    merge(s.a, s.b, s.other);
                    s.a.swap(s.merged);
                    merge(s.a, s.other, s.merged);
                }
                if (s.merged.empty()) continue;
                const Float4 *row0, *row1;
                rows_for(here ? r0 : -1, here ? r1 : -1, s, row0, row1);
                const Float4 w0 = splat(1.0f - wj), w1 = splat(wj);
                Float4* image_row = &st_.image[static_cast<std::size_t>(y) * W];
                for (const Interval& iv : s.merged) {
                    for (int x = st_.find(y, iv.lo); x <= iv.hi; x = st_.find(y, x + 1)) {
                        Float4 sample{0, 0, 0, 0};
                        double fi = (x - m.c_i) * inv_ai;
                        long long i0 = static_cast<long long>(std::floor(fi));
                        if (here && fi >= 0.0 && fi <= double(rle.ni - 1)) {
                            const float wi = static_cast<float>(fi - double(i0));
                            const Float4 u0 = splat(1.0f - wi), u1 = splat(wi);
                            const std::size_t c = static_cast<std::size_t>(i0 + 1);
                            sample = w0 * (u0 * row0[c] + u1 * row0[c + 1]) + w1 * (u0 * row1[c] + u1 * row1[c + 1]);
                        }
                        const std::size_t p = static_cast<std::size_t>(y) * W + x;
                        Float4& acc = image_row[x];
                        if (samples > 1) {
                            // Between the previous slice and this one: interpolate the two along the ray.
                            const Float4 before = st_.last_slice[p] == n - 1 && n > 0 ? st_.last_sample[p] : Float4{0, 0, 0, 0};
                            st_.last_sample[p] = sample;
                            st_.last_slice[p] = n;
                            for (int q = 1; q < samples && acc[3] < max_opacity; ++q) {
                                const float t = q * step;
                                composite_sample<Split>(acc, before + (sample - before) * splat(t), key - 1.0f + t, step,
                                                        key_lo, key_hi, p, max_opacity);
                            }
                        }
                        if (acc[3] < max_opacity)
                            composite_sample<Split>(acc, sample, key, step, key_lo, key_hi, p, max_opacity);
                        if (acc[3] >= max_opacity) st_.mark_opaque(y, x);
                    }
                }
            }
        }
    }

    // One sample standing for keys [centre - step / 2, centre + step / 2] within the volume's [lo, hi].
    template <bool Split>
    void composite_sample(Float4& acc, Float4 sample, float centre, float step, float lo, float hi, std::size_t p,
                          float max_opacity) {
        const bool per_pixel = !st_.exponent.empty();
        const float e = per_pixel ? st_.exponent[p] : exponent_;
        if (!(sample[3] > 0)) return;
        const float a = std::max(centre - 0.5f * step, lo), b = std::min(centre + 0.5f * step, hi);
        if (!(b > a)) return;
        const bool full = b - a >= step;
        if constexpr (Split) {
            const bool fragment_inside = !st_.next_key.empty() && st_.next_key[p] < b;
            if (full && !fragment_inside && !clip_)
                composite_over(acc, per_pixel ? corrected(sample, e) : sample * splat(table_->factor(sample[3])));
            else
                split_sample(acc, sample, a, b, step, e, p, max_opacity);
        } else {
            if (full)
                composite_over(acc, per_pixel ? corrected(sample, e) : sample * splat(table_->factor(sample[3])));
            else
                volume_piece(acc, sample, a, b, -kInf, kInf, step, e);
        }
    }

    // A sample whose segment [s0, s1] holds fragments or a clipping boundary: composite the pieces in order.
    void split_sample(Float4& acc, Float4 sample, float s0, float s1, float step, float e, std::size_t p,
                      float max_opacity) {
        const float lo = clip_ ? clip_->lo[p] : -kInf, hi = clip_ ? clip_->hi[p] : kInf;
        float start = s0;
        while (!st_.next_key.empty() && st_.next_key[p] < s1) {
            const ZNode* node = st_.cursor[p];
            if (node->key > start) {
                volume_piece(acc, sample, start, node->key, lo, hi, step, e);
                start = node->key;
            }
            fragment_over(acc, *node);
            st_.cursor[p] = node->next;
            st_.next_key[p] = node->next ? node->next->key : kInf;
            if (acc[3] >= max_opacity) return;
        }
        volume_piece(acc, sample, start, s1, lo, hi, step, e);
    }

    // Fragments behind the last volume sample of their pixel (or in pixels the volume never reached).
    void remaining_fragments(int y_begin, int y_end) {
        for (int y = y_begin; y < y_end; ++y)
            for (int x = 0; x < f_.width; ++x) {
                std::size_t p = static_cast<std::size_t>(y) * f_.width + x;
                Float4& acc = st_.image[p];
                for (const ZNode* node = st_.cursor[p]; node && acc[3] < in_.max_ray_opacity; node = node->next)
                    fragment_over(acc, *node);
            }
    }
};

}  // namespace

std::vector<Float4> composite(const CompositeInput& in, Workers& workers) {
    const Factorization& f = *in.factor;
    PixelState st;
    st.width = f.width;
    const std::size_t pixels = static_cast<std::size_t>(f.width) * f.height;
    st.image.assign(pixels, Float4{0, 0, 0, 0});
    if (pixels == 0) return std::move(st.image);
    if (in.rle) {
        st.skip.resize(static_cast<std::size_t>(f.width + 1) * f.height);
        for (int y = 0; y < f.height; ++y)
            for (int x = 0; x <= f.width; ++x) st.skip[static_cast<std::size_t>(y) * (f.width + 1) + x] = x;
    }
    if (in.rle && f.perspective) {
        st.exponent.resize(pixels);
        const double per_sample = 1.0 / (in.unit_length * in.depth_samples);
        workers.parallel_for(static_cast<std::size_t>(f.height), [&](std::size_t y, int) {
            for (int x = 0; x < f.width; ++x)
                st.exponent[y * f.width + x] =
                    static_cast<float>(f.length_per_k(f.ray_point(x, double(y), f.k_ref)) * per_sample);
        });
    }
    if (in.rle && in.depth_samples > 1) {
        st.last_sample.resize(pixels);
        st.last_slice.assign(pixels, static_cast<std::size_t>(-1));
    }
    if (in.zlists) {
        st.cursor.resize(pixels);
        st.next_key.resize(pixels);
        for (std::size_t p = 0; p < pixels; ++p) {
            st.cursor[p] = in.zlists->head(p);
            st.next_key[p] = st.cursor[p] ? st.cursor[p]->key : kInf;
        }
    }
    Compositor compositor(in, st);
    const std::size_t ni = in.rle ? in.rle->ni : 0;
    std::vector<Scratch> scratch(static_cast<std::size_t>(workers.size()));
    for (Scratch& s : scratch) {
        s.rows[0].assign(ni + 2, Float4{0, 0, 0, 0});
        s.rows[1].assign(ni + 2, Float4{0, 0, 0, 0});
        s.zero.assign(ni + 2, Float4{0, 0, 0, 0});
    }
    const std::size_t blocks = (static_cast<std::size_t>(f.height) + kBlockRows - 1) / kBlockRows;
    workers.parallel_for(blocks, [&](std::size_t b, int worker) {
        int y0 = static_cast<int>(b) * kBlockRows;
        compositor.block(y0, std::min(f.height, y0 + kBlockRows), scratch[static_cast<std::size_t>(worker)]);
    });
    return std::move(st.image);
}

}  // namespace hsw
