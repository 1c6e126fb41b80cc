#include "core/runtime.h"

#include <ATen/CPUGeneratorImpl.h>
#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <dlfcn.h>
#include <malloc.h>

#include <atomic>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <string>
#include <thread>

#include "core/error.h"
#include "core/parallel.h"

namespace ude2::runtime {

namespace {
std::atomic<int> g_stop{0};
bool g_interop_set = false;

// glibc's malloc hands a freed block above its mmap threshold (128 kB at start, raised to the largest block freed
// so far, at most 32 MB) back to the kernel, and trims the heap's free top beyond twice that. A tensor of a few MB
// allocated again and again then comes back as fresh pages, each one a page fault: the condition encoder's
// attention scores ([8, 512, 512], 8 MB) cost 2048 faults per op, 17 ms on this kind of machine for a division that
// takes 0.2 ms in memory already mapped, and the encoder ran at 230 to 690 ms by the luck of the heap's history.
// Kept instead: every block comes from the heap (no mmap: a training step's activations are 40-300 MB each, above any
// threshold glibc allows, and mapping them anew made the paper-scale generator's step at batch 32 1.9x slower), and
// the heap keeps up to 1 GB free at its top. A thread's arena that cannot grow falls back to the main heap. The
// resident size stays at the peak. UDE2_MALLOC=glibc leaves glibc's defaults (to compare).
bool keep_freed_memory() {
  const char* policy = std::getenv("UDE2_MALLOC");
  if (policy && std::string(policy) == "glibc") return false;
  return mallopt(M_MMAP_MAX, 0) == 1 && mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1;
}
const bool g_kept = keep_freed_memory();

extern "C" void on_stop_signal(int sig) {
  g_stop.store(sig);
  std::signal(sig, SIG_DFL);  // a second signal ends the process at once
}
}  // namespace

bool freed_memory_kept() { return g_kept; }

namespace {
int g_threads = 0;  // what set_threads chose (0: never called)
}  // namespace

void use_threads_here() {
  // LibTorch's OpenMP thread count is a per-thread setting (omp_set_num_threads): a thread started later runs
  // with OpenMP's default, all cores, unless it is told again.
  if (g_threads > 0) at::set_num_threads(g_threads);
}

int set_threads(int64_t requested) {
  int n = static_cast<int>(requested);
  if (n <= 0) n = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  if (!g_interop_set) {
    try {
      at::set_num_interop_threads(1);
    } catch (const std::exception&) {
      // already started by an earlier torch call; the default is fine
    }
    g_interop_set = true;
  }
  parallel::reset_guard();
  at::set_num_threads(n);
  g_threads = n;
  // OpenBLAS (libopenblas0-pthread) keeps its own thread pool beside LibTorch's OpenMP one. With both at 2 on 2
  // cores, libgomp's spinning workers and OpenBLAS's fight for the cores: the generator's music stage ran at
  // 0.5 steps/s with 2 threads against 0.8 with 1. With OpenBLAS single-threaded under LibTorch's 2 it ran at 0.9
  // (ude2-train, 20 steps, configs/stage2_music.json). OPENBLAS_NUM_THREADS, when set, is left alone.
  if (std::getenv("OPENBLAS_NUM_THREADS") == nullptr) {
    using SetThreads = void (*)(int);
    if (auto* set_blas = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads")))
      set_blas(n > 1 ? 1 : n);
  }
  return at::get_num_threads();
}

namespace {
torch::Device g_device(torch::kCPU);
}

torch::Device device() { return g_device; }

void set_device(const std::string& spec, const std::string& key) {
  const std::string at = key + " = '" + spec + "'";
  if (spec == "cpu") {
    g_device = torch::Device(torch::kCPU);
    return;
  }
  int index = -1;
  if (spec == "cuda") {
    index = 0;
  } else if (spec.rfind("cuda:", 0) == 0 && spec.size() > 5 && spec.size() < 9 &&
             spec.find_first_not_of("0123456789", 5) == std::string::npos) {
    index = std::stoi(spec.substr(5));
  } else {
    throw UserError(at + ": expected cpu, cuda or cuda:N");
  }
  if (!torch::cuda::is_available())
    throw UserError(at + ": this LibTorch (" + std::string(TORCH_VERSION) + ") has no CUDA" +
                    " (Debian's is built without it); build against a CUDA LibTorch with cmake -DTorch_DIR=..." +
                    " (see README), or use cpu");
  const auto count = static_cast<int>(torch::cuda::device_count());
  if (index >= count) throw UserError(at + ": " + std::to_string(count) + " CUDA device(s) visible");
  g_device = torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(index));
}

std::mutex& c_rand_mutex() {
  static std::mutex m;
  return m;
}

void seed_everything(uint64_t seed) { torch::manual_seed(seed); }

std::string rng_state() {
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  const at::Tensor state = gen.get_state();
  return std::string(reinterpret_cast<const char*>(state.data_ptr<uint8_t>()), static_cast<size_t>(state.numel()));
}

void set_rng_state(const std::string& bytes) {
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  at::Tensor state = torch::empty({static_cast<int64_t>(bytes.size())}, torch::kUInt8);
  std::memcpy(state.data_ptr<uint8_t>(), bytes.data(), bytes.size());
  gen.set_state(state);
}

void install_stop_handlers() {
  g_stop.store(0);
  std::signal(SIGINT, on_stop_signal);
  std::signal(SIGTERM, on_stop_signal);
}

void uninstall_stop_handlers() {
  std::signal(SIGINT, SIG_DFL);
  std::signal(SIGTERM, SIG_DFL);
}

int stop_requested() { return g_stop.load(); }
void clear_stop() { g_stop.store(0); }

namespace {
const char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
}

std::string base64_encode(const std::string& bytes) {
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v = (uint8_t(bytes[i]) << 16) | (uint8_t(bytes[i + 1]) << 8) | uint8_t(bytes[i + 2]);
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += kAlphabet[v & 63];
  }
  if (i < bytes.size()) {
    uint32_t v = uint8_t(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= uint8_t(bytes[i + 1]) << 8;
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

std::string base64_decode(const std::string& text) {
  int table[256];
  std::fill(std::begin(table), std::end(table), -1);
  for (int i = 0; i < 64; ++i) table[static_cast<uint8_t>(kAlphabet[i])] = i;
  std::string out;
  uint32_t acc = 0;
  int bits = 0;
  for (char c : text) {
    if (c == '=') break;
    const int v = table[static_cast<uint8_t>(c)];
    if (v < 0) throw UserError("invalid base64 character in checkpoint state");
    acc = (acc << 6) | static_cast<uint32_t>(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out += static_cast<char>((acc >> bits) & 0xFF);
    }
  }
  return out;
}

}  // namespace ude2::runtime
