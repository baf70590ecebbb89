#pragma once
// An array that is not zeroed when made: its owner writes every element (in parallel, so that the pages are
// first touched by the threads that fill them rather than by one clearing pass).
#include <cstddef>
#include <memory>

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

}  // namespace hsw
