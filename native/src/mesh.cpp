// Mesh validation, and what renders need to know of a mesh's shape: whether it is a closed, opaque solid.
#include "hsw/scene.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

namespace hsw {

namespace {

// Each vertex's component (the smallest vertex index joined to it through triangles).
class Components {
public:
    explicit Components(std::size_t n) : parent_(n) { std::iota(parent_.begin(), parent_.end(), std::size_t{0}); }
    std::size_t root(std::size_t v) {
        while (parent_[v] != v) v = parent_[v] = parent_[parent_[v]];
        return v;
    }
    void join(std::size_t a, std::size_t b) {
        a = root(a), b = root(b);
        if (a != b) parent_[std::max(a, b)] = std::min(a, b);
    }

private:
    std::vector<std::size_t> parent_;
};

// +1 when the triangles bound solids with outward winding (every edge used once in each direction,
// and every connected part of positive volume), -1 when all parts wind inward, 0 otherwise (open, non-manifold,
// inconsistently wound, mixed, or too flat to tell). Seen from outside such a mesh, every pixel's nearest
// fragment comes from a triangle facing the eye.
int closed_orientation(const MeshData& mesh) {
    const std::size_t m = mesh.triangle_count(), n = mesh.vertex_count();
    // A closed surface needs at least a tetrahedron, and has no more vertices than triangles (V = F / 2 + 2 - 2g
    // per part): that rules out at once the meshes whose triangles have corners of their own (the add-on's).
    // Edges are counted in 32 bits below.
    if (m < 4 || n > m || 3 * m > std::numeric_limits<std::uint32_t>::max()) return 0;
    // Corner e's edge runs to the next corner of its triangle.
    auto edge_end = [&](std::size_t e) { return mesh.triangles[e % 3 == 2 ? e - 2 : e + 1]; };
    // Each edge filed under its smaller vertex as (larger vertex, direction): every vertex's few entries must
    // pair up as one edge each way. Counting sort, linear in the triangles (a full sort of the edges made
    // building a 100k-triangle mesh ten times slower).
    std::vector<std::uint32_t> begin(n + 1, 0), entries(3 * m);
    for (std::size_t e = 0; e < 3 * m; ++e) {
        const std::int32_t a = mesh.triangles[e], b = edge_end(e);
        if (a == b) return 0;
        ++begin[static_cast<std::size_t>(std::min(a, b)) + 1];
    }
    std::partial_sum(begin.begin(), begin.end(), begin.begin());
    std::vector<std::uint32_t> fill(begin.begin(), begin.end() - 1);
    for (std::size_t e = 0; e < 3 * m; ++e) {
        const std::int32_t a = mesh.triangles[e], b = edge_end(e);
        const auto lo = static_cast<std::size_t>(std::min(a, b));
        const auto hi = static_cast<std::uint32_t>(std::max(a, b));
        entries[fill[lo]++] = hi << 1 | (a < b ? 1u : 0u);
    }
    for (std::size_t v = 0; v < n; ++v) {
        std::uint32_t* first = entries.data() + begin[v];
        std::uint32_t* last = entries.data() + begin[v + 1];
        if ((last - first) % 2) return 0;
        for (std::uint32_t* i = first + 1; i < last; ++i)  // a handful each: insertion sort
            for (std::uint32_t* j = i; j > first && j[-1] > j[0]; --j) std::swap(j[-1], j[0]);
        // Sorted, an edge's two entries are neighbours: the same larger vertex, directions 0 then 1.
        for (; first != last; first += 2)
            if ((first[0] & 1) || first[1] != (first[0] | 1)) return 0;
    }
    Components parts(n);
    for (std::size_t e = 0; e < 3 * m; e += 3) {
        parts.join(static_cast<std::size_t>(mesh.triangles[e]), static_cast<std::size_t>(mesh.triangles[e + 1]));
        parts.join(static_cast<std::size_t>(mesh.triangles[e]), static_cast<std::size_t>(mesh.triangles[e + 2]));
    }
    // Signed volume per part, about the mesh's centre (a closed surface's volume does not depend on the origin;
    // a near one keeps the terms small).
    const Vec3 centre = (mesh.lower + mesh.upper) * 0.5;
    std::vector<double> volume(n, 0.0), magnitude(n, 0.0);
    std::vector<char> is_part(n, 0);  // the representatives of the parts
    for (std::size_t t = 0; t < m; ++t) {
        const std::int32_t* idx = &mesh.triangles[3 * t];
        const Vec3 a = mesh.vertex(static_cast<std::size_t>(idx[0])) - centre;
        const Vec3 b = mesh.vertex(static_cast<std::size_t>(idx[1])) - centre;
        const Vec3 c = mesh.vertex(static_cast<std::size_t>(idx[2])) - centre;
        const double term = dot(a, cross(b, c));
        const std::size_t part = parts.root(static_cast<std::size_t>(idx[0]));
        volume[part] += term, magnitude[part] += std::fabs(term), is_part[part] = 1;
    }
    int orientation = 0;
    for (std::size_t v = 0; v < volume.size(); ++v) {
        if (!is_part[v]) continue;
        // Rounding of the sum is far below a millionth of its terms: less than that is too flat to tell.
        if (!(std::fabs(volume[v]) > 1e-6 * magnitude[v])) return 0;
        const int part = volume[v] > 0 ? 1 : -1;
        if (orientation != 0 && part != orientation) return 0;
        orientation = part;
    }
    return orientation;
}

}  // namespace

void MeshData::validate() {
    const std::string which = "mesh";
    if (vertices.size() % 3 || triangles.size() % 3)
        throw std::invalid_argument(which + ": vertices and triangles must have 3 columns");
    const std::size_t n = vertex_count(), m = triangle_count();
    for (float v : vertices)
        if (!std::isfinite(v)) throw std::invalid_argument(which + ": vertices contain NaN or infinite values");
    lower = upper = n ? vertex(0) : Vec3{};
    for (std::size_t v = 1; v < n; ++v) {
        const float* p = &vertices[3 * v];
        lower = {std::min(lower.x, double(p[0])), std::min(lower.y, double(p[1])), std::min(lower.z, double(p[2]))};
        upper = {std::max(upper.x, double(p[0])), std::max(upper.y, double(p[1])), std::max(upper.z, double(p[2]))};
    }
    for (std::int32_t t : triangles)
        if (t < 0 || static_cast<std::size_t>(t) >= n)
            throw std::invalid_argument(which + ": triangle index " + std::to_string(t) + " is out of range [0, " +
                                        std::to_string(n) + ")");
    if (colors.size() != 4 * (per_vertex_colors ? n : m))
        throw std::invalid_argument(which + ": colors must have 4 channels per " +
                                    (per_vertex_colors ? "vertex" : "triangle"));
    for (float c : colors)
        if (!std::isfinite(c) || c < 0) throw std::invalid_argument(which + ": colors must be finite and >= 0");
    uniform_color = true;
    for (std::size_t i = 4; i < colors.size() && uniform_color; ++i) uniform_color = colors[i] == colors[i % 4];
    if (!normals.empty() && normals.size() != vertices.size())
        throw std::invalid_argument(which + ": normals must be given per vertex");
    for (float v : normals)
        if (!std::isfinite(v)) throw std::invalid_argument(which + ": normals contain NaN or infinite values");
    bool opaque = true;
    for (std::size_t i = 3; i < colors.size() && opaque; i += 4) opaque = colors[i] >= 1.0f;
    // Only opaque meshes gain from culling, so only they pay for the analysis (a few linear passes).
    solid_orientation = opaque ? closed_orientation(*this) : 0;
}

}  // namespace hsw
