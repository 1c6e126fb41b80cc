#include "core/parallel.h"

#include <ATen/Parallel.h>

#include <dlfcn.h>

#include <algorithm>
#include <atomic>
#include <exception>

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
  std::atomic_flag failed = ATOMIC_FLAG_INIT;
  std::exception_ptr error;
};

void run_chunk(void* data) {
  auto* job = static_cast<Job*>(data);
  const int64_t tid = gomp().thread_num();
  const int64_t begin = tid * job->chunk;
  if (begin >= job->n) return;
  try {
    (*job->f)(begin, std::min(job->n, begin + job->chunk));
  } catch (...) {
    if (!job->failed.test_and_set()) job->error = std::current_exception();
  }
}

}  // namespace

int threads() { return gomp().ok() ? at::get_num_threads() : 1; }

void chunks(int64_t n, int64_t grain, const std::function<void(int64_t, int64_t)>& f) {
  if (n <= 0) return;
  const auto& g = gomp();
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
  g.parallel(run_chunk, &job, 0, 0);
  if (job.error) std::rethrow_exception(job.error);
}

}  // namespace ude2::parallel
