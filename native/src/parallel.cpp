#include "hsw/parallel.h"

#include <algorithm>
#include <chrono>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace hsw {

namespace {

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
    _mm_pause();
#elif defined(__aarch64__)
    asm volatile("yield");
#endif
}

// A render's stages follow each other within microseconds, and a sleeping thread takes tens of microseconds to
// wake on a shared machine: so both sides spin this long before they sleep. Long enough to bridge the gap
// between back-to-back renders (a turntable's frames are a tenth of a millisecond of Python apart), short
// enough that a pool kept between renders costs nothing measurable while it waits (it sleeps after the spin).
constexpr auto kSpin = std::chrono::microseconds(500);

// Spins until done() or kSpin has passed; true when done() held.
template <class Done>
bool spin_until(Done done) {
    const auto deadline = std::chrono::steady_clock::now() + kSpin;
    for (unsigned n = 1;; ++n) {
        if (done()) return true;
        cpu_relax();
        if (n % 64 == 0 && std::chrono::steady_clock::now() > deadline) return false;
    }
}

}  // namespace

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

void Workers::poll_cancel() {
    if (!cancel_) return;
    const auto now = std::chrono::steady_clock::now();
    if (now < next_poll_) return;
    next_poll_ = now + kCancelPoll;
    if ((*cancel_)()) throw Cancelled("the render was cancelled");
}

void Workers::run_items(int worker) {
    for (;;) {
        const std::size_t begin = next_.fetch_add(grain_);
        if (begin >= count_) return;
        const std::size_t end = std::min(count_, begin + grain_);
        try {
            for (std::size_t i = begin; i < end; ++i) (*body_)(i, worker);
            if (worker == 0) poll_cancel();
        } catch (...) {
            std::lock_guard<std::mutex> lock(mutex_);
            if (!error_) error_ = std::current_exception();
            next_ = count_;
            return;
        }
    }
}

void Workers::wake() {
    if (helpers_.empty()) return;
    {
        std::lock_guard<std::mutex> lock(mutex_);
        ++wakes_;
    }
    wake_.notify_all();
}

void Workers::help(int worker) {
    unsigned long long seen = 0, seen_wakes = 0;
    for (;;) {
        auto posted = [&] { return stop_ || generation_ != seen; };
        if (!spin_until(posted)) {
            std::unique_lock<std::mutex> lock(mutex_);
            wake_.wait(lock, [&] { return posted() || wakes_ != seen_wakes; });
            seen_wakes = wakes_;
            if (!posted()) continue;  // woken ahead of the job: spin for it
        }
        if (stop_) return;
        seen = generation_;
        run_items(worker);
        if (--busy_ == 0) {
            std::lock_guard<std::mutex> lock(mutex_);  // pairs with the caller's wait
            done_.notify_one();
        }
    }
}

void Workers::parallel_for(std::size_t count, const std::function<void(std::size_t, int)>& body, std::size_t grain) {
    if (count == 0) return;
    if (helpers_.empty() || count <= grain) {
        for (std::size_t i = 0; i < count; ++i) {
            body(i, 0);
            poll_cancel();
        }
        return;
    }
    {
        std::lock_guard<std::mutex> lock(mutex_);
        body_ = &body, count_ = count, grain_ = std::max<std::size_t>(grain, 1), next_ = 0;
        busy_ = static_cast<int>(helpers_.size());
        error_ = nullptr;
        ++generation_;  // publishes the job: helpers read it after seeing the new generation
    }
    wake_.notify_all();
    run_items(0);
    auto finished = [&] { return busy_ == 0; };
    if (!spin_until(finished)) {
        std::unique_lock<std::mutex> lock(mutex_);
        done_.wait(lock, finished);
    }
    std::exception_ptr error;
    {
        std::lock_guard<std::mutex> lock(mutex_);
        error = error_;
        body_ = nullptr;
    }
    if (error) std::rethrow_exception(error);
}

}  // namespace hsw
