#include "hsw/clip.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "hsw/parallel.h"

namespace hsw {

std::vector<ClipPlane> volume_clip_planes(const SceneData& scene, const CameraView& view) {
    std::vector<ClipPlane> planes;
    for (const auto& c : scene.cutting_planes) planes.push_back({c.normal, dot(c.normal, c.point)});
    if (scene.volume) {
        const auto& d = scene.volume->dims();
        auto add_if_cutting = [&](const ClipPlane& plane) {
            for (int c = 0; c < 8; ++c) {
                Vec3 corner{c & 1 ? d[0] - 1.0 : 0.0, c & 2 ? d[1] - 1.0 : 0.0, c & 4 ? d[2] - 1.0 : 0.0};
                if (plane.signed_distance(scene.volume->index_to_world().point(corner)) > 0) {
                    planes.push_back(plane);
                    return;
                }
            }
        };
        add_if_cutting(view.near_plane);
        if (view.has_far()) add_if_cutting(view.far_plane);
    }
    return planes;
}

ClipPlane to_permuted(const ClipPlane& world, const Factorization& f) {
    const Mat4& m = f.perm_to_world;
    Vec3 n{0, 0, 0};
    for (int c = 0; c < 3; ++c) n[c] = m.m[0][c] * world.normal.x + m.m[1][c] * world.normal.y + m.m[2][c] * world.normal.z;
    Vec3 t{m.m[0][3], m.m[1][3], m.m[2][3]};
    return {n, world.offset - dot(world.normal, t)};
}

KeyIntervals clip_intervals(const std::vector<ClipPlane>& world_planes, const Factorization& f, Workers& workers) {
    KeyIntervals out;
    if (world_planes.empty() || f.width == 0) return out;
    std::vector<ClipPlane> planes;
    for (const auto& p : world_planes) planes.push_back(to_permuted(p, f));
    const std::size_t pixels = static_cast<std::size_t>(f.width) * f.height;
    out.lo.resize(pixels);
    out.hi.resize(pixels);
    constexpr float inf = std::numeric_limits<float>::infinity();
    workers.parallel_for(static_cast<std::size_t>(f.height), [&](std::size_t y, int) {
        for (int x = 0; x < f.width; ++x) {
            double lo = -inf, hi = inf;
            Vec3 p0 = f.ray_point(x, double(y), 0.0), p1 = f.ray_point(x, double(y), 1.0);
            for (const ClipPlane& plane : planes) {
                // Signed distance along the ray is affine in k: d(k) = d0 + k * dk; kept where d <= 0.
                double d0 = plane.signed_distance(p0), dk = plane.signed_distance(p1) - d0;
                if (std::fabs(dk) < 1e-12) {
                    if (d0 > 0) lo = inf, hi = -inf;
                    continue;
                }
                double k = -d0 / dk;
                // In keys (sign * k) the kept side is below the crossing when d grows with the key.
                double key = f.key(k);
                if (dk * f.sign > 0)
                    hi = std::min(hi, key);
                else
                    lo = std::max(lo, key);
            }
            std::size_t p = y * f.width + x;
            out.lo[p] = static_cast<float>(lo), out.hi[p] = static_cast<float>(hi);
        }
    });
    return out;
}

std::vector<MeshData> cutting_plane_polygons(const SceneData& scene, const CameraView& view) {
    std::vector<MeshData> meshes;
    if (!scene.volume) return meshes;
    const auto& d = scene.volume->dims();
    const Mat4& to_world = scene.volume->index_to_world();
    Vec3 corner[8];
    for (int c = 0; c < 8; ++c)
        corner[c] = to_world.point({c & 1 ? d[0] - 1.0 : 0.0, c & 2 ? d[1] - 1.0 : 0.0, c & 4 ? d[2] - 1.0 : 0.0});
    for (const auto& plane : scene.cutting_planes) {
        if (!plane.show) continue;
        std::vector<Vec3> points;
        for (int a = 0; a < 8; ++a)
            for (int bit = 1; bit < 8; bit <<= 1) {
                int b = a | bit;
                if (b == a) continue;  // each box edge once: from the corner without the bit
                double da = dot(corner[a] - plane.point, plane.normal), db = dot(corner[b] - plane.point, plane.normal);
                if ((da < 0) != (db < 0) || da == 0) {
                    double t = da == db ? 0.0 : da / (da - db);
                    points.push_back(corner[a] + (corner[b] - corner[a]) * t);
                }
            }
        if (points.size() < 3) continue;
        Vec3 centre{0, 0, 0};
        for (Vec3 p : points) centre = centre + p * (1.0 / points.size());
        Vec3 u = normalized(cross(plane.normal, std::fabs(plane.normal.x) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0}));
        Vec3 v = cross(plane.normal, u);
        std::sort(points.begin(), points.end(), [&](Vec3 a, Vec3 b) {
            return std::atan2(dot(a - centre, v), dot(a - centre, u)) < std::atan2(dot(b - centre, v), dot(b - centre, u));
        });
        bool outer = view.perspective ? dot(view.eye - plane.point, plane.normal) > 0
                                      : dot(view.forward, plane.normal) < 0;
        const auto& color = outer ? plane.outer_color : plane.inner_color;
        MeshData mesh;
        mesh.lit = false;
        mesh.vertices.reserve(points.size() * 3 + 3);
        for (Vec3 p : points) mesh.vertices.insert(mesh.vertices.end(), {float(p.x), float(p.y), float(p.z)});
        for (std::size_t n = 1; n + 1 < points.size(); ++n) {
            mesh.triangles.insert(mesh.triangles.end(), {0, int(n), int(n + 1)});
            mesh.colors.insert(mesh.colors.end(), color.begin(), color.end());
        }
        mesh.validate();  // finite by construction; records the bounding box
        meshes.push_back(std::move(mesh));
    }
    return meshes;
}

}  // namespace hsw
