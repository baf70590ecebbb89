#include "hsw/texture.h"

#include <stdexcept>
#include <string>

namespace hsw {

void Texture::validate() {
    const std::string which = "mesh texture";
    if (width < 1 || height < 1 || width > kMaxSide || height > kMaxSide)
        throw std::invalid_argument(which + ": size " + std::to_string(width) + "x" + std::to_string(height) +
                                    " is out of range (1 to " + std::to_string(kMaxSide) + " per side)");
    if (texels.size() != 4 * static_cast<std::size_t>(width) * static_cast<std::size_t>(height))
        throw std::invalid_argument(which + ": needs 4 channels per texel");
    opaque = true;
    for (std::size_t i = 0; i < texels.size(); i += 4) {
        const float alpha = texels[i + 3];
        for (int c = 0; c < 4; ++c)
            if (!std::isfinite(texels[i + c]) || texels[i + c] < 0 || (c == 3 && alpha > 1))
                throw std::invalid_argument(which + ": texels must be finite and >= 0, with alpha in [0, 1]");
        opaque = opaque && alpha >= 1;
        for (int c = 0; c < 3; ++c) texels[i + c] *= alpha;
    }
    // Clipped, a texture fades to its outside beyond [0, 1].
    if (extension == TextureExtension::Clip && outside[3] < 1) opaque = false;
    if (!opacity) opaque = true;
}

}  // namespace hsw
