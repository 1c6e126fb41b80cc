// Training step time (forward + Eq. 2 losses + backward + Adam), and encode / decode throughput in frames per
// second, of two torso tokenizers:
// - the paper-scale one (75-D SMPL input, 512 channels, codebook 1024 x 512, window 64, batch 32), two-stage and
//   single-stage, with 1 and 2 intra-op threads;
// - the quick start's (69-D synthetic-world input, 128 channels, codebook 512 x 128, window 64, batch 16) with its
//   refiner at [32, 64, 128] (configs/generator/tokenizers/torso_text.json) against [64, 128, 256] (the tokenizer
//   base config's), with 2 intra-op threads.
// Usage: ude2-bench-tokenizer [repetitions=5] [steps per repetition=3]. Prints Markdown tables of medians.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <string>
#include <vector>

#include "tokenizers/vqvae.h"

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

template <class F>
double time_ms(F&& f, int n) {
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < n; ++i) f();
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() / n;
}

struct Shape {
  int64_t channels, width, res_blocks, codebook, code_dim, batch;
  bool two_stage;
  std::vector<int64_t> refiner;
  int threads;
};

// One row: the median step time and frames/s of the shape, printed as a Markdown table row.
void bench_row(const Shape& s, int reps, int steps) {
  using namespace ude2::tokenizers;
  const int64_t window = 64;
  at::set_num_threads(s.threads);
  torch::manual_seed(1);
  VqVaeOptions o;
  o.input_dim = s.channels;
  o.width = s.width;
  o.res_blocks = s.res_blocks;
  o.two_stage = s.two_stage;
  o.refiner_channels = s.refiner;
  o.quantizer.codebook_size = s.codebook;
  o.quantizer.dim = s.code_dim;
  VqVae model(o);
  int64_t params = 0;
  for (const auto& p : model->parameters()) params += p.numel();
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(1e-4));
  const auto x_local = torch::randn({s.batch, window, s.channels});
  const auto x_global = torch::randn({s.batch, window, s.channels});
  model->train();
  auto train_step = [&] {
    opt.zero_grad();
    const auto out = model->forward(x_local);
    model->losses(out, x_local, x_global).total.backward();
    opt.step();
  };
  train_step();  // warm-up: allocations, Adam state, codebook initialisation
  std::vector<double> train, enc, dec;
  for (int r = 0; r < reps; ++r) train.push_back(time_ms(train_step, steps));
  model->eval();
  torch::NoGradGuard no_grad;
  const auto ids = model->encode(x_local);
  for (int r = 0; r < reps; ++r) {
    enc.push_back(time_ms([&] { model->encode(x_local); }, steps));
    dec.push_back(time_ms([&] { model->decode(ids, window); }, steps));
  }
  const double frames = static_cast<double>(s.batch * window);
  const double t = median(train), e = median(enc), d = median(dec);
  std::string refiner = "-";
  if (s.two_stage) {
    refiner.clear();
    for (size_t i = 0; i < s.refiner.size(); ++i) refiner += (i ? ", " : "") + std::to_string(s.refiner[i]);
  }
  std::printf("| %s | %s | %d | %.2fM | %.1f | %.1f | %.0f | %.0f | %.0f |\n",
              s.two_stage ? "two-stage" : "single-stage", refiner.c_str(), s.threads, params / 1e6, t, 1000.0 / t,
              frames / (t / 1000.0), frames / (e / 1000.0), frames / (d / 1000.0));
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  const int steps = argc > 2 ? std::max(1, std::atoi(argv[2])) : 3;
  at::set_num_interop_threads(1);
  const char* header =
      "| variant | refiner channels | threads | parameters | train step (ms) | steps/s | train frames/s | "
      "encode frames/s | decode frames/s |\n|---|---|---|---|---|---|---|---|---|\n";
  std::printf("Paper-scale torso tokenizer: input 75-D, width 512, codebook 1024 x 512, window 64, batch 32; median of "
              "%d repetitions (%d steps each)\n\n%s",
              reps, steps, header);
  for (const bool two_stage : {true, false})
    for (const int threads : {1, 2})
      bench_row({75, 512, 3, 1024, 512, 32, two_stage, {256, 512, 1024}, threads}, reps, steps);
  std::printf("\nThe quick start's torso tokenizer: input 69-D, width 128, codebook 512 x 128, window 64, batch 16; "
              "median of %d repetitions (%d steps each)\n\n%s",
              reps, 3 * steps, header);
  for (const auto& refiner : {std::vector<int64_t>{32, 64, 128}, std::vector<int64_t>{64, 128, 256}})
    bench_row({69, 128, 2, 512, 128, 16, true, refiner, 2}, reps, 3 * steps);
  return 0;
}
