#pragma once
// The view factorisation: camera quantities, the principal-axis permutation, the per-slice shear (and scale
// for perspective) into the intermediate image, and the 2D projective warp from it to the output image.
#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

#include "hsw/scene.h"

namespace hsw {

// A plane that removes what lies where dot(normal, x) > offset.
struct ClipPlane {
    Vec3 normal;
    double offset;
    double signed_distance(Vec3 x) const { return dot(normal, x) - offset; }
};

struct CameraView {
    Mat4 world_to_clip, clip_to_world;
    bool perspective = false;
    Vec3 eye;      // camera origin (world)
    Vec3 forward;  // unit view direction (world)
    double near = 0;
    // Infinite when the projection has none to use (an infinite-far projection, or one whose NDC z = +1 does not
    // lie beyond the near plane): nothing is removed behind.
    double far = std::numeric_limits<double>::infinity();
    ClipPlane near_plane;  // removes what is closer than the near clip distance
    ClipPlane far_plane;   // removes what lies beyond the far clip distance (when far is finite)
    int width = 0, height = 0;
    // The frame the image is part of (see SceneData), in the image's pixels: the automatic sampling rate is the
    // whole frame's, so that a part renders the pixels the whole would.
    int frame_x = 0, frame_y = 0, frame_width = 0, frame_height = 0;

    bool has_far() const { return std::isfinite(far); }
    // Centre of output pixel (px, py) in normalised device coordinates.
    double ndc_x(double px) const { return (px + 0.5) / width * 2.0 - 1.0; }
    double ndc_y(double py) const { return 1.0 - (py + 0.5) / height * 2.0; }
    // World point of NDC (x, y) on the near plane.
    Vec3 unproject_near(double x, double y) const { return (clip_to_world * Vec4{x, y, -1.0, 1.0}).project(); }
    // The unit direction towards the eye from world point p (constant for orthographic cameras).
    Vec3 to_eye(Vec3 p) const { return perspective ? normalized(eye - p) : forward * -1.0; }
};

CameraView make_camera_view(const SceneData& scene);

// An affine function of output pixel coordinates: c0 + cx * px + cy * py.
struct Affine2 {
    double c0 = 0, cx = 0, cy = 0;
    double operator()(double px, double py) const { return c0 + cx * px + cy * py; }
};

struct SliceMap {
    double a_i, c_i, a_j, c_j;  // intermediate x = a_i * i + c_i, y = a_j * j + c_j
};

struct Factorization {
    int axis = 2;        // principal axis c (original index axis most parallel to the view)
    double sign = 1;     // compositing runs front to back along key = sign * k
    bool perspective = false;
    Mat4 world_to_perm, perm_to_world;  // permuted index space (i, j, k) <-> world
    std::size_t ni = 0, nj = 0, nk = 0;  // permuted volume size (0 without a volume)
    Vec3 eye;            // permuted space (perspective)
    Vec3 dir;            // permuted-space ray direction with dir.z == sign (orthographic)
    double k_ref = 0;    // the base plane k = k_ref that the intermediate image lies in
    double scale_i = 1, scale_j = 1;    // intermediate pixels per unit of i and j on the base plane
    double origin_x = 0, origin_y = 0;  // x = scale_i * b_i - origin_x (b: base-plane point)
    int width = 0, height = 0;          // intermediate image size
    // Perspective with content around the eye and some of the view's rays more than 90 degrees from the principal
    // axis: what those rays would see is not rendered (shear-warp composites along the axis).
    bool rays_lost = false;
    Affine2 warp_i, warp_j, warp_w, warp_valid;  // output pixel -> base plane: b = (warp_i, warp_j) / warp_w

    double key(double k) const { return sign * k; }
    SliceMap slice_map(double k) const;
    // Perspective distance along k from the eye (positive in front); 1 for orthographic.
    double depth_from_eye(double k) const { return perspective ? sign * (k - eye.z) : 1.0; }
    // Point at slice coordinate k on the ray of intermediate pixel (x, y), in permuted space.
    Vec3 ray_point(double x, double y, double k) const;
    // Intermediate coordinates of a permuted-space point: x, y and the perspective weight 1 / depth_from_eye.
    // Inline: every mesh vertex goes through it each render.
    void to_intermediate(Vec3 p, double& x, double& y, double& w) const {
        if (perspective) {
            double h = sign * (p.z - eye.z);
            double g = sign * (k_ref - eye.z) / h;
            x = scale_i * (eye.x + (p.x - eye.x) * g) - origin_x;
            y = scale_j * (eye.y + (p.y - eye.y) * g) - origin_y;
            w = 1.0 / h;
            return;
        }
        double shift = sign * (p.z - k_ref);
        x = scale_i * (p.x - dir.x * shift) - origin_x;
        y = scale_j * (p.y - dir.y * shift) - origin_y;
        w = 1.0;
    }
    // World displacement along the ray through permuted point p per unit of k, and its length.
    Vec3 world_per_k(Vec3 p) const;
    double length_per_k(Vec3 p) const { return length(world_per_k(p)); }
};

// Chooses the principal axis, the base plane and the intermediate image covering what the camera sees of
// the content (the scene's volume box and the bounding boxes of `meshes`). Throws std::invalid_argument for settings
// that would need an absurd intermediate image.
Factorization factorize(const SceneData& scene, const std::vector<const MeshData*>& meshes, const CameraView& view,
                        const RenderSettings& settings);

// Planes in permuted space that keep the points ahead of the eye whose intermediate position lies within
// `margin` pixels of the intermediate image. Polygons are clipped to them so that no vertex lies far outside the
// image: one clipped next to the eye in perspective otherwise projects 1e10 pixels away, where the fill's
// arithmetic no longer resolves pixels (it left cracks).
std::vector<ClipPlane> guard_band(const Factorization& f, double margin);

// Largest intermediate image the renderer allocates (pixels).
constexpr double kMaxIntermediatePixels = 48.0 * 1024 * 1024;
// Largest intermediate image an automatic sampling rate makes, in output pixels (views from outside the content
// need up to 6).
constexpr double kMaxOversampling = 16.0;

}  // namespace hsw
