#pragma once
// The brute-force ray caster of the same model, simple on purpose: for every output pixel a ray, trilinear
// samples of the premultiplied voxel colours every `step` world units, exact ray-triangle intersections, and
// volume pieces split at every hit. Tests use it as the truth for `render`.
#include "hsw/scene.h"

namespace hsw {

// step <= 0: a quarter of the smallest voxel spacing.
Image render_reference(const SceneData& scene, const RenderSettings& settings, double step);

}  // namespace hsw
