// Process-wide runtime settings: threads (set once, in main), seeds, and the stop signal flag.
#pragma once

#include <cstdint>
#include <mutex>
#include <string>

#include <torch/types.h>

namespace ude2::runtime {

// Intra-op threads for LibTorch: `requested` > 0, or all cores when 0. Inter-op is set to 1 the first
// time only (LibTorch refuses a second call). OpenBLAS runs single-threaded under more than one intra-op
// thread (its pool and OpenMP's fight for the cores otherwise; see runtime.cpp) unless OPENBLAS_NUM_THREADS
// is set. Returns the intra-op count now in effect.
int set_threads(int64_t requested);
// In a thread started after set_threads (a server's worker, a connection): the same intra-op thread count, which
// OpenMP keeps per thread.
void use_threads_here();

// Whether the C library keeps freed memory for reuse instead of returning it to the kernel (set when the program
// starts; UDE2_MALLOC=glibc leaves glibc's defaults): see runtime.cpp. Allocation-heavy code (the condition
// encoder's attention, training steps) otherwise pays a page fault per 4 kB page of each large tensor.
bool freed_memory_kept();

// The device that models, batches, caches, evaluators and generation use (run.device; the CPU by default).
torch::Device device();
// Select it from "cpu", "cuda" or "cuda:N". A malformed value, or a CUDA device that this LibTorch cannot run
// (built without CUDA, or fewer GPUs than N + 1), is a UserError naming `key` and the value.
void set_device(const std::string& spec, const std::string& key = "run.device");

// Seed torch's default CPU generator.
void seed_everything(uint64_t seed);
// The C library's rand() has one state per process. Code that reseeds it, or calls into a library that draws from
// it, holds this lock for the whole of that use: flite's clustergen voices draw their excitation noise from it
// (synth/speech.cpp) and fluidsynth draws ~96,000 values for its dither table when its first synthesizer is made
// (synth/music.cpp); without the lock, music started beside speech changed one or two speech WAVs per world.
std::mutex& c_rand_mutex();

// Torch's default CPU generator state, as bytes, and back.
std::string rng_state();
void set_rng_state(const std::string& bytes);

// SIGINT/SIGTERM set a flag instead of killing the process; a second signal kills as usual.
void install_stop_handlers();
void uninstall_stop_handlers();
// 0 when no stop was asked for, else the signal number.
int stop_requested();
void clear_stop();

// base64 for binary blobs stored in JSON.
std::string base64_encode(const std::string& bytes);
std::string base64_decode(const std::string& text);

}  // namespace ude2::runtime
