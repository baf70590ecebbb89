#include "hsw/reference.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

#include "hsw/parallel.h"
#include "hsw/render.h"
#include "hsw/shade.h"
#include "hsw/zlist.h"

namespace hsw {

namespace {

struct Hit {
    double t;
    ZNode fragment;
};

// A ray-triangle hit, lit by the same model as the rasteriser's fragments: straight colour and alpha (the
// triangle's emission is added by the caller).
Float4 shade_hit(const Shader& shader, bool lit, const float rgba[4], Vec3 normal, Vec3 position,
                 const CameraView& view) {
    float out[3] = {rgba[0], rgba[1], rgba[2]};
    if (lit) shader.shade(rgba, normal, view.to_eye(position), out);
    return Float4{out[0], out[1], out[2], rgba[3]};
}

// Moller-Trumbore; fills barycentrics (u, v) of vertices 1 and 2.
bool intersect(Vec3 o, Vec3 d, Vec3 a, Vec3 b, Vec3 c, double& t, double& u, double& v) {
    Vec3 e1 = b - a, e2 = c - a, p = cross(d, e2);
    double det = dot(e1, p);
    if (std::fabs(det) < 1e-300) return false;
    double inv = 1.0 / det;
    Vec3 s = o - a;
    u = dot(s, p) * inv;
    if (u < 0 || u > 1) return false;
    Vec3 q = cross(s, e1);
    v = dot(d, q) * inv;
    if (v < 0 || u + v > 1) return false;
    t = dot(e2, q) * inv;
    return true;
}

void mesh_hits(const PreparedScene& prep, Vec3 o, Vec3 d, double t_min, double t_max, std::vector<Hit>& hits) {
    hits.clear();
    for (std::size_t index = 0; index < prep.meshes.size(); ++index) {
        const MeshData& mesh = *prep.meshes[index];
        for (std::size_t tri = 0; tri < mesh.triangle_count(); ++tri) {
            const std::int32_t* idx = &mesh.triangles[3 * tri];
            Vec3 p[3] = {mesh.vertex(idx[0]), mesh.vertex(idx[1]), mesh.vertex(idx[2])};
            double t, u, v;
            if (!intersect(o, d, p[0], p[1], p[2], t, u, v) || t < t_min || t > t_max) continue;
            const double w[3] = {1 - u - v, u, v};
            float rgba[4];
            for (int ch = 0; ch < 4; ++ch) {
                if (mesh.per_vertex_colors) {
                    double s = 0;
                    for (int c = 0; c < 3; ++c) s += w[c] * mesh.colors[4 * idx[c] + ch];
                    rgba[ch] = static_cast<float>(s);
                } else {
                    rgba[ch] = mesh.colors[4 * tri + ch];
                }
            }
            rgba[3] = std::min(rgba[3], 1.0f);
            if (mesh.texture) {
                double uv[2] = {0, 0};
                for (int q = 0; q < 2; ++q)
                    for (int c = 0; c < 3; ++c) uv[q] += w[c] * mesh.uvs[2 * static_cast<std::size_t>(idx[c]) + q];
                const Float4 texel = mesh.texture->sample(uv[0], uv[1]);
                for (int ch = 0; ch < 4; ++ch) rgba[ch] *= texel[ch];
            }
            if (!(rgba[3] > 0)) continue;
            Vec3 n = normalized(cross(p[1] - p[0], p[2] - p[0]));
            if (!mesh.normals.empty()) {
                Vec3 s{0, 0, 0};
                for (int c = 0; c < 3; ++c) {
                    const float* nn = &mesh.normals[3 * idx[c]];
                    s = s + Vec3{nn[0], nn[1], nn[2]} * w[c];
                }
                n = normalized(s);
            }
            const Float4 c = shade_hit(prep.mesh_shaders[index], mesh.lit, rgba, n, o + d * t, prep.view) + mesh.emitted(tri);
            const Float4 lit = premultiplied(c, c[3]);
            hits.push_back({t, ZNode{float(t), lit[0], lit[1], lit[2], lit[3], kNoNode}});
        }
    }
    std::sort(hits.begin(), hits.end(), [](const Hit& a, const Hit& b) {
        return a.t != b.t ? a.t < b.t : fragment_before(a.fragment, b.fragment);
    });
}

struct DenseVolume {
    std::array<std::size_t, 3> dims{};
    std::vector<Float4> rgba;  // premultiplied, lit, per unit length
    Float4 at(double x, double y, double z) const {
        const double pos[3] = {x, y, z};
        long long i0[3];
        double w[3];
        for (int a = 0; a < 3; ++a) {
            long long top = static_cast<long long>(dims[a]) - 1;
            if (pos[a] < 0 || pos[a] > double(top)) return Float4{0, 0, 0, 0};
            i0[a] = std::min(static_cast<long long>(std::floor(pos[a])), std::max(top - 1, 0LL));
            w[a] = pos[a] - double(i0[a]);
        }
        Float4 sum{0, 0, 0, 0};
        for (int c = 0; c < 8; ++c) {
            double weight = 1;
            std::size_t idx[3];
            for (int a = 0; a < 3; ++a) {
                bool up = (c >> a) & 1;
                weight *= up ? w[a] : 1 - w[a];
                idx[a] = static_cast<std::size_t>(std::min(i0[a] + (up ? 1 : 0), static_cast<long long>(dims[a]) - 1));
            }
            if (weight == 0) continue;
            sum += splat(static_cast<float>(weight)) * rgba[(idx[2] * dims[1] + idx[1]) * dims[0] + idx[0]];
        }
        return sum;
    }
};

DenseVolume dense_volume(const VolumeGrid& grid, const PreparedScene& prep, Workers& workers) {
    DenseVolume dv;
    dv.dims = grid.dims();
    auto classes = classify_volume(grid, prep.transfer, workers);
    dv.rgba.assign(grid.voxel_count(), Float4{0, 0, 0, 0});
    const std::unique_ptr<VoxelShading> lit = volume_shading(prep, classes->color_scale, workers);
    const VoxelShading& shading = *lit;
    workers.parallel_for(dv.dims[2], [&](std::size_t k, int) {
        for (std::size_t j = 0; j < dv.dims[1]; ++j)
            for (std::size_t i = 0; i < dv.dims[0]; ++i) {
                std::size_t idx = grid.linear_index(i, j, k);
                float a = classes->alpha[idx];
                if (a <= 0) continue;
                const auto c = voxel_color(grid, *classes, idx);  // unquantised: the reference is exact
                dv.rgba[idx] = shading.shade(Float4{c[0], c[1], c[2], 1.0f}, classes->normal[idx], a);
            }
    });
    return dv;
}

}  // namespace

Image render_reference(const SceneData& scene, const RenderSettings& settings, double step) {
    if (settings.antialiasing != 1)  // kept out of the truth: the tests average its renders of supersampled cameras
        throw std::invalid_argument("render_reference casts one ray per pixel (antialiasing 1): render a supersampled "
                                    "camera and average its pixels");
    PreparedScene prep = prepare(scene, settings);
    Workers workers(resolve_threads(settings.threads));
    const CameraView& view = prep.view;
    DenseVolume dense;
    if (scene.volume) {
        const double spacing = scene.volume->min_spacing();
        if (!(step > 0)) step = spacing / 4;
        // Finer steps add nothing but time, and one too small to move a ray's parameter would never end.
        if (step < spacing / 1024) {
            std::ostringstream message;
            message << "render_reference step " << step << " is too fine: at least 1/1024 of the smallest voxel "
                    << "spacing (" << spacing << "); the default is a quarter of it";
            throw std::invalid_argument(message.str());
        }
        dense = dense_volume(*scene.volume, prep, workers);
    }
    const float max_opacity = static_cast<float>(settings.max_ray_opacity);
    Image out(scene.width, scene.height);
    if (settings.depth) out.depth.assign(static_cast<std::size_t>(out.width) * out.height, kNoDepth);
    workers.parallel_for(static_cast<std::size_t>(out.height), [&](std::size_t py, int) {
        std::vector<Hit> hits;
        for (int px = 0; px < out.width; ++px) {
            Vec3 near = view.unproject_near(view.ndc_x(px), view.ndc_y(double(py)));
            Vec3 origin = view.perspective ? view.eye : near;
            Vec3 dir = view.perspective ? normalized(near - view.eye) : view.forward;
            double t_start = view.perspective ? length(near - view.eye) : 0.0;
            // Where the ray meets the far plane (the volume's end there is among prep.volume_clip).
            double t_end = std::numeric_limits<double>::infinity();
            if (view.has_far())
                t_end = -view.far_plane.signed_distance(origin) / dot(view.far_plane.normal, dir);
            mesh_hits(prep, origin, dir, t_start, t_end, hits);

            // The ray's stretch inside the volume box and on the kept side of every clipping plane.
            double t0 = t_start, t1 = -1;
            Vec3 o, d;
            if (scene.volume) {
                o = scene.volume->world_to_index().point(origin), d = scene.volume->world_to_index().vector(dir);
                t1 = std::numeric_limits<double>::infinity();
                for (int a = 0; a < 3; ++a) {
                    double hi = double(dense.dims[a]) - 1;
                    if (std::fabs(d[a]) < 1e-300) {
                        if (o[a] < 0 || o[a] > hi) t1 = -1;
                        continue;
                    }
                    double ta = (0 - o[a]) / d[a], tb = (hi - o[a]) / d[a];
                    t0 = std::max(t0, std::min(ta, tb)), t1 = std::min(t1, std::max(ta, tb));
                }
                for (const ClipPlane& plane : prep.volume_clip) {
                    double f0 = plane.signed_distance(origin), fd = dot(plane.normal, dir);
                    if (std::fabs(fd) < 1e-300) {
                        if (f0 > 0) t1 = -1;
                        continue;
                    }
                    double t = -f0 / fd;
                    if (fd > 0)
                        t1 = std::min(t1, t);
                    else
                        t0 = std::max(t0, t);
                }
            }
            Float4 acc{0, 0, 0, 0};
            // With depth: the ray parameter where acc first reaches kDepthOpacity (infinite: not yet).
            double half_t = std::numeric_limits<double>::infinity();
            auto piece = [&](double a, double b) {
                a = std::max(a, t0), b = std::min(b, t1);
                if (!(b > a) || acc[3] >= max_opacity) return;
                double mid = 0.5 * (a + b);
                Vec3 p = o + d * mid;
                Float4 s = dense.at(p.x, p.y, p.z);
                float alpha = s[3];
                if (!(alpha > 0)) return;
                float corrected = alpha >= 1 ? 1.0f
                                             : static_cast<float>(-std::expm1((b - a) / prep.unit_length *
                                                                              std::log1p(-double(alpha))));
                const double before = acc[3];
                composite_over(acc, s * splat(corrected / alpha));
                if (acc[3] >= kDepthOpacity && before < kDepthOpacity) {
                    // The piece absorbs evenly along its length: where the transmittance halves.
                    const double after = std::min(double(acc[3]), 1.0 - 1e-12);
                    half_t = a + (b - a) * std::log((1.0 - kDepthOpacity) / (1.0 - before)) /
                                     std::log((1.0 - after) / (1.0 - before));
                }
            };
            std::size_t h = 0;
            auto fragments_until = [&](double t_end, double& t) {
                for (; h < hits.size() && hits[h].t < t_end && acc[3] < max_opacity; ++h) {
                    if (hits[h].t > t) {
                        piece(t, hits[h].t);
                        t = hits[h].t;
                    }
                    const ZNode& n = hits[h].fragment;
                    const float before = acc[3];
                    composite_over(acc, Float4{n.r, n.g, n.b, n.a});
                    if (acc[3] >= kDepthOpacity && before < kDepthOpacity) half_t = hits[h].t;
                }
            };
            double t = -std::numeric_limits<double>::infinity();
            if (t1 > t0) {
                fragments_until(t0, t);  // in front of the volume: no volume pieces before t0
                t = t0;
                while (t < t1 && acc[3] < max_opacity) {
                    double next = std::min(t + step, t1);
                    fragments_until(next, t);
                    piece(t, next);
                    t = next;
                }
            }
            t = std::numeric_limits<double>::infinity();
            fragments_until(std::numeric_limits<double>::infinity(), t);
            float* dst = out.row(static_cast<int>(py)) + 4 * px;
            for (int ch = 0; ch < 4; ++ch) dst[ch] = acc[ch];
            if (settings.depth && half_t < std::numeric_limits<double>::infinity())
                out.depth[py * static_cast<std::size_t>(out.width) + px] =
                    static_cast<float>(dot(origin + dir * half_t - view.eye, view.forward));
        }
    });
    return out;
}

}  // namespace hsw
