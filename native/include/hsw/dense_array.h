#pragma once
// An array that is not zeroed when made: its owner writes every element (in parallel, so that the pages are
// first touched by the threads that fill them rather than by one clearing pass).
#include <cstddef>
#include <memory>
#include <vector>

namespace hsw {

template <class T>
class DenseArray {
public:
    void allocate(std::size_t n) { data_.reset(new T[n]); }
    T& operator[](std::size_t i) { return data_[i]; }
    const T& operator[](std::size_t i) const { return data_[i]; }

private:
    std::unique_ptr<T[]> data_;
};

// Makes a buffer kept between renders hold at least n elements, for an owner that writes every element it reads.
// It never shrinks: views of a turntable alternate between intermediate images of different sizes, and growing
// back after a shrink would zero the difference (up to 160 KB of the zlist-buffer's heads per frame) only for
// it to be written again.
template <class T>
void hold_at_least(std::vector<T>& buffer, std::size_t n) {
    if (buffer.size() < n) buffer.resize(n);
}

}  // namespace hsw
