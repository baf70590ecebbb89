#include "hsw/zlist.h"

#include <algorithm>

namespace hsw {

void ZNodeArena::reset() {
    chunk_ = used_in_chunk_ = 0;
    free_ = nullptr;
    free_count_ = peak_ = 0;
}

ZlistBuffer::ZlistBuffer(int width, int height, int band_rows, float opacity_threshold, ZlistStorage& storage,
                         Workers& workers)
    : width_(width), height_(height), threshold_(opacity_threshold),
      store_(storage) {
    // Bands of a power of two rows, at least `band_rows`: a row's band is then a shift away.
    while ((1 << band_shift_) < band_rows) ++band_shift_;
    band_rows_ = 1 << band_shift_;
    bands_ = std::max(0, (height_ + band_rows_ - 1) / band_rows_);
    if (store_.arenas.size() < static_cast<std::size_t>(bands_)) store_.arenas.resize(static_cast<std::size_t>(bands_));
    for (ZNodeArena& arena : store_.arenas) arena.reset();
    counts_.resize(static_cast<std::size_t>(bands_));
    std::size_t pixels = static_cast<std::size_t>(width_) * static_cast<std::size_t>(height_);
    store_.heads.resize(pixels);
    store_.flags.resize(pixels);
    store_.head_keys.resize(pixels);
    workers.parallel_for(static_cast<std::size_t>(bands_), [&](std::size_t band, int) {
        const auto [begin, end] = band_pixels(band);
        std::fill_n(store_.heads.begin() + static_cast<std::ptrdiff_t>(begin), end - begin, nullptr);
    });
}

void ZlistBuffer::insert_into_list(std::size_t pixel, std::size_t band, float key, Float4 colour) {
    ZlistCounts& count = counts_[band];
    ZNode* flag = store_.flags[pixel];
    // z-flag: behind the node that completed the threshold, nothing can be seen any more.
    if (flag && !fragment_before(ZNode{key, colour[0], colour[1], colour[2], colour[3], nullptr}, *flag)) {
        ++count.rejected;
        return;
    }
    ++count.joined;
    ZNodeArena& arena = store_.arenas[band];
    ZNode* node = arena.allocate();
    write(*node, key, colour);
    ZNode** link = &store_.heads[pixel];
    while (*link && !fragment_before(*node, **link)) link = &(*link)->next;
    node->next = *link;
    *link = node;
    if (link == &store_.heads[pixel]) store_.head_keys[pixel] = key;

    float accumulated = 0;
    std::size_t length = 1;
    ZNode* last = store_.heads[pixel];
    for (; last; last = last->next, ++length) {
        accumulated += (1.0f - accumulated) * last->a;
        if (accumulated >= threshold_) break;
    }
    if (!last) {
        store_.flags[pixel] = nullptr;
        count.longest = std::max(count.longest, length - 1);
        return;
    }
    for (ZNode* dead = last->next; dead;) {
        ZNode* next = dead->next;
        arena.release(dead);
        ++count.freed;
        dead = next;
    }
    last->next = nullptr;
    store_.flags[pixel] = last;
    count.longest = std::max(count.longest, length);
}

std::size_t ZlistBuffer::live_nodes() const {
    std::size_t n = 0;
    for (int b = 0; b < bands_; ++b) n += store_.arenas[static_cast<std::size_t>(b)].live();
    return n;
}

std::size_t ZlistBuffer::peak_nodes() const {
    std::size_t n = 0;
    for (int b = 0; b < bands_; ++b) n += store_.arenas[static_cast<std::size_t>(b)].peak();
    return n;
}

ZlistBuffer::Totals ZlistBuffer::counts() const {
    Totals total;
    std::size_t joined = 0;
    for (const auto& c : counts_) {
        total.rejected += c.rejected, total.freed += c.freed, joined += c.joined;
        total.longest_list = std::max(total.longest_list, c.longest);
    }
    total.inserted = live_nodes() + total.freed;
    // Every other inserted fragment was the first of its pixel (a list never empties once it has a node).
    total.covered_pixels = total.inserted - joined;
    if (total.covered_pixels > 0) total.longest_list = std::max<std::size_t>(total.longest_list, 1);
    return total;
}

}  // namespace hsw
