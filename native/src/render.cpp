#include "hsw/render.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>

#include "hsw/composite.h"
#include "hsw/parallel.h"
#include "hsw/raster.h"
#include "hsw/warp.h"

namespace hsw {

namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

void check_unit_interval(double v, const char* name, bool allow_zero) {
    if (!std::isfinite(v) || v > 1.0 || v < 0.0 || (!allow_zero && v == 0.0))
        throw std::invalid_argument(std::string(name) + " must be in " + (allow_zero ? "[0, 1]" : "(0, 1]"));
}

// The scene of a frame n times as fine (its frame too, so that a region's samples are the whole frame's).
SceneData supersampled(const SceneData& scene, int n) {
    SceneData fine = scene;
    fine.width *= n, fine.height *= n;
    fine.frame_x *= n, fine.frame_y *= n, fine.frame_width *= n, fine.frame_height *= n;
    return fine;
}

}  // namespace

void validate(const SceneData& scene, const RenderSettings& settings) {
    check_unit_interval(settings.max_ray_opacity, "max_ray_opacity", false);
    check_unit_interval(settings.zlist_opacity_threshold, "zlist_opacity_threshold", false);
    check_unit_interval(settings.min_voxel_opacity, "min_voxel_opacity", true);
    if (!std::isfinite(settings.sampling_rate) || settings.sampling_rate < 0 || settings.sampling_rate > 64)
        throw std::invalid_argument("sampling_rate must be in (0, 64], or 0 to match the output resolution");
    if (settings.depth_samples < 0 || settings.depth_samples > 16)
        throw std::invalid_argument("depth_samples must be in 1..16 (0: automatic)");
    if (settings.threads < 0 || settings.threads > 1024) throw std::invalid_argument("threads must be in 0..1024");
    if (settings.antialiasing < 1 || settings.antialiasing > 8)
        throw std::invalid_argument("antialiasing must be in 1..8 (samples per pixel along each axis)");
    const double n = settings.antialiasing;  // the frame sampled is n times as fine as the image
    if (scene.width < 1 || scene.height < 1 || n * scene.width * n * scene.height > 64.0 * 1024 * 1024 ||
        n * scene.width > 16384 || n * scene.height > 16384)
        throw std::invalid_argument("image size " + std::to_string(scene.width) + "x" + std::to_string(scene.height) +
                                    (n > 1 ? " with " + std::to_string(settings.antialiasing) + " x " +
                                                 std::to_string(settings.antialiasing) + " samples a pixel"
                                           : std::string()) +
                                    " is out of range (at most 16384 samples per side and 64M samples)");
    // The frame's numbers are multiplied by the samples per pixel (supersampled): kept where ints hold them.
    for (const int v : {scene.frame_x, scene.frame_y, scene.frame_width, scene.frame_height})
        if (std::abs(static_cast<double>(v)) * n > double(1 << 30))
            throw std::invalid_argument("the image's frame (" + std::to_string(scene.frame_x) + ", " +
                                        std::to_string(scene.frame_y) + ", " + std::to_string(scene.frame_width) +
                                        " x " + std::to_string(scene.frame_height) + ") times " +
                                        std::to_string(settings.antialiasing) + " samples a pixel is out of range");
    for (const auto& p : scene.cutting_planes)
        if (!std::isfinite(length(p.point) + length(p.normal)) || !(length(p.normal) > 0))
            throw std::invalid_argument("cutting plane point and normal must be finite, normal non-zero");
    for (const auto& l : scene.lights)
        if (!std::isfinite(length(l.to_light) + length(l.color)) || !(length(l.to_light) > 0))
            throw std::invalid_argument("light direction and colour must be finite, direction non-zero");
    if (!std::isfinite(scene.unit_length) || scene.unit_length < 0)
        throw std::invalid_argument("unit_length must be a positive length");
    scene.material.validate("material");
    if (!(scene.volume_matte <= 1))
        throw std::invalid_argument("volume_matte must be a grey in [0, 1], or negative for none");
}

std::unique_ptr<VoxelShading> volume_shading(const PreparedScene& prep, float color_scale, Workers& workers) {
    auto shading = std::make_unique<VoxelShading>(prep.volume_shader, prep.view.forward * -1.0, color_scale, workers);
    if (prep.volume_matte >= 0) shading->paint(prep.volume_matte);
    return shading;
}

PreparedScene prepare(const SceneData& scene, const RenderSettings& settings) {
    validate(scene, settings);
    PreparedScene p;
    p.view = make_camera_view(scene);
    p.plane_meshes = cutting_plane_polygons(scene, p.view);
    for (const auto& m : scene.meshes) p.meshes.push_back(m.get());
    for (const MeshData& m : p.plane_meshes) p.meshes.push_back(&m);
    p.volume_shader = make_shader(scene, scene.material, scene.shading, p.view.forward);
    for (const MeshData* mesh : p.meshes)
        p.mesh_shaders.push_back(make_shader(scene, mesh->has_material ? mesh->material : scene.material, true,
                                             p.view.forward));
    p.transfer = scene.transfer;
    p.transfer.min_voxel_opacity = settings.min_voxel_opacity;
    p.volume_matte = scene.volume_matte;
    if (scene.volume) {
        p.unit_length = scene.unit_length > 0 ? scene.unit_length : scene.volume->min_spacing();
        p.volume_clip = volume_clip_planes(scene, p.view);
    }
    return p;
}

Image render(const SceneData& image_scene, const RenderSettings& settings, RenderStats& stats,
             RenderBuffers* buffers, const std::function<bool()>* cancelled) {
    const auto start = Clock::now();
    validate(image_scene, settings);
    // Anti-aliased, everything up to the warp renders the frame whose pixels are the samples.
    const int antialiasing = settings.antialiasing;
    SceneData fine;
    RenderSettings frame_settings = settings;
    if (antialiasing > 1) fine = supersampled(image_scene, antialiasing), frame_settings.antialiasing = 1;
    const SceneData& scene = antialiasing > 1 ? fine : image_scene;
    PreparedScene prep = prepare(scene, frame_settings);
    const int threads = resolve_threads(settings.threads);
    RenderBuffers local;  // used when the caller keeps none
    RenderBuffers& kept = buffers ? *buffers : local;
    std::unique_lock<std::mutex> hold(kept.in_use, std::try_to_lock);
    if (!hold.owns_lock())
        throw std::invalid_argument("these RenderBuffers are in use by a render running on another thread: "
                                    "give each thread its own");
    const long process = static_cast<long>(getpid());
    if (kept.workers && kept.owner_process != process) {
        // Inherited through fork(): the threads stayed in the parent, so there is nothing to join here.
        static_cast<void>(kept.workers.release());
    }
    if (!kept.workers || kept.workers->size() != threads) {
        kept.workers = std::make_unique<Workers>(threads);  // threads start once, then serve every render
        kept.owner_process = process;
    }
    Workers& workers = *kept.workers;
    const Workers::CancelCheck cancel_check(workers, cancelled);
    workers.wake();  // kept helpers sleep between renders; they get up while the view is factorised
    const Factorization f = factorize(scene, prep.meshes, prep.view, settings);
    stats["principal_axis"] = f.axis;
    stats["rays_lost"] = f.rays_lost ? 1.0 : 0.0;
    stats["intermediate_width"] = f.width;
    stats["intermediate_height"] = f.height;
    stats["sampling_rate_i"] = f.scale_i;
    stats["sampling_rate_j"] = f.scale_j;
    stats["threads"] = threads;

    int samples = settings.depth_samples;
    if (samples == 0 && scene.volume) {
        // World length of the ray between two slices, along the central view direction, in unit lengths: up to
        // 1.73 for cubic voxels (one sample per slice is enough there), more where slices are thicker than the
        // voxel spacing within them.
        double ratio = f.length_per_k(f.eye + f.world_to_perm.vector(prep.view.forward)) / prep.unit_length;
        samples = settings.sampling_rate > 0 ? 1 : std::clamp(int(ratio / 1.75 + 0.5), 1, 8);
    }
    samples = std::max(samples, 1);
    stats["depth_samples"] = samples;
    std::shared_ptr<const RleVolume> rle;
    std::unique_ptr<VoxelShading> shading;
    if (scene.volume && f.width > 0) {
        double classify_seconds = 0;
        rle = classified_rle(*scene.volume, prep.transfer, f.axis, workers, &classify_seconds);
        stats["classify_seconds"] = classify_seconds;
        auto t = Clock::now();
        shading = volume_shading(prep, rle->color_scale, workers);
        stats["shade_seconds"] = seconds_since(t);
        stats["stored_voxels"] = double(rle->voxels.size());
    }

    std::unique_ptr<ZlistBuffer> zlists;
    if (!prep.meshes.empty() && f.width > 0) {
        auto t = Clock::now();
        zlists = std::make_unique<ZlistBuffer>(f.width, f.height, 16,
                                               static_cast<float>(settings.zlist_opacity_threshold),
                                               kept.zlists);
        // A guard band far enough out that it cuts next to nothing of an ordinary scene.
        RasterInput in{&prep.meshes, &f, &prep.view, &prep.mesh_shaders, {}, 1e5};
        in.clip_planes.push_back(to_permuted(prep.view.near_plane, f));
        if (prep.view.has_far()) in.clip_planes.push_back(to_permuted(prep.view.far_plane, f));
        if (f.perspective) in.clip_planes.push_back({{0, 0, -f.sign}, -f.sign * f.eye.z - 1e-6});
        const RasterCounts triangles = rasterize(in, *zlists, workers);
        stats["triangles_drawn"] = double(triangles.drawn);
        stats["triangles_culled"] = double(triangles.culled);
        const ZlistBuffer::Totals counts = zlists->counts();
        stats["zlist_nodes"] = double(zlists->live_nodes());
        stats["zlist_peak_nodes"] = double(zlists->peak_nodes());
        stats["zlist_covered_pixels"] = double(counts.covered_pixels);
        stats["zlist_longest_list"] = double(counts.longest_list);
        stats["zlist_inserted"] = double(counts.inserted);
        stats["zlist_rejected"] = double(counts.rejected);
        stats["zlist_freed"] = double(counts.freed);
        stats["raster_seconds"] = seconds_since(t);
    }

    auto t = Clock::now();
    KeyIntervals clip = rle ? clip_intervals(prep.volume_clip, f, workers) : KeyIntervals{};
    CompositeInput in;
    in.factor = &f;
    in.rle = rle.get();
    in.shading = shading.get();
    in.zlists = zlists.get();
    in.clip = &clip;
    in.max_ray_opacity = static_cast<float>(settings.max_ray_opacity);
    in.depth_samples = samples;
    in.unit_length = prep.unit_length;
    in.depth = settings.depth;
    const std::vector<Float4>& intermediate = composite(in, workers, kept.composite);
    stats["composite_seconds"] = seconds_since(t);
    t = Clock::now();
    Image image = warp(f, intermediate, image_scene.width, image_scene.height, antialiasing, workers);
    if (settings.depth)
        image.depth = warp_depth(f, prep.view, kept.composite.half_key, image.width, image.height, antialiasing, workers);
    stats["warp_seconds"] = seconds_since(t);
    stats["total_seconds"] = seconds_since(start);
    return image;
}

}  // namespace hsw
