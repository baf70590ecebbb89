#include "hsw/warp.h"

#include <cmath>

#include "hsw/parallel.h"

namespace hsw {

Image warp(const Factorization& f, const std::vector<Float4>& intermediate, int width, int height, int threads) {
    Image out;
    out.width = width, out.height = height;
    out.rgba.assign(static_cast<std::size_t>(width) * height * 4, 0.0f);
    if (f.width == 0 || f.height == 0) return out;
    const int W = f.width, H = f.height;
    auto texel = [&](long long x, long long y) {
        if (x < 0 || y < 0 || x >= W || y >= H) return Float4{0, 0, 0, 0};
        return intermediate[static_cast<std::size_t>(y) * W + static_cast<std::size_t>(x)];
    };
    parallel_for(static_cast<std::size_t>(height), threads, [&](std::size_t py, int) {
        float* row = &out.rgba[py * static_cast<std::size_t>(width) * 4];
        for (int px = 0; px < width; ++px) {
            double x, y;
            if (!f.output_to_intermediate(px, double(py), x, y)) continue;
            if (!(x > -1.0 && y > -1.0 && x < W && y < H)) continue;
            long long x0 = static_cast<long long>(std::floor(x)), y0 = static_cast<long long>(std::floor(y));
            float fx = static_cast<float>(x - double(x0)), fy = static_cast<float>(y - double(y0));
            Float4 top = splat(1 - fx) * texel(x0, y0) + splat(fx) * texel(x0 + 1, y0);
            Float4 bottom = splat(1 - fx) * texel(x0, y0 + 1) + splat(fx) * texel(x0 + 1, y0 + 1);
            Float4 c = splat(1 - fy) * top + splat(fy) * bottom;
            for (int ch = 0; ch < 4; ++ch) row[4 * px + ch] = c[ch];
        }
    });
    return out;
}

}  // namespace hsw
