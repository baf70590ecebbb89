#include "hsw/zlist.h"

#include <algorithm>

namespace hsw {

ZNode* ZNodeArena::allocate() {
    ZNode* node;
    if (free_) {
        node = free_;
        free_ = free_->next;
    } else {
        if (used_in_chunk_ == kChunk) {
            chunks_.emplace_back(new ZNode[kChunk]);
            used_in_chunk_ = 0;
        }
        node = &chunks_.back()[used_in_chunk_++];
    }
    if (++live_ > peak_) peak_ = live_;
    return node;
}

void ZNodeArena::release(ZNode* node) {
    node->next = free_;
    free_ = node;
    --live_;
}

ZlistBuffer::ZlistBuffer(int width, int height, int band_rows, float opacity_threshold)
    : width_(width), height_(height), band_rows_(band_rows > 0 ? band_rows : 1), threshold_(opacity_threshold) {
    int bands = (height_ + band_rows_ - 1) / band_rows_;
    arenas_.resize(static_cast<std::size_t>(bands > 0 ? bands : 0));
    counts_.resize(arenas_.size());
    std::size_t pixels = static_cast<std::size_t>(width_) * static_cast<std::size_t>(height_);
    heads_.assign(pixels, nullptr);
    flags_.assign(pixels, nullptr);
}

void ZlistBuffer::insert(int x, int y, const ZNode& fragment) {
    const std::size_t pixel = static_cast<std::size_t>(y) * width_ + x;
    const std::size_t band = static_cast<std::size_t>(y / band_rows_);
    ZlistCounts& count = counts_[band];
    ZNode* flag = flags_[pixel];
    // z-flag: behind the node that completed the threshold, nothing can be seen any more.
    if (flag && !fragment_before(fragment, *flag)) {
        ++count.rejected;
        return;
    }
    ZNodeArena& arena = arenas_[band];
    ZNode* node = arena.allocate();
    *node = fragment;
    ZNode** link = &heads_[pixel];
    while (*link && !fragment_before(fragment, **link)) link = &(*link)->next;
    node->next = *link;
    *link = node;
    ++count.inserted;

    float accumulated = 0;
    ZNode* last = heads_[pixel];
    for (; last; last = last->next) {
        accumulated += (1.0f - accumulated) * last->a;
        if (accumulated >= threshold_) break;
    }
    if (!last) {
        flags_[pixel] = nullptr;
        return;
    }
    for (ZNode* dead = last->next; dead;) {
        ZNode* next = dead->next;
        arena.release(dead);
        ++count.freed;
        dead = next;
    }
    last->next = nullptr;
    flags_[pixel] = last;
}

std::size_t ZlistBuffer::live_nodes() const {
    std::size_t n = 0;
    for (const auto& a : arenas_) n += a.live();
    return n;
}

std::size_t ZlistBuffer::covered_pixels() const {
    std::size_t n = 0;
    for (const ZNode* head : heads_) n += head != nullptr;
    return n;
}

std::size_t ZlistBuffer::longest_list() const {
    std::size_t longest = 0;
    for (const ZNode* node : heads_) {
        std::size_t length = 0;
        for (; node; node = node->next) ++length;
        longest = std::max(longest, length);
    }
    return longest;
}

std::size_t ZlistBuffer::peak_nodes() const {
    std::size_t n = 0;
    for (const auto& a : arenas_) n += a.peak();
    return n;
}

ZlistCounts ZlistBuffer::counts() const {
    ZlistCounts total;
    for (const auto& c : counts_) {
        total.inserted += c.inserted, total.rejected += c.rejected, total.freed += c.freed;
    }
    return total;
}

}  // namespace hsw
