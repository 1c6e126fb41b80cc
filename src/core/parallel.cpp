#include "core/parallel.h"

#include <ATen/Parallel.h>

#include <dlfcn.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdlib>
#include <exception>
#include <string>

namespace ude2::parallel {

namespace {

using GompParallel = void (*)(void (*)(void*), void*, unsigned, unsigned);
using OmpInt = int (*)();

struct Gomp {
  GompParallel parallel = nullptr;
  OmpInt thread_num = nullptr;
  OmpInt num_threads = nullptr;
  OmpInt in_parallel = nullptr;
  bool ok() const { return parallel && thread_num && num_threads && in_parallel; }
};

const Gomp& gomp() {
  static const Gomp g = [] {
    Gomp r;
    r.parallel = reinterpret_cast<GompParallel>(dlsym(RTLD_DEFAULT, "GOMP_parallel"));
    r.thread_num = reinterpret_cast<OmpInt>(dlsym(RTLD_DEFAULT, "omp_get_thread_num"));
    r.num_threads = reinterpret_cast<OmpInt>(dlsym(RTLD_DEFAULT, "omp_get_num_threads"));
    r.in_parallel = reinterpret_cast<OmpInt>(dlsym(RTLD_DEFAULT, "omp_in_parallel"));
    return r;
  }();
  return g;
}

struct Job {
  const std::function<void(int64_t, int64_t)>* f;
  int64_t n, chunk;
  int64_t own_ns = 0;  // the calling thread's own chunk
  std::atomic_flag failed = ATOMIC_FLAG_INIT;
  std::exception_ptr error;
};

int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// The oversubscription guard. A region ends when every thread of the team has done its chunk, so when other
// processes hold the other cores the caller waits for a worker the kernel has not scheduled: a timeslice per
// region. Packed decoding runs thousands of small regions a second: with a compiler busy on the second core,
// ude2-generate's synthetic-world speech took 16.4 s on 2 threads against 0.20 s on 1. So a region whose caller
// waited more than kWaitNs and more than 4x its own chunk counts as slow; after kSlowRegions slow regions in a row
// the process drops to one intra-op thread (LibTorch's own ops included) for kSerialNs, then tries its threads
// again. UDE2_PARALLEL_GUARD=0 turns the guard off (benchmarks of contention itself).
constexpr int64_t kWaitNs = 500000;
constexpr int kSlowRegions = 3;
constexpr int64_t kSerialNs = 200000000;
std::atomic<int> g_slow_streak{0};
std::atomic<int> g_restore_threads{0};  // > 0: the guard dropped to one thread; the count to restore
std::atomic<int64_t> g_serial_until_ns{0};

bool guard_enabled() {
  static const bool on = [] {
    const char* v = std::getenv("UDE2_PARALLEL_GUARD");
    return !(v && std::string(v) == "0");
  }();
  return on;
}

// Back to the team once the serial period is over.
void maybe_restore() {
  const int restore = g_restore_threads.load(std::memory_order_relaxed);
  if (restore > 0 && now_ns() >= g_serial_until_ns.load(std::memory_order_relaxed)) g_restore_threads.exchange(0);
}

void run_chunk(void* data) {
  auto* job = static_cast<Job*>(data);
  const int64_t tid = gomp().thread_num();
  const int64_t begin = tid * job->chunk;
  if (begin >= job->n) return;
  try {
    const int64_t t0 = tid == 0 ? now_ns() : 0;
    (*job->f)(begin, std::min(job->n, begin + job->chunk));
    if (tid == 0) job->own_ns = now_ns() - t0;
  } catch (...) {
    if (!job->failed.test_and_set()) job->error = std::current_exception();
  }
}

}  // namespace

int threads() {
  return gomp().ok() && g_restore_threads.load(std::memory_order_relaxed) == 0 ? at::get_num_threads() : 1;
}

void reset_guard() {
  g_restore_threads.store(0);
  g_slow_streak.store(0);
}

bool guard_serial() { return g_restore_threads.load() > 0; }

void chunks(int64_t n, int64_t grain, const std::function<void(int64_t, int64_t)>& f) {
  if (n <= 0) return;
  const auto& g = gomp();
  if (g.ok() && !g.in_parallel()) maybe_restore();
  const int64_t t = threads();
  if (t <= 1 || n <= std::max<int64_t>(grain, 1) || g.in_parallel()) {
    f(0, n);
    return;
  }
  const int64_t used = std::min<int64_t>(t, (n + std::max<int64_t>(grain, 1) - 1) / std::max<int64_t>(grain, 1));
  Job job;
  job.f = &f;
  job.n = n;
  job.chunk = (n + used - 1) / used;
  // 0: the team LibTorch set up (omp_set_num_threads via at::set_num_threads), as its own regions do; threads
  // past `used` find no chunk. A num_threads request would resize libgomp's pool (pytorch#32008).
  const int64_t start = now_ns();
  g.parallel(run_chunk, &job, 0, 0);
  const int64_t waited = now_ns() - start - job.own_ns;
  if (guard_enabled() && waited > kWaitNs && waited > 4 * job.own_ns) {
    if (g_slow_streak.fetch_add(1, std::memory_order_relaxed) + 1 >= kSlowRegions) {
      g_slow_streak.store(0, std::memory_order_relaxed);
      g_serial_until_ns.store(now_ns() + kSerialNs, std::memory_order_relaxed);
      // chunks() alone goes serial: LibTorch's thread count is left as set, so that no op's summation order (and
      // so no result) depends on how busy the machine was.
      g_restore_threads.store(static_cast<int>(t), std::memory_order_relaxed);
    }
  } else {
    g_slow_streak.store(0, std::memory_order_relaxed);
  }
  if (job.error) std::rethrow_exception(job.error);
}

}  // namespace ude2::parallel
