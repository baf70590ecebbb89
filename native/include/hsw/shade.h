#pragma once
// Lighting shared by the volume (gradient normals, per voxel) and lit meshes (per fragment), and by both
// renderers: two-sided Blinn-Phong with directional lights.
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "hsw/dense_array.h"
#include "hsw/parallel.h"
#include "hsw/scene.h"

namespace hsw {

struct Shader {
    bool enabled = true;
    Vec3 usual_to_eye;  // the camera's own view direction (every orthographic fragment uses it)
    // What lighting reads, in single precision like the image: per light its direction, colour and half vector
    // for usual_to_eye (fourth lanes 0); the material; its shininess when a whole number up to 256 (raised by
    // squaring), else -1.
    struct Light {
        Float4 to_light, color, usual_half;
    };
    std::vector<Light> light_terms;
    float ambient = 0, diffuse = 0, specular = 0, shininess = 0;
    int whole_shininess = -1;
    // A metal's share m, as Principled's Metallic blends a dielectric with a metal: the ambient and diffuse light
    // and the white highlight scaled by 1 - m, and m times a highlight in the surface's own colour at full strength
    // (whatever `specular`), so that a metal is dark but for highlights of its colour.
    float metallic = 0;

    // Lighting is affine in the colour: lit = c * gain + highlight, per channel (fourth lanes 0), for a unit
    // normal `n` (zero: no orientation, lit as if facing each light) seen from the unit direction `to_eye`.
    // Inline: the voxel shading table and every lit fragment call it.
    void affine(Vec3 n, Vec3 to_eye, Float4& gain, Float4& highlight) const {
        const float nv[3] = {static_cast<float>(n.x), static_cast<float>(n.y), static_cast<float>(n.z)};
        const float eye[3] = {static_cast<float>(to_eye.x), static_cast<float>(to_eye.y), static_cast<float>(to_eye.z)};
        affine(nv, usual(to_eye) ? nullptr : eye, gain, highlight);
    }
    // Whether `to_eye` is the camera's own view direction (its half vectors are then those held per light).
    bool usual(Vec3 to_eye) const {
        return to_eye.x == usual_to_eye.x && to_eye.y == usual_to_eye.y && to_eye.z == usual_to_eye.z;
    }
    // The same in single precision, as the fill of lit fragments calls it: `to_eye` null for usual_to_eye. Lit as
    // lane 0 of four (lighting4), so that one and four at a time come out the same.
    void affine(const float nv[3], const float* to_eye, Float4& gain, Float4& highlight) const {
        const Float4 n[3] = {splat(nv[0]), splat(nv[1]), splat(nv[2])};
        Float4 eye[3] = {};
        if (to_eye) eye[0] = splat(to_eye[0]), eye[1] = splat(to_eye[1]), eye[2] = splat(to_eye[2]);
        Float4 gains[4], highlights[4];
        lighting4(n, to_eye ? eye : nullptr, gains, highlights);
        gain = gains[0], highlight = highlights[0];
    }
    // affine for four fragments: lanes of n[0], n[1], n[2] are the unit normals' x, y, z, and of to_eye[0..2] the
    // directions' (null: usual_to_eye); gain[i] and highlight[i] are lane i's. A metal's (see metallic) takes its
    // share of the lights' highlights into its gain.
    void lighting4(const Float4 n[3], const Float4* to_eye, Float4 gain[4], Float4 highlight[4]) const {
        diffuse_gain4(n, gain);
        Float4 shine[4] = {};
        if (enabled && (specular > 0 || is_metal())) shine4(n, to_eye, shine);
        for (int i = 0; i < 4; ++i) highlight[i] = splat(specular) * shine[i];
        if (!is_metal()) return;
        const Float4 m = splat(metallic), rest = splat(1.0f - metallic);
        for (int i = 0; i < 4; ++i) gain[i] = gain[i] * rest + shine[i] * m, highlight[i] *= rest;
    }
    // Whether the surface is a metal's in part (its gain then depends on the view).
    bool is_metal() const { return enabled && metallic > 0; }
    // The parts of that: the gain does not depend on the view (a flat triangle's is the same at every fragment).
    // One fragment is lit as lane 0 of four (below), so that one and four at a time come out the same.
    Float4 diffuse_gain(const float nv[3]) const {
        const Float4 n[3] = {splat(nv[0]), splat(nv[1]), splat(nv[2])};
        Float4 gain[4];
        diffuse_gain4(n, gain);
        return gain[0];
    }
    Float4 specular_highlight(const float nv[3], const float* to_eye) const {
        const Float4 n[3] = {splat(nv[0]), splat(nv[1]), splat(nv[2])};
        Float4 eye[3] = {};
        if (to_eye) eye[0] = splat(to_eye[0]), eye[1] = splat(to_eye[1]), eye[2] = splat(to_eye[2]);
        Float4 highlight[4];
        specular_highlight4(n, to_eye ? eye : nullptr, highlight);
        return highlight[0];
    }
    // Four fragments at once: lanes of n[0], n[1], n[2] are the unit normals' x, y, z, and of to_eye[0..2] the
    // directions' (null: usual_to_eye); gain[i] and highlight[i] are lane i's.
    void diffuse_gain4(const Float4 n[3], Float4 gain[4]) const {
        Float4 sum[4] = {};
        const Int4 facing = oriented_lanes(n);
        for (const Light& light : light_terms) {
            const Float4 to_light[3] = {splat(light.to_light[0]), splat(light.to_light[1]), splat(light.to_light[2])};
            const Float4 lambert = facing ? magnitude(dot_lanes(n, to_light)) : splat(1.0f);
            for (int i = 0; i < 4; ++i) sum[i] += light.color * splat(lambert[i]);
        }
        for (int i = 0; i < 4; ++i)
            gain[i] = enabled ? splat(ambient) * Float4{1, 1, 1, 0} + splat(diffuse) * sum[i] : Float4{1, 1, 1, 0};
    }
    void specular_highlight4(const Float4 n[3], const Float4* to_eye, Float4 highlight[4]) const {
        Float4 sum[4] = {};
        if (enabled && specular > 0) shine4(n, to_eye, sum);
        for (int i = 0; i < 4; ++i) highlight[i] = splat(specular) * sum[i];
    }
    // The lights' Blinn-Phong highlights on four fragments, summed, before `specular` scales them.
    void shine4(const Float4 n[3], const Float4* to_eye, Float4 sum[4]) const {
        for (int i = 0; i < 4; ++i) sum[i] = Float4{0, 0, 0, 0};
        const Int4 facing = oriented_lanes(n);
        for (const Light& light : light_terms) {
            Float4 half[3];
            for (int q = 0; q < 3; ++q)
                half[q] = to_eye ? splat(light.to_light[q]) + to_eye[q] : splat(light.usual_half[q]);
            if (to_eye) normalize_lanes(half);
            const Float4 shine = raised_lanes(magnitude(dot_lanes(n, half)));
            for (int i = 0; i < 4; ++i)
                if (facing[i]) sum[i] += light.color * splat(shine[i]);
        }
    }

    // Lights the straight colour `c`.
    void shade(const float c[3], Vec3 n, Vec3 to_eye, float out[3]) const {
        Float4 gain, highlight;
        affine(n, to_eye, gain, highlight);
        for (int ch = 0; ch < 3; ++ch) out[ch] = c[ch] * gain[ch] + highlight[ch];
    }

private:
    // Whether a normal has an orientation (else it is lit as if facing each light).
    static Int4 oriented_lanes(const Float4 n[3]) { return dot_lanes(n, n) > splat(0.25f); }
    static Float4 magnitude(Float4 v) { return reinterpret_cast<Float4>(reinterpret_cast<Int4>(v) & 0x7FFFFFFF); }
    // x ** shininess lane by lane, by squaring for the usual whole exponents.
    Float4 raised_lanes(Float4 x) const {
        if (whole_shininess < 0) {
            auto raised = [this](float v) { return std::pow(v, shininess); };
            return Float4{raised(x[0]), raised(x[1]), raised(x[2]), raised(x[3])};
        }
        Float4 result = splat(1.0f), base = x;
        for (unsigned e = static_cast<unsigned>(whole_shininess); e; e >>= 1, base *= base)
            if (e & 1) result *= base;
        return result;
    }
};

// The scene's lights, or a white headlight from the camera when shading is on and it has none, on `material`.
Shader make_shader(const SceneData& scene, const MaterialData& material, bool enabled, Vec3 camera_forward);

}  // namespace hsw

#include "hsw/factor.h"
#include "hsw/rle.h"

namespace hsw {

// Octahedral normal codes on a kNormalGrid x kNormalGrid grid (about 2 degrees apart, like VolPack's 13-bit codes), plus one code for
// "no orientation". Voxels are lit through per-render tables indexed by code, as VolPack does.
constexpr std::uint32_t kNormalGrid = 64;
constexpr std::uint32_t kNoNormal = kNormalGrid * kNormalGrid;
std::uint32_t encode_normal(Vec3 normal);  // any length: the code depends on the direction only
Vec3 decode_normal(std::uint32_t code);

// Per render: for every normal code, the factors that light a straight colour c into c * gain + highlight.
// The view direction for highlights is the camera's (constant for orthographic cameras; for perspective the
// central one, as for a distant viewer).
struct VoxelShading {
    struct Entry {
        Float4 gain, highlight;  // rgb; fourth lanes 0 and 1, so that the lit colour's fourth lane is 1
    };
    DenseArray<Entry> table;  // every entry written by the constructor
    Float4 unpack;  // packed (r, g, b, alpha) -> straight colour and opacity, see ClassifiedVoxel

    // `color_scale`: that of the packed voxels to be shaded (RleVolume::color_scale).
    VoxelShading(const Shader& shader, Vec3 to_eye, float color_scale, Workers& workers);
    // Every voxel unlit in this one straight grey, whatever its colour and normal: the volume as a matte.
    void paint(float grey);
    // Lit and premultiplied: a straight colour (any fourth lane) of opacity a with normal code `normal`.
    Float4 shade(Float4 straight, std::uint32_t normal, float a) const {
        const Entry& e = table[normal];
        return (straight * e.gain + e.highlight) * splat(a);
    }
    Float4 shade(const ClassifiedVoxel& v) const {
        typedef std::uint16_t Packed4 __attribute__((vector_size(8)));
        typedef std::int32_t Int4 __attribute__((vector_size(16)));
        Packed4 packed;
        std::memcpy(&packed, &v, sizeof packed);  // r, g, b, alpha
        // Through signed 32-bit lanes: two vector instructions (unsigned 16-bit to float has none, and was
        // converted lane by lane).
        const Float4 rgba = __builtin_convertvector(__builtin_convertvector(packed, Int4), Float4) * unpack;
        return shade(rgba, v.normal, rgba[3]);
    }
};

}  // namespace hsw
