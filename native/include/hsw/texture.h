#pragma once
// Image textures on meshes (labels, decals, printed instruments): RGBA texels sampled at a fragment's texture
// coordinates, bilinearly between texel centres or from the nearest texel, beyond [0, 1] repeated, extended,
// clipped (to `outside`: transparent, or opaque black) or mirrored as Blender's Image Texture node does. Texture
// coordinates (0, 0) are the image's bottom-left corner, (1, 1) its top-right; row 0 of the texels is the image's
// top row, as images are usually held. Texels are filtered premultiplied by their opacity, so that transparent
// texels lend no colour to their neighbours' edges. The alpha is the mesh's opacity there, or (`opacity` false)
// only weighs the filter, the mesh staying opaque. Scan conversion and the reference ray caster sample alike.
#include <cmath>
#include <cstddef>
#include <cstring>
#include <vector>

#include "hsw/math.h"

namespace hsw {

enum class TextureExtension { Repeat, Extend, Clip, Mirror };

struct Texture {
    static constexpr int kMaxSide = 16384;

    int width = 0, height = 0;
    std::vector<float> texels;  // height * width * 4 RGBA, row 0 = top: straight until validate(), then premultiplied
    TextureExtension extension = TextureExtension::Repeat;
    bool nearest = false;   // the nearest texel rather than bilinear filtering
    bool opacity = true;    // the alpha makes the mesh translucent (else samples have alpha 1)
    Float4 outside{0, 0, 0, 0};  // the premultiplied texel clipped coordinates read
    bool opaque = true;     // set by validate(): no sample has alpha below 1

    // Checks the straight texels (throws std::invalid_argument naming the problem: size, NaN, negative colour,
    // alpha beyond [0, 1]) and premultiplies them.
    void validate();

    // The straight colour and opacity at (u, v).
    Float4 sample(double u, double v) const {
        const double x = u * width - 0.5, y = (1.0 - v) * height - 0.5;
        if (!std::isfinite(x) || !std::isfinite(y)) return straight(outside);
        // The texel containing (u, v), counted from the bottom row as Blender's Closest does (so that a coordinate
        // on a row boundary falls into the row above it).
        if (nearest) {
            int i, j;
            const bool inside = index(std::floor(u * width), width, i) &&
                                index(height - 1 - std::floor(v * height), height, j);
            return straight(inside ? texel(i, j) : outside);
        }
        const double left = std::floor(x), up = std::floor(y);
        const Float4 across = splat(static_cast<float>(x - left)), down = splat(static_cast<float>(y - up));
        // The two columns and rows the four texels lie on (false: clipped).
        int i0, i1, j0, j1;
        const bool in_i0 = index(left, width, i0), in_i1 = index(left + 1, width, i1);
        const bool in_j0 = index(up, height, j0), in_j1 = index(up + 1, height, j1);
        auto at = [&](bool in_i, int i, bool in_j, int j) { return in_i && in_j ? texel(i, j) : outside; };
        const Float4 top_left = at(in_i0, i0, in_j0, j0), bottom_left = at(in_i0, i0, in_j1, j1);
        const Float4 top = top_left + across * (at(in_i1, i1, in_j0, j0) - top_left);
        const Float4 bottom = bottom_left + across * (at(in_i1, i1, in_j1, j1) - bottom_left);
        return straight(top + down * (bottom - top));
    }

private:
    // A filtered premultiplied value as straight colour and opacity (alpha 1 where it is not the opacity).
    Float4 straight(Float4 p) const {
        const float alpha = opacity ? p[3] : 1.0f;
        return p[3] > 0 ? Float4{p[0] / p[3], p[1] / p[3], p[2] / p[3], alpha} : Float4{0, 0, 0, alpha};
    }
    // The premultiplied texel at column i, row j of the image.
    Float4 texel(int i, int j) const {
        Float4 t;
        std::memcpy(&t, &texels[4 * (static_cast<std::size_t>(j) * width + i)], sizeof t);
        return t;
    }
    // Where whole coordinate w falls in [0, n) under the extension; false where it is clipped.
    bool index(double w, int n, int& out) const {
        if (w >= 0 && w < n) {
            out = static_cast<int>(w);
            return true;
        }
        switch (extension) {
            case TextureExtension::Clip:
                return false;
            case TextureExtension::Extend:
                out = w < 0 ? 0 : n - 1;
                return true;
            case TextureExtension::Repeat:
                out = modulo(w, n);
                return true;
            case TextureExtension::Mirror: {
                const int m = modulo(w, 2 * n);
                out = m < n ? m : 2 * n - 1 - m;
                return true;
            }
        }
        return false;
    }
    // A whole number modulo n, in [0, n) (far-off coordinates included).
    static int modulo(double whole, int n) {
        const double m = whole - n * std::floor(whole / n);
        return m >= 0 && m < n ? static_cast<int>(m) : 0;
    }
};

}  // namespace hsw
