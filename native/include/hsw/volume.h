#pragma once
// A voxel grid as handed over from Python: typed scalar or pre-classified RGBA data plus its affine matrix,
// with the per-transfer-function classification cache that renders reuse.
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>

#include "hsw/math.h"

namespace hsw {

enum class VoxelType { U8, U16, I16, F32, RGBA32F };

struct ClassificationCache;  // defined in classify.h

class VolumeGrid {
public:
    // `data` must stay valid while `owner` is alive; dims are (nx, ny, nz) with x fastest in memory.
    VolumeGrid(const void* data, VoxelType type, std::array<std::size_t, 3> dims, const Mat4& index_to_world,
               std::shared_ptr<const void> owner);

    VoxelType type() const { return type_; }
    bool is_rgba() const { return type_ == VoxelType::RGBA32F; }
    const std::array<std::size_t, 3>& dims() const { return dims_; }
    std::size_t voxel_count() const { return dims_[0] * dims_[1] * dims_[2]; }
    std::size_t linear_index(std::size_t i, std::size_t j, std::size_t k) const {
        return (k * dims_[1] + j) * dims_[0] + i;
    }
    const void* data() const { return data_; }
    const Mat4& index_to_world() const { return index_to_world_; }
    const Mat4& world_to_index() const { return world_to_index_; }
    // World length of one index step along each axis, and the smallest of them.
    const Vec3& spacing() const { return spacing_; }
    double min_spacing() const { return std::fmin(spacing_.x, std::fmin(spacing_.y, spacing_.z)); }
    // Inverse transpose of the linear part: maps index-space gradients to world-space normals.
    const Mat4& normal_matrix() const { return normal_matrix_; }

    // Scalar value (or alpha for RGBA data) at an integer voxel.
    float value(std::size_t index) const;

    std::mutex& cache_mutex() const { return cache_mutex_; }
    std::shared_ptr<ClassificationCache>& cache() const { return cache_; }

private:
    const void* data_;
    VoxelType type_;
    std::array<std::size_t, 3> dims_;
    Mat4 index_to_world_, world_to_index_, normal_matrix_;
    Vec3 spacing_;
    std::shared_ptr<const void> owner_;
    mutable std::mutex cache_mutex_;
    mutable std::shared_ptr<ClassificationCache> cache_;
};

}  // namespace hsw
