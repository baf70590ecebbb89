#pragma once
// Orchestration of one hybrid shear-warp render: classify (cached) -> shade -> rasterize props into the
// zlist-buffer -> composite slices with fragments -> warp. Also the preparation shared with the reference.
#include <functional>
#include <memory>
#include <mutex>
#include <vector>

#include "hsw/clip.h"
#include "hsw/composite.h"
#include "hsw/shade.h"

namespace hsw {

// What both renderers derive from the scene before drawing anything.
struct PreparedScene {
    CameraView view;
    std::vector<MeshData> plane_meshes;     // visible cutting-plane polygons
    std::vector<const MeshData*> meshes;    // the scene's meshes, then the plane polygons
    Shader volume_shader;
    std::vector<Shader> mesh_shaders;  // per mesh of `meshes`: its material's, else the scene's
    TransferFunction transfer;
    float volume_matte = -1;  // SceneData::volume_matte
    double unit_length = 1;
    std::vector<ClipPlane> volume_clip;  // world space
};

// Validates everything native code relies on (throws std::invalid_argument with a clear message).
void validate(const SceneData& scene, const RenderSettings& settings);
PreparedScene prepare(const SceneData& scene, const RenderSettings& settings);
// How the stored voxels of a volume (packed at `color_scale`) are lit for this scene, by both renderers.
std::unique_ptr<VoxelShading> volume_shading(const PreparedScene& prep, float color_scale, Workers& workers);

// Working memory and worker threads a caller may keep between renders (one per thread that renders; a second
// render using them while one runs is refused).
struct RenderBuffers {
    CompositeBuffers composite;
    ZlistStorage zlists;
    std::unique_ptr<Workers> workers;  // kept while renders ask for the same number of threads
    long owner_process = 0;            // the process the workers' threads live in
    std::mutex in_use;
};

// `cancelled`, if given, is asked every 20 ms or so while the render runs (on the calling thread): true stops it
// with Cancelled.
Image render(const SceneData& scene, const RenderSettings& settings, RenderStats& stats,
             RenderBuffers* buffers = nullptr, const std::function<bool()>* cancelled = nullptr);

}  // namespace hsw
