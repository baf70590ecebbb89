#include "hsw/zlist.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "hsw/classify.h"  // physical_memory_bytes
#include "hsw/dense_array.h"

namespace hsw {

void ZNodeArena::reset(NodeIndex band, NodeBudget& budget) {
    base_ = band << kLocalBits;
    budget_ = &budget;
    state_ = State{};
}

void ZNodeArena::grow() {
    const std::size_t size = std::min<std::size_t>(kLocalMask, std::max<std::size_t>(4096, 2 * nodes_.size()));
    const std::size_t more = size - nodes_.size();
    const char* advice = ": lower zlist_opacity_threshold (below 1.0 a pixel's list stops growing once opaque) or "
                         "sampling_rate";
    if (more == 0)
        throw std::length_error("more than " + std::to_string(kLocalMask) +
                                " polygon fragments in one band of rows of the intermediate image" + advice);
    if (budget_->reserved.fetch_add(more) + more > budget_->limit) {
        budget_->reserved.fetch_sub(more);
        throw std::length_error("the props make more polygon fragments than half of this machine's memory holds (" +
                                std::to_string(budget_->limit) + " fragments of " + std::to_string(sizeof(ZNode)) +
                                " bytes)" + advice);
    }
    nodes_.resize(size);
}

ZlistBuffer::ZlistBuffer(int width, int height, int band_rows, float opacity_threshold, ZlistStorage& storage)
    : width_(width), height_(height), threshold_(opacity_threshold),
      store_(storage) {
    // Bands of a power of two rows, at least `band_rows`: a row's band is then a shift away. A node index holds
    // its band in the bits above ZNodeArena::kLocalBits, which limits the bands' number.
    constexpr int kMaxBands = 1 << (32 - ZNodeArena::kLocalBits);
    while ((1 << band_shift_) < band_rows || (height_ >> band_shift_) >= kMaxBands) ++band_shift_;
    band_rows_ = 1 << band_shift_;
    bands_ = std::max(0, (height_ + band_rows_ - 1) / band_rows_);
    if (store_.arenas.size() < static_cast<std::size_t>(bands_)) store_.arenas.resize(static_cast<std::size_t>(bands_));
    // Half the machine's memory for nodes at most: an error, not the out-of-memory killer, stops a runaway scene
    // (asked of the system once per storage, not per render).
    if (store_.budget.limit == 0) store_.budget.limit = physical_memory_bytes() / 2 / sizeof(ZNode);
    for (std::size_t band = 0; band < store_.arenas.size(); ++band)
        store_.arenas[band].reset(static_cast<NodeIndex>(band), store_.budget);
    counts_.resize(static_cast<std::size_t>(bands_));
    std::size_t pixels = static_cast<std::size_t>(width_) * static_cast<std::size_t>(height_);
    hold_at_least(store_.heads, pixels);  // a row's are set up when it is first given fragments
    hold_at_least(store_.head_keys, pixels);
    if (store_.ends_size < pixels) {  // read only where a list has three nodes, which writes it first
        store_.ends.allocate(pixels);
        store_.ends_size = pixels;
    }
    store_.rows.assign(static_cast<std::size_t>(height_),
                       {std::numeric_limits<float>::infinity(), false, width_, 0, width_, 0, width_, 0});
    if (store_.sort_scratch.size() < static_cast<std::size_t>(bands_))
        store_.sort_scratch.resize(static_cast<std::size_t>(bands_));
}

void ZlistBuffer::sort_list(std::size_t pixel, std::vector<KeyedNode>& order, ZNodeArena::RowFill& arena,
                            ZlistCounts& count) {
    ZlistStorage::ListEnd& end = store_.ends[pixel];
    // Sorted by key beside the index (the nodes lie scattered through the arena), the rest of the order only
    // between equal keys. std::sort needs a strict weak order, which `<` is not where a NaN might come: a NaN key
    // sorts last (as a walk, which no comparison with it stops, appends it), so that nothing can read out of bounds.
    order.clear();
    for (NodeIndex n = store_.heads[pixel]; n != kNoNode; n = arena.at(n).next) order.push_back({arena.at(n).key, n});
    std::sort(order.begin(), order.end(), [&](const KeyedNode& x, const KeyedNode& y) {
        const bool x_nan = std::isnan(x.key), y_nan = std::isnan(y.key);
        if (x_nan || y_nan) return !x_nan;
        return x.key != y.key ? x.key < y.key : fragment_before(arena.at(x.node), arena.at(y.node));
    });
    // Linked in order up to the node where the accumulated opacity reaches the threshold, as the walks compute it;
    // the nodes behind it can no longer be seen.
    float accumulated = 0, product = 1;
    std::size_t length = 0;
    for (; length < order.size(); ++length) {
        const ZNode& node = arena.at(order[length].node);
        accumulated = accumulate(accumulated, node.a);
        product *= 1.0f - node.a;
        if (accumulated >= threshold_) {
            ++length;
            break;
        }
    }
    for (std::size_t n = length; n < order.size(); ++n) {
        arena.release(order[n].node);
        ++count.freed;
    }
    for (std::size_t n = 0; n + 1 < length; ++n) arena.at(order[n].node).next = order[n + 1].node;
    arena.at(order[length - 1].node).next = kNoNode;
    store_.heads[pixel] = order[0].node;
    store_.head_keys[pixel] = order[0].key;
    end = {order[length - 1].node, static_cast<std::uint32_t>(length), 0, accumulated, product, true};
    count.longest = std::max(count.longest, length);
}

void ZlistBuffer::sort_row(int y, bool all) {
    ZlistStorage::RowState& row = store_.rows[static_cast<std::size_t>(y)];
    const std::size_t band = static_cast<std::size_t>(y >> band_shift_);
    ZNodeArena::RowFill arena(store_.arenas[band]);
    ZlistCounts count = counts_[band];
    for (int x = all ? row.unsorted_begin : row.due_begin, last = all ? row.unsorted_end : row.due_end; x < last; ++x) {
        const std::size_t pixel = static_cast<std::size_t>(y) * width_ + x;
        const NodeIndex head = store_.heads[pixel];
        if (head == kNoNode || !keeps_end(arena, head)) continue;
        const ZlistStorage::ListEnd& end = store_.ends[pixel];
        if (end.unsorted == 0) continue;
        if (all || 2 * end.unsorted >= end.length) sort_list(pixel, store_.sort_scratch[band].order, arena, count);
    }
    counts_[band] = count;
    row.due_begin = width_, row.due_end = 0;
    if (all) row.unsorted_begin = width_, row.unsorted_end = 0;
}

void ZlistBuffer::finish_band(int band) {
    const int first = band * band_rows_, last = std::min(height_, first + band_rows_);
    for (int y = first; y < last; ++y) {
        const ZlistStorage::RowState& row = store_.rows[static_cast<std::size_t>(y)];
        if (row.unsorted_begin < row.unsorted_end) sort_row(y, true);
    }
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
