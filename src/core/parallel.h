// Splitting a loop over LibTorch's intra-op threads from code that is not compiled with OpenMP.
//
// ATen's at::parallel_for is a header template whose parallel region is an `#pragma omp parallel` in the
// including translation unit: compiled without -fopenmp (ude2 is built with clang, whose OpenMP codegen targets
// libomp, while Debian's LibTorch runs libgomp), it silently runs the whole range on the calling thread.
// parallel_chunks calls libgomp's own entry point (GOMP_parallel, the ABI that g++ emits for the pragma, looked
// up at run time in the libgomp that LibTorch loaded), so the work runs on the same thread pool as LibTorch's
// ops and at its thread count (at::set_num_threads), without a second pool competing for the cores. Without
// libgomp in the process it runs serially.
#pragma once

#include <cstdint>
#include <functional>

namespace ude2::parallel {

// f(begin, end) over contiguous chunks of [0, n), at most one per thread and none smaller than `grain`
// (except the last); serial when n <= grain, with one thread, or inside another parallel region. An exception
// thrown by a chunk is rethrown on the calling thread (the first one, when several throw).
void chunks(int64_t n, int64_t grain, const std::function<void(int64_t, int64_t)>& f);

// Threads chunks() may use now (LibTorch's intra-op count; 1 without libgomp).
int threads();

// The oversubscription guard: when the calling thread of chunks() waits for the team's other threads (more than
// 0.5 ms and 4x its own chunk, three regions in a row: other processes hold the cores), chunks() runs on the calling
// thread alone for 200 ms, then tries the team again. LibTorch's own thread count is never changed by it: chunks()
// splits independent outputs (any split gives the same bits), LibTorch's reductions would not (on 61b5dd4 the guard
// set LibTorch to one thread too, so a result could depend on the load). UDE2_PARALLEL_GUARD=0 turns it off.
// guard_serial(): chunks() is serial now. reset_guard(): back to the team (runtime::set_threads calls it).
bool guard_serial();
void reset_guard();

}  // namespace ude2::parallel
