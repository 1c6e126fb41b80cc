// Intra-op threads: 1 vs 2 (vs all cores) for the shapes ude2 trains, so run.threads has a measured default.
// Prints a Markdown table of the median forward+backward+Adam step time over several repetitions.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <string>
#include <thread>
#include <vector>

namespace {

struct Model {
  std::shared_ptr<torch::nn::Module> module;            // owns the parameters
  std::function<torch::Tensor(torch::Tensor)> forward;  // runs it
};

struct Shape {
  std::string name;
  std::function<Model()> make;
  std::function<torch::Tensor()> input;
};

template <class M>
Model wrap(M m) {
  return Model{m.ptr(), [m](torch::Tensor x) mutable { return m->forward(x); }};
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

double time_steps(Model& m, const torch::Tensor& x, int steps) {
  torch::optim::AdamW opt(m.module->parameters(), torch::optim::AdamWOptions(1e-4));
  auto one = [&] {
    opt.zero_grad();
    auto y = m.forward(x);
    y.pow(2).mean().backward();
    opt.step();
  };
  one();  // warm-up: allocations, Adam state
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < steps; ++i) one();
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() / steps;
}

}  // namespace

int main(int argc, char** argv) {
  const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  at::set_num_interop_threads(1);
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  std::vector<Shape> shapes = {
      {"mlp_regression (64x8 -> 64 -> 64 -> 1)",
       [] {
         return wrap(torch::nn::Sequential(torch::nn::Linear(8, 64), torch::nn::GELU(), torch::nn::Linear(64, 64),
                                           torch::nn::GELU(), torch::nn::Linear(64, 1)));
       },
       [] {
         return torch::randn({64, 8});
       }},
      {"conv1d VQ encoder block (32x75x64, 512 ch)",
       [] {
         return wrap(torch::nn::Sequential(
             torch::nn::Conv1d(torch::nn::Conv1dOptions(75, 512, 4).stride(2).padding(1)), torch::nn::LeakyReLU(),
             torch::nn::Conv1d(torch::nn::Conv1dOptions(512, 512, 3).padding(1)), torch::nn::LeakyReLU(),
             torch::nn::Conv1d(torch::nn::Conv1dOptions(512, 512, 4).stride(2).padding(1))));
       },
       [] {
         return torch::randn({32, 75, 64});
       }},
      {"transformer layer (32x54x256, 4 heads)",
       [] {
         return wrap(torch::nn::TransformerEncoderLayer(
             torch::nn::TransformerEncoderLayerOptions(256, 4).dim_feedforward(1024)));
       },
       [] {
         return torch::randn({54, 32, 256});
       }},
  };
  std::vector<int> counts = {1, 2};
  if (cores > 2) counts.push_back(cores);
  std::printf("| shape | threads | step ms (median of %d) | speed-up vs 1 |\n|---|---|---|---|\n", reps);
  for (auto& s : shapes) {
    torch::manual_seed(1);
    auto m = s.make();
    auto x = s.input();
    double base = 0;
    for (int n : counts) {
      at::set_num_threads(n);
      const int steps = s.name.rfind("mlp", 0) == 0 ? 200 : 5;
      std::vector<double> times;
      for (int r = 0; r < reps; ++r) times.push_back(time_steps(m, x, steps));
      const double ms = median(times);
      if (n == 1) base = ms;
      std::printf("| %s | %d | %.3f | %.2fx |\n", s.name.c_str(), n, ms, base / ms);
    }
  }
  return 0;
}
