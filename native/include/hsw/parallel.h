#pragma once
// A fork-join worker pool, made once per render and shared by its stages. Every parallel stage splits work into
// items whose results do not depend on which thread ran them, so images are bit-identical for any thread count.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <exception>
#include <functional>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <vector>

namespace hsw {

inline int resolve_threads(int requested) {
    if (requested > 0) return requested;
    unsigned n = std::thread::hardware_concurrency();
    return n ? static_cast<int>(n) : 1;
}

// Thrown out of parallel_for when the check a render set (Workers::CancelCheck) says to stop.
struct Cancelled : std::runtime_error {
    using std::runtime_error::runtime_error;
};

class Workers {
public:
    // While one lives, `check` is asked on the calling thread between the items of every parallel_for, at most once
    // every kCancelPoll, and true stops it with Cancelled: a render stops within a few items of being cancelled.
    class CancelCheck {
    public:
        CancelCheck(Workers& workers, const std::function<bool()>* check) : workers_(workers) {
            workers_.cancel_ = check && *check ? check : nullptr;
            workers_.next_poll_ = std::chrono::steady_clock::now() + kCancelPoll;
        }
        ~CancelCheck() { workers_.cancel_ = nullptr; }
        CancelCheck(const CancelCheck&) = delete;
        CancelCheck& operator=(const CancelCheck&) = delete;

    private:
        Workers& workers_;
    };
    static constexpr std::chrono::milliseconds kCancelPoll{20};

    explicit Workers(int threads);
    ~Workers();
    Workers(const Workers&) = delete;
    Workers& operator=(const Workers&) = delete;

    int size() const { return static_cast<int>(helpers_.size()) + 1; }

    // Gets sleeping helpers up without waiting for them: they spin for the next parallel_for, which then starts
    // on every thread at once. For the start of a render, whose first stages are short.
    void wake();

    // Runs body(item, worker) for item in [0, count), items handed out in order in chunks of `grain`; worker is
    // in [0, size()). The first exception thrown by any worker is rethrown here.
    void parallel_for(std::size_t count, const std::function<void(std::size_t, int)>& body, std::size_t grain = 1);

private:
    void help(int worker);
    void run_items(int worker);
    // On the calling thread: throws Cancelled when the check is due and says so.
    void poll_cancel();

    std::vector<std::thread> helpers_;
    std::mutex mutex_;  // guards sleeping and waking, and error_
    std::condition_variable wake_, done_;
    const std::function<void(std::size_t, int)>* body_ = nullptr;
    std::size_t count_ = 0, grain_ = 1;
    std::atomic<std::size_t> next_{0};
    std::atomic<unsigned long long> generation_{0};
    std::atomic<int> busy_{0};
    std::atomic<bool> stop_{false};
    unsigned long long wakes_ = 0;  // wake() calls, under mutex_
    std::exception_ptr error_;
    const std::function<bool()>* cancel_ = nullptr;  // see CancelCheck
    std::chrono::steady_clock::time_point next_poll_;
};

}  // namespace hsw
