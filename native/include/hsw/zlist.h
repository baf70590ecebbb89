#pragma once
// The zlist-buffer of the paper: per intermediate pixel a list of polygon fragments sorted front to back
// (increasing key), with the z-flag rule: once the fragments' accumulated opacity reaches the threshold the
// list stops growing and the nodes behind are freed. Nodes live in per-band arenas with free lists.
#include <cstddef>
#include <cstdint>
#include <algorithm>
#include <cstring>
#include <memory>
#include <utility>
#include <vector>

#include "hsw/math.h"
#include "hsw/parallel.h"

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

// Chunked node storage with stable addresses; freed nodes are reused before new chunks are taken. One per band
// of rows, written by the thread filling that band: cache-line aligned so that neighbouring bands' arenas do
// not share lines (that false sharing once cost an eighth of a hybrid frame).
class alignas(64) ZNodeArena {
public:
    // Inline: called for every fragment; no counter on the usual path (live nodes are the chunk nodes handed
    // out less those on the free list).
    ZNode* allocate() {
        if (free_) {
            ZNode* node = free_;
            free_ = free_->next;
            --free_count_;
            return node;
        }
        if (chunk_ == chunks_.size()) chunks_.emplace_back(new ZNode[kChunk]);
        ZNode* node = &chunks_[chunk_][used_in_chunk_];
        if (++used_in_chunk_ == kChunk) ++chunk_, used_in_chunk_ = 0;
        return node;
    }
    void release(ZNode* node) {
        peak_ = std::max(peak_, live());  // live only grows between releases: its peaks come before them
        node->next = free_;
        free_ = node;
        ++free_count_;
    }
    void reset();  // forgets every node but keeps the chunks for the next render
    std::size_t live() const { return chunk_ * kChunk + used_in_chunk_ - free_count_; }
    std::size_t peak() const { return std::max(peak_, live()); }

private:
    static constexpr std::size_t kChunk = 4096;
    std::vector<std::unique_ptr<ZNode[]>> chunks_;
    std::size_t chunk_ = 0, used_in_chunk_ = 0;  // the next unused node is chunks_[chunk_][used_in_chunk_]
    ZNode* free_ = nullptr;
    std::size_t free_count_ = 0, peak_ = 0;
};

// The zlist-buffer's memory, which a caller may keep between renders.
struct ZlistStorage {
    std::vector<ZNode*> heads;  // per pixel: the nearest fragment
    // z-flag: the node where the threshold was reached (nullptr: +infinity). Valid only where heads is not null
    // (a pixel's first fragment sets it), so it needs no clearing between renders.
    std::vector<ZNode*> flags;
    std::vector<float> head_keys;  // the nearest fragment's key, likewise valid only where heads is not null
    std::vector<ZNodeArena> arenas;  // one per band of rows
};

struct alignas(64) ZlistCounts {  // per band, like the arenas
    std::size_t rejected = 0, freed = 0;
    std::size_t joined = 0;   // fragments placed in a list that had nodes already
    std::size_t longest = 0;  // the most nodes a list of the band held after an insertion
};

class ZlistBuffer {
public:
    // `band_rows` rows (rounded up to a power of two) share one arena; bands are filled by one thread each.
    ZlistBuffer(int width, int height, int band_rows, float opacity_threshold, ZlistStorage& storage,
                Workers& workers);

    int band_count() const { return bands_; }
    int band_rows() const { return band_rows_; }
    // Inserts the fragments of pixels [x_begin, x_end) of row y, left to right: `fragment_at(key, colour)` is
    // called once per pixel, in order, and returns false where the pixel has none, else sets its depth and
    // straight colour and opacity. Only the thread owning y's band may call this. A pixel's first fragment is
    // placed here (the usual case), the others by insert_into_list.
    template <class FragmentAt>
    void insert_row(int y, int x_begin, int x_end, FragmentAt&& fragment_at) {
        const std::size_t row = static_cast<std::size_t>(y) * width_;
        const std::size_t band = static_cast<std::size_t>(y >> band_shift_);
        // The row's arrays and its band's arena at hand, not reloaded after every node written.
        ZNode** const heads = store_.heads.data() + row;
        ZNode** const flags = store_.flags.data() + row;
        float* const head_keys = store_.head_keys.data() + row;
        ZNodeArena& arena = store_.arenas[band];
        const float threshold = threshold_;
        for (int x = x_begin; x < x_end; ++x) {
            float key;
            Float4 colour;
            if (!fragment_at(key, colour)) continue;
            if (heads[x]) {
                insert_into_list(row + static_cast<std::size_t>(x), band, key, colour);
                continue;
            }
            ZNode* node = arena.allocate();
            write(*node, key, colour);
            heads[x] = node;
            head_keys[x] = key;
            flags[x] = colour[3] >= threshold ? node : nullptr;
        }
    }
    ZNode* head(std::size_t pixel) const { return store_.heads[pixel]; }
    // The head's key, stored beside it: the compositor reads every pixel's first key, and the nodes themselves
    // lie scattered through the arenas.
    float head_key(std::size_t pixel) const { return store_.head_keys[pixel]; }

    std::size_t live_nodes() const;
    std::size_t peak_nodes() const;
    struct Totals {
        std::size_t inserted = 0, rejected = 0, freed = 0;
        std::size_t covered_pixels = 0;  // pixels holding at least one fragment
        // The most fragments a pixel's list held (after the z-flag rule trimmed it): lists change only when a
        // fragment comes, so this is counted there rather than in a pass over the lists afterwards.
        std::size_t longest_list = 0;
    };
    Totals counts() const;  // every inserted node is live or freed

private:
    void insert_into_list(std::size_t pixel, std::size_t band, float key, Float4 colour);
    // The colour comes in a register and is stored whole: a node assembled field by field on the stack and
    // copied was read back wider than written, which stalled every fragment.
    static void write(ZNode& node, float key, Float4 colour) {
        node.key = key;
        std::memcpy(&node.r, &colour, sizeof colour);
        node.next = nullptr;
    }
    // The pixels [first, last) of a band's rows.
    std::pair<std::size_t, std::size_t> band_pixels(std::size_t band) const {
        const std::size_t rows = static_cast<std::size_t>(band_rows_), w = static_cast<std::size_t>(width_);
        const std::size_t first = band * rows * w;
        return {first, std::min(static_cast<std::size_t>(height_) * w, first + rows * w)};
    }

    int width_, height_, band_shift_ = 0, band_rows_ = 1, bands_ = 0;
    float threshold_;
    ZlistStorage& store_;
    std::vector<ZlistCounts> counts_;
};

}  // namespace hsw
