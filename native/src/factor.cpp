#include "hsw/factor.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "hsw/rle.h"

namespace hsw {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Box2 {
    double lo_x = kInf, lo_y = kInf, hi_x = -kInf, hi_y = -kInf;
    bool unbounded = false;
    void add(double x, double y) {
        lo_x = std::min(lo_x, x), lo_y = std::min(lo_y, y), hi_x = std::max(hi_x, x), hi_y = std::max(hi_y, y);
    }
    bool empty() const { return !unbounded && !(lo_x <= hi_x && lo_y <= hi_y); }
};

Vec4 column(const Mat4& m, int c) { return {m.m[0][c], m.m[1][c], m.m[2][c], m.m[3][c]}; }

// The content to cover: volume box corners and mesh bounding-box corners, in world space.
std::vector<Vec3> content_corners(const SceneData& scene, const std::vector<const MeshData*>& meshes) {
    std::vector<Vec3> corners;
    auto add_box = [&](Vec3 lo, Vec3 hi, const Mat4& to_world) {
        for (int c = 0; c < 8; ++c)
            corners.push_back(to_world.point({c & 1 ? hi.x : lo.x, c & 2 ? hi.y : lo.y, c & 4 ? hi.z : lo.z}));
    };
    if (scene.volume) {
        const auto& d = scene.volume->dims();
        add_box({0, 0, 0}, {double(d[0] - 1), double(d[1] - 1), double(d[2] - 1)}, scene.volume->index_to_world());
    }
    for (const MeshData* m : meshes) {
        if (m->triangle_count()) add_box(m->lower, m->upper, Mat4::identity());
    }
    return corners;
}

}  // namespace

CameraView make_camera_view(const SceneData& scene) {
    if (!scene.world_to_camera.finite() || !scene.projection.finite())
        throw std::invalid_argument("camera matrices contain NaN or infinite entries");
    if (scene.width < 1 || scene.height < 1) throw std::invalid_argument("image size must be at least 1x1");
    CameraView v;
    v.width = scene.width, v.height = scene.height;
    if (scene.frame_width == 0 && scene.frame_height == 0) {
        v.frame_width = scene.width, v.frame_height = scene.height;
    } else if (scene.frame_x < 0 || scene.frame_y < 0 || scene.frame_width < 1 || scene.frame_height < 1 ||
               scene.frame_x > scene.frame_width - scene.width || scene.frame_y > scene.frame_height - scene.height) {
        throw std::invalid_argument("the image (" + std::to_string(scene.width) + "x" + std::to_string(scene.height) +
                                    " at " + std::to_string(scene.frame_x) + ", " + std::to_string(scene.frame_y) +
                                    ") does not lie inside its frame (" + std::to_string(scene.frame_width) + "x" +
                                    std::to_string(scene.frame_height) + ")");
    } else {
        v.frame_x = scene.frame_x, v.frame_y = scene.frame_y;
        v.frame_width = scene.frame_width, v.frame_height = scene.frame_height;
    }
    v.world_to_clip = scene.projection * scene.world_to_camera;
    v.clip_to_world = v.world_to_clip.inverse("the camera's projection * world_to_camera matrix");
    const Mat4& p = scene.projection;
    v.perspective = std::fabs(p.m[3][0]) + std::fabs(p.m[3][1]) + std::fabs(p.m[3][2]) > 1e-12;
    Mat4 camera_to_world = scene.world_to_camera.inverse("world_to_camera");
    v.eye = camera_to_world.point({0, 0, 0});
    v.forward = normalized(camera_to_world.vector({0, 0, -1}));
    const Mat4 camera_from_clip = p.inverse("projection");
    auto depth_at = [&](double ndc_z) {  // camera-space z of the plane at this NDC depth
        Vec4 c = camera_from_clip * Vec4{0, 0, ndc_z, 1};
        return c.z / c.w;
    };
    const double near_z = depth_at(-1.0), far_z = depth_at(1.0);
    v.near = -near_z;
    if (v.perspective && !(v.near > 0))
        throw std::invalid_argument("the perspective projection has no positive near clip distance");
    // Camera z is row . x + row[3]; the camera looks down -z, so nearer points have larger z.
    const auto& row = scene.world_to_camera.m[2];
    v.near_plane = {{row[0], row[1], row[2]}, near_z - row[3]};
    v.far = -far_z > v.near && std::isfinite(far_z) ? -far_z : kInf;
    if (v.has_far()) v.far_plane = {{-row[0], -row[1], -row[2]}, row[3] - far_z};
    return v;
}

SliceMap Factorization::slice_map(double k) const {
    if (perspective) {
        double g = (k_ref - eye.z) / (k - eye.z);
        return {scale_i * g, scale_i * eye.x * (1 - g) - origin_x, scale_j * g, scale_j * eye.y * (1 - g) - origin_y};
    }
    double shift = sign * (k - k_ref);
    return {scale_i, -scale_i * dir.x * shift - origin_x, scale_j, -scale_j * dir.y * shift - origin_y};
}

Vec3 Factorization::ray_point(double x, double y, double k) const {
    double bx = (x + origin_x) / scale_i, by = (y + origin_y) / scale_j;
    if (perspective) {
        double t = (k - eye.z) / (k_ref - eye.z);
        return {eye.x + (bx - eye.x) * t, eye.y + (by - eye.y) * t, k};
    }
    double shift = sign * (k - k_ref);
    return {bx + dir.x * shift, by + dir.y * shift, k};
}

Vec3 Factorization::world_per_k(Vec3 p) const {
    Vec3 d = perspective ? p - eye : dir;
    if (std::fabs(d.z) < 1e-12) return {0, 0, 1};  // a ray along the slices (never composited): unit length
    return perm_to_world.vector(d * (1.0 / std::fabs(d.z)));
}

Factorization factorize(const SceneData& scene, const std::vector<const MeshData*>& meshes, const CameraView& view,
                        const RenderSettings& settings) {
    Factorization f;
    f.perspective = view.perspective;
    const Mat4 identity = Mat4::identity();
    const Mat4& index_to_world = scene.volume ? scene.volume->index_to_world() : identity;
    const Mat4& world_to_index = scene.volume ? scene.volume->world_to_index() : identity;

    Vec3 d = world_to_index.vector(view.forward);
    f.axis = 2;
    for (int a = 1; a >= 0; --a)
        if (std::fabs(d[a]) > std::fabs(d[f.axis])) f.axis = a;
    Mat4 perm;
    for (int r = 0; r < 3; ++r) perm.m[r][permuted_axis(f.axis, r)] = 1.0;
    perm.m[3][3] = 1.0;
    f.world_to_perm = perm * world_to_index;
    f.perm_to_world = index_to_world * perm.transposed();
    if (scene.volume) {
        const auto& dims = scene.volume->dims();
        f.ni = dims[permuted_axis(f.axis, 0)], f.nj = dims[permuted_axis(f.axis, 1)], f.nk = dims[f.axis];
    }
    f.dir = f.world_to_perm.vector(view.forward);
    f.sign = f.dir.z > 0 ? 1.0 : -1.0;
    f.dir = f.dir * (1.0 / std::fabs(f.dir.z));
    f.eye = f.world_to_perm.point(view.eye);

    std::vector<Vec3> corners = content_corners(scene, meshes);
    if (corners.empty()) return f;  // nothing to render: a 0x0 intermediate image
    for (Vec3& c : corners) c = f.world_to_perm.point(c);
    // The base plane stays where the props cannot move it: through the volume's centre, or without a volume the
    // plane k = 0 through the world origin. Centred on all the content, a prop moving in depth moved it, and with
    // it the lattice of rays everything else is resampled on: static objects shimmered. In perspective it must lie
    // in front of the eye: an anchor behind is mirrored there, at the same distance, so that a given sampling rate
    // still counts pixels at that distance (the 1 keeps it off the eye).
    const double anchor_k = scene.volume ? 0.5 * (double(f.nk) - 1.0) : 0.0;
    f.k_ref = f.perspective ? f.eye.z + f.sign * std::max(std::fabs(anchor_k - f.eye.z), 1.0) : anchor_k;

    // Output pixel -> base plane, as ratios of affine functions (see header).
    const Mat4 clip_to_perm = f.world_to_perm * view.clip_to_world;
    const Vec4 qx = column(clip_to_perm, 0), qy = column(clip_to_perm, 1), b = column(clip_to_perm, 2);
    const Vec4 q0 = {clip_to_perm.m[0][3] - b.x, clip_to_perm.m[1][3] - b.y, clip_to_perm.m[2][3] - b.z,
                     clip_to_perm.m[3][3] - b.w};  // A at NDC (0, 0) on the near plane
    const double beta = b.z - f.k_ref * b.w;
    const double w_sign = q0.w >= 0 ? 1.0 : -1.0;
    auto affine_in_pixels = [&](auto fn) {
        double c0 = fn(q0), cx = fn(qx), cy = fn(qy);  // fn is linear in A, so A's affine parts map through
        double w = view.width, h = view.height;
        return Affine2{c0 + cx * (1.0 / w - 1.0) + cy * (1.0 - 1.0 / h), 2.0 * cx / w, -2.0 * cy / h};
    };
    auto g = [&](const Vec4& a) { return a.z - f.k_ref * a.w; };
    f.warp_i = affine_in_pixels([&](const Vec4& a) { return a.x * beta - g(a) * b.x; });
    f.warp_j = affine_in_pixels([&](const Vec4& a) { return a.y * beta - g(a) * b.y; });
    f.warp_w = affine_in_pixels([&](const Vec4& a) { return a.w * beta - g(a) * b.w; });
    f.warp_valid = affine_in_pixels([&](const Vec4& a) { return w_sign * f.sign * (a.z - f.eye.z * a.w); });
    auto to_base = [&](double px, double py, double& bx, double& by) {
        if (f.perspective && f.warp_valid(px, py) <= 0) return false;
        double w = f.warp_w(px, py);
        if (std::fabs(w) < 1e-300) return false;
        bx = f.warp_i(px, py) / w, by = f.warp_j(px, py) / w;
        return std::isfinite(bx) && std::isfinite(by);
    };

    // Footprint on the base plane: the content's projection intersected with the view frustum's.
    Box2 content, frustum, footprint;
    for (const Vec3& c : corners) {
        if (f.perspective) {
            double h = f.sign * (c.z - f.eye.z);
            if (h <= 1e-9) {
                content.unbounded = true;
                continue;
            }
            double s = (f.k_ref - f.eye.z) / (c.z - f.eye.z);
            content.add(f.eye.x + (c.x - f.eye.x) * s, f.eye.y + (c.y - f.eye.y) * s);
        } else {
            double shift = f.sign * (c.z - f.k_ref);
            content.add(c.x - f.dir.x * shift, c.y - f.dir.y * shift);
        }
    }
    const double W = view.width, H = view.height, FW = view.frame_width, FH = view.frame_height;
    const double edge_x[2] = {-0.5, W - 0.5}, edge_y[2] = {-0.5, H - 0.5};
    for (double ey : edge_y)
        for (double ex : edge_x) {
            double bx, by;
            if (to_base(ex, ey, bx, by))
                frustum.add(bx, by);
            else
                frustum.unbounded = true;
        }
    f.rays_lost = content.unbounded && frustum.unbounded;
    if (f.rays_lost) {
        // Camera inside the content with a view wider than the base plane: cover the visible hits generously.
        double bx, by;
        if (to_base(0.5 * W, 0.5 * H, bx, by)) frustum.add(bx, by);
        double rx = 2.0 * (frustum.hi_x - frustum.lo_x) + 1.0, ry = 2.0 * (frustum.hi_y - frustum.lo_y) + 1.0;
        footprint = {frustum.lo_x - rx, frustum.lo_y - ry, frustum.hi_x + rx, frustum.hi_y + ry, false};
    } else if (content.unbounded) {
        footprint = frustum;
    } else if (frustum.unbounded) {
        footprint = content;
    } else {
        footprint = {std::max(content.lo_x, frustum.lo_x), std::max(content.lo_y, frustum.lo_y),
                     std::min(content.hi_x, frustum.hi_x), std::min(content.hi_y, frustum.hi_y), false};
    }
    if (footprint.empty() || !std::isfinite(footprint.lo_x + footprint.hi_x + footprint.lo_y + footprint.hi_y))
        return f;

    // Intermediate pixels per base-plane unit: given, or as fine as the output pixels wherever they look.
    bool automatic = !(settings.sampling_rate > 0);
    if (automatic) {
        double si = 0, sj = 0, centre_i = 0, centre_j = 0;
        // Probed over the whole frame (the image's own pixels when it is the frame), in the image's pixels.
        const double x0 = -view.frame_x, y0 = -view.frame_y, x1 = x0 + FW - 1, y1 = y0 + FH - 1;
        const double probes[5][2] = {{x0 + 0.5 * FW, y0 + 0.5 * FH}, {x0, y0}, {x1, y0}, {x0, y1}, {x1, y1}};
        for (int n = 0; n < 5; ++n) {
            double px = probes[n][0], py = probes[n][1], b0x, b0y, b1x, b1y, b2x, b2y;
            if (!to_base(px, py, b0x, b0y) || !to_base(px + 1, py, b1x, b1y) || !to_base(px, py + 1, b2x, b2y))
                continue;
            // Jacobian of base plane w.r.t. pixels, inverted: pixels per base-plane unit along i and j.
            double j00 = b1x - b0x, j10 = b1y - b0y, j01 = b2x - b0x, j11 = b2y - b0y;
            double det = j00 * j11 - j01 * j10;
            if (!(std::fabs(det) > 0)) continue;
            double k00 = j11 / det, k10 = -j10 / det, k01 = -j01 / det, k11 = j00 / det;
            double pi = std::hypot(k00, k10), pj = std::hypot(k01, k11);
            if (n == 0) centre_i = pi, centre_j = pj;
            if (centre_i > 0) pi = std::min(pi, 4 * centre_i), pj = std::min(pj, 4 * centre_j);
            si = std::max(si, pi), sj = std::max(sj, pj);
        }
        if (!(si > 0) || !(sj > 0) || !std::isfinite(si + sj)) si = sj = 1.0;
        f.scale_i = si, f.scale_j = sj;
    } else {
        f.scale_i = f.scale_j = settings.sampling_rate;
    }
    for (;;) {
        double x0 = std::floor(f.scale_i * footprint.lo_x) - 2, x1 = std::ceil(f.scale_i * footprint.hi_x) + 2;
        double y0 = std::floor(f.scale_j * footprint.lo_y) - 2, y1 = std::ceil(f.scale_j * footprint.hi_y) + 2;
        double pixels = (x1 - x0 + 1) * (y1 - y0 + 1);
        // Automatic: as fine as the output wherever it looks, but no more than kMaxOversampling times the frame's
        // pixels (and never below a small image, which its border alone could exceed). An eye inside the content,
        // looking obliquely to the principal axis, sees the base plane so foreshortened that matching the output
        // everywhere took 180 times its pixels (4 s and 1.5 GB for a 512x512 frame). A part of a frame, whose
        // intermediate image is part of the whole's, then shrinks only when the whole does.
        const double oversampled = std::max(kMaxOversampling * FW * FH, 65536.0);
        const double limit = automatic ? std::min(kMaxIntermediatePixels, oversampled) : kMaxIntermediatePixels;
        if (pixels <= limit && x1 - x0 < 32768 && y1 - y0 < 32768) {
            // Without a volume, half a pixel over: the world origin, on the base plane, then falls between pixel
            // centres. On one, a model's edges through it ran along rows of centres, where a silhouette's front and
            // back faces tie in depth and the image showed whichever colour sorts first.
            const double phase = scene.volume ? 0.0 : 0.5;
            f.origin_x = x0 + phase, f.origin_y = y0 + phase;
            f.width = static_cast<int>(x1 - x0 + 1), f.height = static_cast<int>(y1 - y0 + 1);
            return f;
        }
        if (!automatic)
            throw std::invalid_argument(
                "sampling_rate " + std::to_string(settings.sampling_rate) + " needs an intermediate image of " +
                std::to_string(static_cast<long long>(x1 - x0 + 1)) + "x" +
                std::to_string(static_cast<long long>(y1 - y0 + 1)) + " pixels, more than the renderer allows; " +
                "lower sampling_rate or use None to match the output resolution");
        double shrink = std::sqrt(limit / pixels) * 0.95;
        shrink = std::min(shrink, 0.95);
        f.scale_i *= shrink, f.scale_j *= shrink;
    }
}

std::vector<ClipPlane> guard_band(const Factorization& f, double margin) {
    std::vector<ClipPlane> planes;
    // Per axis (x from p.x with scale_i and origin_x, y likewise): keep lo <= position <= hi.
    for (int axis = 0; axis < 2; ++axis) {
        const double scale = axis == 0 ? f.scale_i : f.scale_j, origin = axis == 0 ? f.origin_x : f.origin_y;
        const double eye = axis == 0 ? f.eye.x : f.eye.y, dir = axis == 0 ? f.dir.x : f.dir.y;
        const double size = axis == 0 ? f.width : f.height;
        for (const double bound : {-margin, size + margin}) {
            const double upper = bound > 0 ? 1.0 : -1.0;  // keep position <= bound, or >= bound
            Vec3 n{};
            double offset;
            if (f.perspective) {
                // position = scale * (eye + (p - eye) * r / h) - origin with r = sign (k_ref - eye.z) > 0 and
                // h = sign (p.z - eye.z) > 0 ahead of the eye: multiplied through by h, a plane through the eye.
                const double r = f.sign * (f.k_ref - f.eye.z), a = bound + origin - scale * eye;
                n[axis] = upper * scale * r, n.z = -upper * a * f.sign;
                offset = upper * (scale * r * eye - a * f.sign * f.eye.z);
            } else {
                // position = scale * (p - dir * sign (p.z - k_ref)) - origin.
                n[axis] = upper * scale, n.z = -upper * scale * dir * f.sign;
                offset = upper * (bound + origin - scale * dir * f.sign * f.k_ref);
            }
            planes.push_back({n, offset});
        }
    }
    return planes;
}

}  // namespace hsw
