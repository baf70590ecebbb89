#pragma once
// The 2D warp: each output pixel looks up the intermediate image through the factorisation's projective
// map with bilinear filtering (zero outside); anti-aliased, each averages the lookups of its `samples` x `samples`
// pixels of the factorisation's frame (which is that many times finer than the output).
#include <vector>

#include "hsw/parallel.h"
#include "hsw/factor.h"

namespace hsw {

Image warp(const Factorization& f, const std::vector<Float4>& intermediate, int width, int height, int samples,
           Workers& workers);

}  // namespace hsw
