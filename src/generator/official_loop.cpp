#include "generator/official_loop.h"

#include <algorithm>
#include <cmath>

#include <torch/torch.h>

#include "core/error.h"
#include "io/audio.h"

namespace ude2::generator {

namespace {

constexpr int64_t kTextTokens = 54;  // demo.py's max_num_tokens for text

GenerateOptions step_options(const SynthesisOptions& o, int64_t sample, int64_t step) {
  GenerateOptions g;
  static_cast<DecodeOptions&>(g) = o;
  g.seed = derive_seed(o.seed, sample, step);
  return g;
}

// The audio window the official loop encodes: `n` samples from `start` (fewer at the end of the audio).
Condition audio_window(const Condition& c, int64_t start, int64_t n) {
  Condition w = c;
  w.audio_path.clear();
  const int64_t total = c.waveform.size(0);
  w.waveform = c.waveform.narrow(0, start, std::min(n, total - start)).clone();
  w.words.clear();
  return w;
}

tokenizers::PartTokens text_tokens(SynthesisModel& m, const Condition& c, const SynthesisOptions& o, int64_t sample,
                                   std::set<std::string>& paths) {
  GenerateOptions g = step_options(o, sample, 0);
  g.max_tokens = kTextTokens;
  g.min_tokens = 1;
  g.stop_on_special = true;
  const auto res = m.generator->generate(m.encode(c, "text"), g);
  paths.insert(res.path.label());
  const int64_t n = res.lengths[0].item<int64_t>();
  tokenizers::PartTokens out;
  for (const auto& [part, ids] : res.ids) out[part] = ids[0].narrow(0, 0, n).clone();
  return out;
}

tokenizers::PartTokens audio_tokens(SynthesisModel& m, const Condition& c, const std::string& domain,
                                    const SynthesisOptions& o, int64_t sample, std::set<std::string>& paths) {
  const int64_t total = c.waveform.size(0);
  const int64_t block_tokens = o.window_frames / m.frames_per_token;                      // 40
  const int64_t block_samples = static_cast<int64_t>(o.window_frames * 16000.0 / m.fps);  // int(160 * 16000 / 30)
  const int64_t max_tokens = static_cast<int64_t>(total * m.fps / 16000.0) / m.frames_per_token;
  GenerateOptions g = step_options(o, sample, 0);
  g.length = block_tokens;
  auto first = m.generator->generate(m.encode(audio_window(c, 0, block_samples), domain), g);
  paths.insert(first.path.label());
  std::map<std::string, std::vector<torch::Tensor>> pieces;
  for (const auto& [part, ids] : first.ids) pieces[part].push_back(ids[0]);
  std::map<std::string, torch::Tensor> so_far;
  for (const auto& [part, ids] : first.ids) so_far[part] = ids;  // [1, T]
  for (int64_t step = 1; step < max_tokens; ++step) {
    const int64_t start = static_cast<int64_t>(step * 16000.0 / m.fps);
    if (start + block_samples > total) break;  // the official loop stops at the first short window
    GenerateOptions s = step_options(o, sample, step);
    s.length = 1;
    s.sos = false;
    for (const auto& [part, ids] : so_far) {
      const int64_t t = ids.size(1), keep = std::min(t, block_tokens);
      s.prefix[part] = ids.narrow(1, t - keep, keep);
    }
    const auto res = m.generator->generate(m.encode(audio_window(c, start, block_samples), domain), s);
    paths.insert(res.path.label());
    for (const auto& [part, ids] : res.ids) {
      pieces[part].push_back(ids[0]);
      so_far[part] = torch::cat({so_far[part], ids}, 1);
    }
  }
  tokenizers::PartTokens out;
  for (auto& [part, list] : pieces) out[part] = torch::cat(list, 0);
  return out;
}

// demo.py's decoding of every part (`outputs`: its features) onto one clip (the first tokenizer's skeleton).
MotionClip decode_parts(SynthesisModel& m, const tokenizers::PartTokens& tokens, const std::string& domain,
                        std::map<std::string, torch::Tensor>& outputs) {
  int64_t frames = -1;
  tokenizers::Tokenizer* first = nullptr;
  for (const auto& [part, ids] : tokens) {
    auto& tok = m.tokenizers->at(part, domain);
    const bool root = tok.part().root;
    torch::Tensor out;
    if (domain == "speech" && tok.options().architecture == "seqvq")
      out = tokenizers::seqvq_decode_long(*tok.model(), ids, root);
    else out = tok.decode(ids);
    outputs[part] = tok.options().architecture == "seqvq" ? tokenizers::seqvq_at_origin(out, root) : out;
    if (frames >= 0 && out.size(0) != frames)
      throw UserError("official schedule: the parts decode to different lengths");
    frames = out.size(0);
    if (!first) first = &tok;
  }
  MotionClip clip;
  clip.skeleton = first->skeleton();
  clip.fps = first->fps();
  clip.root_translation = torch::zeros({frames, 3});
  clip.rotations = torch::zeros({frames, clip.skeleton.num_joints(), 3});
  for (const auto& [part, out] : outputs) {
    auto& tok = m.tokenizers->at(part, domain);
    if (!tok.writes_rotations()) {
      tokenizers::warn_left_at_rest(tok);
      continue;
    }
    tok.apply(clip, out, torch::zeros({3}));
  }
  return clip;
}

}  // namespace

SynthesisResult official_synthesize(SynthesisModel& m, const Condition& c, const std::string& domain,
                                    const SynthesisOptions& o) {
  if (o.window_frames % m.frames_per_token != 0 || o.window_frames <= 0)
    throw UserError("sample.window_frames: " + std::to_string(o.window_frames) + " is not a positive multiple of " +
                    std::to_string(m.frames_per_token) + " frames per token");
  SynthesisResult result;
  Condition cond = c;
  if (domain != "text") {
    if (!c.waveform.defined() || c.waveform.dim() != 1 || c.waveform.size(0) == 0)
      throw UserError("synthesis: a " + domain + " condition needs a waveform [N] at 16 kHz");
    if (o.seconds > 0) {
      const int64_t n = std::min<int64_t>(c.waveform.size(0), std::llround(o.seconds * io::kAudioRate));
      cond.waveform = c.waveform.narrow(0, 0, n);
    }
  } else if (c.captions.empty() || c.captions[0].text.empty()) {
    throw UserError("synthesis: a text condition needs a caption");
  }
  for (int64_t i = 0; i < o.num_samples; ++i) {
    const auto tokens = domain == "text" ? text_tokens(m, cond, o, i, result.decode_paths)
                                         : audio_tokens(m, cond, domain, o, i, result.decode_paths);
    std::map<std::string, torch::Tensor> features;
    result.clips.push_back(decode_parts(m, tokens, domain, features));
    result.tokens.push_back(tokens);
    result.features.push_back(std::move(features));
  }
  return result;
}

}  // namespace ude2::generator
