#pragma once
// Scan conversion of triangles into the zlist-buffer in the volume's sheared space: vertices go through the
// same permutation and shear (and perspective scale) as the slices, are clipped against the camera's near and
// far planes (and a guard band far around the image), and are filled row by row with a half-open rule (x >= left,
// x < right; y >= top, y < bottom) evaluated identically for shared edges, so closed meshes are watertight with no
// double hits. Opaque closed meshes seen from outside skip the triangles facing away from the eye (their own front
// hides them).
#include <limits>
#include <vector>

#include "hsw/parallel.h"
#include "hsw/factor.h"
#include "hsw/shade.h"
#include "hsw/zlist.h"

namespace hsw {

struct RasterInput {
    const std::vector<const MeshData*>* meshes;
    const Factorization* factor;
    const CameraView* view;
    const std::vector<Shader>* shaders;   // per mesh: lights it (if lit)
    std::vector<ClipPlane> clip_planes;   // in permuted space
    // Polygons are also clipped to the guard band this many pixels around the intermediate image (guard_band),
    // so that none of their vertices lies far outside it; a vertex inside the band needs no clipping (tested on
    // its intermediate position). Infinite: no band.
    double guard_margin = std::numeric_limits<double>::infinity();
};

struct RasterCounts {
    std::size_t drawn = 0;   // triangles that cover pixel centres (fragment tests)
    std::size_t culled = 0;  // triangles of solid meshes facing away from the eye, hidden by the mesh itself
};

// Fills `zlists` (bands in parallel).
RasterCounts rasterize(const RasterInput& in, ZlistBuffer& zlists, Workers& workers);

}  // namespace hsw
