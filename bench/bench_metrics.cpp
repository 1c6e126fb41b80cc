// Time of each metric of metrics/metrics.h at the paper's scales (HumanML3D test set: 4,384 pairs; FID features
// 10,000 x 512; AIST++-like BAS: 1,000 clips of 20 s at 30 fps), 1 vs 2 intra-op threads.
// Prints a Markdown table of medians over several runs: ude2-bench-metrics [runs = 5] [ROW...] (only the rows
// whose name contains one of the ROW words).
// Threads are set as ude2-eval sets them (runtime::set_threads: OpenBLAS single-threaded beside LibTorch's pool),
// so a row measures what the programs get; OPENBLAS_NUM_THREADS, when set, is left alone as there.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <string>
#include <unistd.h>
#include <vector>

#include "core/runtime.h"
#include "metrics/metrics.h"
#include "render/figures.h"

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// Warm-up: calls for at least 200 ms (and once). After a thread-count change the woken pool worker first shares
// the main thread's core until the scheduler moves it (measured: a 3 ms row ran at 6.6 ms for its first ~10
// calls on 2 threads, then 2.8 ms), and the programs set their threads once, so that transient is not timed.
double time_ms(const std::function<void()>& f, int runs) {
  const auto warm = std::chrono::steady_clock::now();
  do f();
  while (std::chrono::steady_clock::now() - warm < std::chrono::milliseconds(200));
  std::vector<double> t;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    t.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return median(t);
}

struct Case {
  std::string name, scale;
  std::function<void()> run;
};

volatile double sink = 0;  // keeps results alive

}  // namespace

int main(int argc, char** argv) {
  const int runs = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  const std::vector<std::string> only(argv + std::min(argc, 2), argv + argc);
  ude2::runtime::set_threads(1);  // also sets the inter-op threads to 1, once
  torch::manual_seed(0);
  using namespace ude2;

  const auto fid_a = torch::randn({10000, 512}), fid_b = torch::randn({10000, 512}) * 1.1 + 0.1;
  const auto text = torch::randn({4384, 512}), motion = text + 0.5 * torch::randn({4384, 512});
  const auto mm = torch::randn({100, 30, 512});  // 100 conditions x 30 generations (T2M)
  std::vector<torch::Tensor> clips;
  std::vector<std::vector<int64_t>> beats;
  for (int i = 0; i < 1000; ++i) {
    clips.push_back(torch::randn({600, 24, 3}).cumsum(0) * 0.01);  // 20 s at 30 fps, 24 joints
    std::vector<int64_t> b;
    for (int64_t f = 7 + i % 5; f < 600; f += 15) b.push_back(f);  // 2 beats per second
    beats.push_back(b);
  }
  std::vector<torch::Tensor> pred, gt;  // 137 batches of 32 clips x 196 frames x 22 joints
  for (int i = 0; i < 137; ++i) {
    gt.push_back(torch::randn({32, 196, 22, 3}));
    pred.push_back(gt.back() + 0.05 * torch::randn({32, 196, 22, 3}));
  }
  const auto emb = torch::randn({1000, 512}), labels = torch::randint(10, {1000}, torch::kLong);
  const auto logits = torch::randn({1000, 10});
  const auto ids = torch::randint(512, {4384, 49}, torch::kLong);
  std::vector<double> counts(512);
  for (size_t k = 0; k < counts.size(); ++k) counts[k] = (k * 7919) % 1000;
  const auto sim = torch::rand({10, 10});
  const std::string dir = "/tmp/ude2-bench-metrics-" + std::to_string(::getpid());
  std::system(("mkdir -p " + dir).c_str());

  std::vector<Case> cases = {
      {"FID", "10,000 x 512 vs 10,000 x 512", [&] { sink = metrics::fid(fid_a, fid_b); }},
      {"R-precision + matching score", "4,384 pairs x 512, batches of 32",
       [&] { sink = metrics::r_precision(text, motion, 32, 1).top[0]; }},
      {"Diversity", "300 pairs of 4,384 x 512", [&] { sink = metrics::diversity(text, 300, 1); }},
      {"MultiModality", "100 conditions x 30 x 512, 10 pairs", [&] { sink = metrics::multimodality(mm, 10, 1); }},
      {"BAS", "1,000 clips x 600 frames x 24 joints", [&] { sink = metrics::bas_mean(clips, beats); }},
      {"MPJPE/MPJVE/MPJAE", "137 batches of 32 x 196 x 22 (4,384 clips)",
       [&] {
         metrics::JointErrorAccumulator acc;
         for (size_t i = 0; i < pred.size(); ++i) acc.add(pred[i], gt[i]);
         sink = acc.mean().mpjpe;
       }},
      {"MDSC Acc", "1,000 x 10 logits", [&] { sink = metrics::accuracy(logits, labels); }},
      {"MDSC Top-1 Retr.", "1,000 x 1,000 (512-D, cosine)", [&] { sink = metrics::retrieval_top1(emb, emb * 2); }},
      {"I2I (class-mean centres)", "1,000 x 512, 10 clusters", [&] { sink = metrics::i2i(emb, labels); }},
      {"Simi", "1,000 pairs x 512", [&] { sink = metrics::mean_pair_cosine(emb, emb + 1); }},
      {"code counts + usage", "4,384 x 49 ids, K = 512",
       [&] { sink = metrics::code_usage(metrics::code_counts(ids, 512)).perplexity; }},
      {"Fig. 12 histogram PNG", "512 codes, 800 x 480",
       [&] { render::write_activation_histogram(counts, dir + "/hist.png", "bench"); }},
      {"Fig. 11 similarity PNG", "10 x 10, 1000 x 720",
       [&] { render::write_similarity_matrix(sim, {}, dir + "/sim.png", "bench"); }},
  };

  std::printf("| metric | scale | 1 thread (ms) | 2 threads (ms) |\n|---|---|---:|---:|\n");
  for (const auto& c : cases) {
    if (!only.empty() && std::none_of(only.begin(), only.end(),
                                      [&](const std::string& w) { return c.name.find(w) != std::string::npos; }))
      continue;
    runtime::set_threads(1);
    const double t1 = time_ms(c.run, runs);
    runtime::set_threads(2);
    const double t2 = time_ms(c.run, runs);
    std::printf("| %s | %s | %.2f | %.2f |\n", c.name.c_str(), c.scale.c_str(), t1, t2);
    std::fflush(stdout);
  }
  std::printf("\nmedians of %d runs after a warm-up of at least 200 ms\n", runs);
  std::system(("rm -rf " + dir).c_str());
  return 0;
}
