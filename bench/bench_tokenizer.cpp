// The paper-scale torso tokenizer (75-D SMPL input, 512 channels, codebook 1024 x 512, window 64, batch 32):
// training step time (forward + Eq. 2 losses + backward + Adam), and encode / decode throughput in frames per
// second, for the two-stage and the single-stage variant, with 1 and 2 intra-op threads.
// Usage: ude2-bench-tokenizer [repetitions=5] [steps per repetition=3]. Prints a Markdown table of medians.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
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

}  // namespace

int main(int argc, char** argv) {
  using namespace ude2::tokenizers;
  const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  const int steps = argc > 2 ? std::max(1, std::atoi(argv[2])) : 3;
  at::set_num_interop_threads(1);
  const int64_t batch = 32, window = 64, channels = 75;
  std::printf("Paper-scale torso tokenizer: input %lld-D, width 512, codebook 1024 x 512, window %lld, batch %lld; "
              "median of %d repetitions (%d steps each)\n\n",
              static_cast<long long>(channels), static_cast<long long>(window), static_cast<long long>(batch), reps,
              steps);
  std::printf("| variant | threads | parameters | train step (ms) | train frames/s | encode frames/s | decode frames/s |\n");
  std::printf("|---|---|---|---|---|---|---|\n");
  for (const bool two_stage : {true, false}) {
    for (const int threads : {1, 2}) {
      at::set_num_threads(threads);
      torch::manual_seed(1);
      VqVaeOptions o;
      o.input_dim = channels;
      o.width = 512;
      o.res_blocks = 3;
      o.two_stage = two_stage;
      o.refiner_channels = {256, 512, 1024};
      o.quantizer.codebook_size = 1024;
      o.quantizer.dim = 512;
      VqVae model(o);
      int64_t params = 0;
      for (const auto& p : model->parameters()) params += p.numel();
      torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(1e-4));
      const auto x_local = torch::randn({batch, window, channels});
      const auto x_global = torch::randn({batch, window, channels});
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
      const double frames = static_cast<double>(batch * window);
      const double t = median(train), e = median(enc), d = median(dec);
      std::printf("| %s | %d | %.1fM | %.1f | %.0f | %.0f | %.0f |\n", two_stage ? "two-stage" : "single-stage", threads,
                  params / 1e6, t, frames / (t / 1000.0), frames / (e / 1000.0), frames / (d / 1000.0));
      std::fflush(stdout);
    }
  }
  return 0;
}
