#include "hsw/volume.h"

#include <cmath>
#include <stdexcept>
#include <string>

namespace hsw {

namespace {

template <class T>
void check_finite(const T* data, std::size_t count) {
    if constexpr (std::is_floating_point_v<T>) {
        for (std::size_t i = 0; i < count; ++i)
            if (!std::isfinite(data[i]))
                throw std::invalid_argument("volume data contains NaN or infinite values (first at flat index " +
                                            std::to_string(i) + "); replace them, e.g. numpy.nan_to_num(data)");
    }
}

}  // namespace

VolumeGrid::VolumeGrid(const void* data, VoxelType type, std::array<std::size_t, 3> dims,
                       const Mat4& index_to_world, std::shared_ptr<const void> owner)
    : data_(data), type_(type), dims_(dims), index_to_world_(index_to_world), owner_(std::move(owner)) {
    if (!data_) throw std::invalid_argument("volume data is null");
    for (std::size_t d : dims_)
        if (d == 0) throw std::invalid_argument("volume has a zero-size axis");
    if (!index_to_world_.finite()) throw std::invalid_argument("index_to_world contains NaN or infinite entries");
    world_to_index_ = index_to_world_.inverse("index_to_world");
    normal_matrix_ = world_to_index_.transposed();
    for (int a = 0; a < 3; ++a) {
        Vec3 column{index_to_world_.m[0][a], index_to_world_.m[1][a], index_to_world_.m[2][a]};
        spacing_[a] = length(column);
    }
    if (!(min_spacing() > 0)) throw std::invalid_argument("index_to_world has a zero-length axis");
    std::size_t n = voxel_count();
    switch (type_) {
        case VoxelType::F32: check_finite(static_cast<const float*>(data_), n); break;
        case VoxelType::RGBA32F: check_finite(static_cast<const float*>(data_), n * 4); break;
        default: break;
    }
}

float VolumeGrid::value(std::size_t index) const {
    switch (type_) {
        case VoxelType::U8: return static_cast<const std::uint8_t*>(data_)[index];
        case VoxelType::U16: return static_cast<const std::uint16_t*>(data_)[index];
        case VoxelType::I16: return static_cast<const std::int16_t*>(data_)[index];
        case VoxelType::F32: return static_cast<const float*>(data_)[index];
        case VoxelType::RGBA32F: return static_cast<const float*>(data_)[index * 4 + 3];
    }
    return 0.0f;
}

}  // namespace hsw
