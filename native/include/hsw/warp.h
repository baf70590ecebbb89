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

// Image::depth from the compositor's half_key (CompositeBuffers): each output sample blends the keys of the
// intermediate pixels its colour's lookup blends (of those that have one), takes the point at that key on its own
// ray, and its distance along the view direction; a pixel the nearest of its samples.
std::vector<float> warp_depth(const Factorization& f, const CameraView& view, const std::vector<float>& half_key,
                              int width, int height, int samples, Workers& workers);

}  // namespace hsw
