#pragma once
// The zlist-buffer of the paper: per intermediate pixel a list of polygon fragments sorted front to back
// (increasing key), with the z-flag rule: once the fragments' accumulated opacity reaches the threshold the
// list stops growing and the nodes behind are freed. Nodes live in per-band arenas with free lists.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

namespace hsw {

struct ZNode {
    float key;         // depth along the compositing direction (sign * k)
    float r, g, b, a;  // lit straight colour and opacity
    ZNode* next;
};

// Total order on fragments, so that the lists (and the image) do not depend on insertion order.
inline bool fragment_before(const ZNode& x, const ZNode& y) {
    if (x.key != y.key) return x.key < y.key;
    if (x.a != y.a) return x.a > y.a;
    if (x.r != y.r) return x.r < y.r;
    if (x.g != y.g) return x.g < y.g;
    return x.b < y.b;
}

// Chunked node storage with stable addresses; freed nodes are reused before new chunks are taken.
class ZNodeArena {
public:
    ZNode* allocate();
    void release(ZNode* node);
    std::size_t live() const { return live_; }
    std::size_t peak() const { return peak_; }

private:
    static constexpr std::size_t kChunk = 4096;
    std::vector<std::unique_ptr<ZNode[]>> chunks_;
    std::size_t used_in_chunk_ = kChunk;
    ZNode* free_ = nullptr;
    std::size_t live_ = 0, peak_ = 0;
};

struct ZlistCounts {
    std::size_t inserted = 0, rejected = 0, freed = 0;
};

class ZlistBuffer {
public:
    // `band_rows` rows of the intermediate image share one arena; bands are filled by one thread each.
    ZlistBuffer(int width, int height, int band_rows, float opacity_threshold);

    int band_count() const { return static_cast<int>(arenas_.size()); }
    int band_rows() const { return band_rows_; }
    // Inserts a fragment at pixel (x, y); only the thread owning y's band may call this.
    void insert(int x, int y, const ZNode& fragment);
    ZNode* head(std::size_t pixel) const { return heads_[pixel]; }

    std::size_t live_nodes() const;
    // Pixels holding at least one fragment, and the longest list.
    std::size_t covered_pixels() const;
    std::size_t longest_list() const;
    std::size_t peak_nodes() const;
    ZlistCounts counts() const;

private:
    int width_, height_, band_rows_;
    float threshold_;
    std::vector<ZNode*> heads_;  // per pixel: the nearest fragment
    std::vector<ZNode*> flags_;  // z-flag: the node where the threshold was reached (nullptr: +infinity)
    std::vector<ZNodeArena> arenas_;
    std::vector<ZlistCounts> counts_;
};

}  // namespace hsw
