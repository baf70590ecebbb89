#pragma once
// Image textures on meshes (labels, decals, printed instruments): straight RGBA texels sampled bilinearly between
// texel centres at a fragment's texture coordinates, repeating beyond [0, 1] as Blender's default extension does.
// Texture coordinates (0, 0) are the image's bottom-left corner, (1, 1) its top-right; row 0 of the texels is the
// image's top row, as images are usually held. Scan conversion and the reference ray caster sample alike.
#include <cmath>
#include <cstddef>
#include <cstring>
#include <vector>

#include "hsw/math.h"

namespace hsw {

struct Texture {
    int width = 0, height = 0;
    std::vector<float> texels;  // height * width * 4 straight RGBA, row 0 = top
    bool opaque = true;         // set by validate(): every texel's alpha is 1

    // Throws std::invalid_argument naming the problem (size, NaN, negative colour, alpha beyond [0, 1]).
    void validate();

    // The straight colour and opacity at (u, v).
    Float4 sample(double u, double v) const {
        const double x = u * width - 0.5, y = (1.0 - v) * height - 0.5;
        if (!std::isfinite(x) || !std::isfinite(y)) return texel(0, 0);
        const double left = std::floor(x), up = std::floor(y);
        const int x0 = wrapped(left, width), y0 = wrapped(up, height);
        const int x1 = x0 + 1 == width ? 0 : x0 + 1, y1 = y0 + 1 == height ? 0 : y0 + 1;
        const Float4 across = splat(static_cast<float>(x - left)), down = splat(static_cast<float>(y - up));
        const Float4 top = texel(x0, y0) + across * (texel(x1, y0) - texel(x0, y0));
        const Float4 bottom = texel(x0, y1) + across * (texel(x1, y1) - texel(x0, y1));
        return top + down * (bottom - top);
    }

private:
    // A whole number modulo n, in [0, n) (far-off coordinates included).
    static int wrapped(double whole, int n) {
        const double m = whole - n * std::floor(whole / n);
        return m >= 0 && m < n ? static_cast<int>(m) : 0;
    }
    Float4 texel(int x, int y) const {
        Float4 v;
        std::memcpy(&v, &texels[4 * (static_cast<std::size_t>(y) * width + x)], sizeof v);
        return v;
    }
};

}  // namespace hsw
