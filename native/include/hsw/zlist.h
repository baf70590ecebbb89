#pragma once
// The zlist-buffer of the paper: per intermediate pixel a list of polygon fragments sorted front to back
// (increasing key), with the z-flag rule: once the fragments' accumulated opacity reaches the threshold the
// list stops growing and the nodes behind are freed. Nodes live in per-band arenas with free lists.
#include <cstddef>
#include <cstdint>
#include <algorithm>
#include <atomic>
#include <cstring>
#include <limits>
#include <utility>
#include <vector>

#include "hsw/dense_array.h"
#include "hsw/math.h"

namespace hsw {

// Nodes are linked by 32-bit indices rather than pointers: a node is 24 bytes instead of 32, and the per-pixel
// arrays hold 4 bytes instead of 8 (a fill at the default sampling rate is largely memory traffic: this made it
// 13% faster).
// An index names its band (high bits) and the node within the band's arena.
using NodeIndex = std::uint32_t;
constexpr NodeIndex kNoNode = 0xFFFFFFFFu;

struct ZNode {
    float key;         // depth along the compositing direction (sign * k)
    float r, g, b, a;  // lit colour premultiplied by its opacity, and the opacity (as compositing reads them)
    NodeIndex next;    // kNoNode: the last of its list
};

// Total order on fragments, so that the lists (and the image) do not depend on insertion order.
inline bool fragment_before(const ZNode& x, const ZNode& y) {
    if (x.key != y.key) return x.key < y.key;
    if (x.a != y.a) return x.a > y.a;
    if (x.r != y.r) return x.r < y.r;
    if (x.g != y.g) return x.g < y.g;
    return x.b < y.b;
}

// A node's index beside its key, as lists are sorted.
struct KeyedNode {
    float key;
    NodeIndex node;
};

// The nodes all bands may hold together, kept well inside the machine's memory: lists of translucent fragments
// that never complete the opacity threshold grow with every layer.
struct NodeBudget {
    std::atomic<std::size_t> reserved{0};  // nodes the arenas hold memory for (it is kept between renders)
    std::size_t limit = 0;
};

// Node storage of one band of rows: one array that grows by doubling (links are indices, so nodes may move
// while the band is filled); freed nodes are reused before the array grows. Written by the thread filling that
// band only; cache-line aligned so that neighbouring bands' arenas do not share lines (that false sharing once
// cost an eighth of a hybrid frame).
class alignas(64) ZNodeArena {
    // What allocation changes.
    struct State {
        std::size_t used = 0;  // nodes handed out from the array (some may be on the free list)
        NodeIndex free = kNoNode;
        std::size_t free_count = 0, peak = 0;
    };

public:
    static constexpr int kLocalBits = 24;  // nodes per band: up to 2^24 - 1 (400 MB); bands: up to 256
    // Room for `count` more nodes, and for the lines asked for ahead of them, without growing: a RowFill takes it
    // for granted, so that the fill's innermost loop does not test for it.
    void reserve(std::size_t count) {
        while (state_.used + count + kWriteAhead > nodes_.size()) grow();
    }

    // Allocation while one row is filled, within what reserve() made room for. The arena's state is copied into
    // this object (kept in registers) and back when it goes: a fragment's colour is stored with memcpy, which may
    // alias anything, so state read from the arena was reloaded and stored again for every fragment, a chain
    // through memory that bounded the fill.
    class RowFill {
    public:
        explicit RowFill(ZNodeArena& arena)
            : arena_(arena), nodes_(arena.nodes_.data()), base_(arena.base_), state_(arena.state_) {}
        ~RowFill() { arena_.state_ = state_; }
        RowFill(const RowFill&) = delete;
        RowFill& operator=(const RowFill&) = delete;
        // A node's index, and where it is (`node`). Inline: called for every fragment; no counter on the usual
        // path (live nodes are the nodes handed out less those on the free list).
        NodeIndex allocate(ZNode*& node) {
            if (__builtin_expect(state_.free != kNoNode, 0)) {  // only the z-flag rule frees nodes
                const NodeIndex index = state_.free;
                node = &at(index);
                state_.free = node->next;
                --state_.free_count;
                return index;
            }
            // New nodes are written in order, and the arena has left the caches since the last render (the
            // frame's output passes through them): ask for the lines a few nodes ahead, to be written, so that
            // the stores do not wait for them (scan conversion of the Fig. 4 props 10% faster; 96 nodes ahead
            // rather than 32, more lines in flight at once: another -0.01 ms, in-process A/B).
            node = nodes_ + state_.used;
            __builtin_prefetch(node + kWriteAhead, 1);
            return base_ | static_cast<NodeIndex>(state_.used++);
        }
        void release(NodeIndex index) {
            state_.peak = std::max(state_.peak, state_.used - state_.free_count);  // live only grows between releases
            at(index).next = state_.free;
            state_.free = index;
            ++state_.free_count;
        }
        ZNode& at(NodeIndex index) const { return nodes_[index & kLocalMask]; }

    private:
        ZNodeArena& arena_;
        ZNode* const nodes_;
        const NodeIndex base_;
        State state_;
    };

    const ZNode& at(NodeIndex index) const { return nodes_[index & kLocalMask]; }
    void reset(NodeIndex band, NodeBudget& budget);  // forgets every node but keeps the memory for the next render
    std::size_t live() const { return state_.used - state_.free_count; }
    std::size_t peak() const { return std::max(state_.peak, live()); }

private:
    static constexpr NodeIndex kLocalMask = (NodeIndex(1) << kLocalBits) - 1;
    static constexpr std::size_t kWriteAhead = 96;  // nodes: 36 cache lines
    void grow();  // throws std::length_error past kLocalMask nodes, or past the budget
    std::vector<ZNode> nodes_;
    NodeBudget* budget_ = nullptr;
    NodeIndex base_ = 0;  // the band, in the high bits of every index
    State state_;
};

// The zlist-buffer's memory, which a caller may keep between renders.
struct ZlistStorage {
    std::vector<NodeIndex> heads;  // per pixel: the nearest fragment (kNoNode: none)
    std::vector<float> head_keys;  // the nearest fragment's key (+inf: none)
    // Per pixel whose list has three nodes or more (set when it gets its third; not read before): its last node, its
    // length, the opacity accumulated through the whole list as the insertion walks compute it (`exact`: since the
    // last walk to the end) and the list's transmittance as a running product. A fragment that belongs at the end
    // is appended without a walk, and one in front of the end is placed without the walk on to the end where the
    // list is surely not opaque enough to cut, each as the walks would do it: thousands of coplanar translucent
    // layers cost a step each rather than a walk each (2,000 of them over 64 x 64 pixels: 0.5 s rather than 148 s).
    // A fragment whose place lies further down a long list than kLongestWalk nodes is appended at its end instead,
    // and one placed so that the cut it moves lies further on is left there uncut; such a list is sorted and cut
    // once those fragments (`unsorted`) are as many as the others, and when its band is filled: layers in random
    // depth order, or drawn far to near once the list is opaque enough to cut, cost a sort's share each rather than a
    // walk each.
    struct ListEnd {
        NodeIndex tail;
        std::uint32_t length, unsorted;
        float accumulated, transmittance;
        bool exact;
    };
    DenseArray<ListEnd> ends;  // not cleared: a list's entry is written when it gets its third node
    std::size_t ends_size = 0;
    // Per row: no fragment of it lies nearer than first_key (+inf: it has none). Its heads and keys are set up
    // when it is first given fragments (`ready`), so that a small prop on a large image clears a few rows, not
    // the image: rows without fragments are never read.
    struct RowState {
        float first_key;
        bool ready;
        int x_begin, x_end;  // the pixels given fragments lie in [x_begin, x_end) (empty: width, 0)
        // The pixels whose lists have unsorted or uncut nodes (ListEnd::unsorted) lie in [unsorted_begin,
        // unsorted_end), and those with as many of them as of the others in [due_begin, due_end) (empty: width, 0):
        // the lists sorted after a row is filled are looked for there, within the row's span.
        int unsorted_begin, unsorted_end, due_begin, due_end;
    };
    std::vector<RowState> rows;
    std::vector<ZNodeArena> arenas;  // one per band of rows
    // Per band, room for sorting a list (cache-line aligned: each band's thread grows its own).
    struct alignas(64) SortScratch {
        std::vector<KeyedNode> order;
    };
    std::vector<SortScratch> sort_scratch;
    NodeBudget budget;
};

struct alignas(64) ZlistCounts {  // per band, like the arenas
    std::size_t rejected = 0, freed = 0;
    std::size_t joined = 0;   // fragments placed in a list that had nodes already
    std::size_t longest = 0;  // the most nodes a list of the band held after an insertion
};

class ZlistBuffer {
public:
    // `band_rows` rows (rounded up to a power of two) share one arena; bands are filled by one thread each.
    ZlistBuffer(int width, int height, int band_rows, float opacity_threshold, ZlistStorage& storage);

    int band_count() const { return bands_; }
    int band_rows() const { return band_rows_; }
    // Inserts the fragments of pixels [x_begin, x_end) of row y, left to right: `fragment_at(key, colour)` is
    // called once per pixel, in order, and returns false where the pixel has none, else sets its depth and
    // premultiplied colour and opacity. Only the thread owning y's band may call this. A pixel's first fragment is
    // placed here (the usual case), the others by insert_into_list.
    template <class FragmentAt>
    __attribute__((always_inline)) void insert_row(int y, int x_begin, int x_end, FragmentAt&& fragment_at) {
        const std::size_t row = static_cast<std::size_t>(y) * width_;
        const std::size_t band = static_cast<std::size_t>(y >> band_shift_);
        // The row's arrays and its band's arena at hand, not reloaded after every node written.
        NodeIndex* const heads = store_.heads.data() + row;
        float* const head_keys = store_.head_keys.data() + row;
        ZlistStorage::RowState& state = store_.rows[static_cast<std::size_t>(y)];
        if (!state.ready) {
            std::fill_n(heads, width_, kNoNode);
            std::fill_n(head_keys, width_, std::numeric_limits<float>::infinity());
            state.ready = true;
        }
        state.x_begin = std::min(state.x_begin, x_begin), state.x_end = std::max(state.x_end, x_end);
        // A node per pixel at most.
        store_.arenas[band].reserve(static_cast<std::size_t>(std::max(0, x_end - x_begin)));
        float row_first = state.first_key;
        {
            // The band's arena state and counts in locals while the row is filled (see RowFill).
            ZNodeArena::RowFill arena(store_.arenas[band]);
            ZlistCounts count = counts_[band];
            for (int x = x_begin; x < x_end; ++x) {
                float key;
                Float4 colour;
                if (!fragment_at(key, colour)) continue;
                row_first = std::min(row_first, key);
                if (heads[x] != kNoNode) {
                    insert_into_list(heads[x], head_keys[x], arena, count, key, colour);
                    continue;
                }
                ZNode* node;
                heads[x] = arena.allocate(node);
                head_keys[x] = key;
                write(*node, key, colour);
            }
            counts_[band] = count;
        }
        state.first_key = row_first;
        // Lists are sorted once the row is filled, not as they fall due: no call in the fill's loop, which would cost
        // the Fig. 4 props' scan conversion 12% more instructions (callgrind) though it never ran there.
        if (state.due_begin < state.due_end) sort_row(y, false);
    }
    const ZNode& node(NodeIndex index) const { return store_.arenas[index >> ZNodeArena::kLocalBits].at(index); }
    // Every list of row y lives in the arena of y's band (its thread filled them): walking a row's lists needs
    // only that arena, not a lookup of the band per node.
    const ZNodeArena& row_arena(int y) const { return store_.arenas[static_cast<std::size_t>(y >> band_shift_)]; }
    float row_first_key(int y) const { return store_.rows[static_cast<std::size_t>(y)].first_key; }
    // The pixels [begin, end) of row y that may hold fragments (none outside; only meaningful for a row that holds
    // fragments).
    std::pair<int, int> row_pixels(int y) const {
        const ZlistStorage::RowState& state = store_.rows[static_cast<std::size_t>(y)];
        return {state.x_begin, state.x_end};
    }
    // Per pixel of a row that holds fragments (row_first_key < +inf; other rows' are not set up), the head of its
    // list and the head's key (+inf: none; kept beside the head because the compositor reads every pixel's first
    // key, and the nodes lie scattered through the arenas). Compositing walks each list once, front to back,
    // advancing these in place rather than copying them first: after that the lists are consumed and only the
    // counts remain meaningful.
    NodeIndex* consumed_heads(int y) { return store_.heads.data() + static_cast<std::size_t>(y) * width_; }
    float* consumed_head_keys(int y) { return store_.head_keys.data() + static_cast<std::size_t>(y) * width_; }

    // Sorts and cuts the lists of a band left unsorted or uncut (see ZlistStorage::ListEnd): after its last
    // insert_row, before the lists are read. Only the thread owning the band may call this.
    void finish_band(int band);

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
    // The opacity accumulated through a list after a node of opacity `a`, as every walk computes it.
    static float accumulate(float accumulated, float a) { return accumulated + (1.0f - accumulated) * a; }
    // How far the running product's opacity 1 - transmittance may lie from the walks' accumulated opacity for a
    // list of `length` nodes: each step of either rounds by at most about 6e-8, taken four times over.
    static float surely_short(std::uint32_t length) { return 1e-5f + 2.4e-7f * static_cast<float>(length); }
    // Whether the list from `head` (which has a node) has an end kept in ZlistStorage::ends: three nodes or more.
    static bool keeps_end(const ZNodeArena::RowFill& arena, NodeIndex head) {
        const NodeIndex second = arena.at(head).next;
        return second != kNoNode && arena.at(second).next != kNoNode;
    }
    // The nodes a fragment walks down a list of three or more, to its place or on to the cut, before the list is
    // left unsorted or uncut instead (see ZlistStorage::ListEnd).
    static constexpr std::size_t kLongestWalk = 32;

    // A fragment for a pixel whose list has nodes (`head`, `head_key`: its entries in the row's arrays). Inline in
    // the fill kernels, with the band's arena and counts at hand: no call and no lookups per joining fragment.
    // (Forced, as insert_row is: grown by the lists' ends, they were no longer inlined, and the calls cost the
    // Fig. 4 props' scan conversion 19% more instructions.)
    __attribute__((always_inline)) void insert_into_list(NodeIndex& head, float& head_key, ZNodeArena::RowFill& arena,
                                                         ZlistCounts& count, float key, Float4 colour) {
        const ZNode incoming{key, colour[0], colour[1], colour[2], colour[3], kNoNode};
        ZNode& only = arena.at(head);
        if (only.next == kNoNode) {
            // The usual join (two props crossing): a list of one node, placed in front of it or behind it, as
            // the walks below would do it.
            const bool front = fragment_before(incoming, only);
            if (!front && only.a >= threshold_) {
                ++count.rejected;
                return;
            }
            ZNode* added;
            const NodeIndex index = joined_node(arena, count, key, colour, added);
            std::size_t length = 2;
            if (front) {
                if (colour[3] >= threshold_) {
                    arena.release(head);
                    ++count.freed;
                    length = 1;
                } else {
                    added->next = head;
                }
                head = index, head_key = key;
            } else {
                only.next = index;
            }
            count.longest = std::max(count.longest, length);
            return;
        }
        // Lists of two (two props crossing, the usual join after the first) are walked: their end is kept from three
        // nodes on, so that it costs the props nothing until lists grow long (kept for every list of two, it cost
        // the Fig. 4 props' scan conversion 0.1 ms, a third: the ends' lines are cold).
        const bool kept_end = keeps_end(arena, head);
        // Found from the head's place rather than kept at hand in the fill's loop, which it would crowd.
        const std::size_t pixel = static_cast<std::size_t>(&head - store_.heads.data());
        ZlistStorage::ListEnd& end = store_.ends[pixel];
        if (kept_end && end.unsorted > 0) {
            append_unsorted(pixel, end, arena, count, key, colour);
            return;
        }
        if (kept_end && end.exact && !fragment_before(incoming, arena.at(end.tail))) {
            // Behind the last node (or level with it, after it as a walk would place it): the walk would pass every
            // node, rejecting the fragment where the list is opaque enough already (it ends at that node).
            if (end.accumulated >= threshold_) {
                ++count.rejected;
                return;
            }
            ZNode* added;
            const NodeIndex index = joined_node(arena, count, key, colour, added);
            arena.at(end.tail).next = index;
            end = {index, end.length + 1, 0, accumulate(end.accumulated, colour[3]),
                   end.transmittance * (1.0f - colour[3]), true};
            count.longest = std::max<std::size_t>(count.longest, end.length);
            return;
        }
        // Walk to the fragment's place, accumulating the opacity in front of it. The z-flag is the node where that
        // reaches the threshold: a fragment behind it can no longer be seen. (It is found on the way rather than
        // stored: lists stop growing there, so the walk is short, and the list is walked to insert anyway.)
        float accumulated = 0, product = 1;  // product: the transmittance afresh, along the walks
        std::size_t length = 1;  // of the list up to the new node
        NodeIndex previous = kNoNode, following = head;
        for (; following != kNoNode; ++length) {
            if (kept_end && length > kLongestWalk) {
                append_unsorted(pixel, end, arena, count, key, colour);
                return;
            }
            const ZNode& node = arena.at(following);
            if (fragment_before(incoming, node)) break;
            accumulated = accumulate(accumulated, node.a);
            product *= 1.0f - node.a;
            if (accumulated >= threshold_) {
                ++count.rejected;
                return;
            }
            previous = following, following = node.next;
        }
        ZNode* added;
        const NodeIndex index = joined_node(arena, count, key, colour, added);
        added->next = following;
        if (previous == kNoNode)
            head = index, head_key = key;
        else
            arena.at(previous).next = index;
        if (kept_end && following != kNoNode) {
            const float transmittance = end.transmittance * (1.0f - colour[3]);
            if (1.0f - transmittance < threshold_ - surely_short(end.length + 1)) {
                // Not at the end, and the whole list is surely not opaque enough for the walk on to cut it: nothing
                // to free, and the list's end stays where it was (its exact opacity is now out of date).
                end = {end.tail, end.length + 1, 0, end.accumulated, transmittance, false};
                count.longest = std::max<std::size_t>(count.longest, end.length);
                return;
            }
        }
        // From the new node on: where the threshold is reached now, the list ends and the nodes behind are freed.
        NodeIndex last = index;
        for (std::size_t walked = 0;; ++length, ++walked) {
            if (kept_end && walked > kLongestWalk) {  // not at the end (the new node would be it)
                deferred(pixel, end, end.tail, colour[3]);
                return;
            }
            ZNode& node = arena.at(last);
            accumulated = accumulate(accumulated, node.a);
            product *= 1.0f - node.a;
            if (accumulated >= threshold_) {
                for (NodeIndex dead = node.next; dead != kNoNode;) {
                    const NodeIndex next = arena.at(dead).next;
                    arena.release(dead);
                    ++count.freed;
                    dead = next;
                }
                node.next = kNoNode;
                break;
            }
            if (node.next == kNoNode) break;
            last = node.next;
        }
        end = {last, static_cast<std::uint32_t>(length), 0, accumulated, product, true};
        count.longest = std::max(count.longest, length);
    }
    // A fragment joining a long list at its end whatever its key (see ZlistStorage::ListEnd).
    __attribute__((always_inline)) void append_unsorted(std::size_t pixel, ZlistStorage::ListEnd& end,
                                                        ZNodeArena::RowFill& arena, ZlistCounts& count, float key,
                                                        Float4 colour) {
        ZNode* added;
        const NodeIndex index = joined_node(arena, count, key, colour, added);
        arena.at(end.tail).next = index;
        deferred(pixel, end, index, colour[3]);
    }
    // A long list given a fragment of opacity `a` and left unsorted or uncut, ending at `tail`: it falls due to be
    // sorted and cut once the fragments so placed are as many as the others. No call: see insert_row.
    __attribute__((always_inline)) void deferred(std::size_t pixel, ZlistStorage::ListEnd& end, NodeIndex tail,
                                                 float a) {
        const std::size_t y = pixel / static_cast<std::size_t>(width_);
        const int x = static_cast<int>(pixel - y * static_cast<std::size_t>(width_));
        ZlistStorage::RowState& row = store_.rows[y];
        end = {tail, end.length + 1, end.unsorted + 1, end.accumulated, end.transmittance * (1.0f - a), false};
        row.unsorted_begin = std::min(row.unsorted_begin, x), row.unsorted_end = std::max(row.unsorted_end, x + 1);
        if (2 * end.unsorted >= end.length)
            row.due_begin = std::min(row.due_begin, x), row.due_end = std::max(row.due_end, x + 1);
    }
    // Sorts and cuts the lists of row y that have unsorted or uncut nodes: all of them, or those fallen due.
    __attribute__((noinline, cold)) void sort_row(int y, bool all);
    // The list of `pixel` in order, cut where its opacity reaches the threshold, as the walks would have left it.
    void sort_list(std::size_t pixel, std::vector<KeyedNode>& order, ZNodeArena::RowFill& arena, ZlistCounts& count);
    // The node of a fragment joining a list, written (the caller links it), and counted.
    __attribute__((always_inline)) static NodeIndex joined_node(ZNodeArena::RowFill& arena, ZlistCounts& count,
                                                                float key, Float4 colour, ZNode*& node) {
        ++count.joined;
        const NodeIndex index = arena.allocate(node);
        write(*node, key, colour);
        return index;
    }
    // The colour comes in a register and is stored whole: a node assembled field by field on the stack and
    // copied was read back wider than written, which stalled every fragment.
    static void write(ZNode& node, float key, Float4 colour) {
        node.key = key;
        std::memcpy(&node.r, &colour, sizeof colour);
        node.next = kNoNode;
    }

    int width_, height_, band_shift_ = 0, band_rows_ = 1, bands_ = 0;
    float threshold_;
    ZlistStorage& store_;
    std::vector<ZlistCounts> counts_;
};

}  // namespace hsw
