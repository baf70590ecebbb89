#include "hsw/composite.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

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

// Composites the part [a, b] of a sample's unit-length segment, clipped to [lo, hi].
inline void volume_piece(Float4& acc, Float4 sample, float a, float b, float lo, float hi) {
    float length = std::min(b, hi) - std::max(a, lo);
    if (!(length > 0)) return;
    if (length >= 1.0f) {
        composite_over(acc, sample);
        return;
    }
    float alpha = sample[3];
    float piece = alpha >= 1.0f ? 1.0f : -std::expm1(length * std::log1p(-alpha));
    composite_over(acc, sample * splat(piece / alpha));
}

inline void fragment_over(Float4& acc, const ZNode& n) { composite_over(acc, Float4{n.r * n.a, n.g * n.a, n.b * n.a, n.a}); }

struct Interval {
    int lo, hi;
};

struct Scratch {
    std::vector<Float4> rows[2], zero;
    long long tag[2] = {-1, -1};
    std::vector<Interval> a, b, merged;
};

class Compositor {
public:
    Compositor(const CompositeInput& in, PixelState& st) : in_(in), f_(*in.factor), st_(st) {
        if (in.clip && !in.clip->empty()) clip_ = in.clip;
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

    const Float4* decode(long long row, Scratch& s, int slot) {
        const RleVolume& rle = *in_.rle;
        if (row < 0) return s.zero.data();
        if (s.tag[slot] == row) return s.rows[slot].data();
        Float4* buf = s.rows[slot].data();
        std::memset(static_cast<void*>(buf), 0, sizeof(Float4) * s.rows[slot].size());
        std::size_t voxel = rle.row_voxel_begin[row];
        for (std::size_t n = rle.row_span_begin[row]; n < rle.row_span_begin[row + 1]; ++n) {
            const RleSpan span = rle.spans[n];
            std::memcpy(static_cast<void*>(buf + 1 + span.start), &(*in_.shaded)[voxel], sizeof(Float4) * span.length);
            voxel += span.length;
        }
        s.tag[slot] = row;
        return buf;
    }

    // Rows j0 and j0 + 1, reusing what the previous scanline decoded.
    void rows_for(long long r0, long long r1, Scratch& s, const Float4*& p0, const Float4*& p1) {
        if (r0 >= 0 && s.tag[1] == r0 && s.tag[0] != r0) {
            std::swap(s.rows[0], s.rows[1]);
            std::swap(s.tag[0], s.tag[1]);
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

    template <bool Split>
    void slices(int y_begin, int y_end, Scratch& s) {
        const RleVolume& rle = *in_.rle;
        const float key_lo = static_cast<float>(std::min(f_.key(0.0), f_.key(double(rle.nk - 1))));
        const float key_hi = static_cast<float>(std::max(f_.key(0.0), f_.key(double(rle.nk - 1))));
        const float max_opacity = in_.max_ray_opacity;
        const int W = f_.width;
        s.tag[0] = s.tag[1] = -1;
        for (std::size_t n = 0; n < rle.nk; ++n) {
            const double k = f_.sign > 0 ? double(n) : double(rle.nk - 1 - n);
            if (f_.depth_from_eye(k) <= 1e-6) continue;  // at or behind the eye
            std::size_t first_row = rle.row(0, static_cast<std::size_t>(k));
            if (rle.row_span_begin[first_row] == rle.row_span_begin[first_row + rle.nj]) continue;  // empty slice
            const SliceMap m = f_.slice_map(k);
            const double inv_ai = 1.0 / m.a_i, inv_aj = 1.0 / m.a_j;
            const float key = static_cast<float>(f_.key(k));
            const float s0 = std::max(key - 0.5f, key_lo), s1 = std::min(key + 0.5f, key_hi);
            if (!(s1 > s0)) continue;
            const bool full = s1 - s0 >= 1.0f;
            int ya = std::max(y_begin, static_cast<int>(std::floor(m.c_j - m.a_j)) + 1);
            int yb = std::min(y_end - 1, static_cast<int>(std::ceil(m.a_j * double(rle.nj) + m.c_j)) - 1);
            s.tag[0] = s.tag[1] = -1;
            for (int y = ya; y <= yb; ++y) {
                double jf = (y - m.c_j) * inv_aj;
                long long j0 = static_cast<long long>(std::floor(jf));
                if (j0 < -1 || j0 >= static_cast<long long>(rle.nj)) continue;
                const float wj = static_cast<float>(jf - double(j0));
                long long r0 = j0 >= 0 ? static_cast<long long>(rle.row(static_cast<std::size_t>(j0), std::size_t(k))) : -1;
                long long r1 = j0 + 1 < static_cast<long long>(rle.nj)
                                   ? static_cast<long long>(rle.row(static_cast<std::size_t>(j0 + 1), std::size_t(k)))
                                   : -1;
                intervals(r0, m, s.a);
                intervals(r1, m, s.b);
                if (s.a.empty() && s.b.empty()) continue;
                merge(s.a, s.b, s.merged);
                const Float4 *row0, *row1;
                rows_for(r0, r1, s, row0, row1);
                const Float4 w0 = splat(1.0f - wj), w1 = splat(wj);
                Float4* image_row = &st_.image[static_cast<std::size_t>(y) * W];
                for (const Interval& iv : s.merged) {
                    for (int x = st_.find(y, iv.lo); x <= iv.hi; x = st_.find(y, x + 1)) {
                        double fi = (x - m.c_i) * inv_ai;
                        long long i0 = static_cast<long long>(std::floor(fi));
                        if (i0 < -1 || i0 >= static_cast<long long>(rle.ni)) continue;
                        const float wi = static_cast<float>(fi - double(i0));
                        const Float4 u0 = splat(1.0f - wi), u1 = splat(wi);
                        const std::size_t c = static_cast<std::size_t>(i0 + 1);
                        Float4 sample = w0 * (u0 * row0[c] + u1 * row0[c + 1]) + w1 * (u0 * row1[c] + u1 * row1[c + 1]);
                        if (!(sample[3] > 0)) continue;
                        Float4& acc = image_row[x];
                        if constexpr (Split) {
                            std::size_t p = static_cast<std::size_t>(y) * W + x;
                            if (full && st_.next_key[p] >= s1 && !clip_)
                                composite_over(acc, sample);
                            else
                                split_sample(acc, sample, s0, s1, p, max_opacity);
                        } else {
                            if (full)
                                composite_over(acc, sample);
                            else
                                volume_piece(acc, sample, s0, s1, -kInf, kInf);
                        }
                        if (acc[3] >= max_opacity) st_.mark_opaque(y, x);
                    }
                }
            }
        }
    }

    // A sample whose segment [s0, s1] holds fragments or a clipping boundary: composite the pieces in order.
    void split_sample(Float4& acc, Float4 sample, float s0, float s1, std::size_t p, float max_opacity) {
        const float lo = clip_ ? clip_->lo[p] : -kInf, hi = clip_ ? clip_->hi[p] : kInf;
        float start = s0;
        while (st_.next_key[p] < s1) {
            const ZNode* node = st_.cursor[p];
            if (node->key > start) {
                volume_piece(acc, sample, start, node->key, lo, hi);
                start = node->key;
            }
            fragment_over(acc, *node);
            st_.cursor[p] = node->next;
            st_.next_key[p] = node->next ? node->next->key : kInf;
            if (acc[3] >= max_opacity) return;
        }
        volume_piece(acc, sample, start, s1, lo, hi);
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

std::vector<Float4> composite(const CompositeInput& in, int threads) {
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
    std::vector<Scratch> scratch(static_cast<std::size_t>(resolve_threads(threads)));
    for (Scratch& s : scratch) {
        s.rows[0].assign(ni + 2, Float4{0, 0, 0, 0});
        s.rows[1].assign(ni + 2, Float4{0, 0, 0, 0});
        s.zero.assign(ni + 2, Float4{0, 0, 0, 0});
    }
    const std::size_t blocks = (static_cast<std::size_t>(f.height) + kBlockRows - 1) / kBlockRows;
    parallel_for(blocks, threads, [&](std::size_t b, int worker) {
        int y0 = static_cast<int>(b) * kBlockRows;
        compositor.block(y0, std::min(f.height, y0 + kBlockRows), scratch[static_cast<std::size_t>(worker)]);
    });
    return std::move(st.image);
}

}  // namespace hsw
