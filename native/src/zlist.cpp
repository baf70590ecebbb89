#include "hsw/zlist.h"

#include <algorithm>

namespace hsw {

void ZNodeArena::reset() {
    chunk_ = used_in_chunk_ = 0;
    free_ = nullptr;
    live_ = peak_ = 0;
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
    workers.parallel_for(static_cast<std::size_t>(bands_), [&](std::size_t band, int) {
        const auto [begin, end] = band_pixels(band);
        std::fill_n(store_.heads.begin() + static_cast<std::ptrdiff_t>(begin), end - begin, nullptr);
    });
}

void ZlistBuffer::insert_into_list(std::size_t pixel, std::size_t band, const ZNode& fragment) {
    ZlistCounts& count = counts_[band];
    ZNode* flag = store_.flags[pixel];
    // z-flag: behind the node that completed the threshold, nothing can be seen any more.
    if (flag && !fragment_before(fragment, *flag)) {
        ++count.rejected;
        return;
    }
    ZNodeArena& arena = store_.arenas[band];
    ZNode* node = arena.allocate();
    *node = fragment;
    ZNode** link = &store_.heads[pixel];
    while (*link && !fragment_before(fragment, **link)) link = &(*link)->next;
    node->next = *link;
    *link = node;

    float accumulated = 0;
    ZNode* last = store_.heads[pixel];
    for (; last; last = last->next) {
        accumulated += (1.0f - accumulated) * last->a;
        if (accumulated >= threshold_) break;
    }
    if (!last) {
        store_.flags[pixel] = nullptr;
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
}

std::size_t ZlistBuffer::live_nodes() const {
    std::size_t n = 0;
    for (int b = 0; b < bands_; ++b) n += store_.arenas[static_cast<std::size_t>(b)].live();
    return n;
}

ZlistBuffer::Coverage ZlistBuffer::coverage(Workers& workers) const {
    std::vector<Coverage> per_band(static_cast<std::size_t>(bands_));
    workers.parallel_for(static_cast<std::size_t>(bands_), [&](std::size_t band, int) {
        const auto [begin, end] = band_pixels(band);
        Coverage& c = per_band[band];
        for (std::size_t p = begin; p < end; ++p) {
            std::size_t length = 0;
            for (const ZNode* node = store_.heads[p]; node; node = node->next) ++length;
            c.covered_pixels += length > 0;
            c.longest_list = std::max(c.longest_list, length);
        }
    });
    Coverage total;
    for (const Coverage& c : per_band)
        total.covered_pixels += c.covered_pixels, total.longest_list = std::max(total.longest_list, c.longest_list);
    return total;
}

std::size_t ZlistBuffer::peak_nodes() const {
    std::size_t n = 0;
    for (int b = 0; b < bands_; ++b) n += store_.arenas[static_cast<std::size_t>(b)].peak();
    return n;
}

ZlistBuffer::Totals ZlistBuffer::counts() const {
    Totals total;
    for (const auto& c : counts_) total.rejected += c.rejected, total.freed += c.freed;
    total.inserted = live_nodes() + total.freed;
    return total;
}

}  // namespace hsw
