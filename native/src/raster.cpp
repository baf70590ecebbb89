#include "hsw/raster.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "hsw/parallel.h"

namespace hsw {

namespace {

// Per-vertex values interpolated across a triangle: key, straight RGBA, world normal, world position.
constexpr int kAttrs = 11;
using Attrs = std::array<double, kAttrs>;

struct ClipVertex {
    Vec3 p;  // permuted space
    Attrs attr;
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
                for (int q = 0; q < kAttrs; ++q) c.attr[q] = u.attr[q] + (v.attr[q] - u.attr[q]) * t;
                tmp.push_back(c);
            }
        }
        std::swap(poly, tmp);
    }
}

struct ScreenVertex {
    double x, y, w;
    Attrs attr_w;  // attributes times w (perspective-correct interpolation)
};

// Linear function over the intermediate image: value(x, y) = v0 + vx * (x - x0) + vy * (y - y0).
struct Plane2 {
    double v0, vx, vy;
};

struct TriangleRef {
    std::uint32_t mesh, triangle;
};

struct Setup {
    std::vector<ClipVertex> poly, tmp;
};

// Clipped polygon of one triangle in intermediate coordinates; false when nothing is left.
bool setup_polygon(const RasterInput& in, const MeshData& mesh, std::size_t t, Setup& s,
                   std::vector<ScreenVertex>& out) {
    const Factorization& f = *in.factor;
    const std::int32_t* idx = &mesh.triangles[3 * t];
    Vec3 world[3];
    for (int c = 0; c < 3; ++c) world[c] = mesh.vertex(static_cast<std::size_t>(idx[c]));
    Vec3 face = normalized(cross(world[1] - world[0], world[2] - world[0]));
    s.poly.clear();
    for (int c = 0; c < 3; ++c) {
        ClipVertex v;
        v.p = f.world_to_perm.point(world[c]);
        v.attr[0] = f.key(v.p.z);
        const float* col = mesh.per_vertex_colors ? &mesh.colors[4 * static_cast<std::size_t>(idx[c])]
                                                  : &mesh.colors[4 * t];
        for (int q = 0; q < 4; ++q) v.attr[1 + q] = col[q];
        Vec3 n = face;
        if (!mesh.normals.empty()) {
            const float* nn = &mesh.normals[3 * static_cast<std::size_t>(idx[c])];
            n = {nn[0], nn[1], nn[2]};
        }
        for (int q = 0; q < 3; ++q) v.attr[5 + q] = n[q], v.attr[8 + q] = world[c][q];
        s.poly.push_back(v);
    }
    clip_polygon(s.poly, in.clip_planes, s.tmp);
    if (s.poly.size() < 3) return false;
    out.clear();
    for (const ClipVertex& v : s.poly) {
        ScreenVertex sv;
        f.to_intermediate(v.p, sv.x, sv.y, sv.w);
        for (int q = 0; q < kAttrs; ++q) sv.attr_w[q] = v.attr[q] * sv.w;
        out.push_back(sv);
    }
    return true;
}

// Each mesh vertex once: its intermediate-image position, and whether every clip plane keeps it.
struct ProjectedVertex {
    float x, y;
    bool kept;
};

std::vector<ProjectedVertex> project_vertices(const RasterInput& in, const MeshData& mesh, Workers& workers) {
    const Factorization& f = *in.factor;
    std::vector<ProjectedVertex> out(mesh.vertex_count());
    const std::size_t chunk = 8192;
    workers.parallel_for((out.size() + chunk - 1) / chunk, [&](std::size_t c, int) {
        for (std::size_t v = c * chunk; v < std::min(out.size(), (c + 1) * chunk); ++v) {
            const Vec3 p = f.world_to_perm.point(mesh.vertex(v));
            bool kept = true;
            for (const ClipPlane& plane : in.clip_planes) kept = kept && plane.signed_distance(p) <= 0;
            double x = 0, y = 0, w;
            if (kept) f.to_intermediate(p, x, y, w);
            out[v] = {static_cast<float>(x), static_cast<float>(y), kept};
        }
    });
    return out;
}

// Bounding box of the triangle's clipped polygon in the intermediate image: from the projected vertices when
// no clip plane touches it (the usual case), else from the full set-up.
bool screen_bounds(const RasterInput& in, const MeshData& mesh, const std::vector<ProjectedVertex>& projected,
                   std::size_t t, Setup& s, std::vector<ScreenVertex>& poly, double lo[2], double hi[2]) {
    const std::int32_t* idx = &mesh.triangles[3 * t];
    const ProjectedVertex &a = projected[idx[0]], &b = projected[idx[1]], &c = projected[idx[2]];
    if (a.kept && b.kept && c.kept) {
        // Float positions: widen by a little so that no covered pixel centre is lost to rounding.
        constexpr double slack = 1e-3;
        lo[0] = std::min({a.x, b.x, c.x}) - slack, hi[0] = std::max({a.x, b.x, c.x}) + slack;
        lo[1] = std::min({a.y, b.y, c.y}) - slack, hi[1] = std::max({a.y, b.y, c.y}) + slack;
        return true;
    }
    if (!setup_polygon(in, mesh, t, s, poly)) return false;
    lo[0] = lo[1] = std::numeric_limits<double>::infinity(), hi[0] = hi[1] = -lo[0];
    for (const auto& v : poly)
        lo[0] = std::min(lo[0], v.x), hi[0] = std::max(hi[0], v.x), lo[1] = std::min(lo[1], v.y), hi[1] = std::max(hi[1], v.y);
    return true;
}

Plane2 plane_through(const ScreenVertex& a, const ScreenVertex& b, const ScreenVertex& c, double va, double vb,
                     double vc, double inv_det) {
    double d1x = b.x - a.x, d1y = b.y - a.y, d2x = c.x - a.x, d2y = c.y - a.y;
    return {va, ((vb - va) * d2y - (vc - va) * d1y) * inv_det, ((vc - va) * d1x - (vb - va) * d2x) * inv_det};
}

// x where the edge crosses row y, computed from the endpoint with smaller (y, x) so shared edges agree.
double edge_x(const ScreenVertex& a, const ScreenVertex& b, double y) {
    bool a_first = a.y < b.y || (a.y == b.y && a.x < b.x);
    const ScreenVertex& u = a_first ? a : b;
    const ScreenVertex& v = a_first ? b : a;
    return u.x + (y - u.y) * (v.x - u.x) / (v.y - u.y);
}

void rasterize_triangle(const RasterInput& in, bool lit, const ScreenVertex& a, const ScreenVertex& b,
                        const ScreenVertex& c, int row_begin, int row_end, ZlistBuffer& zlists, int width) {
    double det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
    if (!(std::fabs(det) > 1e-300)) return;  // degenerate: covers no pixel centre
    double inv_det = 1.0 / det;
    Plane2 w = plane_through(a, b, c, a.w, b.w, c.w, inv_det);
    const int used = !lit ? 5 : (in.view->perspective ? kAttrs : 8);
    std::array<Plane2, kAttrs> attr;
    for (int q = 0; q < used; ++q) attr[q] = plane_through(a, b, c, a.attr_w[q], b.attr_w[q], c.attr_w[q], inv_det);

    double ymin = std::min({a.y, b.y, c.y}), ymax = std::max({a.y, b.y, c.y});
    int y0 = std::max(row_begin, static_cast<int>(std::ceil(ymin)));
    int y1 = std::min(row_end, static_cast<int>(std::ceil(ymax)));
    const ScreenVertex* v[3] = {&a, &b, &c};
    for (int y = y0; y < y1; ++y) {
        double xs[2];
        int found = 0;
        for (int e = 0; e < 3 && found < 2; ++e) {
            const ScreenVertex& p = *v[e];
            const ScreenVertex& q = *v[(e + 1) % 3];
            double lo = std::min(p.y, q.y), hi = std::max(p.y, q.y);
            if (lo <= y && y < hi) xs[found++] = edge_x(p, q, y);
        }
        if (found < 2) continue;
        double xl = std::min(xs[0], xs[1]), xr = std::max(xs[0], xs[1]);
        int x0 = std::max(0, static_cast<int>(std::ceil(xl)));
        int x1 = std::min(width, static_cast<int>(std::ceil(xr)));
        // Step the interpolants along the span: key and RGBA always, the normal when lit, the position when lit
        // in perspective (where it sets the view direction).
        const double dx0 = x0 - a.x, dy = y - a.y;
        double ww = w.v0 + w.vx * dx0 + w.vy * dy;
        double val[kAttrs] = {};
        for (int q = 0; q < used; ++q) val[q] = attr[q].v0 + attr[q].vx * dx0 + attr[q].vy * dy;
        for (int x = x0; x < x1; ++x, ww += w.vx) {
            if (ww > 0) {
                const double inv = 1.0 / ww;
                if (val[4] * inv > 0) {  // a fully transparent fragment has nothing to composite
                    float rgba[4] = {static_cast<float>(val[1] * inv), static_cast<float>(val[2] * inv),
                                     static_cast<float>(val[3] * inv), static_cast<float>(std::min(val[4] * inv, 1.0))};
                    Vec3 normal = lit ? normalized({val[5], val[6], val[7]}) : Vec3{};
                    Vec3 position{val[8] * inv, val[9] * inv, val[10] * inv};
                    zlists.insert(x, y, shade_fragment(*in.shader, lit, rgba, normal, position, *in.view,
                                                       static_cast<float>(val[0] * inv)));
                }
            }
            for (int q = 0; q < used; ++q) val[q] += attr[q].vx;
        }
    }
}

}  // namespace

ZNode shade_fragment(const Shader& shader, bool lit, const float rgba[4], Vec3 normal, Vec3 position,
                     const CameraView& view, float key) {
    ZNode node{};
    node.key = key;
    node.a = rgba[3];
    float out[3] = {rgba[0], rgba[1], rgba[2]};
    if (lit) shader.shade(rgba, normal, view.to_eye(position), out);
    node.r = out[0], node.g = out[1], node.b = out[2];
    return node;
}

std::size_t rasterize(const RasterInput& in, ZlistBuffer& zlists, Workers& workers) {
    const Factorization& f = *in.factor;
    const int bands = zlists.band_count(), band_rows = zlists.band_rows();
    if (bands == 0) return 0;
    const auto& meshes = *in.meshes;

    // Bucket triangles by the bands their clipped polygon spans (counting sort, deterministic).
    std::vector<TriangleRef> refs;
    std::vector<std::pair<int, int>> band_range;
    for (std::size_t m = 0; m < meshes.size(); ++m)
        for (std::size_t t = 0; t < meshes[m]->triangle_count(); ++t)
            refs.push_back({static_cast<std::uint32_t>(m), static_cast<std::uint32_t>(t)});
    band_range.assign(refs.size(), {0, -1});
    std::vector<std::vector<ProjectedVertex>> projected;
    for (const MeshData* mesh : meshes) projected.push_back(project_vertices(in, *mesh, workers));
    std::vector<Setup> setups(static_cast<std::size_t>(workers.size()));
    std::vector<std::vector<ScreenVertex>> polys(static_cast<std::size_t>(workers.size()));
    const std::size_t chunk = 4096;
    workers.parallel_for((refs.size() + chunk - 1) / chunk, [&](std::size_t c, int worker) {
        for (std::size_t r = c * chunk; r < std::min(refs.size(), (c + 1) * chunk); ++r) {
            double lo[2], hi[2];
            if (!screen_bounds(in, *meshes[refs[r].mesh], projected[refs[r].mesh], refs[r].triangle,
                               setups[static_cast<std::size_t>(worker)], polys[static_cast<std::size_t>(worker)], lo, hi))
                continue;
            // Pixel centres covered lie in [ceil(lo), ceil(hi) - 1] on each axis (the fill rule is half open):
            // small triangles often hold none and are dropped here.
            const double x_first = std::max(0.0, std::ceil(lo[0])), x_last = std::min(f.width - 1.0, std::ceil(hi[0]) - 1);
            double first = std::max(0.0, std::ceil(lo[1])), last = std::min(f.height - 1.0, std::ceil(hi[1]) - 1);
            if (!(first <= last) || !(x_first <= x_last)) continue;
            band_range[r] = {static_cast<int>(first) / band_rows, static_cast<int>(last) / band_rows};
        }
    });
    std::vector<std::size_t> band_begin(static_cast<std::size_t>(bands) + 1, 0);
    for (const auto& br : band_range)
        for (int b = br.first; b <= br.second; ++b) ++band_begin[static_cast<std::size_t>(b) + 1];
    for (int b = 0; b < bands; ++b) band_begin[b + 1] += band_begin[b];
    std::vector<std::uint32_t> bucket(band_begin.back());
    std::vector<std::size_t> fill(band_begin.begin(), band_begin.end() - 1);
    std::size_t drawn = 0;
    for (std::size_t r = 0; r < refs.size(); ++r) {
        drawn += band_range[r].first <= band_range[r].second;
        for (int b = band_range[r].first; b <= band_range[r].second; ++b)
            bucket[fill[static_cast<std::size_t>(b)]++] = static_cast<std::uint32_t>(r);
    }

    workers.parallel_for(static_cast<std::size_t>(bands), [&](std::size_t band, int worker) {
        int row_begin = static_cast<int>(band) * band_rows;
        int row_end = std::min(f.height, row_begin + band_rows);
        auto& poly = polys[static_cast<std::size_t>(worker)];
        for (std::size_t n = band_begin[band]; n < band_begin[band + 1]; ++n) {
            const TriangleRef& ref = refs[bucket[n]];
            const MeshData& mesh = *meshes[ref.mesh];
            if (!setup_polygon(in, mesh, ref.triangle, setups[static_cast<std::size_t>(worker)], poly)) continue;
            for (std::size_t v = 1; v + 1 < poly.size(); ++v)
                rasterize_triangle(in, mesh.lit, poly[0], poly[v], poly[v + 1], row_begin, row_end, zlists, f.width);
        }
    });
    return drawn;
}

}  // namespace hsw
