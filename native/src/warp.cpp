#include "hsw/warp.h"

#include <cmath>
#include <cstring>

#include "hsw/parallel.h"

namespace hsw {

Image warp(const Factorization& f, const std::vector<Float4>& intermediate, int width, int height, int threads) {
    Image out;
    out.width = width, out.height = height;
    out.rgba.assign(static_cast<std::size_t>(width) * height * 4, 0.0f);
    if (f.width == 0 || f.height == 0) return out;
    const long long W = f.width, H = f.height;
    const Float4* image = intermediate.data();
    auto texel = [&](long long x, long long y) {
        if (x < 0 || y < 0 || x >= W || y >= H) return Float4{0, 0, 0, 0};
        return image[y * W + x];
    };
    parallel_for(static_cast<std::size_t>(height), threads, [&](std::size_t row_index, int) {
        const double py = double(row_index);
        float* row = &out.rgba[row_index * static_cast<std::size_t>(width) * 4];
        // The map is a ratio of affine functions of the pixel: step them along the row (the denominator is
        // constant for orthographic cameras).
        double ni = f.warp_i(0, py), nj = f.warp_j(0, py), nw = f.warp_w(0, py), nv = f.warp_valid(0, py);
        const double di = f.warp_i.cx, dj = f.warp_j.cx, dw = f.warp_w.cx, dv = f.warp_valid.cx;
        const float fw = static_cast<float>(W), fh = static_cast<float>(H);
        // Orthographic: x and y are affine in px, so step them directly.
        const double x_start = f.scale_i * ni / nw - f.origin_x, y_start = f.scale_j * nj / nw - f.origin_y;
        const double x_step = f.scale_i * di / nw, y_step = f.scale_j * dj / nw;
        for (int px = 0; px < width; ++px, ni += di, nj += dj, nw += dw, nv += dv) {
            float x, y;
            if (f.perspective) {
                if (nv <= 0 || std::fabs(nw) < 1e-300) continue;
                const double inv = 1.0 / nw;
                x = static_cast<float>(f.scale_i * (ni * inv) - f.origin_x);
                y = static_cast<float>(f.scale_j * (nj * inv) - f.origin_y);
            } else {
                x = static_cast<float>(x_start + x_step * px), y = static_cast<float>(y_start + y_step * px);
            }
            if (!(x > -1.0f && y > -1.0f && x < fw && y < fh)) continue;
            const float xf = std::floor(x), yf = std::floor(y);
            const long long x0 = static_cast<long long>(xf), y0 = static_cast<long long>(yf);
            const Float4 fx = splat(x - xf), fy = splat(y - yf);
            Float4 a, b, c, d;
            if (x0 >= 0 && y0 >= 0 && x0 + 1 < W && y0 + 1 < H) {
                const Float4* p = image + y0 * W + x0;
                a = p[0], b = p[1], c = p[W], d = p[W + 1];
            } else {
                a = texel(x0, y0), b = texel(x0 + 1, y0), c = texel(x0, y0 + 1), d = texel(x0 + 1, y0 + 1);
            }
            const Float4 top = a + fx * (b - a), bottom = c + fx * (d - c);
            const Float4 v = top + fy * (bottom - top);
            std::memcpy(row + 4 * px, &v, sizeof v);
        }
    });
    return out;
}

}  // namespace hsw
