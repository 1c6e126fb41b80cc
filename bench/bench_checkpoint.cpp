// What checkpoint integrity costs: SHA-256 throughput (the CPU's SHA extensions against the portable path), and
// writing + verifying a checkpoint of a paper-scale generator's size (fp32 weights and Adam's two moments).
// Prints a Markdown table of medians: ude2-bench-checkpoint [runs = 5] [params in millions = 60] [dir = /tmp].
#include <torch/torch.h>

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/sha256.h"

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

double time_s(const std::function<void()>& f, int runs) {
  std::vector<double> t;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return median(t);
}

struct Blob : torch::nn::Module {
  explicit Blob(int64_t n) { w = register_parameter("w", torch::randn({n})); }
  torch::Tensor w;
};

}  // namespace

int main(int argc, char** argv) {
  using namespace ude2;
  const int runs = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  const int64_t millions = argc > 2 ? std::max(1, std::atoi(argv[2])) : 60;
  const std::string dir = (argc > 3 ? std::string(argv[3]) : std::string("/tmp")) + "/ude2-bench-checkpoint-" +
                          std::to_string(::getpid());
  torch::manual_seed(0);

  std::string bytes(256 << 20, '\0');
  for (size_t i = 0; i < bytes.size(); i += 8) bytes[i] = static_cast<char>(i * 2654435761u >> 24);
  std::printf("| what | size | time (median of %d) | throughput |\n|---|---|---|---|\n", runs);
  const bool ni = sha256_uses_cpu_extensions();
  volatile char sink = 0;
  for (const bool portable : {false, true}) {
    if (!portable && !ni) continue;
    sha256_force_portable(portable);
    const double s = time_s([&] { sink = sink + sha256_hex(bytes)[0]; }, runs);
    std::printf("| SHA-256, %s | 256 MB | %.3f s | %.2f GB/s |\n", portable ? "portable C++" : "SHA extensions", s,
                bytes.size() / s / 1e9);
  }
  sha256_force_portable(false);

  // A checkpoint of `millions` M fp32 parameters: model.pt, and optimizer.pt with two moments as large.
  Blob model(millions * 1000000), moments(2 * millions * 1000000);
  CheckpointStore store(dir);
  CheckpointState state;
  state.kind = "bench";
  int64_t step = 0;
  std::string last;
  const double write = time_s(
      [&] {
        state.step = ++step;
        last = store.save(state, Json::object(), [&](const std::string& d) {
          save_module(model, fs::join(d, "model.pt"));
          save_module(moments, fs::join(d, "optimizer.pt"));
        });
        store.prune(1, -1);
      },
      runs);
  const double total = static_cast<double>(std::filesystem::file_size(fs::join(last, "model.pt")) +
                                           std::filesystem::file_size(fs::join(last, "optimizer.pt")));
  const double verify = time_s([&] { verify_checkpoint(last); }, runs);
  std::printf("| checkpoint write (serialize, fsync, hash, rename) | %.0f MB | %.3f s | %.2f GB/s |\n", total / 1e6,
              write, total / write / 1e9);
  std::printf("| checkpoint verify (SHA-256 of every file, from the page cache) | %.0f MB | %.3f s | %.2f GB/s |\n",
              total / 1e6, verify, total / verify / 1e9);
  std::filesystem::remove_all(dir);
  return 0;
}
