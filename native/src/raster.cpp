#include "hsw/raster.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numeric>
#include <utility>

#include "hsw/dense_array.h"
#include "hsw/parallel.h"

namespace hsw {

namespace {

// Values interpolated across a (clipped) triangle: the key and the barycentric coordinates (b1, b2) of the mesh
// triangle, from which every other vertex value is blended per fragment (b0 = 1 - b1 - b2). Three planes per
// triangle, whatever it carries: most triangles of a dense mesh draw a pixel or two.
constexpr int kAttrs = 3;
using Attrs = std::array<double, kAttrs>;

struct ClipVertex {
    Vec3 p;  // permuted space
    Attrs attr;
    std::int64_t source;  // the mesh vertex it is, or -1 for a point cut by a clip plane
};

bool lexicographic_less(Vec3 a, Vec3 b) {
    if (a.x != b.x) return a.x < b.x;
    if (a.y != b.y) return a.y < b.y;
    return a.z < b.z;
}

// Sutherland-Hodgman against each plane (removing signed distance > 0). Edge intersections are computed
// from the lexicographically smaller endpoint, so a shared edge is cut at the same point in both triangles.
void clip_polygon(std::vector<ClipVertex>& poly, const std::vector<ClipPlane>& planes, std::vector<ClipVertex>& tmp) {
    for (const ClipPlane& plane : planes) {
        if (poly.empty()) return;
        tmp.clear();
        for (std::size_t n = 0; n < poly.size(); ++n) {
            const ClipVertex& a = poly[n];
            const ClipVertex& b = poly[(n + 1) % poly.size()];
            double da = plane.signed_distance(a.p), db = plane.signed_distance(b.p);
            if (da <= 0) tmp.push_back(a);
            if ((da <= 0) != (db <= 0)) {
                bool a_first = lexicographic_less(a.p, b.p);
                const ClipVertex& u = a_first ? a : b;
                const ClipVertex& v = a_first ? b : a;
                double du = a_first ? da : db, dv = a_first ? db : da;
                double t = du / (du - dv);
                ClipVertex c;
                c.p = u.p + (v.p - u.p) * t;
                c.source = -1;
                for (int q = 0; q < kAttrs; ++q) c.attr[q] = u.attr[q] + (v.attr[q] - u.attr[q]) * t;
                tmp.push_back(c);
            }
        }
        std::swap(poly, tmp);
    }
}

// Each mesh vertex once: its intermediate-image position and key. Every triangle takes its unclipped vertices
// from here, so coverage tests and fills see the very same numbers.
struct ProjectedVertex {
    double x, y, w, key;
};

// Pixel-centre columns and row around a vertex, clamped to the image: ceil(x -+ margin), ceil(y); row -1 where a
// clip plane removes the vertex. A triangle whose corners share a row value, or whose lowest column below exceeds
// no highest column above, covers no pixel centre; most of a dense mesh's triangles end there, so this test
// reads a compact array of its own.
struct PixelCell {
    std::int32_t column_lo, column_hi, row;
    bool kept() const { return row >= 0; }
};

struct ProjectedMesh {
    DenseArray<ProjectedVertex> vertices;  // every element written by project_vertices
    DenseArray<PixelCell> cells;
    // Non-zero for a mesh with solid parts (MeshData::solid_orientation): a triangle of a solid that no clip
    // plane cuts, so that the eye is outside it, faces away from the eye, hidden behind the solid's own opaque
    // front, where back_facing * (its part's orientation) * (its signed area in the intermediate image) > 0.
    double back_facing = 0;
    std::vector<char> clipped_parts;  // per part (MeshData::triangle_part) a clip plane cuts: 1; empty if none
    // back_facing times the orientation of triangle t's part where that part is an uncut solid, else 0.
    double facing(const MeshData& mesh, std::size_t t) const {
        if (back_facing == 0) return 0;
        return clipped_parts.empty() || !clipped_parts[mesh.triangle_part[t]] ? back_facing * mesh.solid_orientation[t]
                                                                               : 0;
    }
    bool kept(const std::int32_t* triangle) const {
        for (int c = 0; c < 3; ++c)
            if (!cells[static_cast<std::size_t>(triangle[c])].kept()) return false;
        return true;
    }
};

struct ScreenVertex {
    // Left unset: every field is written where a polygon's vertices are set up (zeroing them first, as
    // emplace_back() would, was over a third of setup_polygon's instructions under callgrind).
    ScreenVertex() {}
    double x, y, w;
    Attrs attr_w;  // attributes times w (perspective-correct interpolation)
};

// Linear function over the intermediate image: value(x, y) = v0 + vx * (x - x0) + vy * (y - y0).
struct Plane2 {
    double v0, vx, vy;
};

// A triangle that covers pixel centres, and the bands of rows it does so in.
struct DrawnTriangle {
    std::uint32_t mesh, triangle;
    int first_band, last_band;
};

// Fragments of one span lit ahead of their insertion (see light_span), per worker.
struct SpanLighting {
    std::vector<Float4> normal, to_eye;  // per group of four fragments: their x, y and z in lanes
    std::vector<Float4> straight, lit;   // per fragment: straight colour and opacity; lit and premultiplied
    std::vector<float> key;              // per fragment: its depth key
    // Per fragment: whether there is one (in front of the eye, not transparent). Not a char: a char store may alias
    // anything, and the compiler then reloaded every value of the span loop after it.
    std::vector<std::uint32_t> valid;
    void resize(std::size_t padded) {
        if (lit.size() >= padded) return;
        normal.resize(3 * padded / 4), to_eye.resize(3 * padded / 4);
        straight.resize(padded), lit.resize(padded), key.resize(padded), valid.resize(padded);
    }
};

// Per worker: scratch for clipping, and the polygon to fill. Cache-line aligned: the polygon's vector is
// written for every triangle, and two workers' vectors sharing a line made each thread's fill twice as slow.
struct alignas(64) Setup {
    // What polygons are clipped to: RasterInput::clip_planes, then the guard band's (which hold for the points
    // the planes before them keep).
    std::vector<ClipPlane> polygon_planes;
    std::vector<ClipVertex> poly, tmp;
    std::vector<ScreenVertex> screen;
    SpanLighting span;
};

// A triangle's corners. In perspective, from the lexicographically smallest position on, in the same turn (its
// winding kept), so that whichever corner a mesh lists first and however it numbers its vertices, the spans set up
// in single precision (set_up_lanes) come out the same, bit for bit; orthographic fills interpolate in double, whose
// results the order has not changed in any test, and keep the mesh's order (the search cost the Fig. 4 scan
// conversion 1% more instructions).
std::array<std::int32_t, 3> corners(const RasterInput& in, const MeshData& mesh, std::size_t t) {
    const std::int32_t* i = &mesh.triangles[3 * t];
    if (!in.view->perspective) return {i[0], i[1], i[2]};
    auto before = [&](int a, int b) {
        const float* p = &mesh.vertices[3 * static_cast<std::size_t>(i[a])];
        const float* q = &mesh.vertices[3 * static_cast<std::size_t>(i[b])];
        return std::lexicographical_compare(p, p + 3, q, q + 3);
    };
    const int first = before(1, 0) ? (before(2, 1) ? 2 : 1) : (before(2, 0) ? 2 : 0);
    return {i[first], i[(first + 1) % 3], i[(first + 2) % 3]};
}

// Clipped polygon of one triangle in intermediate coordinates; false when nothing is left.
bool setup_polygon(const RasterInput& in, const MeshData& mesh, const ProjectedMesh& projected,
                   const std::array<std::int32_t, 3>& idx, Setup& s) {
    std::vector<ScreenVertex>& out = s.screen;
    const Factorization& f = *in.factor;
    constexpr double corner[3][2] = {{0, 0}, {1, 0}, {0, 1}};
    out.clear();
    const ProjectedVertex* pv[3];
    for (int c = 0; c < 3; ++c) pv[c] = &projected.vertices[static_cast<std::size_t>(idx[c])];
    if (projected.kept(idx.data())) {
        for (int c = 0; c < 3; ++c) {
            // Written in place: a vertex built on the stack and copied whole is read back in wider pieces than
            // it was written, which stalls every load (a third of this function's time).
            const ProjectedVertex& v = *pv[c];
            ScreenVertex& sv = out.emplace_back();
            sv.x = v.x, sv.y = v.y, sv.w = v.w;
            sv.attr_w = {v.key * v.w, corner[c][0] * v.w, corner[c][1] * v.w};
        }
        return true;
    }
    s.poly.clear();
    for (int c = 0; c < 3; ++c) {
        ClipVertex v;
        v.p = f.world_to_perm.point(mesh.vertex(static_cast<std::size_t>(idx[c])));
        v.attr = {pv[c]->key, corner[c][0], corner[c][1]};
        v.source = idx[c];
        s.poly.push_back(v);
    }
    clip_polygon(s.poly, s.polygon_planes, s.tmp);
    if (s.poly.size() < 3) return false;
    for (const ClipVertex& v : s.poly) {
        ScreenVertex& sv = out.emplace_back();
        if (v.source >= 0) {  // as in the neighbouring triangles that no plane cuts
            const ProjectedVertex& kept = projected.vertices[static_cast<std::size_t>(v.source)];
            sv.x = kept.x, sv.y = kept.y, sv.w = kept.w;
        } else {
            f.to_intermediate(v.p, sv.x, sv.y, sv.w);
        }
        for (int q = 0; q < kAttrs; ++q) sv.attr_w[q] = v.attr[q] * sv.w;
    }
    return true;
}

// No column of pixel centres between a triangle's extreme x means nothing to fill (half open, as in y). Widened by
// far more than the rounding of the fill's edge crossings, so that the test never drops what the fill would draw.
constexpr double kColumnMargin = 1e-7;

// +1 or -1: the sign of the Jacobian of world space -> (x, y, key) (key increases away from the eye). A triangle
// wound counter-clockwise about its normal n has signed area of that sign times the sign of dot(n, view ray)
// in the intermediate image (orthographic: the maps' determinants scale_i, scale_j, sign and world_to_perm's;
// perspective: the same, the per-slice scale entering squared).
double view_orientation(const Factorization& f) {
    const auto& w = f.world_to_perm.m;
    const double det = w[0][0] * (w[1][1] * w[2][2] - w[1][2] * w[2][1]) -
                       w[0][1] * (w[1][0] * w[2][2] - w[1][2] * w[2][0]) +
                       w[0][2] * (w[1][0] * w[2][1] - w[1][1] * w[2][0]);
    return det * f.scale_i * f.scale_j * f.sign > 0 ? 1.0 : -1.0;
}

ProjectedMesh project_vertices(const RasterInput& in, const MeshData& mesh, Workers& workers) {
    const Factorization& f = *in.factor;
    ProjectedMesh out;
    const std::size_t n = mesh.vertex_count(), chunk = 8192;
    out.vertices.allocate(n);
    out.cells.allocate(n);
    workers.parallel_for((n + chunk - 1) / chunk, [&](std::size_t c, int) {
        // What the loop reads, in locals: its stores of doubles and ints may alias the factorisation's fields for
        // the compiler, which then reloaded them for every vertex (100k-triangle sphere: 10% of the projection's
        // instructions, 4% of its scan conversion's, under callgrind).
        const Factorization factor = f;
        const double margin = in.guard_margin;
        const std::vector<ClipPlane>& planes = in.clip_planes;
        ProjectedVertex* const vertices = &out.vertices[0];
        PixelCell* const cells = &out.cells[0];
        for (std::size_t v = c * chunk; v < std::min(n, (c + 1) * chunk); ++v) {
            const Vec3 p = factor.world_to_perm.point(mesh.vertex(v));
            bool kept = true;
            for (const ClipPlane& plane : planes) kept = kept && plane.signed_distance(p) <= 0;
            const double key = factor.key(p.z);
            double x = 0, y = 0, w = 0;
            if (kept) factor.to_intermediate(p, x, y, w);
            vertices[v] = {x, y, w, key};
            // Outside the guard band (or removed by a clip plane): its triangles are clipped.
            if (!kept || !(x >= -margin && x <= factor.width + margin && y >= -margin && y <= factor.height + margin)) {
                cells[v] = {0, 0, -1};
                continue;
            }
            cells[v] = {clamped_int(std::ceil(x - kColumnMargin), 0, factor.width),
                        clamped_int(std::ceil(x + kColumnMargin), 0, factor.width),
                        clamped_int(std::ceil(y), 0, factor.height)};
        }
    });
    if (!mesh.solid_orientation.empty()) {
        // A triangle facing the eye has negative area times orientation (see view_orientation).
        out.back_facing = view_orientation(f);
        bool any_clipped = false;
        for (std::size_t v = 0; v < n && !any_clipped; ++v) any_clipped = !out.cells[v].kept();
        if (any_clipped) {  // the parts with a clipped corner
            out.clipped_parts.assign(mesh.triangle_count(), 0);
            for (std::size_t t = 0; t < mesh.triangle_count(); ++t)
                if (!out.kept(&mesh.triangles[3 * t])) out.clipped_parts[mesh.triangle_part[t]] = 1;
        }
    }
    return out;
}

// Whether a triangle of a solid faces away from the eye, beyond doubt (`facing`: ProjectedMesh::facing): its
// signed area beyond the rounding of its computation (a sliver of uncertain sign is drawn, which is always right).
bool faces_away(double facing, const ProjectedVertex* const v[3]) {
    const double d1x = v[1]->x - v[0]->x, d1y = v[1]->y - v[0]->y, d2x = v[2]->x - v[0]->x, d2y = v[2]->y - v[0]->y;
    const double a = d1x * d2y, b = d2x * d1y;
    return facing * (a - b) > 1e-12 * (std::fabs(a) + std::fabs(b));
}

Plane2 plane_through(const ScreenVertex& a, const ScreenVertex& b, const ScreenVertex& c, double va, double vb,
                     double vc, double inv_det) {
    double d1x = b.x - a.x, d1y = b.y - a.y, d2x = c.x - a.x, d2y = c.y - a.y;
    return {va, ((vb - va) * d2y - (vc - va) * d1y) * inv_det, ((vc - va) * d1x - (vb - va) * d2x) * inv_det};
}

// A triangle's three edges, set up once so that each row costs a multiply per edge crossed: an edge crosses row y
// at x = x0 + (y - y0) * slope, from its endpoint with the smaller (y, x), so that the two triangles sharing an
// edge compute the very same crossings.
struct EdgeTable {
    double lo[3], hi[3], x0[3], y0[3], slope[3];  // rows lo <= y < hi cross edge e

    template <class Vertex>
    explicit EdgeTable(const Vertex* const v[3]) {
        for (int e = 0; e < 3; ++e) {
            const Vertex& a = *v[e];
            const Vertex& b = *v[(e + 1) % 3];
            const bool a_first = a.y < b.y || (a.y == b.y && a.x < b.x);
            const Vertex& u = a_first ? a : b;
            const Vertex& w = a_first ? b : a;
            lo[e] = u.y, hi[e] = w.y, x0[e] = u.x, y0[e] = u.y;
            slope[e] = w.y > u.y ? (w.x - u.x) / (w.y - u.y) : 0.0;  // horizontal edges cross no row
        }
    }

    // The pixel centres [x_begin, x_end) of row y inside the triangle: the half-open fill rule, in one place for
    // the fill and for the coverage test. False when the row holds none.
    bool row_span(int y, int width, int& x_begin, int& x_end) const {
        double xs[2];
        int found = 0;
        for (int e = 0; e < 3 && found < 2; ++e)
            if (lo[e] <= y && y < hi[e]) xs[found++] = x0[e] + (y - y0[e]) * slope[e];
        if (found < 2) return false;
        x_begin = clamped_int(std::ceil(std::min(xs[0], xs[1])), 0, width);
        x_end = clamped_int(std::ceil(std::max(xs[0], xs[1])), 0, width);
        return x_begin < x_end;
    }
};

// Rows [first, last] of the intermediate image where the triangle covers pixel centres; false when it covers
// none, or faces away on a solid (counted in `culled`). Exact for triangles no clip plane touches (the usual
// case: most triangles of a dense mesh cover no pixel centre and are dropped here); others are bounded by their
// clipped polygon.
bool covered_rows(const RasterInput& in, const MeshData& mesh, const ProjectedMesh& projected, std::size_t t,
                  Setup& s, int& first, int& last, std::size_t& culled) {
    const Factorization& f = *in.factor;
    const std::int32_t* idx = &mesh.triangles[3 * t];
    const PixelCell& c0 = projected.cells[static_cast<std::size_t>(idx[0])];
    const PixelCell& c1 = projected.cells[static_cast<std::size_t>(idx[1])];
    const PixelCell& c2 = projected.cells[static_cast<std::size_t>(idx[2])];
    if (projected.kept(idx)) {
        // The corners' clamped pixel-centre rows and columns bound what the fill reaches.
        const int y0 = std::min(c0.row, std::min(c1.row, c2.row)), y1 = std::max(c0.row, std::max(c1.row, c2.row));
        if (y0 >= y1) return false;
        if (std::min(c0.column_lo, std::min(c1.column_lo, c2.column_lo)) >=
            std::max(c0.column_hi, std::max(c1.column_hi, c2.column_hi)))
            return false;
        const ProjectedVertex* v[3] = {&projected.vertices[static_cast<std::size_t>(idx[0])],
                                       &projected.vertices[static_cast<std::size_t>(idx[1])],
                                       &projected.vertices[static_cast<std::size_t>(idx[2])]};
        const double facing = projected.facing(mesh, t);
        if (facing != 0 && faces_away(facing, v)) {
            ++culled;
            return false;
        }
        // The first and last rows that hold pixel centres, searched from either end (rows between them may hold
        // none, as in a sliver: the fill finds that out again).
        const EdgeTable edges(v);
        int x0, x1;
        for (first = y0; first < y1 && !edges.row_span(first, f.width, x0, x1);) ++first;
        if (first == y1) return false;
        for (last = y1 - 1; !edges.row_span(last, f.width, x0, x1);) --last;
        return true;
    }
    if (!setup_polygon(in, mesh, projected, corners(in, mesh, t), s)) return false;
    double ymin = std::numeric_limits<double>::infinity(), ymax = -ymin;
    double xmin = ymin, xmax = ymax;
    for (const auto& p : s.screen)
        xmin = std::min(xmin, p.x), xmax = std::max(xmax, p.x), ymin = std::min(ymin, p.y), ymax = std::max(ymax, p.y);
    // Pixel centres covered lie in [ceil(lo), ceil(hi) - 1] on each axis (the fill rule is half open).
    if (!(std::max(0.0, std::ceil(xmin)) <= std::min(f.width - 1.0, std::ceil(xmax) - 1))) return false;
    first = static_cast<int>(std::max(0.0, std::ceil(ymin)));
    last = static_cast<int>(std::min(f.height - 1.0, std::ceil(ymax) - 1));
    return first <= last;
}

// What varies over a triangle's fragments, decided once per triangle: the key always; the colour unless the
// vertices share it; the shading unless it is an affine function of the colour that holds for the whole
// triangle (unlit, or a flat normal seen by an orthographic camera, where the view direction is constant); for a
// flat triangle of one colour in perspective, only the highlight (the diffuse part is the same everywhere).
enum class Varying { Key, KeyAndColour, Highlight, Everything };

// Lit colour = straight colour * gain + highlight, for triangles whose shading does not vary.
struct AffineShading {
    Float4 gain{1, 1, 1, 0}, highlight{0, 0, 0, 0};
};

// A value at the mesh triangle's corners, blended by barycentric coordinates: v0 + b1 (v1 - v0) + b2 (v2 - v0).
template <int N>
struct Blend {
    double v0[N], d1[N], d2[N];
    void set(const double v[3][N]) {
        for (int q = 0; q < N; ++q) v0[q] = v[0][q], d1[q] = v[1][q] - v[0][q], d2[q] = v[2][q] - v[0][q];
    }
    bool constant() const {
        for (int q = 0; q < N; ++q)
            if (d1[q] != 0 || d2[q] != 0) return false;
        return true;
    }
    double at(int q, double b1, double b2) const { return v0[q] + b1 * d1[q] + b2 * d2[q]; }
};

// What a mesh triangle's fragments are made from, set up once per triangle and band.
struct TriangleShading {
    Varying kind = Varying::Everything;
    Blend<4> rgba;      // straight colour
    Blend<3> normal;    // world normal (the face normal for flat meshes)
    Blend<3> position;  // world position (perspective: it sets the view direction)
    const Texture* texture = nullptr;  // the mesh's, multiplying the blended colour
    Blend<2> uv;                       // texture coordinates, with a texture
    AffineShading shading;  // kinds Key and KeyAndColour; kind Highlight: its gain
    // Kind Everything with one normal for the whole triangle (a flat mesh seen in perspective): its unit normal,
    // as every fragment would compute it.
    bool flat = false;
    float unit_normal[3] = {0, 0, 0};
    // One colour for the whole triangle (most props; always so for kinds Key and Highlight): that colour, as
    // every fragment would blend it (opacity clamped to 1). Never with a texture.
    bool one_colour = false;
    float colour[4] = {0, 0, 0, 0};
    // In perspective, whether its spans may be set up in single precision (see set_up_lanes).
    bool single_precision = false;
    // Kinds Highlight and Everything: the triangle's emission, added to each fragment's lit colour (the affine
    // kinds hold it in their highlight).
    Float4 emission{0, 0, 0, 0};
    const Shader* shader = nullptr;  // its mesh's
};

// Whether a perspective triangle's spans may be set up in single precision (set_up_lanes). There the direction to the
// eye comes out of terms as long as the triangle's size and its corner's distance from the eye, each rounded to about
// 6e-8 of itself, while the direction may be as short as the eye's distance from the triangle's plane: kept to
// within 16 times that (a relative error below 1e-6). A large triangle seen from close by or nearly edge on is set
// up one fragment at a time in double (a 2000-unit plane 0.01 units below the eye had its direction to the eye 1.3%
// off and its highlight 0.07 off the reference's: tests/test_render_hybrid.py).
bool single_precision_suffices(const TriangleShading& ts, const CameraView& view) {
    const Blend<3>& p = ts.position;
    const Vec3 to_corner = view.eye - Vec3{p.v0[0], p.v0[1], p.v0[2]};
    const Vec3 d1{p.d1[0], p.d1[1], p.d1[2]}, d2{p.d2[0], p.d2[1], p.d2[2]};
    const Vec3 n = cross(d1, d2);
    const double distance = std::fabs(dot(n, to_corner)) / length(n);  // NaN for a degenerate triangle: false
    return length(to_corner) + length(d1) + length(d2) <= 16 * distance;
}

// The straight colour and opacity at barycentrics (b1, b2) of a triangle whose colour varies: its corners' colours
// blended (opacity clamped to 1), times its texture there. False where the fragment is fully transparent.
inline bool varying_colour(const TriangleShading& ts, double b1, double b2, Float4& straight) {
    const double alpha = ts.rgba.at(3, b1, b2);
    if (!(alpha > 0)) {  // no texel makes it visible: the texture is not sampled
        straight = Float4{0, 0, 0, 0};
        return false;
    }
    straight = Float4{static_cast<float>(ts.rgba.at(0, b1, b2)), static_cast<float>(ts.rgba.at(1, b1, b2)),
                      static_cast<float>(ts.rgba.at(2, b1, b2)), static_cast<float>(std::min(alpha, 1.0))};
    if (!ts.texture) return true;
    straight *= ts.texture->sample(ts.uv.at(0, b1, b2), ts.uv.at(1, b1, b2));
    return straight[3] > 0;
}

// A normal blended at a fragment (or a triangle's one normal), made unit length in single precision like the
// image; zero stays zero (no orientation).
void unit_normal(const Blend<3>& normal, double b1, double b2, float out[3]) {
    for (int q = 0; q < 3; ++q) out[q] = static_cast<float>(normal.at(q, b1, b2));
    normalize3(out);
}

// Triangle t of the mesh, from its corners (as its polygon was set up).
TriangleShading triangle_shading(const RasterInput& in, const MeshData& mesh, const Shader& shader, std::size_t t,
                                 const std::array<std::int32_t, 3>& idx) {
    TriangleShading ts;
    ts.shader = &shader;
    const bool perspective = in.view->perspective;
    double rgba[3][4], normal[3][3], position[3][3];
    for (int c = 0; c < 3; ++c) {
        const std::size_t v = static_cast<std::size_t>(idx[c]);
        const float* col = mesh.color(t, v);
        for (int q = 0; q < 4; ++q) rgba[c][q] = col[q];
        // Positions set the view direction in perspective only.
        for (int q = 0; q < 3; ++q) position[c][q] = perspective ? mesh.vertices[3 * v + q] : 0.0;
    }
    const bool smooth = !mesh.normals.empty();
    const Vec3 face = smooth ? Vec3{} : normalized(cross(mesh.vertex(idx[1]) - mesh.vertex(idx[0]),
                                                        mesh.vertex(idx[2]) - mesh.vertex(idx[0])));
    for (int c = 0; c < 3; ++c)
        for (int q = 0; q < 3; ++q)
            normal[c][q] = smooth ? double(mesh.normals[3 * static_cast<std::size_t>(idx[c]) + q]) : face[q];
    ts.rgba.set(rgba);
    if (mesh.texture) {
        ts.texture = mesh.texture.get();
        double uv[3][2];
        for (int c = 0; c < 3; ++c)
            for (int q = 0; q < 2; ++q) uv[c][q] = mesh.uvs[2 * static_cast<std::size_t>(idx[c]) + q];
        ts.uv.set(uv);
    }
    const bool one_colour = ts.rgba.constant() && !ts.texture;
    if (one_colour) {
        ts.one_colour = true;
        for (int q = 0; q < 4; ++q) ts.colour[q] = static_cast<float>(ts.rgba.v0[q]);
        ts.colour[3] = std::min(ts.colour[3], 1.0f);
    }
    ts.normal.set(normal);
    ts.position.set(position);
    // Only lit spans of one colour are set up four at a time (light_span).
    ts.single_precision = perspective && mesh.lit && one_colour && single_precision_suffices(ts, *in.view);
    if (!mesh.lit || (!perspective && ts.normal.constant())) {
        if (mesh.lit) {
            const Vec3 n = normalized({ts.normal.v0[0], ts.normal.v0[1], ts.normal.v0[2]});
            shader.affine(n, in.view->to_eye({0, 0, 0}), ts.shading.gain, ts.shading.highlight);
        }
        ts.shading.highlight += mesh.emitted(t);
        ts.kind = one_colour ? Varying::Key : Varying::KeyAndColour;
        return ts;
    }
    ts.emission = mesh.emitted(t);
    if (ts.normal.constant()) {
        ts.flat = true;
        unit_normal(ts.normal, 0, 0, ts.unit_normal);
        if (one_colour && !shader.is_metal()) {  // a metal's gain takes its highlight: it varies too
            ts.kind = Varying::Highlight;  // only in perspective: orthographic flat triangles are kind Key
            ts.shading.gain = shader.diffuse_gain(ts.unit_normal);
        }
    }
    return ts;
}

struct TriangleFill {
    const RasterInput* in;
    const TriangleShading* shading;
    const ScreenVertex* v[3];
    Plane2 w;
    std::array<Plane2, kAttrs> attr;  // key * w, b1 * w, b2 * w
    int row_begin, row_end, width;
    SpanLighting* span;  // the worker's (kinds Highlight and Everything)
};

// Whether a triangle's fragments share its unit normal, and its one colour: by definition for kind Highlight
// (and Key, for the colour), else as the triangle says.
template <Varying Kind>
bool has_flat_normal(const TriangleShading& ts) {
    return Kind == Varying::Highlight || ts.flat;
}
template <Varying Kind>
bool has_one_colour(const TriangleShading& ts) {
    return Kind == Varying::Key || Kind == Varying::Highlight || ts.one_colour;
}

// Kinds Highlight and Everything light the fragments of a span of at least kLitAheadSpan pixels before they are
// inserted, four at a time (lane by lane as Shader::affine lights one, so each comes out the same; in perspective,
// spans of one colour are set up four at a time too, which differs from one by one only by rounding: set_up_lanes):
// a fragment's lighting is a long chain of square roots and divisions, and four side by side take little longer
// than one.
// Lit planes in perspective: scan conversion -31%; the Fig. 4 sphere's spans are shorter and lit one by one.
constexpr int kLitAheadSpan = 4;

// What lighting a fragment of kind Highlight or Everything at barycentrics (b1, b2) starts from: its straight
// colour and opacity, its normal (flat triangles: the face's, unit length; else blended, not yet unit length) and
// in perspective its direction to the eye (not yet unit length). False where it is fully transparent.
// Inlined where the fragments are stepped through (as a call it was a fifth of a lit perspective fill).
template <bool Perspective, Varying Kind>
__attribute__((always_inline)) inline bool surface_at(const TriangleShading& ts, const CameraView& view, double b1,
                                                      double b2, Float4& straight, float normal[3], float to_eye[3]) {
    for (int q = 0; q < 3; ++q) {
        normal[q] = has_flat_normal<Kind>(ts) ? ts.unit_normal[q] : static_cast<float>(ts.normal.at(q, b1, b2));
        if constexpr (Perspective) to_eye[q] = static_cast<float>(view.eye[q] - ts.position.at(q, b1, b2));
    }
    if (!has_one_colour<Kind>(ts)) return varying_colour(ts, b1, b2, straight);
    straight = Float4{ts.colour[0], ts.colour[1], ts.colour[2], ts.colour[3]};
    return ts.colour[3] > 0;
}

// Perspective spans of one colour (most lit props under Blender's cameras): each group of four fragments' key,
// direction to the eye and (unless the triangle is flat) normal, set up at once in single precision rather than one
// by one in double: the Fig. 4 planes' perspective scan conversion -23% of its instructions, -0.04 to -0.09 ms a
// frame at sampling_rate=1 and -0.15 ms at the default rate (in-process A/B). For the triangles it takes
// (single_precision_suffices), images differ from the one-by-one set-up by rounding only (at most 2e-6 in the tests'
// and the benchmarks' scenes).
void set_up_lanes(const TriangleFill& t, double ww, const double val[kAttrs], std::size_t padded, int count, bool flat,
                  SpanLighting& out) {
    const TriangleShading& ts = *t.shading;
    // What the loop reads, converted once and held in locals (the key's store may alias anything).
    struct Stepped {  // along the span, at fragment i
        Float4 start, step;
        Float4 at(Float4 i) const { return start + step * i; }
    };
    struct Blended {  // at barycentrics (b1, b2)
        Float4 v0, d1, d2;
        Float4 at(Float4 b1, Float4 b2) const { return v0 + b1 * d1 + b2 * d2; }
    };
    auto stepped = [](double start, double step) {
        return Stepped{splat(static_cast<float>(start)), splat(static_cast<float>(step))};
    };
    const Stepped w = stepped(ww, t.w.vx), key_w = stepped(val[0], t.attr[0].vx), b1_w = stepped(val[1], t.attr[1].vx),
                  b2_w = stepped(val[2], t.attr[2].vx);
    Blended to_eye[3], normal[3];
    for (int q = 0; q < 3; ++q) {
        const Blend<3>& p = ts.position;
        const Blend<3>& n = ts.normal;
        to_eye[q] = {splat(static_cast<float>(t.in->view->eye[q] - p.v0[q])), splat(static_cast<float>(-p.d1[q])),
                     splat(static_cast<float>(-p.d2[q]))};
        normal[q] = {splat(static_cast<float>(n.v0[q])), splat(static_cast<float>(n.d1[q])),
                     splat(static_cast<float>(n.d2[q]))};
    }
    const int visible = ts.colour[3] > 0 ? -1 : 0;
    const Int4 shown{visible, visible, visible, visible};
    const Float4 last = splat(static_cast<float>(count));
    for (std::size_t first = 0; first < padded; first += 4) {
        const Float4 i = Float4{0, 1, 2, 3} + splat(static_cast<float>(first));
        const Float4 w_i = w.at(i);
        const Int4 in_front = w_i > splat(0.0f);
        const Float4 inv = in_front ? splat(1.0f) / w_i : splat(1.0f);
        const Float4 key = key_w.at(i) * inv, b1 = b1_w.at(i) * inv, b2 = b2_w.at(i) * inv;
        const Int4 valid = in_front & (i < last) & shown;
        const std::size_t group = 3 * (first >> 2);
        for (int q = 0; q < 3; ++q) {
            out.to_eye[group + q] = to_eye[q].at(b1, b2);
            if (!flat) out.normal[group + q] = normal[q].at(b1, b2);
        }
        for (int lane = 0; lane < 4; ++lane) out.valid[first + static_cast<std::size_t>(lane)] = valid[lane] != 0;
        std::memcpy(&out.key[first], &key, sizeof key);
    }
}

template <bool Perspective, Varying Kind>
void light_span(const TriangleFill& t, double ww, const double* interpolants, int count, SpanLighting& out) {
    const TriangleShading& ts = *t.shading;
    const Shader& shader = *ts.shader;
    const std::size_t padded = (static_cast<std::size_t>(count) + 3) & ~std::size_t{3};
    out.resize(padded);
    double val[kAttrs];
    std::copy(interpolants, interpolants + kAttrs, val);
    // A flat triangle's normal and a triangle's one colour are the same in every lane: not stored per fragment.
    const bool flat = has_flat_normal<Kind>(ts), one_colour = has_one_colour<Kind>(ts);
    const Float4 colour{ts.colour[0], ts.colour[1], ts.colour[2], ts.colour[3]};
    if (Perspective && one_colour && ts.single_precision) {
        set_up_lanes(t, ww, val, padded, count, flat, out);
    } else {
        // Per fragment, as the insertion steps through them: the barycentrics, the straight colour, and the
        // unnormalised normal and direction to the eye, lane by lane.
        for (std::size_t i = 0; i < padded; ++i) {
            const bool in_front = !Perspective || ww > 0;
            const double inv = Perspective && in_front ? 1.0 / ww : 1.0;
            const double b1 = val[1] * inv, b2 = val[2] * inv;
            out.key[i] = static_cast<float>(val[0] * inv);
            for (int q = 0; q < kAttrs; ++q) val[q] += t.attr[q].vx;
            if constexpr (Perspective) ww += t.w.vx;
            Float4 straight;
            float normal[3], to_eye[3] = {0, 0, 0};
            const bool opaque_enough =
                surface_at<Perspective, Kind>(ts, *t.in->view, b1, b2, straight, normal, to_eye);
            out.valid[i] = opaque_enough && in_front && i < static_cast<std::size_t>(count);
            if (!one_colour) out.straight[i] = straight;
            const std::size_t lane = i & 3, group = 3 * (i >> 2);
            for (int q = 0; q < 3; ++q) {
                if (!flat) out.normal[group + q][lane] = normal[q];
                if constexpr (Perspective) out.to_eye[group + q][lane] = to_eye[q];
            }
        }
    }
    Float4 flat_normal[3] = {splat(ts.unit_normal[0]), splat(ts.unit_normal[1]), splat(ts.unit_normal[2])};
    for (std::size_t first = 0; first < padded; first += 4) {
        Float4* const normal = flat ? flat_normal : &out.normal[3 * (first >> 2)];
        Float4* const to_eye = Perspective ? &out.to_eye[3 * (first >> 2)] : nullptr;
        if (!flat) normalize_lanes(normal);
        if (Perspective) normalize_lanes(to_eye);
        Float4 gain[4], highlight[4];
        if constexpr (Kind == Varying::Highlight) {
            shader.specular_highlight4(normal, to_eye, highlight);
            for (int i = 0; i < 4; ++i) gain[i] = ts.shading.gain;
        } else {
            shader.lighting4(normal, to_eye, gain, highlight);
        }
        for (std::size_t i = 0; i < 4; ++i) {
            const Float4 straight = one_colour ? colour : out.straight[first + i];
            out.lit[first + i] = premultiplied(
                Float4{straight[0], straight[1], straight[2], 0} * gain[i] + highlight[i] + ts.emission, straight[3]);
        }
    }
}

template <bool Perspective, Varying Kind>
void fill_triangle(const TriangleFill& t, ZlistBuffer& zlists) {
    // Kind Key needs the key alone; the others the barycentrics too.
    constexpr int used = Kind == Varying::Key ? 1 : kAttrs;
    const TriangleShading& ts = *t.shading;
    const ScreenVertex& a = *t.v[0];
    const ScreenVertex& b = *t.v[1];
    const ScreenVertex& c = *t.v[2];
    double ymin = std::min({a.y, b.y, c.y}), ymax = std::max({a.y, b.y, c.y});
    int y0 = clamped_int(std::ceil(ymin), t.row_begin, t.row_end);
    int y1 = clamped_int(std::ceil(ymax), t.row_begin, t.row_end);
    // A fully transparent triangle of one colour has nothing to composite.
    if ((Kind == Varying::Key || Kind == Varying::Highlight) && !(ts.colour[3] > 0)) return;
    Float4 flat{};  // kind Key: the fragments' lit colour, premultiplied
    if constexpr (Kind == Varying::Key)
        flat = premultiplied(
            Float4{ts.colour[0], ts.colour[1], ts.colour[2], 0} * ts.shading.gain + ts.shading.highlight, ts.colour[3]);
    const EdgeTable edges(t.v);
    // The steps along a row, in locals: the fragments' stores (memcpy) may alias anything the fill reads
    // through a pointer, which was then reloaded for every fragment.
    double step[used];
    for (int q = 0; q < used; ++q) step[q] = t.attr[q].vx;
    const double w_step = Perspective ? t.w.vx : 0.0;  // orthographic fills leave t.w unset
    for (int y = y0, x0, x1; y < y1; ++y) {
        if (!edges.row_span(y, t.width, x0, x1)) continue;
        // Step the interpolants along the span (premultiplied by w, see ScreenVertex).
        const double dx0 = x0 - a.x, dy = y - a.y;
        double ww = Perspective ? t.w.v0 + t.w.vx * dx0 + t.w.vy * dy : 1.0;
        double val[used];
        for (int q = 0; q < used; ++q) val[q] = t.attr[q].v0 + t.attr[q].vx * dx0 + t.attr[q].vy * dy;
        // Fragment x of the span, in order: false where there is none (behind the eye, or fully transparent:
        // nothing to composite). The interpolants step once per pixel, fragment or not.
        constexpr bool lit = Kind == Varying::Highlight || Kind == Varying::Everything;
        // Spans of a few pixels (a dense mesh's) are lit fragment by fragment: four lanes would mostly idle.
        if (lit && x1 - x0 >= kLitAheadSpan) {
            light_span<Perspective, Kind>(t, ww, val, x1 - x0, *t.span);
            // Inserted by a loop of their own, with the span's arrays at hand: the Fig. 4 planes' perspective scan
            // conversion 8% fewer instructions, -0.007 ms a frame (-0.014 ms at the default rate), in-process A/B.
            const float* const keys = t.span->key.data();
            const Float4* const lit_colours = t.span->lit.data();
            const std::uint32_t* const valid = t.span->valid.data();
            std::size_t fragment = 0;
            zlists.insert_row(y, x0, x1, [&](float& key, Float4& colour) {
                const std::size_t i = fragment++;
                key = keys[i], colour = lit_colours[i];
                return valid[i] != 0;
            });
            continue;
        }
        zlists.insert_row(y, x0, x1, [&](float& key, Float4& colour) {
            const bool in_front = !Perspective || ww > 0;
            const double inv = Perspective && in_front ? 1.0 / ww : 1.0;
            double here[used];  // this pixel's interpolants; the next pixel's are stepped to at once
            for (int q = 0; q < used; ++q) here[q] = val[q], val[q] += step[q];
            if constexpr (Perspective) ww += w_step;
            if (!in_front) return false;
            key = static_cast<float>(here[0] * inv);
            if constexpr (Kind == Varying::Key) {
                colour = flat;
                return true;
            } else if constexpr (lit) {
                Float4 straight;
                float normal[3], to_eye[3];
                const double b1 = here[1] * inv, b2 = here[2] * inv;
                if (!surface_at<Perspective, Kind>(ts, *t.in->view, b1, b2, straight, normal, to_eye)) return false;
                if (!has_flat_normal<Kind>(ts)) normalize3(normal);
                if constexpr (Perspective) normalize3(to_eye);
                Float4 gain, highlight;
                if constexpr (Kind == Varying::Highlight) {
                    gain = ts.shading.gain, highlight = ts.shader->specular_highlight(normal, Perspective ? to_eye : nullptr);
                } else {
                    ts.shader->affine(normal, Perspective ? to_eye : nullptr, gain, highlight);
                }
                colour = premultiplied(Float4{straight[0], straight[1], straight[2], 0} * gain + highlight + ts.emission,
                                       straight[3]);
                return true;
            } else {  // kind KeyAndColour
                Float4 straight;
                if (!varying_colour(ts, here[1] * inv, here[2] * inv, straight)) return false;
                colour = premultiplied(Float4{straight[0], straight[1], straight[2], 0} * ts.shading.gain +
                                           ts.shading.highlight,
                                       straight[3]);
                return true;
            }
        });
    }
}

void rasterize_triangle(const RasterInput& in, const TriangleShading& ts, const ScreenVertex& a,
                        const ScreenVertex& b, const ScreenVertex& c, int row_begin, int row_end, ZlistBuffer& zlists,
                        int width, SpanLighting& span) {
    double det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
    if (!(std::fabs(det) > 1e-300)) return;  // degenerate: covers no pixel centre
    const bool perspective = in.view->perspective;
    TriangleFill t;  // every field set below (no clearing pass first: most triangles draw a pixel or two)
    t.in = &in, t.shading = &ts, t.v[0] = &a, t.v[1] = &b, t.v[2] = &c;
    t.row_begin = row_begin, t.row_end = row_end, t.width = width, t.span = &span;
    const double inv_det = 1.0 / det;
    if (perspective) t.w = plane_through(a, b, c, a.w, b.w, c.w, inv_det);  // orthographic fills never read it
    for (int q = 0; q < (ts.kind == Varying::Key ? 1 : kAttrs); ++q)
        t.attr[q] = plane_through(a, b, c, a.attr_w[q], b.attr_w[q], c.attr_w[q], inv_det);
    // The one dispatch point of the fill kernels.
    switch (ts.kind) {
        case Varying::Key:
            return perspective ? fill_triangle<true, Varying::Key>(t, zlists)
                               : fill_triangle<false, Varying::Key>(t, zlists);
        case Varying::KeyAndColour:
            return perspective ? fill_triangle<true, Varying::KeyAndColour>(t, zlists)
                               : fill_triangle<false, Varying::KeyAndColour>(t, zlists);
        case Varying::Highlight:
            return fill_triangle<true, Varying::Highlight>(t, zlists);  // chosen in perspective only
        case Varying::Everything:
            return perspective ? fill_triangle<true, Varying::Everything>(t, zlists)
                               : fill_triangle<false, Varying::Everything>(t, zlists);
    }
}

// How many drawn triangles ahead the fill asks for data (see rasterize).
constexpr std::size_t kAhead = 4;

void prefetch_indices(const std::vector<const MeshData*>& meshes, const DrawnTriangle& d) {
    __builtin_prefetch(&meshes[d.mesh]->triangles[3 * static_cast<std::size_t>(d.triangle)]);
}

void prefetch_vertices(const std::vector<const MeshData*>& meshes, const std::vector<ProjectedMesh>& projected,
                       const DrawnTriangle& d) {
    const MeshData& mesh = *meshes[d.mesh];
    const std::int32_t* idx = &mesh.triangles[3 * static_cast<std::size_t>(d.triangle)];
    for (int c = 0; c < 3; ++c) {
        const std::size_t v = static_cast<std::size_t>(idx[c]);
        __builtin_prefetch(&projected[d.mesh].vertices[v]);
        __builtin_prefetch(&mesh.vertices[3 * v]);
        if (!mesh.normals.empty()) __builtin_prefetch(&mesh.normals[3 * v]);
        if (!mesh.uniform_color) __builtin_prefetch(mesh.color(d.triangle, v));
    }
}

}  // namespace

RasterCounts rasterize(const RasterInput& in, ZlistBuffer& zlists, Workers& workers) {
    const Factorization& f = *in.factor;
    const int bands = zlists.band_count(), band_rows = zlists.band_rows();
    if (bands == 0) return {};
    const auto& meshes = *in.meshes;

    // Which triangles cover pixel centres, and in which bands: in parallel over chunks of all triangles, each
    // chunk keeping its own list (most triangles of a dense mesh cover none, so the lists are short).
    std::vector<std::size_t> mesh_begin(meshes.size() + 1, 0);  // triangles numbered across the meshes
    for (std::size_t m = 0; m < meshes.size(); ++m) mesh_begin[m + 1] = mesh_begin[m] + meshes[m]->triangle_count();
    std::vector<ProjectedMesh> projected;
    for (const MeshData* mesh : meshes) projected.push_back(project_vertices(in, *mesh, workers));
    std::vector<Setup> setups(static_cast<std::size_t>(workers.size()));
    std::vector<ClipPlane> polygon_planes = in.clip_planes;
    if (std::isfinite(in.guard_margin))
        for (const ClipPlane& plane : guard_band(f, in.guard_margin)) polygon_planes.push_back(plane);
    for (Setup& s : setups) s.polygon_planes = polygon_planes;
    // Chunks of up to 4096 triangles, and at least four per worker where there are enough: a prop of a few hundred
    // triangles (the Fig. 4 sphere) was one chunk, tested on one thread while the others waited.
    const std::size_t total = mesh_begin.back();
    const std::size_t chunk = std::clamp<std::size_t>(total / (4 * static_cast<std::size_t>(workers.size())), 128, 4096);
    std::vector<std::vector<DrawnTriangle>> found((total + chunk - 1) / chunk);
    std::vector<std::size_t> culled(found.size(), 0);
    workers.parallel_for(found.size(), [&](std::size_t c, int worker) {
        const std::size_t end = std::min(total, (c + 1) * chunk);
        std::size_t m = static_cast<std::size_t>(std::upper_bound(mesh_begin.begin(), mesh_begin.end(), c * chunk) -
                                                 mesh_begin.begin()) - 1;
        std::vector<DrawnTriangle> list;  // filled here, stored once: neighbouring chunks' vectors share lines
        std::size_t faced_away = 0;
        for (std::size_t g = c * chunk; g < end; ++g) {
            while (g >= mesh_begin[m + 1]) ++m;
            const std::size_t t = g - mesh_begin[m];
            int first = 0, last = -1;
            if (covered_rows(in, *meshes[m], projected[m], t, setups[static_cast<std::size_t>(worker)], first, last,
                             faced_away))
                list.push_back({static_cast<std::uint32_t>(m), static_cast<std::uint32_t>(t), first / band_rows,
                                last / band_rows});
        }
        found[c] = std::move(list);
        culled[c] = faced_away;
    });
    std::vector<DrawnTriangle> drawn;  // in mesh and triangle order, whatever the threads did
    for (auto& list : found) drawn.insert(drawn.end(), list.begin(), list.end());
    // Bucket them by band (counting sort, deterministic).
    std::vector<std::size_t> band_begin(static_cast<std::size_t>(bands) + 1, 0);
    for (const DrawnTriangle& d : drawn)
        for (int b = d.first_band; b <= d.last_band; ++b) ++band_begin[static_cast<std::size_t>(b) + 1];
    for (int b = 0; b < bands; ++b) band_begin[b + 1] += band_begin[b];
    std::vector<std::uint32_t> bucket(band_begin.back());
    std::vector<std::size_t> fill(band_begin.begin(), band_begin.end() - 1);
    for (std::size_t n = 0; n < drawn.size(); ++n)
        for (int b = drawn[n].first_band; b <= drawn[n].last_band; ++b)
            bucket[fill[static_cast<std::size_t>(b)]++] = static_cast<std::uint32_t>(n);

    workers.parallel_for(static_cast<std::size_t>(bands), [&](std::size_t band, int worker) {
        int row_begin = static_cast<int>(band) * band_rows;
        int row_end = std::min(f.height, row_begin + band_rows);
        Setup& setup = setups[static_cast<std::size_t>(worker)];
        const std::vector<ScreenVertex>& poly = setup.screen;
        const std::size_t end = band_begin[band + 1];
        for (std::size_t n = band_begin[band]; n < end; ++n) {
            // The drawn triangles of a dense mesh lie scattered through its arrays: ask for what triangles a
            // few places ahead will read (their indices first, then their vertices' data) so that it arrives
            // while this one is filled.
            if (n + 2 * kAhead < end) prefetch_indices(meshes, drawn[bucket[n + 2 * kAhead]]);
            if (n + kAhead < end) prefetch_vertices(meshes, projected, drawn[bucket[n + kAhead]]);
            const DrawnTriangle& d = drawn[bucket[n]];
            const MeshData& mesh = *meshes[d.mesh];
            const std::array<std::int32_t, 3> idx = corners(in, mesh, d.triangle);
            if (!setup_polygon(in, mesh, projected[d.mesh], idx, setup)) continue;
            const TriangleShading ts = triangle_shading(in, mesh, (*in.shaders)[d.mesh], d.triangle, idx);
            for (std::size_t v = 1; v + 1 < poly.size(); ++v)
                rasterize_triangle(in, ts, poly[0], poly[v], poly[v + 1], row_begin, row_end, zlists, f.width,
                                   setup.span);
        }
        zlists.finish_band(static_cast<int>(band));
    });
    return {drawn.size(), std::accumulate(culled.begin(), culled.end(), std::size_t{0})};
}

}  // namespace hsw
