#include "hsw/parallel.h"

#include <algorithm>

namespace hsw {

Workers::Workers(int threads) {
    for (int w = 1; w < std::max(threads, 1); ++w) helpers_.emplace_back(&Workers::help, this, w);
}

Workers::~Workers() {
    {
        std::lock_guard<std::mutex> lock(mutex_);
        stop_ = true;
    }
    wake_.notify_all();
    for (auto& t : helpers_) t.join();
}

void Workers::run_items(int worker) {
    for (;;) {
        std::size_t begin;
        {
            std::lock_guard<std::mutex> lock(mutex_);
            if (next_ >= count_) return;
            begin = next_;
            next_ = std::min(count_, next_ + grain_);
        }
        const std::size_t end = std::min(count_, begin + grain_);
        try {
            for (std::size_t i = begin; i < end; ++i) (*body_)(i, worker);
        } catch (...) {
            std::lock_guard<std::mutex> lock(mutex_);
            if (!error_) error_ = std::current_exception();
            next_ = count_;
            return;
        }
    }
}

void Workers::help(int worker) {
    unsigned long long seen = 0;
    for (;;) {
        {
            std::unique_lock<std::mutex> lock(mutex_);
            wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
            if (stop_) return;
            seen = generation_;
        }
        run_items(worker);
        {
            std::lock_guard<std::mutex> lock(mutex_);
            if (--busy_ == 0) done_.notify_one();
        }
    }
}

void Workers::parallel_for(std::size_t count, const std::function<void(std::size_t, int)>& body, std::size_t grain) {
    if (count == 0) return;
    if (helpers_.empty() || count <= grain) {
        for (std::size_t i = 0; i < count; ++i) body(i, 0);
        return;
    }
    {
        std::lock_guard<std::mutex> lock(mutex_);
        body_ = &body, count_ = count, grain_ = std::max<std::size_t>(grain, 1), next_ = 0;
        busy_ = static_cast<int>(helpers_.size());
        error_ = nullptr;
        ++generation_;
    }
    wake_.notify_all();
    run_items(0);
    std::exception_ptr error;
    {
        std::unique_lock<std::mutex> lock(mutex_);
        done_.wait(lock, [&] { return busy_ == 0; });
        error = error_;
        body_ = nullptr;
    }
    if (error) std::rethrow_exception(error);
}

}  // namespace hsw
