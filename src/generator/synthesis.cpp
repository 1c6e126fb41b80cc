#include "generator/synthesis.h"

#include <algorithm>
#include <cmath>
#include <random>

#include <torch/torch.h>

#include "core/error.h"
#include "generator/unified.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/npy.h"
#include "motion/rotations.h"

namespace ude2::generator {

namespace {

// A seed for (sample, window) of a run seeded with `seed`: the same on every platform (seed_seq is specified).
int64_t derive_seed(int64_t seed, int64_t sample, int64_t window) {
  std::seed_seq seq{static_cast<uint32_t>(seed & 0xffffffff), static_cast<uint32_t>(seed >> 32),
                    static_cast<uint32_t>(sample), static_cast<uint32_t>(window)};
  uint32_t out[2];
  seq.generate(out, out + 2);
  return static_cast<int64_t>(((static_cast<uint64_t>(out[0]) << 32) | out[1]) >> 1);
}

GenerateOptions generate_options(const SynthesisOptions& o, int64_t seed) {
  GenerateOptions g;
  g.sampling = o.sampling;
  g.use_cache = o.use_cache;
  g.fast = o.fast;
  g.weights = o.weights;
  g.min_tokens = o.min_tokens;
  g.max_tokens = o.max_tokens;
  g.seed = seed;
  return g;
}

// Yaw about +y of root rotations [T, 3] (axis-angle): the heading of the rotated +z axis.
torch::Tensor heading(const torch::Tensor& root_rotations) {
  const auto m = axis_angle_to_matrix(root_rotations.to(torch::kDouble));  // [T, 3, 3]
  const auto forward = m.select(-1, 2);                                     // R e_z
  return torch::atan2(forward.select(-1, 0), forward.select(-1, 2));
}

torch::Tensor yaw_matrix(double angle) {
  return axis_angle_to_matrix(torch::tensor({0.0, angle, 0.0}, torch::kDouble));
}

bool has_root_part(tokenizers::TokenizerSet& set, const std::vector<std::string>& parts, const std::string& domain) {
  for (const auto& p : parts)
    if (set.at(p, domain).part().root) return true;
  return false;
}

void check_model(const SynthesisModel& m) {
  if (m.generator.is_empty()) throw UserError("synthesis: no generator");
  if (!m.tokenizers) throw UserError("synthesis: no tokenizer set");
  if (!m.encode) throw UserError("synthesis: no condition encoder");
  if (m.frames_per_token < 1) throw UserError("synthesis: frames_per_token must be >= 1");
  if (!(m.fps > 0)) throw UserError("synthesis: fps must be > 0");
}

}  // namespace

SynthesisOptions synthesis_options_from(const Json& sample, const std::string& where, SynthesisOptions base,
                                        bool strict) {
  if (sample.is_null()) return base;
  if (!sample.is_object()) throw UserError(where + ": expected an object");
  Json known = Json::object();
  if (strict) {
    known = sample;
  } else {
    const Json names = config::to_json(base);
    for (auto it = sample.begin(); it != sample.end(); ++it)
      if (names.contains(it.key())) known[it.key()] = it.value();
  }
  config::Sources sources;
  sources.root = where;
  config::Reader reader(&known, where, &sources);
  describe(reader, base);
  reader.finish();
  return base;
}

SynthesisModel synthesis_model(LoadedGenerator& g) {
  SynthesisModel m;
  m.generator = g.model->generator;
  m.tokenizers = g.tokenizers.get();
  LoadedGenerator* loaded = &g;
  m.encode = [loaded](const Condition& c, const std::string& d) { return loaded->model->encode({&c}, d, 0); };
  m.fps = g.fps;
  m.frames_per_token = g.factor;
  return m;
}

std::vector<WindowSpan> plan_windows(int64_t frames, int64_t frames_per_token, int64_t window_frames,
                                     int64_t context_tokens) {
  if (frames_per_token < 1) throw UserError("synthesis: frames_per_token must be >= 1");
  if (window_frames < frames_per_token || window_frames % frames_per_token != 0)
    throw UserError("sample.window_frames: " + std::to_string(window_frames) + " must be a positive multiple of " +
                    std::to_string(frames_per_token) + " frames per token");
  const int64_t per_window = window_frames / frames_per_token;
  if (context_tokens < 0 || context_tokens >= per_window)
    throw UserError("sample.context_tokens: " + std::to_string(context_tokens) + " must be in [0, " +
                    std::to_string(per_window) + "), below the tokens of a window (sample.window_frames " +
                    std::to_string(window_frames) + " / " + std::to_string(frames_per_token) + " frames per token)");
  const int64_t tokens = (frames + frames_per_token - 1) / frames_per_token;
  std::vector<WindowSpan> out;
  for (int64_t begin = 0; begin < tokens;) {
    WindowSpan w;
    w.context_tokens = std::min(context_tokens, begin);
    w.new_tokens = std::min(per_window - w.context_tokens, tokens - begin);
    w.begin = begin * frames_per_token;
    w.context_begin = (begin - w.context_tokens) * frames_per_token;
    w.end = std::min(frames, (begin + w.new_tokens) * frames_per_token);
    out.push_back(w);
    begin += w.new_tokens;
  }
  return out;
}

namespace {

// The first `n` motion ids of row 0 of a result, per part.
tokenizers::PartTokens take_row(const GenerateResult& r, int64_t n) {
  tokenizers::PartTokens ids;
  for (const auto& [part, t] : r.ids) ids[part] = t[0].narrow(0, 0, n).clone();
  return ids;
}

MotionClip decode_text(SynthesisModel& m, const Condition& condition, const SynthesisOptions& o, int64_t sample,
                       tokenizers::PartTokens& tokens_out) {
  const std::string domain = "text";
  GenerateOptions g = generate_options(o, derive_seed(o.seed, sample, 0));
  if (o.seconds > 0) g.length = std::max<int64_t>(1, std::llround(o.seconds * m.fps / m.frames_per_token));
  g.min_tokens = std::max<int64_t>(1, g.min_tokens);
  const auto input = m.encode(condition, domain);
  const auto r = m.generator->generate(input, g);
  const int64_t n = std::max<int64_t>(1, r.lengths[0].item<int64_t>());
  auto ids = take_row(r, std::min(n, r.ids.begin()->second.size(1)));
  tokens_out = ids;
  const int64_t frames = ids.begin()->second.numel() * m.frames_per_token;
  const auto skeleton = m.tokenizers->at(ids.begin()->first, domain).skeleton();
  auto anchor = torch::tensor({0.0, standing_height(skeleton), 0.0}, torch::kFloat);
  return m.tokenizers->decode(ids, domain, frames, anchor);
}

MotionClip decode_audio(SynthesisModel& m, const Condition& condition, const std::string& domain,
                        const SynthesisOptions& o, int64_t sample, const std::vector<WindowSpan>& windows,
                        int64_t frames, tokenizers::PartTokens& tokens_out) {
  const auto parts = m.generator->parts(domain);
  const bool rooted = has_root_part(*m.tokenizers, parts, domain);
  std::map<std::string, torch::Tensor> all;                 // part -> ids so far [n]
  MotionClip out;
  std::vector<torch::Tensor> translation, rotations;
  torch::Tensor last_position, last_rotation;  // previous output's last root position [3], rotation [3]
  for (size_t k = 0; k < windows.size(); ++k) {
    const auto& w = windows[k];
    // The audio of the frames this window's context and new tokens cover.
    const int64_t new_end_frame = w.begin + w.new_tokens * m.frames_per_token;
    const Condition segment = crop_condition(condition, m.fps, w.context_begin, new_end_frame);
    const auto input = m.encode(segment, domain);

    GenerateOptions g = generate_options(o, derive_seed(o.seed, sample, static_cast<int64_t>(k)));
    g.length = w.new_tokens;
    if (w.context_tokens > 0)
      for (const auto& p : parts) g.prefix[p] = all[p].narrow(0, all[p].size(0) - w.context_tokens, w.context_tokens).unsqueeze(0);
    const auto r = m.generator->generate(input, g);

    // Decode context + new tokens, keep the new frames.
    tokenizers::PartTokens ids;
    for (const auto& p : parts) {
      const auto fresh = r.ids.at(p)[0].narrow(0, 0, w.new_tokens);
      ids[p] = w.context_tokens > 0
                   ? torch::cat({all[p].narrow(0, all[p].size(0) - w.context_tokens, w.context_tokens), fresh})
                   : fresh.clone();
      all[p] = all.count(p) ? torch::cat({all[p], fresh}) : fresh.clone();
    }
    const int64_t span = (w.context_tokens + w.new_tokens) * m.frames_per_token;
    const auto skeleton = m.tokenizers->at(parts[0], domain).skeleton();
    const auto start = k == 0 ? torch::tensor({0.0, standing_height(skeleton), 0.0}, torch::kFloat)
                              : torch::zeros({3});
    auto clip = m.tokenizers->decode(ids, domain, span, start);
    const int64_t keep_from = w.context_tokens * m.frames_per_token;
    const int64_t keep = w.end - w.begin;
    auto trans = clip.root_translation.narrow(0, keep_from, keep).to(torch::kDouble);
    auto rot = clip.rotations.narrow(0, keep_from, keep).clone();
    if (rooted && k > 0) {
      // Re-anchor at the seam frame (the last context frame): heading turned onto the previous output's last
      // heading, translation continued from its last root position.
      // Without a context (context_tokens 0) the window's first frame is put on the previous last pose.
      const int64_t seam = std::max<int64_t>(0, keep_from - 1);
      const auto seam_rot = clip.rotations[seam][0].unsqueeze(0);
      const auto seam_pos = clip.root_translation[seam].to(torch::kDouble);
      const double delta = heading(last_rotation.unsqueeze(0))[0].item<double>() - heading(seam_rot)[0].item<double>();
      const auto turn = yaw_matrix(delta);
      trans = last_position.to(torch::kDouble) + matvec3(turn, trans - seam_pos);
      const auto root = axis_angle_to_matrix(rot.select(1, 0).to(torch::kDouble));
      rot.select(1, 0).copy_(matrix_to_axis_angle(matmul3(turn, root)).to(rot.dtype()));
    }
    translation.push_back(trans.to(torch::kFloat));
    rotations.push_back(rot);
    last_position = translation.back()[keep - 1].clone();
    last_rotation = rot[keep - 1][0].clone();
    if (k == 0) {
      out.skeleton = clip.skeleton;
      out.fps = clip.fps;
    }
  }
  out.root_translation = torch::cat(translation, 0);
  out.rotations = torch::cat(rotations, 0);
  if (out.num_frames() != frames)
    throw std::logic_error("synthesis: assembled " + std::to_string(out.num_frames()) + " frames, expected " +
                           std::to_string(frames));
  tokens_out = all;
  return out;
}

}  // namespace

SynthesisResult synthesize(SynthesisModel& m, const Condition& condition, const std::string& domain,
                           const SynthesisOptions& o) {
  check_model(m);
  check(o.sampling);
  if (o.num_samples < 1) throw UserError("sample.num_samples: must be >= 1");
  const auto parts = m.generator->parts(domain);  // UserError for a domain without heads
  for (const auto& p : parts) m.tokenizers->at(p, domain);
  SynthesisResult result;
  if (domain == "text") {
    if (condition.captions.empty() || condition.captions[0].text.empty())
      throw UserError("synthesis: a text condition needs a caption");
    for (int64_t i = 0; i < o.num_samples; ++i) {
      tokenizers::PartTokens tokens;
      result.clips.push_back(decode_text(m, condition, o, i, tokens));
      result.tokens.push_back(tokens);
    }
    return result;
  }
  if (!condition.waveform.defined() || condition.waveform.dim() != 1 || condition.waveform.size(0) == 0)
    throw UserError("synthesis: a " + domain + " condition needs a waveform [N] at 16 kHz");
  const double duration = condition.waveform.size(0) / static_cast<double>(io::kAudioRate);
  if (o.seconds > duration + 1e-9)
    throw UserError("sample.seconds: " + std::to_string(o.seconds) + " s is longer than the audio (" +
                    std::to_string(duration) + " s)");
  const double seconds = o.seconds > 0 ? o.seconds : duration;
  const int64_t frames = std::max<int64_t>(1, std::llround(seconds * m.fps));
  result.windows = plan_windows(frames, m.frames_per_token, o.window_frames, o.context_tokens);
  for (int64_t i = 0; i < o.num_samples; ++i) {
    tokenizers::PartTokens tokens;
    result.clips.push_back(decode_audio(m, condition, domain, o, i, result.windows, frames, tokens));
    result.tokens.push_back(tokens);
  }
  return result;
}

std::vector<std::string> numbered_paths(const std::string& path, int64_t n) {
  if (n <= 1) return {path};
  const auto dot = path.find_last_of('.');
  const auto slash = path.find_last_of('/');
  const bool has_ext = dot != std::string::npos && (slash == std::string::npos || dot > slash);
  const std::string stem = has_ext ? path.substr(0, dot) : path;
  const std::string ext = has_ext ? path.substr(dot) : "";
  std::vector<std::string> out;
  for (int64_t i = 0; i < n; ++i) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "_%03lld", static_cast<long long>(i));
    out.push_back(stem + buf + ext);
  }
  return out;
}

std::string motion_format(const std::string& path) {
  const auto dot = path.find_last_of('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext == "bvh" || ext == "npz") return ext;
  throw UserError("--out " + path + ": unknown extension " + quote(ext.empty() ? "(none)" : "." + ext) +
                  " (expected .bvh or .npz)");
}

void write_motion(const std::string& path, const MotionClip& clip) {
  const std::string format = motion_format(path);
  if (format == "bvh") {
    io::write_bvh(path, clip);
    return;
  }
  std::map<std::string, torch::Tensor> arrays;
  arrays["rotations_axis_angle"] = clip.rotations.to(torch::kFloat).contiguous();
  arrays["rotations_quaternion"] = axis_angle_to_quaternion(clip.rotations).to(torch::kFloat).contiguous();
  arrays["root_translation"] = clip.root_translation.to(torch::kFloat).contiguous();
  arrays["joints"] = joint_positions(clip).to(torch::kFloat).contiguous();
  arrays["fps"] = torch::tensor({clip.fps}, torch::kDouble);
  arrays["parents"] = torch::tensor(clip.skeleton.parents, torch::kLong);
  io::write_npz(path, arrays);
}

}  // namespace ude2::generator
