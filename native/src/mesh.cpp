// Mesh validation, and what renders need to know of a mesh's shape: which of its parts are closed, opaque solids.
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

// Per triangle, the orientation of its part (its triangles joined through shared edges): +1 where the part bounds
// a solid with outward winding (every edge of it, between points, used once in each direction, every triangle
// opaque, positive volume), -1 the same wound inward, 0 otherwise (open, non-manifold, inconsistently wound,
// translucent anywhere, or too flat to tell); and per triangle its part. Both empty when no part is a solid.
// Parts meet along edges, not at points: two shells touching at a point are two parts, each with its own
// winding. Seen from outside a solid, every pixel's nearest fragment of it comes from one of its triangles facing
// the eye. Linear in the triangles: a few passes.
void find_solids(const MeshData& mesh, std::vector<std::int8_t>& orientation, std::vector<std::uint32_t>& part_of) {
    orientation.clear(), part_of.clear();
    const std::size_t m = mesh.triangle_count(), n = mesh.vertex_count();  // point numbers lie in [0, n)
    // A solid needs at least a tetrahedron. Edges are counted in 32 bits below, and filed under a point number
    // shifted left by one bit.
    constexpr std::size_t kMax32 = std::numeric_limits<std::uint32_t>::max();
    if (m < 4 || 3 * m > kMax32 || n > kMax32 / 2) return;
    // The surface's topology is over its points: the vertices themselves, or the points they stand for.
    std::vector<std::int32_t> mapped;  // each triangle corner's point, where vertices name points
    if (!mesh.points.empty()) {
        mapped.reserve(mesh.triangles.size());
        for (std::int32_t c : mesh.triangles)
            mapped.push_back(static_cast<std::int32_t>(mesh.points[static_cast<std::size_t>(c)]));
    }
    const std::vector<std::int32_t>& corners = mesh.points.empty() ? mesh.triangles : mapped;
    // Every point of a closed surface is a corner of three triangles at least: that rules out at once the meshes
    // whose triangles have corners of their own and no points to join them.
    std::vector<std::uint32_t> uses(n, 0);
    bool shared = false;
    for (std::int32_t v : corners) shared = ++uses[static_cast<std::size_t>(v)] >= 3 || shared;
    if (!shared) return;
    auto opaque = [&](std::size_t t) {
        for (int c = 0; c < 3; ++c)
            if (!(mesh.color(t, static_cast<std::size_t>(mesh.triangles[3 * t + c]))[3] >= 1.0f)) return false;
        return true;
    };
    // Corner e's edge runs to the next corner of its triangle.
    auto edge_end = [&](std::size_t e) { return corners[e % 3 == 2 ? e - 2 : e + 1]; };
    // Each edge filed under its smaller point as (larger point, direction) with its triangle: every point's few
    // entries must pair up as one edge each way. Counting sort, linear in the triangles (a full sort of the edges
    // made building a 100k-triangle mesh ten times slower).
    std::vector<std::uint32_t> begin(n + 1, 0);
    for (std::size_t e = 0; e < 3 * m; ++e)
        ++begin[static_cast<std::size_t>(std::min(corners[e], edge_end(e))) + 1];
    std::partial_sum(begin.begin(), begin.end(), begin.begin());
    struct Entry {
        std::uint32_t key;  // larger point << 1 | direction
        std::uint32_t triangle;
    };
    std::vector<Entry> entries(3 * m);
    std::vector<std::uint32_t> fill(begin.begin(), begin.end() - 1);
    std::vector<char> flawed(m, 0);  // triangles with a degenerate corner or an edge that does not pair up
    for (std::size_t e = 0; e < 3 * m; ++e) {
        const std::int32_t a = corners[e], b = edge_end(e);
        if (a == b) flawed[e / 3] = 1;
        const auto lo = static_cast<std::size_t>(std::min(a, b));
        const auto hi = static_cast<std::uint32_t>(std::max(a, b));
        entries[fill[lo]++] = {hi << 1 | (a < b ? 1u : 0u), static_cast<std::uint32_t>(e / 3)};
    }
    Components parts(m);  // over triangles, joined through the edges they share
    for (std::size_t v = 0; v < n; ++v) {
        Entry* first = entries.data() + begin[v];
        Entry* last = entries.data() + begin[v + 1];
        for (Entry* i = first + 1; i < last; ++i)  // a handful each: insertion sort
            for (Entry* j = i; j > first && j[-1].key > j[0].key; --j) std::swap(j[-1], j[0]);
        // Sorted, an edge's two entries are neighbours: the same larger point, directions 0 then 1, and no third.
        for (Entry* e = first; e != last;) {
            Entry* end = e;
            while (end != last && end->key >> 1 == e->key >> 1) ++end;
            const bool paired = end - e == 2 && !(e[0].key & 1) && (e[1].key & 1);
            for (Entry* t = e; t != end; ++t) {
                parts.join(e->triangle, t->triangle);
                if (!paired) flawed[t->triangle] = 1;
            }
            e = end;
        }
    }
    std::vector<char> open(m, 0);  // per part (at its representative): not a solid
    for (std::size_t t = 0; t < m; ++t)
        if (flawed[t] || !opaque(t)) open[parts.root(t)] = 1;
    // Signed volume per part, about the mesh's centre (a closed surface's volume does not depend on the origin;
    // a near one keeps the terms small).
    const Vec3 centre = (mesh.lower + mesh.upper) * 0.5;
    std::vector<double> volume(m, 0.0), magnitude(m, 0.0);
    for (std::size_t t = 0; t < m; ++t) {
        const std::int32_t* idx = &mesh.triangles[3 * t];
        const std::size_t part = parts.root(t);
        if (open[part]) continue;
        const Vec3 a = mesh.vertex(static_cast<std::size_t>(idx[0])) - centre;
        const Vec3 b = mesh.vertex(static_cast<std::size_t>(idx[1])) - centre;
        const Vec3 c = mesh.vertex(static_cast<std::size_t>(idx[2])) - centre;
        const double term = dot(a, cross(b, c));
        volume[part] += term, magnitude[part] += std::fabs(term);
    }
    orientation.assign(m, 0);
    bool any = false;
    for (std::size_t t = 0; t < m; ++t) {
        const std::size_t part = parts.root(t);
        // Rounding of the sum is far below a millionth of its terms: less than that is too flat to tell.
        if (open[part] || !(std::fabs(volume[part]) > 1e-6 * magnitude[part])) continue;
        orientation[t] = volume[part] > 0 ? 1 : -1;
        any = true;
    }
    if (!any) {
        orientation.clear();
        return;
    }
    part_of.resize(m);
    for (std::size_t t = 0; t < m; ++t) part_of[t] = static_cast<std::uint32_t>(parts.root(t));
}

}  // namespace

void MaterialData::validate(const std::string& which) const {
    for (double c : {ambient, diffuse, specular, shininess, metallic})
        if (!(std::isfinite(c) && c >= 0)) throw std::invalid_argument(which + " coefficients must be finite and >= 0");
    if (metallic > 1) throw std::invalid_argument(which + " metallic must be in [0, 1]");
}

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
    if (!emission.empty() && emission.size() != 3 * m)
        throw std::invalid_argument(which + ": emission must have 3 channels per triangle");
    for (float e : emission)
        if (!std::isfinite(e) || e < 0) throw std::invalid_argument(which + ": emission must be finite and >= 0");
    if (has_material) material.validate(which + ": material");
    if (!normals.empty() && normals.size() != vertices.size())
        throw std::invalid_argument(which + ": normals must be given per vertex");
    for (float v : normals)
        if (!std::isfinite(v)) throw std::invalid_argument(which + ": normals contain NaN or infinite values");
    if (texture && uvs.size() != 2 * n)
        throw std::invalid_argument(which + ": a textured mesh needs texture coordinates (2 per vertex)");
    if (!texture && !uvs.empty()) throw std::invalid_argument(which + ": texture coordinates without a texture");
    if (!points.empty() && points.size() != n)
        throw std::invalid_argument(which + ": points must be given per vertex");
    for (std::uint32_t p : points)
        if (p >= n) throw std::invalid_argument(which + ": point numbers must be in [0, " + std::to_string(n) + ")");
    for (float v : uvs)
        if (!std::isfinite(v))
            throw std::invalid_argument(which + ": texture coordinates contain NaN or infinite values");
    // Only opaque triangles gain from culling, so only meshes with some pay for the analysis. A texture with
    // translucent texels leaves no triangle opaque.
    bool any_opaque = false;
    if (!texture || texture->opaque)
        for (std::size_t i = 3; i < colors.size() && !any_opaque; i += 4) any_opaque = colors[i] >= 1.0f;
    solid_orientation.clear(), triangle_part.clear();
    if (any_opaque) find_solids(*this, solid_orientation, triangle_part);
}

}  // namespace hsw
