#include "generator/compose.h"

#include <algorithm>
#include <cmath>
#include <set>

#include <torch/torch.h>

#include "core/error.h"
#include "generator/window_runner.h"
#include "io/audio.h"
#include "motion/rotations.h"

namespace ude2::generator {

namespace {

std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

std::vector<std::string> model_domains(SynthesisModel& m) {
  std::vector<std::string> out;
  for (const auto& h : m.generator->options().heads)
    if (std::find(out.begin(), out.end(), h.domain) == out.end()) out.push_back(h.domain);
  return out;
}

// The parts of `domain`, UserError naming `what` and the domains the model has.
std::vector<std::string> domain_parts(SynthesisModel& m, const std::string& domain, const std::string& what) {
  const auto domains = model_domains(m);
  if (std::find(domains.begin(), domains.end(), domain) == domains.end())
    throw UserError(what + ": signal " + quote(domain) +
                    " is not one this model was trained on (its signals: " + joined(domains) + ")");
  return m.generator->parts(domain);
}

double audio_seconds(const Signal& s) {
  return s.condition.waveform.defined() ? s.condition.waveform.numel() / static_cast<double>(io::kAudioRate) : 0.0;
}

void check_signal(SynthesisModel& m, const Signal& s, const std::string& what) {
  domain_parts(m, s.domain, what);
  if (s.domain == "text") {
    if (s.condition.captions.empty() || s.condition.captions[0].text.empty())
      throw UserError(what + ": a text signal needs a caption");
  } else if (!s.condition.waveform.defined() || s.condition.waveform.dim() != 1 || s.condition.waveform.numel() == 0) {
    throw UserError(what + ": a " + s.domain + " signal needs audio (a waveform at 16 kHz)");
  }
}

// The condition of clip frames [begin, end) relative to the signal's start (begin < 0: silence before it).
Condition window_condition(const Signal& s, double fps, int64_t begin, int64_t end) {
  if (s.domain == "text") return s.condition;
  Condition c = crop_condition(s.condition, fps, std::max<int64_t>(0, begin), std::max<int64_t>(1, end));
  if (begin < 0) {
    const int64_t pad = std::llround(-begin / fps * io::kAudioRate);
    c.waveform = torch::cat({torch::zeros({pad}, c.waveform.options()), c.waveform});
  }
  return c;
}

// Every tokenizer of `pairs` (part, domain) decodes onto a skeleton with the same joints (by name; their order and
// proportions may differ, as the synthetic world's BVH and SMPL-X layouts do), or a UserError.
void check_one_skeleton(SynthesisModel& m, const std::vector<std::pair<std::string, std::string>>& pairs,
                        const std::string& what) {
  const Skeleton* first = nullptr;
  std::string first_name;
  std::vector<std::string> names;
  for (const auto& [part, domain] : pairs) {
    const auto& s = m.tokenizers->at(part, domain).skeleton();
    auto these = s.joints;
    std::sort(these.begin(), these.end());
    if (!first) {
      first = &s;
      first_name = part + "/" + domain;
      names = these;
    } else if (these != names) {
      throw UserError(what + ": " + part + "/" + domain + " decodes onto skeleton " + quote(s.name) + " (" +
                      std::to_string(s.num_joints()) + " joints) and " + first_name + " onto " + quote(first->name) +
                      " (" + std::to_string(first->num_joints()) +
                      " joints), whose joints differ: composing them needs one skeleton (retarget them first)");
    }
  }
}

// Joint indices on `skeleton` of what a part writes (placeholders skipped); with the root part, the root.
std::vector<int64_t> part_joints(SynthesisModel& m, const std::string& part, const std::string& domain,
                                 const Skeleton& skeleton) {
  auto& tok = m.tokenizers->at(part, domain);
  std::vector<int64_t> out;
  for (const auto& j : tok.part().joints)
    if (!j.empty()) out.push_back(skeleton.require(j));
  if (tok.part().root) {
    const int64_t root = skeleton.require(tok.skeleton().joints.front());
    if (std::find(out.begin(), out.end(), root) == out.end()) out.push_back(root);
  }
  return out;
}

const Skeleton& domain_skeleton(SynthesisModel& m, const std::string& domain) {
  return m.tokenizers->at(m.generator->parts(domain).front(), domain).skeleton();
}

bool is_root_part(SynthesisModel& m, const std::string& part, const std::string& domain) {
  return m.tokenizers->at(part, domain).part().root;
}

// [n] ids of a part fitted to `n` tokens (a tokenizer's encoding may be one short or long of the clip's tokens:
// the last one repeated or the tail dropped).
torch::Tensor fit_tokens(const torch::Tensor& ids, int64_t n) {
  auto t = ids.to(torch::kCPU, torch::kLong).reshape({-1});
  if (t.size(0) >= n) return t.narrow(0, 0, n).clone();
  if (t.size(0) == 0) throw std::logic_error("compose: a tokenizer gave no tokens");
  return torch::cat({t, t.narrow(0, t.size(0) - 1, 1).expand({n - t.size(0)})});
}

MotionClip join(const std::vector<MotionClip>& pieces) {
  MotionClip out = pieces.front();
  std::vector<torch::Tensor> tr, rot;
  for (const auto& p : pieces) {
    tr.push_back(p.root_translation);
    rot.push_back(p.rotations);
  }
  out.root_translation = torch::cat(tr, 0);
  out.rotations = torch::cat(rot, 0);
  out.joint_offsets = torch::Tensor();
  return out;
}

// One generated stretch of a composition: tokens [begin, end) of the clip in one signal's domain.
struct SpanJob {
  const Signal* signal = nullptr;
  int64_t begin = 0, end = 0;                   // clip tokens
  int64_t frames = 0;                           // the clip's frames (the last window ends there)
  int64_t origin = 0;                           // clip frame at which the signal's time 0 sits
  tokenizers::PartTokens context;               // part -> [c] this domain's tokens before `begin` (or empty)
  torch::Tensor last_position, last_rotation;   // root pose before `begin` (undefined: start standing)
  std::map<std::string, torch::Tensor> forced;  // part -> [end - begin] ids (-1: drawn)
  tokenizers::PartTokens suffix;                // part -> [S] kept tokens after `end` (in-betweening)
  int64_t sample = 0;                           // seeds derive_seed(seed, sample, window)
};

struct SpanOut {
  MotionClip clip;                // frames [begin * f, min(end * f, frames))
  tokenizers::PartTokens tokens;  // part -> [end - begin]
};

SpanOut run_span(SynthesisModel& m, const SpanJob& job, const ComposeOptions& o, std::set<std::string>& paths) {
  const std::string& domain = job.signal->domain;
  const int64_t f = m.frames_per_token;
  WindowRunner runner(m, domain, o, job.sample);
  int64_t ctx = job.context.empty() ? 0 : job.context.begin()->second.numel();
  if (job.last_position.defined()) {
    tokenizers::PartTokens context = job.context;
    for (const auto& p : runner.parts())
      if (!context.count(p)) context[p] = torch::zeros({0}, torch::kLong);
    runner.continue_from(context, job.last_position, job.last_rotation);
  } else {
    ctx = 0;
  }
  const bool text = domain == "text";
  const int64_t positions = m.generator->options().decoder.max_tokens - 1;  // SOS takes one
  const int64_t per_window = text ? positions : o.window_frames / f;
  const int64_t suffix_len = job.suffix.empty() ? 0 : job.suffix.begin()->second.numel();
  const int64_t suffix_want = std::min<int64_t>(suffix_len, std::max<int64_t>(1, per_window / 4));
  std::vector<MotionClip> pieces;
  for (int64_t t = job.begin; t < job.end;) {
    const int64_t c = std::min(o.context_tokens, ctx + (t - job.begin));
    int64_t n = per_window - c;
    if (!text && o.step_tokens > 0) n = std::min(n, o.step_tokens);
    n = std::min(n, job.end - t);
    if (text && t + n < job.end)
      throw UserError("compose: a text span of " + std::to_string(job.end - job.begin) + " tokens (" +
                      std::to_string((job.end - job.begin) * f / m.fps) + " s) with " + std::to_string(c) +
                      " context tokens exceeds the decoder's " + std::to_string(positions) +
                      " positions (generator.decoder.max_tokens); shorten it");
    int64_t s = 0;
    if (suffix_want > 0 && t + n == job.end) {
      // The last window leads into the kept motion: leave room for it in the window's positions.
      if (c + n + suffix_want > per_window && n > 1 && !text) n = std::max<int64_t>(1, per_window - c - suffix_want);
      if (t + n == job.end) s = std::min(suffix_want, std::max<int64_t>(0, positions - c - n));
    }
    WindowSpan w;
    w.context_tokens = c;
    w.new_tokens = n;
    w.begin = t * f;
    w.context_begin = (t - c) * f;
    w.end = std::min(job.frames, (t + n) * f);
    WindowRunner::Extras extras;
    for (const auto& [p, ids] : job.forced) extras.forced[p] = ids.narrow(0, t - job.begin, n);
    if (s > 0)
      for (const auto& [p, ids] : job.suffix) extras.suffix[p] = ids.narrow(0, 0, s);
    const Condition cond = window_condition(*job.signal, m.fps, w.context_begin - job.origin, (t + n) * f - job.origin);
    pieces.push_back(runner.run(cond, w, extras));
    t += n;
  }
  paths.insert(runner.paths().begin(), runner.paths().end());
  SpanOut out;
  out.clip = join(pieces);
  for (const auto& [p, ids] : runner.tokens())
    out.tokens[p] = ids.narrow(0, ids.size(0) - (job.end - job.begin), job.end - job.begin);
  return out;
}

// Copy joints `joints` (and the root translation when `root`) of frames [b, e) from `from` into `to`.
void copy_joints(MotionClip& to, const MotionClip& from, const std::vector<int64_t>& joints, bool root, int64_t b,
                 int64_t e, int64_t from_offset = 0) {
  if (e <= b) return;
  const auto idx = torch::tensor(joints, torch::kLong);
  auto dst = to.rotations.narrow(0, b, e - b);
  dst.index_copy_(1, idx, from.rotations.narrow(0, b - from_offset, e - b).index_select(1, idx));
  if (root) to.root_translation.narrow(0, b, e - b).copy_(from.root_translation.narrow(0, b - from_offset, e - b));
}

// Ease joints `joints` of frames [b, b + n) from the pose of frame b - 1 to what they hold (weight of the old
// pose 1 - (i + 1) / (n + 1)): a part's switch to another source, blended on the new side only.
void ease_in(MotionClip& clip, const std::vector<int64_t>& joints, int64_t b, int64_t n) {
  n = std::min(n, clip.num_frames() - b);
  if (b <= 0 || n <= 0 || joints.empty()) return;
  const auto idx = torch::tensor(joints, torch::kLong);
  const auto from = axis_angle_to_quaternion(clip.rotations[b - 1].index_select(0, idx).to(torch::kDouble));
  for (int64_t i = 0; i < n; ++i) {
    const double w_new = static_cast<double>(i + 1) / static_cast<double>(n + 1);
    auto frame = clip.rotations[b + i];
    const auto to = axis_angle_to_quaternion(frame.index_select(0, idx).to(torch::kDouble));
    const auto q =
        quaternion_slerp(from, to, torch::full({static_cast<int64_t>(joints.size())}, w_new, torch::kDouble));
    frame.index_copy_(0, idx, quaternion_to_axis_angle(q).to(frame.dtype()));
  }
}

// The generated frames [b, e) blended onto the kept frame `kept` (b - 1 for a seam before them, e for one after):
// rotations of `joints` slerped towards it, and with `root` the translation offset at the seam ramped in, the
// nearer the seam the fuller (the kept frames are not touched).
void blend_seam(MotionClip& clip, const std::vector<int64_t>& joints, bool root, int64_t b, int64_t e, int64_t kept,
                int64_t n) {
  if (joints.empty() || n <= 0 || e <= b) return;
  const bool before = kept < b;  // the kept frame precedes the generated ones
  const int64_t near = before ? b : e - 1;
  const auto idx = torch::tensor(joints, torch::kLong);
  const auto target = axis_angle_to_quaternion(clip.rotations[kept].index_select(0, idx).to(torch::kDouble));
  torch::Tensor offset;
  if (root && !before) {
    // Where the generated root would be at the kept frame (one more step of its last velocity) against where it is.
    const auto last = clip.root_translation[near].to(torch::kDouble);
    const auto step = near > b ? last - clip.root_translation[near - 1].to(torch::kDouble)
                               : torch::zeros({3}, torch::kDouble);
    offset = clip.root_translation[kept].to(torch::kDouble) - (last + step);
  }
  for (int64_t d = 0; d < std::min(n, e - b); ++d) {
    const int64_t t = before ? b + d : e - 1 - d;
    const double w_kept = 1.0 - static_cast<double>(d + 1) / static_cast<double>(n + 1);
    auto frame = clip.rotations[t];
    const auto from = axis_angle_to_quaternion(frame.index_select(0, idx).to(torch::kDouble));
    const auto q =
        quaternion_slerp(from, target, torch::full({static_cast<int64_t>(joints.size())}, w_kept, torch::kDouble));
    frame.index_copy_(0, idx, quaternion_to_axis_angle(q).to(frame.dtype()));
    if (offset.defined()) {
      // The whole offset at the frame next to the kept one, none at n frames from it.
      const double w = 1.0 - static_cast<double>(d) / static_cast<double>(n);
      clip.root_translation[t].add_((offset * w).to(torch::kFloat));
    }
  }
}

int64_t tokens_for(double seconds, double fps, int64_t f) { return std::llround(seconds * fps / f); }

}  // namespace

MotionClip on_skeleton(const MotionClip& clip, const Skeleton& target) {
  if (clip.skeleton.joints == target.joints) {
    MotionClip out = clip;
    out.skeleton = target;
    return out;
  }
  std::vector<int64_t> from;
  for (const auto& j : target.joints) from.push_back(clip.skeleton.require(j));
  MotionClip out;
  out.skeleton = target;
  out.fps = clip.fps;
  out.root_translation = clip.root_translation.clone();
  out.rotations = clip.rotations.index_select(1, torch::tensor(from, torch::kLong));
  return out;
}

tokenizers::PartTokens retokenize(SynthesisModel& m, const MotionClip& clip, const std::string& domain, int64_t n) {
  tokenizers::PartTokens out;
  for (auto& [part, ids] : m.tokenizers->encode(on_skeleton(clip, domain_skeleton(m, domain)), domain))
    out[part] = fit_tokens(ids, n);
  return out;
}

std::vector<std::string> expand_parts(SynthesisModel& m, const std::vector<std::string>& names,
                                      const std::string& what) {
  std::vector<std::string> known;
  for (const auto& h : m.generator->options().heads)
    if (std::find(known.begin(), known.end(), h.part) == known.end()) known.push_back(h.part);
  std::vector<std::string> out;
  for (const auto& name : names) {
    std::vector<std::string> these;
    if (name == "hands") {
      for (const auto& k : known)
        if (k.size() > 5 && k.compare(k.size() - 5, 5, "_hand") == 0) these.push_back(k);
    } else if (std::find(known.begin(), known.end(), name) != known.end()) {
      these.push_back(name);
    }
    if (these.empty())
      throw UserError(what + ": part " + quote(name) + " is not one this checkpoint generates (its parts: " +
                      joined(known) + (name == "hands" ? "" : "; \"hands\" is both hands") + ")");
    for (const auto& p : these) {
      if (std::find(out.begin(), out.end(), p) != out.end())
        throw UserError(what + ": part " + quote(p) + " is named twice");
      out.push_back(p);
    }
  }
  return out;
}

std::vector<KeepSpan> parse_keep_spans(const std::string& text, const std::string& what) {
  std::vector<KeepSpan> out;
  size_t at = 0;
  while (at <= text.size()) {
    const size_t comma = text.find(',', at);
    const std::string piece = text.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    const size_t dash = piece.find('-');
    KeepSpan s;
    try {
      if (dash == std::string::npos || dash == 0) throw std::invalid_argument("");
      size_t used = 0;
      s.begin = std::stod(piece.substr(0, dash), &used);
      if (used != dash) throw std::invalid_argument("");
      const std::string rest = piece.substr(dash + 1);
      if (rest.empty() || rest == "end") {
        s.end = -1;  // the input's end
      } else {
        s.end = std::stod(rest, &used);
        if (used != rest.size()) throw std::invalid_argument("");
      }
    } catch (const std::exception&) {
      throw UserError(what + ": " + quote(piece) + ": expected A-B in seconds (A-end or A- for the rest)");
    }
    if (!(s.begin >= 0) || (s.end >= 0 && !(s.end > s.begin)))
      throw UserError(what + ": " + quote(piece) + ": a span needs 0 <= A < B");
    out.push_back(s);
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  return out;
}

ComposeResult compose_parts(SynthesisModel& m, const std::vector<PartRoute>& routes, double seconds,
                            const ComposeOptions& o) {
  if (routes.empty()) throw UserError("--part: at least one route PART=SIGNAL:SOURCE");
  check(o.sampling);
  std::vector<std::string> all;
  std::vector<std::pair<std::string, std::string>> pairs;
  std::vector<std::vector<std::string>> domain_of(routes.size());
  for (size_t i = 0; i < routes.size(); ++i) {
    const auto& r = routes[i];
    const std::string what = "--part " + joined(r.parts) + "=" + r.signal.domain;
    check_signal(m, r.signal, what);
    domain_of[i] = domain_parts(m, r.signal.domain, what);
    for (const auto& p : r.parts) {
      if (std::find(all.begin(), all.end(), p) != all.end())
        throw UserError("--part: part " + quote(p) + " is routed twice");
      all.push_back(p);
      if (std::find(domain_of[i].begin(), domain_of[i].end(), p) == domain_of[i].end())
        throw UserError(what + ": the " + r.signal.domain + " signal has no head for part " + quote(p) +
                        " (it drives " + joined(domain_of[i]) + ")");
      pairs.emplace_back(p, r.signal.domain);
    }
  }
  check_one_skeleton(m, pairs, "--part");
  double length = seconds;
  if (length <= 0) {
    for (const auto& r : routes)
      if (r.signal.domain != "text")
        length = length > 0 ? std::min(length, audio_seconds(r.signal)) : audio_seconds(r.signal);
    if (length <= 0) throw UserError("--part: text routes alone need --seconds (no audio sets the length)");
  }
  for (const auto& r : routes)
    if (r.signal.domain != "text" && audio_seconds(r.signal) + 1e-9 < length)
      throw UserError("--part " + joined(r.parts) + ": " + r.signal.label + " lasts " +
                      std::to_string(audio_seconds(r.signal)) + " s, shorter than the " + std::to_string(length) +
                      " s asked for");
  const int64_t f = m.frames_per_token;
  const int64_t frames = std::max<int64_t>(1, std::llround(length * m.fps));
  const int64_t tokens = (frames + f - 1) / f;

  // A route whose domain holds only its own parts goes first (nothing to impose on it).
  std::vector<size_t> order(routes.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  auto self_contained = [&](size_t i) {
    for (const auto& p : domain_of[i])
      if (std::find(routes[i].parts.begin(), routes[i].parts.end(), p) == routes[i].parts.end()) return false;
    return true;
  };
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return self_contained(a) && !self_contained(b); });

  ComposeResult result;
  std::map<std::string, MotionClip> made;  // part -> the whole clip its route generated
  for (const size_t i : order) {
    const auto& r = routes[i];
    SpanJob job;
    job.signal = &r.signal;
    job.begin = 0;
    job.end = tokens;
    job.frames = frames;
    if (o.couple)
      for (const auto& p : domain_of[i]) {
        if (std::find(r.parts.begin(), r.parts.end(), p) != r.parts.end() || !made.count(p)) continue;
        // The part as it will be shown, in this domain's tokens.
        job.forced[p] = fit_tokens(
            m.tokenizers->at(p, r.signal.domain).encode(on_skeleton(made.at(p), domain_skeleton(m, r.signal.domain))),
            tokens);
      }
    auto out = run_span(m, job, o, result.decode_paths);
    for (const auto& p : r.parts) made[p] = out.clip;
  }
  // The clip of the part with the root, every other part's joints from its own route.
  std::string root_part = all.front();
  for (size_t i = 0; i < routes.size(); ++i)
    for (const auto& p : routes[i].parts)
      if (is_root_part(m, p, routes[i].signal.domain)) root_part = p;
  result.clip = made.at(root_part);
  const Skeleton& out_skeleton = result.clip.skeleton;
  for (size_t i = 0; i < routes.size(); ++i)
    for (const auto& p : routes[i].parts) {
      if (p == root_part) continue;
      copy_joints(result.clip, on_skeleton(made.at(p), out_skeleton),
                  part_joints(m, p, routes[i].signal.domain, out_skeleton), is_root_part(m, p, routes[i].signal.domain),
                  0, frames);
    }
  return result;
}

ComposeResult compose_timeline(SynthesisModel& m, const std::vector<TimelineSpan>& spans, const ComposeOptions& o) {
  if (spans.empty()) throw UserError("timeline: no spans");
  check(o.sampling);
  const int64_t f = m.frames_per_token;
  std::vector<std::pair<std::string, std::string>> pairs;
  for (size_t k = 0; k < spans.size(); ++k) {
    const auto& s = spans[k];
    const std::string what = "timeline spans[" + std::to_string(k) + "] (" + s.signal.domain + ")";
    check_signal(m, s.signal, what);
    if (!(s.end > s.begin))
      throw UserError(what + ": end " + std::to_string(s.end) + " must be after begin " + std::to_string(s.begin));
    const double expected = k == 0 ? 0.0 : spans[k - 1].end;
    if (s.begin < expected - 1e-6)
      throw UserError(what + ": begins at " + std::to_string(s.begin) + " s, inside the previous span (which ends at " +
                      std::to_string(expected) + " s): spans may not overlap");
    if (s.begin > expected + 1e-6)
      throw UserError(what + ": begins at " + std::to_string(s.begin) + " s, leaving a gap after " +
                      std::to_string(expected) + " s: spans are consecutive");
    if (s.signal.domain != "text" && audio_seconds(s.signal) + 1e-9 < s.end - s.begin)
      throw UserError(what + ": " + s.signal.label + " lasts " + std::to_string(audio_seconds(s.signal)) +
                      " s, shorter than the span's " + std::to_string(s.end - s.begin) + " s");
    for (const auto& p : m.generator->parts(s.signal.domain)) pairs.emplace_back(p, s.signal.domain);
    if (tokens_for(s.end, m.fps, f) <= tokens_for(s.begin, m.fps, f))
      throw UserError(what + ": shorter than one motion token (" + std::to_string(f / m.fps) + " s)");
  }
  check_one_skeleton(m, pairs, "timeline");
  const int64_t frames = std::max<int64_t>(1, std::llround(spans.back().end * m.fps));
  const int64_t tokens = (frames + f - 1) / f;
  const int64_t blend = std::llround(o.blend_seconds * m.fps);

  ComposeResult result;
  MotionClip so_far;
  tokenizers::PartTokens prev_tokens;
  std::string prev_domain;
  for (size_t k = 0; k < spans.size(); ++k) {
    const auto& s = spans[k];
    SpanJob job;
    job.signal = &s.signal;
    job.begin = tokens_for(s.begin, m.fps, f);
    job.end = k + 1 == spans.size() ? tokens : tokens_for(s.end, m.fps, f);
    job.frames = frames;
    job.origin = job.begin * f;
    job.sample = static_cast<int64_t>(k);
    if (k > 0) {
      const int64_t c = std::min(o.context_tokens, job.begin);
      if (s.signal.domain == prev_domain && prev_tokens.begin()->second.numel() >= c) {
        for (const auto& [p, ids] : prev_tokens) job.context[p] = ids.narrow(0, ids.size(0) - c, c);
      } else if (c > 0) {
        // The motion so far, re-tokenized by this span's tokenizers.
        job.context = retokenize(m, slice(so_far, (job.begin - c) * f, job.begin * f), s.signal.domain, c);
      }
      job.last_position = so_far.root_translation[so_far.num_frames() - 1];
      job.last_rotation = so_far.rotations[so_far.num_frames() - 1][0];
      result.switch_frames.push_back(job.begin * f);
    }
    auto out = run_span(m, job, o, result.decode_paths);
    if (k > 0) {
      // Parts this span's domain does not generate were left at rest by its decode: ease them there.
      std::vector<int64_t> absent;
      const auto present = m.generator->parts(s.signal.domain);
      for (const auto& [part, domain] : pairs)
        if (std::find(present.begin(), present.end(), part) == present.end())
          for (const auto j : part_joints(m, part, domain, so_far.skeleton))
            if (std::find(absent.begin(), absent.end(), j) == absent.end()) absent.push_back(j);
      MotionClip joined_clip = join({so_far, on_skeleton(out.clip, so_far.skeleton)});
      ease_in(joined_clip, absent, so_far.num_frames(), blend);
      so_far = joined_clip;
    } else {
      so_far = out.clip;
    }
    prev_tokens = out.tokens;
    prev_domain = s.signal.domain;
  }
  result.clip = so_far;
  return result;
}

ComposeResult edit_motion(SynthesisModel& m, const MotionClip& input, const Signal& signal,
                          const std::vector<std::string>& keep_parts, const std::vector<KeepSpan>& keep_spans,
                          const ComposeOptions& o) {
  check(o.sampling);
  check_signal(m, signal, "--edit");
  const std::string& domain = signal.domain;
  const auto parts = domain_parts(m, domain, "--edit");
  std::vector<std::pair<std::string, std::string>> pairs;
  for (const auto& p : parts) pairs.emplace_back(p, domain);
  check_one_skeleton(m, pairs, "--edit");
  const auto& skeleton = m.tokenizers->at(parts.front(), domain).skeleton();
  {
    auto a = input.skeleton.joints, b = skeleton.joints;
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    if (a != b)
      throw UserError("--edit: the input's skeleton " + quote(input.skeleton.name) + " (" +
                      std::to_string(input.skeleton.num_joints()) +
                      " joints) does not have the joints of the model's " + quote(skeleton.name) + " (" +
                      std::to_string(skeleton.num_joints()) + "); retarget it first");
  }
  if (std::abs(input.fps - m.fps) > 1e-6)
    throw UserError("--edit: the input runs at " + std::to_string(input.fps) + " fps, the model's tokenizers at " +
                    std::to_string(m.fps) + " fps; resample it first");
  const int64_t f = m.frames_per_token;
  const int64_t frames = input.num_frames();
  const double duration = frames / m.fps;
  if (frames < f)
    throw UserError("--edit: the input has " + std::to_string(frames) + " frames; at least one token (" +
                    std::to_string(f) + ") is needed");
  if (domain != "text" && audio_seconds(signal) + 1.0 / m.fps < duration)
    throw UserError("--edit: " + signal.label + " lasts " + std::to_string(audio_seconds(signal)) +
                    " s, shorter than the input's " + std::to_string(duration) + " s");
  // Kept frames per span, in order, checked.
  std::vector<std::pair<int64_t, int64_t>> kept;  // frame ranges
  auto spans = keep_spans;
  std::sort(spans.begin(), spans.end(), [](const KeepSpan& a, const KeepSpan& b) { return a.begin < b.begin; });
  for (size_t i = 0; i < spans.size(); ++i) {
    auto s = spans[i];
    if (s.end < 0) s.end = duration;
    const std::string piece = std::to_string(s.begin) + "-" + std::to_string(s.end);
    if (s.end > duration + 0.5 / m.fps)
      throw UserError("--keep-span " + piece + ": past the input's end (" + std::to_string(duration) + " s)");
    if (i > 0 && s.begin < spans[i - 1].end - 1e-9 && spans[i - 1].end >= 0)
      throw UserError("--keep-span: " + std::to_string(spans[i - 1].begin) + "-" + std::to_string(spans[i - 1].end) +
                      " and " + piece + " overlap");
    kept.emplace_back(std::llround(s.begin * m.fps),
                      std::min(frames, static_cast<int64_t>(std::llround(s.end * m.fps))));
  }
  const int64_t tokens = (frames + f - 1) / f;
  // A token is kept when all of its frames are; the gaps are the rest.
  std::vector<bool> frame_kept(static_cast<size_t>(frames), false);
  for (const auto& [b, e] : kept)
    for (int64_t t = b; t < e; ++t) frame_kept[static_cast<size_t>(t)] = true;
  std::vector<bool> token_kept(static_cast<size_t>(tokens), true);
  for (int64_t t = 0; t < frames; ++t)
    if (!frame_kept[static_cast<size_t>(t)]) token_kept[static_cast<size_t>(t / f)] = false;
  std::vector<std::string> generated_parts;
  for (const auto& p : parts)
    if (std::find(keep_parts.begin(), keep_parts.end(), p) == keep_parts.end()) generated_parts.push_back(p);
  const bool any_gap = std::find(token_kept.begin(), token_kept.end(), false) != token_kept.end();
  if (generated_parts.empty() || !any_gap)
    throw UserError("--edit: nothing left to generate (every part of the " + domain + " signal is kept" +
                    std::string(any_gap ? "" : " over the whole input") + ")");

  const auto input_tokens = retokenize(m, input, domain, tokens);
  tokenizers::PartTokens sequence = input_tokens;  // this domain's tokens: the input's, then the gaps' generated
  ComposeResult result;
  result.clip = input;
  result.clip.root_translation = input.root_translation.clone();
  result.clip.rotations = input.rotations.clone();
  const bool infill_ok = m.generator->options().decoder.infill;
  if (o.infill == "on" && !infill_ok)
    throw UserError("--infill on: this generator was not trained to see the motion after a gap "
                    "(generator.decoder.infill; configs/compose/stage3_speech_infill.json trains one)");
  std::vector<int64_t> gen_joints;
  bool gen_root = false;
  for (const auto& p : generated_parts) {
    for (const auto j : part_joints(m, p, domain, input.skeleton)) gen_joints.push_back(j);
    gen_root = gen_root || is_root_part(m, p, domain);
  }
  const int64_t blend = std::llround(o.blend_seconds * m.fps);
  int64_t window_sample = 0;
  for (int64_t g0 = 0; g0 < tokens;) {
    if (token_kept[static_cast<size_t>(g0)]) {
      ++g0;
      continue;
    }
    int64_t g1 = g0;
    while (g1 < tokens && !token_kept[static_cast<size_t>(g1)]) ++g1;
    SpanJob job;
    job.signal = &signal;
    job.begin = g0;
    job.end = g1;
    job.frames = frames;
    job.sample = window_sample++;
    const int64_t c = std::min(o.context_tokens, g0);
    for (const auto& [p, ids] : sequence) job.context[p] = ids.narrow(0, g0 - c, c);
    // The generated motion starts on the input's pose: the frame before the gap, or its first.
    const int64_t before = std::max<int64_t>(0, g0 * f - 1);
    job.last_position = result.clip.root_translation[before];
    job.last_rotation = result.clip.rotations[before][0];
    for (const auto& p : keep_parts)
      if (input_tokens.count(p)) job.forced[p] = input_tokens.at(p).narrow(0, g0, g1 - g0);
    if (g1 < tokens && o.infill != "off" && infill_ok) {
      const int64_t s = std::min<int64_t>(tokens - g1, 10);
      for (const auto& [p, ids] : input_tokens) job.suffix[p] = ids.narrow(0, g1, s);
      result.infill = "suffix memory";
    } else if (g1 < tokens && result.infill.empty()) {
      result.infill = "causal";
    }
    auto out = run_span(m, job, o, result.decode_paths);
    const MotionClip generated_clip = on_skeleton(out.clip, input.skeleton);
    for (auto& [p, ids] : sequence) ids.narrow(0, g0, g1 - g0).copy_(out.tokens.at(p));
    // The generated parts of the gap's frames that are not kept frames.
    const int64_t fb = g0 * f, fe = std::min(frames, g1 * f);
    for (int64_t t = fb; t < fe;) {
      if (frame_kept[static_cast<size_t>(t)]) {
        ++t;
        continue;
      }
      int64_t u = t;
      while (u < fe && !frame_kept[static_cast<size_t>(u)]) ++u;
      copy_joints(result.clip, generated_clip, gen_joints, gen_root, t, u, fb);
      result.generated.emplace_back(t, u);
      t = u;
    }
    g0 = g1;
  }
  // Seams: the generated side blended onto the kept frame next to it.
  for (const auto& [b, e] : result.generated) {
    if (b > 0) blend_seam(result.clip, gen_joints, gen_root, b, e, b - 1, std::min(blend, (e - b) / 2));
    if (e < frames) blend_seam(result.clip, gen_joints, gen_root, b, e, e, std::min(blend, (e - b + 1) / 2));
  }
  return result;
}

}  // namespace ude2::generator
