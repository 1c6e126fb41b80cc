#include "generator/synthesis.h"

#include <chrono>

#include <algorithm>
#include <cmath>
#include <random>

#include <torch/torch.h>

#include "core/error.h"
#include "generator/compose.h"
#include "generator/official_loop.h"
#include "generator/unified.h"
#include "generator/window_runner.h"
#include "io/audio.h"
#include "io/motion_file.h"
#include "motion/rotations.h"

namespace ude2::generator {

int64_t derive_seed(int64_t seed, int64_t sample, int64_t window) {
  std::seed_seq seq{static_cast<uint32_t>(seed & 0xffffffff), static_cast<uint32_t>(seed >> 32),
                    static_cast<uint32_t>(sample), static_cast<uint32_t>(window)};
  uint32_t out[2];
  seq.generate(out, out + 2);
  return static_cast<int64_t>(((static_cast<uint64_t>(out[0]) << 32) | out[1]) >> 1);
}

namespace {

// The decoding of one generation: the synthesis' own, with the seed of its sample and window.
GenerateOptions generate_options(const SynthesisOptions& o, int64_t seed) {
  GenerateOptions g;
  static_cast<DecodeOptions&>(g) = o;
  g.seed = seed;
  return g;
}

// Yaw about +y of root rotations [T, 3] (axis-angle): the heading of the rotated +z axis.
torch::Tensor heading(const torch::Tensor& root_rotations) {
  const auto m = axis_angle_to_matrix(root_rotations.to(torch::kDouble));  // [T, 3, 3]
  const auto forward = m.select(-1, 2);                                    // R e_z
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

namespace {

int64_t window_tokens(int64_t frames_per_token, int64_t window_frames, int64_t context_tokens) {
  if (frames_per_token < 1) throw UserError("synthesis: frames_per_token must be >= 1");
  if (window_frames < frames_per_token || window_frames % frames_per_token != 0)
    throw UserError("sample.window_frames: " + std::to_string(window_frames) + " must be a positive multiple of " +
                    std::to_string(frames_per_token) + " frames per token");
  const int64_t per_window = window_frames / frames_per_token;
  if (context_tokens < 0 || context_tokens >= per_window)
    throw UserError("sample.context_tokens: " + std::to_string(context_tokens) + " must be in [0, " +
                    std::to_string(per_window) + "), below the tokens of a window (sample.window_frames " +
                    std::to_string(window_frames) + " / " + std::to_string(frames_per_token) + " frames per token)");
  return per_window;
}

// The window that starts at token `begin`; total_tokens < 0: not known yet (a stream), the window is whole.
WindowSpan next_window(int64_t begin, int64_t frames_per_token, int64_t per_window, int64_t context_tokens,
                       int64_t step_tokens, int64_t frames, int64_t total_tokens) {
  WindowSpan w;
  w.context_tokens = std::min(context_tokens, begin);
  w.new_tokens = per_window - w.context_tokens;
  if (step_tokens > 0) w.new_tokens = std::min(w.new_tokens, step_tokens);
  if (total_tokens >= 0) w.new_tokens = std::min(w.new_tokens, total_tokens - begin);
  w.begin = begin * frames_per_token;
  w.context_begin = (begin - w.context_tokens) * frames_per_token;
  w.end = (begin + w.new_tokens) * frames_per_token;
  if (frames >= 0) w.end = std::min(frames, w.end);
  return w;
}

}  // namespace

std::vector<WindowSpan> plan_windows(int64_t frames, int64_t frames_per_token, int64_t window_frames,
                                     int64_t context_tokens, int64_t step_tokens) {
  const int64_t per_window = window_tokens(frames_per_token, window_frames, context_tokens);
  if (step_tokens < 0) throw UserError("sample.step_tokens: must be >= 0 (0: as many as a window holds)");
  const int64_t tokens = (frames + frames_per_token - 1) / frames_per_token;
  std::vector<WindowSpan> out;
  for (int64_t begin = 0; begin < tokens;) {
    out.push_back(next_window(begin, frames_per_token, per_window, context_tokens, step_tokens, frames, tokens));
    begin += out.back().new_tokens;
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
                       tokenizers::PartTokens& tokens_out, std::set<std::string>& paths) {
  const std::string domain = "text";
  GenerateOptions g = generate_options(o, derive_seed(o.seed, sample, 0));
  if (o.seconds > 0) g.length = std::max<int64_t>(1, std::llround(o.seconds * m.fps / m.frames_per_token));
  g.min_tokens = std::max<int64_t>(1, g.min_tokens);
  const auto input = m.encode(condition, domain);
  const auto r = m.generator->generate(input, g);
  paths.insert(r.path.label());
  const int64_t n = std::max<int64_t>(1, r.lengths[0].item<int64_t>());
  auto ids = take_row(r, std::min(n, r.ids.begin()->second.size(1)));
  tokens_out = ids;
  const int64_t frames = ids.begin()->second.numel() * m.frames_per_token;
  const auto skeleton = m.tokenizers->at(ids.begin()->first, domain).skeleton();
  auto anchor = torch::tensor({0.0, standing_height(skeleton), 0.0}, torch::kFloat);
  return m.tokenizers->decode(ids, domain, frames, anchor);
}

double since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

}  // namespace

WindowRunner::WindowRunner(SynthesisModel& m, const std::string& domain, const SynthesisOptions& o, int64_t sample)
    : m_(m), domain_(domain), o_(o), sample_(sample), parts_(m.generator->parts(domain)),
      rooted_(has_root_part(*m.tokenizers, parts_, domain)) {}

void WindowRunner::continue_from(const tokenizers::PartTokens& tokens, const torch::Tensor& last_position,
                                 const torch::Tensor& last_pose, int64_t ease_frames, int64_t ease_skip,
                                 const torch::Tensor& ease_pose, const torch::Tensor& ease_position) {
  for (const auto& p : parts_) {
    const auto it = tokens.find(p);
    if (it == tokens.end()) throw std::logic_error("WindowRunner::continue_from: no tokens of part " + p);
    all_[p] = it->second.to(torch::kCPU, torch::kLong).reshape({-1}).clone();
  }
  last_position_ = last_position.to(torch::kFloat).reshape({3}).clone();
  const auto pose = last_pose.to(torch::kFloat);
  last_rotation_ = (pose.dim() == 2 ? pose[0] : pose).reshape({3}).clone();
  ease_frames_ = pose.dim() == 2 ? ease_frames : 0;
  ease_skip_ = ease_pose.defined() ? ease_skip : 0;
  ease_pose_ = ease_frames_ > 0 ? (ease_skip_ > 0 ? ease_pose : pose).to(torch::kFloat).clone() : torch::Tensor();
  ease_position_ = ease_skip_ > 0 && ease_position.defined() ? ease_position.to(torch::kFloat).reshape({3}).clone()
                                                             : torch::Tensor();
  anchored_ = true;
}

tokenizers::PartTokens WindowRunner::draw(const Condition& segment, const WindowSpan& w, const Extras& extras) {
  const auto t0 = std::chrono::steady_clock::now();
  const int64_t k = count_++;
  ++times_.windows;
  const auto input = m_.encode(segment, domain_);
  times_.encode += since(t0);
  const auto t1 = std::chrono::steady_clock::now();
  GenerateOptions g = generate_options(o_, derive_seed(o_.seed, sample_, k));
  g.length = w.new_tokens;
  if (w.context_tokens > 0)
    for (const auto& p : parts_)
      g.prefix[p] = all_[p].narrow(0, all_[p].size(0) - w.context_tokens, w.context_tokens).unsqueeze(0);
  for (const auto& [p, ids] : extras.forced) g.forced[p] = ids.reshape({1, -1});
  for (const auto& [p, ids] : extras.suffix) g.suffix[p] = ids.reshape({1, -1});
  const auto r = m_.generator->generate(input, g);
  paths_.insert(r.path.label());
  times_.generate += since(t1);
  // Context + new tokens, to be decoded together; the new ones join the tokens so far.
  tokenizers::PartTokens ids;
  for (const auto& p : parts_) {
    const auto fresh = r.ids.at(p)[0].narrow(0, 0, w.new_tokens);
    ids[p] = w.context_tokens > 0
                 ? torch::cat({all_[p].narrow(0, all_[p].size(0) - w.context_tokens, w.context_tokens), fresh})
                 : fresh.clone();
    all_[p] = all_.count(p) ? torch::cat({all_[p], fresh}) : fresh.clone();
  }
  return ids;
}

void WindowRunner::reanchor(const MotionClip& clip, int64_t keep_from, torch::Tensor& trans, torch::Tensor& rot) const {
  // At the seam frame (the last context frame): heading turned onto the previous output's last heading,
  // translation continued from its last root position. Without a context (context_tokens 0) the window's first
  // frame is put on the previous last pose.
  const int64_t seam = std::max<int64_t>(0, keep_from - 1);
  const auto seam_rot = clip.rotations[seam][0].unsqueeze(0);
  const auto seam_pos = clip.root_translation[seam].to(torch::kDouble);
  const double delta = heading(last_rotation_.unsqueeze(0))[0].item<double>() - heading(seam_rot)[0].item<double>();
  const auto turn = yaw_matrix(delta);
  trans = last_position_.to(torch::kDouble) + matvec3(turn, trans - seam_pos);
  const auto root = axis_angle_to_matrix(rot.select(1, 0).to(torch::kDouble));
  rot.select(1, 0).copy_(matrix_to_axis_angle(matmul3(turn, root)).to(rot.dtype()));
}

void WindowRunner::ease(const MotionClip& clip, int64_t keep_from, torch::Tensor& trans, torch::Tensor& rot) {
  // The offset from this decoding's seam frame (its root turned as reanchor turns it; with ease_skip, new frame
  // ease_skip - 1) to the pose it continues, faded out after it.
  const int64_t keep = rot.size(0);
  const int64_t seam = std::max<int64_t>(0, keep_from - 1);
  const int64_t r = std::min(ease_skip_, keep) - 1;  // the reference among the new frames (-1: the seam frame)
  auto seam_pose = (r >= 0 ? rot[r] : clip.rotations[seam]).to(torch::kDouble).clone();
  if (r >= 0 && ease_position_.defined())
    trans.narrow(0, r + 1, keep - r - 1).add_(ease_position_.to(torch::kDouble) - trans[r]);
  if (rooted_ && r < 0) {
    const double delta = heading(last_rotation_.unsqueeze(0))[0].item<double>() -
                         heading(clip.rotations[seam][0].unsqueeze(0))[0].item<double>();
    seam_pose[0].copy_(matrix_to_axis_angle(matmul3(yaw_matrix(delta), axis_angle_to_matrix(seam_pose[0]))));
  }
  const auto conj = axis_angle_to_quaternion(seam_pose) * torch::tensor({1.0, -1.0, -1.0, -1.0}, torch::kDouble);
  const auto offset = quaternion_multiply(axis_angle_to_quaternion(ease_pose_.to(torch::kDouble)), conj);  // [J, 4]
  const auto identity = torch::tensor({1.0, 0.0, 0.0, 0.0}, torch::kDouble).expand_as(offset);
  const int64_t n = std::min(ease_frames_, keep - r - 1);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t t = r + 1 + i;
    // Whole at the seam, none after ease_frames, a cosine in between (no kink at either end).
    const double w = 0.5 * (1.0 + std::cos(M_PI * static_cast<double>(i + 1) / static_cast<double>(ease_frames_ + 1)));
    const auto part = quaternion_slerp(identity, offset, torch::full({offset.size(0)}, w, torch::kDouble));
    const auto q = quaternion_multiply(part, axis_angle_to_quaternion(rot[t].to(torch::kDouble)));
    rot[t].copy_(quaternion_to_axis_angle(q).to(rot.dtype()));
  }
  ease_frames_ = ease_skip_ = 0;
  ease_pose_ = ease_position_ = torch::Tensor();
}

MotionClip WindowRunner::run(const Condition& segment, const WindowSpan& w, const Extras& extras) {
  const auto t0 = std::chrono::steady_clock::now();
  const auto ids = draw(segment, w, extras);
  // Decode context + new tokens, keep the new frames.
  const int64_t span = (w.context_tokens + w.new_tokens) * m_.frames_per_token;
  const auto skeleton = m_.tokenizers->at(parts_[0], domain_).skeleton();
  const auto start = anchored_ ? torch::zeros({3})
                               : torch::tensor({0.0, standing_height(skeleton), 0.0}, torch::kFloat);
  const auto t2 = std::chrono::steady_clock::now();
  auto clip = m_.tokenizers->decode(ids, domain_, span, start);
  times_.decode += since(t2);
  const int64_t keep_from = w.context_tokens * m_.frames_per_token;
  const int64_t keep = w.end - w.begin;
  auto trans = clip.root_translation.narrow(0, keep_from, keep).to(torch::kDouble);
  auto rot = clip.rotations.narrow(0, keep_from, keep).clone();
  if (rooted_ && anchored_) reanchor(clip, keep_from, trans, rot);
  if (ease_frames_ > 0 && ease_pose_.defined() && ease_pose_.size(0) == rot.size(1)) ease(clip, keep_from, trans, rot);
  MotionClip out;
  out.skeleton = clip.skeleton;
  out.fps = clip.fps;
  out.root_translation = trans.to(torch::kFloat);
  out.rotations = rot;
  last_position_ = out.root_translation[keep - 1].clone();
  last_rotation_ = rot[keep - 1][0].clone();
  anchored_ = true;
  times_.total += since(t0);
  return out;
}

MotionClip join_clips(const std::vector<MotionClip>& pieces) {
  MotionClip out;
  std::vector<torch::Tensor> translation, rotations;
  for (const auto& p : pieces) {
    translation.push_back(p.root_translation);
    rotations.push_back(p.rotations);
  }
  out.skeleton = pieces.front().skeleton;
  out.fps = pieces.front().fps;
  out.root_translation = torch::cat(translation, 0);
  out.rotations = torch::cat(rotations, 0);
  return out;
}

namespace {

MotionClip decode_audio(SynthesisModel& m, const Condition& condition, const std::string& domain,
                        const SynthesisOptions& o, int64_t sample, const std::vector<WindowSpan>& windows,
                        int64_t frames, tokenizers::PartTokens& tokens_out, std::set<std::string>& paths) {
  WindowRunner runner(m, domain, o, sample);
  std::vector<MotionClip> pieces;
  for (size_t k = 0; k < windows.size(); ++k) {
    const auto& w = windows[k];
    // The audio of the frames this window's context and new tokens cover.
    const int64_t new_end_frame = w.begin + w.new_tokens * m.frames_per_token;
    pieces.push_back(runner.run(crop_condition(condition, m.fps, w.context_begin, new_end_frame), w));
    if (o.progress)
      o.progress((static_cast<double>(sample) + static_cast<double>(k + 1) / windows.size()) / o.num_samples);
  }
  MotionClip out = join_clips(pieces);
  if (out.num_frames() != frames)
    throw std::logic_error("synthesis: assembled " + std::to_string(out.num_frames()) + " frames, expected " +
                           std::to_string(frames));
  tokens_out = runner.tokens();
  paths.insert(runner.paths().begin(), runner.paths().end());
  return out;
}

}  // namespace

SynthesisResult synthesize(SynthesisModel& m, const Condition& condition, const std::string& domain,
                           const SynthesisOptions& o) {
  check_model(m);
  check(o.sampling);
  if (o.num_samples < 1) throw UserError("sample.num_samples: must be >= 1");
  if (o.schedule == "official") return official_synthesize(m, condition, domain, o);
  const auto parts = m.generator->parts(domain);  // UserError for a domain without heads
  for (const auto& p : parts) m.tokenizers->at(p, domain);
  SynthesisResult result;
  if (domain == "text") {
    if (condition.captions.empty() || condition.captions[0].text.empty())
      throw UserError("synthesis: a text condition needs a caption");
    for (int64_t i = 0; i < o.num_samples; ++i) {
      tokenizers::PartTokens tokens;
      result.clips.push_back(decode_text(m, condition, o, i, tokens, result.decode_paths));
      result.tokens.push_back(tokens);
      if (o.progress) o.progress(static_cast<double>(i + 1) / o.num_samples);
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
  result.windows = plan_windows(frames, m.frames_per_token, o.window_frames, o.context_tokens, o.step_tokens);
  for (int64_t i = 0; i < o.num_samples; ++i) {
    tokenizers::PartTokens tokens;
    result.clips.push_back(decode_audio(m, condition, domain, o, i, result.windows, frames, tokens,
                                        result.decode_paths));
    result.tokens.push_back(tokens);
  }
  return result;
}

std::set<std::string> StreamingSynthesis::decode_paths() const {
  return runner_ ? runner_->paths() : std::set<std::string>{};
}

WindowTimes StreamingSynthesis::times() const { return runner_ ? runner_->times() : WindowTimes{}; }

StreamingSynthesis::StreamingSynthesis(SynthesisModel& model, const Condition& base, const std::string& domain,
                                       const SynthesisOptions& options)
    : model_(model), base_(base), domain_(domain), options_(options) {
  check_model(model_);
  check(options_.sampling);
  if (domain_ == "text") throw UserError("streaming: text has no stream; only music and speech");
  if (options_.num_samples != 1) throw UserError("streaming: one sample at a time (num_samples 1)");
  for (const auto& p : model_.generator->parts(domain_)) model_.tokenizers->at(p, domain_);
  per_window_ = window_tokens(model_.frames_per_token, options_.window_frames, options_.context_tokens);
  if (options_.step_tokens < 0) throw UserError("sample.step_tokens: must be >= 0");
  base_.waveform = torch::Tensor();
  base_.audio_path.clear();
  runner_ = std::make_unique<WindowRunner>(model_, domain_, options_, 0);
  skeleton_ = model_.tokenizers->at(model_.generator->parts(domain_).front(), domain_).skeleton();
}

void StreamingSynthesis::ease_absent(MotionClip& clip) {
  if (absent_done_ >= absent_frames_) return;
  const auto idx = torch::tensor(absent_joints_, torch::kLong);
  for (int64_t t = 0; t < clip.num_frames() && absent_done_ < absent_frames_; ++t, ++absent_done_) {
    const double w_new = static_cast<double>(absent_done_ + 1) / static_cast<double>(absent_frames_ + 1);
    auto frame = clip.rotations[t];
    const auto to = axis_angle_to_quaternion(frame.index_select(0, idx).to(torch::kDouble));
    const auto q = quaternion_slerp(absent_from_, to, torch::full({idx.numel()}, w_new, torch::kDouble));
    frame.index_copy_(0, idx, quaternion_to_axis_angle(q).to(frame.dtype()));
  }
}

std::vector<MotionClip> StreamingSynthesis::switch_signal(const Condition& base, const std::string& domain) {
  if (finished_) throw std::logic_error("streaming: switch after finish");
  if (domain == "text") throw UserError("streaming: text has no stream; only music and speech");
  for (const auto& p : model_.generator->parts(domain)) model_.tokenizers->at(p, domain);  // UserError if absent
  const int64_t f = model_.frames_per_token;
  // The whole tokens the old signal's audio covers.
  const int64_t arrived =
      static_cast<int64_t>(std::floor(received_ / static_cast<double>(io::kAudioRate) * model_.fps));
  auto out = run_ready(arrived / f * f, arrived / f);
  // The old signal's parts the new one does not drive ease to rest from their last pose.
  const auto now = model_.generator->parts(domain);
  absent_joints_.clear();
  for (const auto& p : model_.generator->parts(domain_)) {
    if (std::find(now.begin(), now.end(), p) != now.end()) continue;
    for (const auto& j : model_.tokenizers->at(p, domain_).part().joints)
      if (!j.empty() && skeleton_.index_of(j) >= 0) absent_joints_.push_back(skeleton_.index_of(j));
  }
  absent_done_ = 0;
  absent_frames_ = absent_joints_.empty() || tail_.num_frames() == 0 ? 0 : std::llround(0.25 * model_.fps);
  if (absent_frames_ > 0)
    absent_from_ = axis_angle_to_quaternion(tail_.rotations[tail_.num_frames() - 1]
                                                .index_select(0, torch::tensor(absent_joints_, torch::kLong))
                                                .to(torch::kDouble));
  domain_ = domain;
  base_ = base;
  base_.waveform = torch::Tensor();
  base_.audio_path.clear();
  switch_sample_ = received_;
  runner_ = std::make_unique<WindowRunner>(model_, domain_, options_, 0);
  if (tail_.num_frames() > 0) {
    const int64_t c = std::min(options_.context_tokens, tail_.num_frames() / f);
    const auto context = retokenize(model_, slice(tail_, tail_.num_frames() - c * f, tail_.num_frames()), domain_, c);
    const int64_t last = tail_.num_frames() - 1;
    const auto& to = model_.tokenizers->at(model_.generator->parts(domain_).front(), domain_).skeleton();
    const auto pose = on_skeleton(slice(tail_, last, last + 1), to).rotations[0];
    runner_->continue_from(context, tail_.root_translation[last], pose, std::llround(0.25 * model_.fps));
  }
  return out;
}

StreamingSynthesis::~StreamingSynthesis() = default;

int64_t StreamingSynthesis::sample_of_frame(int64_t f) const {
  return std::llround(static_cast<double>(f) / model_.fps * io::kAudioRate);
}

std::vector<MotionClip> StreamingSynthesis::push(const float* samples, int64_t n) {
  if (finished_) throw std::logic_error("streaming: push after finish");
  audio_.insert(audio_.end(), samples, samples + n);
  received_ += n;
  return run_ready(-1, -1);
}

std::vector<MotionClip> StreamingSynthesis::finish() {
  if (finished_) return {};
  finished_ = true;
  if (received_ == 0) throw UserError("streaming: the stream ended before any audio arrived");
  const int64_t frames =
      std::max<int64_t>(1, std::llround(received_ / static_cast<double>(io::kAudioRate) * model_.fps));
  const int64_t tokens = (frames + model_.frames_per_token - 1) / model_.frames_per_token;
  return run_ready(frames, tokens);
}

std::vector<MotionClip> StreamingSynthesis::run_ready(int64_t frames, int64_t total_tokens) {
  std::vector<MotionClip> out;
  const int64_t f = model_.frames_per_token;
  while (total_tokens < 0 || next_token_ < total_tokens) {
    const auto w =
        next_window(next_token_, f, per_window_, options_.context_tokens, options_.step_tokens, frames, total_tokens);
    const int64_t new_end_frame = w.begin + w.new_tokens * f;
    // crop_condition's sample range over the whole stream, which must have arrived (or the stream ended).
    const int64_t s_end = std::llround(new_end_frame / model_.fps * io::kAudioRate);
    if (total_tokens < 0 && received_ < s_end) break;
    const int64_t n = received_;
    const int64_t s0 = std::clamp<int64_t>(std::llround(w.context_begin / model_.fps * io::kAudioRate), 0, n - 1);
    const int64_t s1 = std::clamp<int64_t>(s_end, s0 + 1, n);
    Condition segment = base_;
    segment.waveform = torch::from_blob(audio_.data() + (s0 - offset_), {s1 - s0}, torch::kFloat).clone();
    if (s0 < switch_sample_) segment.waveform.narrow(0, 0, std::min(s1, switch_sample_) - s0).zero_();
    out.push_back(on_skeleton(runner_->run(segment, w), skeleton_));
    ease_absent(out.back());
    // The last window's worth of frames, the context of a switch.
    tail_ = tail_.num_frames() ? join_clips({tail_, out.back()}) : out.back();
    const int64_t keep = std::min(tail_.num_frames(), per_window_ * f);
    tail_ = slice(tail_, tail_.num_frames() - keep, tail_.num_frames());
    next_token_ += w.new_tokens;
    emitted_frames_ += out.back().num_frames();
    // Audio before the next window's context is never read again.
    const int64_t next_context = std::max<int64_t>(0, next_token_ - options_.context_tokens) * f;
    const int64_t keep_from = std::clamp<int64_t>(std::llround(next_context / model_.fps * io::kAudioRate) - 1, offset_,
                                                  std::max<int64_t>(offset_, received_ - 1));
    audio_.erase(audio_.begin(), audio_.begin() + (keep_from - offset_));
    offset_ = keep_from;
  }
  return out;
}

std::vector<std::string> numbered_paths(const std::string& path, int64_t n) {
  if (n <= 1) return {path};
  const auto [stem, ext] = io::split_motion_name(path);
  std::vector<std::string> out;
  for (int64_t i = 0; i < n; ++i) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "_%03lld", static_cast<long long>(i));
    out.push_back(stem + buf + ext);
  }
  return out;
}

std::string motion_format(const std::string& path) { return io::motion_format(path, "--out"); }

double ArrivalLog::latency_ms(int64_t s, Clock::time_point now) const {
  if (arrivals_.empty()) return 0;
  const auto it =
      std::upper_bound(arrivals_.begin(), arrivals_.end(), s, [](int64_t v, const auto& a) { return v < a.first; });
  const auto arrived = it == arrivals_.end() ? arrivals_.back().second : it->second;
  return std::chrono::duration<double, std::milli>(now - arrived).count();
}

double nearest_rank(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const auto i = static_cast<size_t>(std::min<double>(v.size() - 1, std::floor(q * (v.size() - 1) + 0.5)));
  return v[i];
}

void check_output(SynthesisModel& model, const std::string& domain, const std::string& path) {
  if (path == "-" || motion_format(path) != "smplx" || !model.tokenizers) return;
  for (const auto& [part, d] : model.tokenizers->keys()) {
    if (d != domain) continue;
    io::smplx_joint_order(model.tokenizers->at(part, d).skeleton(), "--out " + path);
    return;
  }
}

void write_motion(const std::string& path, const MotionClip& clip, const io::MotionFileInfo& info) {
  io::write_motion(path, clip, /*with_joints=*/true, info);
}

}  // namespace ude2::generator
