#pragma once
// The 2D warp: each output pixel looks up the intermediate image through the factorisation's projective
// map with bilinear filtering (zero outside).
#include <vector>

#include "hsw/parallel.h"
#include "hsw/factor.h"

namespace hsw {

Image warp(const Factorization& f, const std::vector<Float4>& intermediate, int width, int height, Workers& workers);

}  // namespace hsw
