// Generating speech-driven whole-body motion at the paper's scale: d 512, 8 heads, FF 1024, condition encoder
// 8 + base decoder 6 + head decoders 2 layers; torso (K 1024 x 512) + both hands (K 512 x 512); 30 fps motion with
// 4x downsampling. Untrained weights: the cost does not depend on them. Semantic-aware sampling (t 2.0, top-k 20),
// batch 1, with and without the KV cache, 1 and 2 intra-op threads. The real-time factor is seconds of motion per
// second of compute (> 1: faster than real time).
//
// Table 1, one pass: 10 s = 75 tokens per part from SOS; the condition is 500 adapted states (50 Hz x 10 s,
// HuBERT's rate) plus a speaker token; the time includes the condition encoder.
// Table 2, the long-generation path (generator/synthesis.h): sliding windows of 160 frames (40 tokens) whose
// decoder prefix is the last <= 10 tokens (40 frames) so far, each window's audio segment encoded on its own, every window
// decoded by paper-scale tokenizers (torso two-stage VQ-VAE width 512 with the 256/512/1024 U-Net, hands width
// 512) with its context, seams re-anchored; the condition states stand in for HuBERT + adapter (random, 50 Hz
// of the segment), so the time is the generator + tokenizers, not the speech encoder.
// Table 1 is measured for both part streams (decoder.part_streams): "own" (the paper's: the base decoder runs over
// each part's own tokens, 3 x the rows) and "joint" (ours: over their sum); the long-generation table uses "own".
// Usage: ude2-bench-generator [repetitions=5] [long seconds=10,30] [threads=1,2] [tables=both|pass|long]
//                             [streams=own,joint].
// Prints Markdown tables of medians.
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cmath>
#include <cstdlib>
#include <string>
#include <vector>

#include "generator/generator.h"
#include "generator/synthesis.h"
#include "motion/parts.h"
#include "motion/skeleton.h"
#include "tokenizers/tokenizer.h"

namespace {

// "1,2" -> {1, 2}
std::vector<double> numbers(const std::string& list) {
  std::vector<double> out;
  for (std::string rest = list; !rest.empty();) {
    const auto comma = rest.find(',');
    out.push_back(std::atof(rest.substr(0, comma).c_str()));
    rest = comma == std::string::npos ? "" : rest.substr(comma + 1);
  }
  return out;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

// Paper-scale untrained tokenizers for the speech parts on SMPL-X (REFERENCE section 3), normalisers fitted on a
// random clip.
ude2::tokenizers::TokenizerSet paper_tokenizers() {
  using namespace ude2;
  const Skeleton s = smplx55();
  MotionClip clip;
  clip.skeleton = s;
  clip.fps = 30.0;
  clip.root_translation = torch::cumsum(torch::randn({320, 3}) * 0.01, 0);
  clip.rotations = torch::randn({320, s.num_joints(), 3}) * 0.3;
  tokenizers::TokenizerSet set;
  for (const auto& part : default_parts(s)) {
    tokenizers::VqVaeOptions o;
    o.input_dim = 0;
    o.width = 512;
    o.quantizer.codebook_size = part.root ? 1024 : 512;
    o.quantizer.dim = 512;
    auto tok = std::make_unique<tokenizers::Tokenizer>(part, "speech", s, 30.0, o);
    tok->fit_normalizers({tok->raw_input(clip)});
    set.add(std::move(tok));
  }
  return set;
}

void long_generation_table(int reps, const std::vector<double>& durations, const std::vector<int>& thread_counts) {
  using namespace ude2;
  using namespace ude2::generator;
  torch::manual_seed(2);
  auto o = paper_scale_options();
  o.encoder.num_speakers = 4;
  o.transformer.dropout = 0.0;
  auto set = paper_tokenizers();
  SynthesisModel m;
  m.generator = Generator(o);
  m.generator->eval();
  for (const auto& [part, domain] : set.keys())
    if (domain == "speech") m.generator->set_codebook(part, domain, set.at(part, domain).model()->quantizer()->codebook());
  m.tokenizers = &set;
  m.fps = 30.0;
  m.frames_per_token = 4;
  const int64_t d = o.transformer.d_model;
  m.encode = [d](const Condition& c, const std::string& domain) {
    ConditionInput in;
    const int64_t states = std::max<int64_t>(1, (c.waveform.size(0) * 50 + 15999) / 16000);
    in.states = torch::randn({1, states, d});
    in.mask = torch::ones({1, states}, torch::kBool);
    in.domain = domain;
    in.speaker = torch::zeros({1}, torch::kLong);
    return in;
  };
  SynthesisOptions so;  // semantic-aware, t 2.0, top-k 20; windows of 160 frames, context 10 tokens
  std::printf("\nLong generation (sliding windows of %lld frames, context <= %lld tokens; generator + paper-scale "
              "tokenizers, condition states given); median of %d runs\n\n",
              static_cast<long long>(so.window_frames), static_cast<long long>(so.context_tokens), reps);
  std::printf("| motion (s) | windows | KV cache | threads | generate (ms) | per window (ms) | real-time factor | same clip |\n");
  std::printf("|---|---|---|---|---|---|---|---|\n");
  for (const double seconds : durations) {
    Condition c;
    c.domain = Domain::speech;
    c.speaker = 0;
    c.waveform = torch::randn({static_cast<int64_t>(seconds * 16000)}) * 0.1;
    for (const int threads : thread_counts) {
      at::set_num_threads(threads);
      torch::Tensor reference;
      for (const bool cache : {true, false}) {
        so.use_cache = cache;
        synthesize(m, c, "speech", so);  // warm-up
        std::vector<double> ms;
        SynthesisResult r;
        for (int i = 0; i < reps; ++i) {
          torch::manual_seed(7);  // the stand-in condition states are the same every run
          const auto t0 = std::chrono::steady_clock::now();
          r = synthesize(m, c, "speech", so);
          ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
        }
        if (cache) reference = r.clips[0].rotations;
        const bool same = torch::equal(reference, r.clips[0].rotations) &&
                          r.clips[0].num_frames() == static_cast<int64_t>(std::llround(seconds * 30));
        const double med = median(ms);
        std::printf("| %.0f | %zu | %s | %d | %.0f | %.0f | %.2f | %s |\n", seconds, r.windows.size(),
                    cache ? "yes" : "no", threads, med, med / static_cast<double>(r.windows.size()),
                    seconds / (med / 1000.0), same ? "yes" : "NO");
      }
    }
  }
}

int main(int argc, char** argv) {
  using namespace ude2::generator;
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // rows appear as they are measured, also into a file
  const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
  const std::vector<double> durations = numbers(argc > 2 ? argv[2] : "10,30");
  std::vector<int> thread_counts;
  for (const double t : numbers(argc > 3 ? argv[3] : "1,2")) thread_counts.push_back(std::max(1, static_cast<int>(t)));
  const std::string tables = argc > 4 ? argv[4] : "both";  // both | pass | long
  at::set_num_interop_threads(1);
  const double seconds = 10.0;
  const int64_t tokens = 75, states = 500;
  std::vector<std::string> streams;
  for (std::string rest = argc > 5 ? argv[5] : "own,joint"; !rest.empty();) {
    const auto comma = rest.find(',');
    streams.push_back(rest.substr(0, comma));
    rest = comma == std::string::npos ? "" : rest.substr(comma + 1);
  }
  auto o = paper_scale_options();
  o.encoder.num_speakers = 4;
  o.transformer.dropout = 0.0;
  ConditionInput c;
  torch::manual_seed(3);
  c.states = torch::randn({1, states, o.transformer.d_model});
  c.mask = torch::ones({1, states}, torch::kBool);
  c.domain = "speech";
  c.speaker = torch::zeros({1}, torch::kLong);
  GenerateOptions go;
  go.length = tokens;
  go.sampling.kind = "semantic_aware";
  go.sampling.top_k = 20;
  go.sampling.sas_temperature = 2.0;

  if (tables != "long") {
    bool header = false;
    for (const auto& stream : streams) {
      o.decoder.part_streams = stream;
      torch::manual_seed(1);
      Generator model(o);
      model->eval();
      if (!header) {
        int64_t params = 0;
        for (const auto& p : model->parameters()) params += p.numel();
        std::printf("Paper-scale generator (%.1fM parameters): %.0f s of speech-driven whole-body motion = %lld tokens "
                    "x 3 parts (torso, left hand, right hand), condition %lld states + speaker (memory %lld); batch 1, "
                    "semantic-aware sampling; median of %d runs\n\n",
                    params / 1e6, seconds, static_cast<long long>(tokens), static_cast<long long>(states),
                    static_cast<long long>(o.encoder.max_length), reps);
        std::printf("| part streams | KV cache | threads | generate 10 s (ms) | per token step (ms) | real-time factor | "
                    "same tokens |\n");
        std::printf("|---|---|---|---|---|---|---|\n");
        header = true;
      }
      for (const int threads : thread_counts) {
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
          std::printf("| %s | %s | %d | %.0f | %.2f | %.1f | %s |\n", stream.c_str(), cache ? "yes" : "no", threads, m,
                      m / tokens, seconds / (m / 1000.0), same ? "yes" : "NO");
        }
      }
    }
  }
  if (tables != "pass") long_generation_table(reps, durations, thread_counts);
  return 0;
}
