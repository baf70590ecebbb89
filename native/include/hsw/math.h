#pragma once
// Small fixed-size linear algebra used by every stage (double precision for geometry set-up).
#include <algorithm>
#include <array>
#include <cstdint>
#include <cmath>
#include <stdexcept>

namespace hsw {

struct Vec3 {
    double x = 0, y = 0, z = 0;
    double& operator[](int i) { return i == 0 ? x : (i == 1 ? y : z); }
    double operator[](int i) const { return i == 0 ? x : (i == 1 ? y : z); }
};

inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(Vec3 a, double s) { return {a.x * s, a.y * s, a.z * s}; }
inline Vec3 operator*(double s, Vec3 a) { return a * s; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
inline double length(Vec3 a) { return std::sqrt(dot(a, a)); }
inline Vec3 normalized(Vec3 a) {
    double l = length(a);
    return l > 0 ? a * (1.0 / l) : Vec3{};
}

struct Vec4 {
    double x = 0, y = 0, z = 0, w = 0;
    Vec3 xyz() const { return {x, y, z}; }
    Vec3 project() const { return {x / w, y / w, z / w}; }
};

// Row-major 4x4 matrix: m[row][col]; column vectors (p' = M p).
struct Mat4 {
    std::array<std::array<double, 4>, 4> m{};

    static Mat4 identity() {
        Mat4 r;
        for (int i = 0; i < 4; ++i) r.m[i][i] = 1.0;
        return r;
    }
    Vec4 operator*(Vec4 v) const {
        return {m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z + m[0][3] * v.w,
                m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z + m[1][3] * v.w,
                m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z + m[2][3] * v.w,
                m[3][0] * v.x + m[3][1] * v.y + m[3][2] * v.z + m[3][3] * v.w};
    }
    // Affine use (the fourth row is not computed): the same sums as operator* gives the first three rows.
    Vec3 point(Vec3 p) const {
        return {m[0][0] * p.x + m[0][1] * p.y + m[0][2] * p.z + m[0][3] * 1.0,
                m[1][0] * p.x + m[1][1] * p.y + m[1][2] * p.z + m[1][3] * 1.0,
                m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + m[2][3] * 1.0};
    }
    Vec3 vector(Vec3 v) const {
        return {m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z + m[0][3] * 0.0,
                m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z + m[1][3] * 0.0,
                m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z + m[2][3] * 0.0};
    }
    Mat4 operator*(const Mat4& b) const {
        Mat4 r;
        for (int i = 0; i < 4; ++i)
            for (int j = 0; j < 4; ++j) {
                double s = 0;
                for (int k = 0; k < 4; ++k) s += m[i][k] * b.m[k][j];
                r.m[i][j] = s;
            }
        return r;
    }
    Mat4 transposed() const {
        Mat4 r;
        for (int i = 0; i < 4; ++i)
            for (int j = 0; j < 4; ++j) r.m[i][j] = m[j][i];
        return r;
    }
    bool finite() const {
        for (auto& row : m)
            for (double v : row)
                if (!std::isfinite(v)) return false;
        return true;
    }
    // Gauss-Jordan with partial pivoting; throws std::invalid_argument when (nearly) singular.
    Mat4 inverse(const char* what) const {
        std::array<std::array<double, 8>, 4> a{};
        double scale = 0;
        for (int i = 0; i < 4; ++i)
            for (int j = 0; j < 4; ++j) {
                a[i][j] = m[i][j];
                scale = std::fmax(scale, std::fabs(m[i][j]));
            }
        for (int i = 0; i < 4; ++i) a[i][4 + i] = 1.0;
        if (!(scale > 0)) throw std::invalid_argument(std::string(what) + " is singular (all zero)");
        for (int c = 0; c < 4; ++c) {
            int piv = c;
            for (int r = c + 1; r < 4; ++r)
                if (std::fabs(a[r][c]) > std::fabs(a[piv][c])) piv = r;
            if (std::fabs(a[piv][c]) < 1e-14 * scale)
                throw std::invalid_argument(std::string(what) + " is singular and cannot be inverted");
            std::swap(a[c], a[piv]);
            double inv = 1.0 / a[c][c];
            for (double& v : a[c]) v *= inv;
            for (int r = 0; r < 4; ++r)
                if (r != c) {
                    double f = a[r][c];
                    if (f != 0)
                        for (int k = 0; k < 8; ++k) a[r][k] -= f * a[c][k];
                }
        }
        Mat4 r;
        for (int i = 0; i < 4; ++i)
            for (int j = 0; j < 4; ++j) r.m[i][j] = a[i][4 + j];
        return r;
    }
};

// Four packed floats for the compositing kernels (premultiplied r, g, b, alpha).
typedef float Float4 __attribute__((vector_size(16)));
typedef std::int32_t Int4 __attribute__((vector_size(16)));  // lane masks of Float4 comparisons

// A kernel that gains from AVX2 and FMA is compiled a second time for x86-64-v3 (2013 on), and the dynamic loader
// picks the build this CPU runs (GCC function multiversioning); elsewhere it is built once, for the baseline.
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define HSW_CPU_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define HSW_CPU_CLONES
#endif

inline Float4 splat(float s) { return Float4{s, s, s, s}; }

// A whole-valued double (a ceil or floor) as an int clamped to [lo, hi], NaN to lo. Clamped before the conversion:
// coordinates can be far beyond any int (a polygon clipped next to the eye in perspective has vertices 1e10
// pixels away), and converting those is undefined (on x86 it gives INT_MIN, which emptied such polygons' spans).
inline int clamped_int(double v, int lo, int hi) {
    return static_cast<int>(std::min(v > lo ? v : static_cast<double>(lo), static_cast<double>(hi)));
}

// A direction made unit length in place, in single precision like what is lit; zero stays zero.
inline void normalize3(float v[3]) {
    const float length2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (length2 > 0) {
        const float inverse = 1.0f / std::sqrt(length2);
        for (int q = 0; q < 3; ++q) v[q] *= inverse;
    }
}

// Four directions at once, lane i of v[0], v[1], v[2] being direction i's x, y and z.
inline Float4 dot_lanes(const Float4 a[3], const Float4 b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
// normalize3 lane by lane, with the same operations (so each lane comes out exactly as normalize3 makes it).
inline void normalize_lanes(Float4 v[3]) {
    const Float4 length2 = dot_lanes(v, v);
#if defined(__SSE__)
    const Float4 root = __builtin_ia32_sqrtps(length2);
#else
    const Float4 root{std::sqrt(length2[0]), std::sqrt(length2[1]), std::sqrt(length2[2]), std::sqrt(length2[3])};
#endif
    const Float4 inverse = splat(1.0f) / root;
    const Int4 nonzero = length2 > splat(0.0f);
    for (int q = 0; q < 3; ++q) v[q] = nonzero ? v[q] * inverse : v[q];
}

// A lit colour (fourth lane ignored) of opacity `alpha`, premultiplied.
inline Float4 premultiplied(Float4 colour, float alpha) {
    Float4 p = colour * splat(alpha);
    p[3] = alpha;
    return p;
}

// "Over" for front-to-back compositing of premultiplied colour.
inline void composite_over(Float4& acc, Float4 sample) { acc += splat(1.0f - acc[3]) * sample; }

}  // namespace hsw
