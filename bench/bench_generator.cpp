// Generating 10 s of speech-driven whole-body motion at the paper's scale: d 512, 8 heads, FF 1024, condition
// encoder 8 + base decoder 6 + head decoders 2 layers; torso (K 1024 x 512) + both hands (K 512 x 512); 30 fps
// motion with 4x downsampling -> 75 tokens per part; the condition is 500 adapted states (50 Hz x 10 s, HuBERT's
// rate) plus a speaker token. Semantic-aware sampling (t 2.0, top-k 20), batch 1, with and without the KV
// cache, 1 and 2 intra-op threads; the time includes the condition encoder. The real-time factor is seconds of
// motion per second of compute (> 1: faster than real time). Untrained weights: the cost does not depend on them.
// Usage: ude2-bench-generator [repetitions=5]. Prints a Markdown table of medians.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "generator/generator.h"

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  using namespace ude2::generator;
  const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  at::set_num_interop_threads(1);
  const double seconds = 10.0;
  const int64_t tokens = 75, states = 500;
  torch::manual_seed(1);
  auto o = paper_scale_options();
  o.encoder.num_speakers = 4;
  o.transformer.dropout = 0.0;
  Generator model(o);
  model->eval();
  int64_t params = 0;
  for (const auto& p : model->parameters()) params += p.numel();
  ConditionInput c;
  c.states = torch::randn({1, states, o.transformer.d_model});
  c.mask = torch::ones({1, states}, torch::kBool);
  c.domain = "speech";
  c.speaker = torch::zeros({1}, torch::kLong);
  GenerateOptions go;
  go.length = tokens;
  go.sampling.kind = "semantic_aware";
  go.sampling.top_k = 20;
  go.sampling.sas_temperature = 2.0;

  std::printf("Paper-scale generator (%.1fM parameters): %.0f s of speech-driven whole-body motion = %lld tokens x 3 "
              "parts (torso, left hand, right hand), condition %lld states + speaker (memory %lld); batch 1, "
              "semantic-aware sampling; median of %d runs\n\n",
              params / 1e6, seconds, static_cast<long long>(tokens), static_cast<long long>(states),
              static_cast<long long>(o.encoder.max_length), reps);
  std::printf("| KV cache | threads | generate 10 s (ms) | per token step (ms) | real-time factor | same tokens |\n");
  std::printf("|---|---|---|---|---|---|\n");
  for (const int threads : {1, 2}) {
    at::set_num_threads(threads);
    torch::Tensor reference;
    for (const bool cache : {true, false}) {
      go.use_cache = cache;
      model->generate(c, go);  // warm-up
      std::vector<double> ms;
      GenerateResult r;
      for (int i = 0; i < reps; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        r = model->generate(c, go);
        ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
      if (cache) reference = r.ids.at("torso");
      const bool same = torch::equal(reference, r.ids.at("torso")) &&
                        r.ids.at("left_hand").size(1) == tokens && r.ids.at("right_hand").size(1) == tokens;
      const double m = median(ms);
      std::printf("| %s | %d | %.0f | %.2f | %.1f | %s |\n", cache ? "yes" : "no", threads, m, m / tokens,
                  seconds / (m / 1000.0), same ? "yes" : "NO");
    }
  }
  return 0;
}
