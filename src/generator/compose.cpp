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

// One generated stretch of a composition: tokens [begin, end) of the clip in one signal's domain.
struct SpanJob {
  const Signal* signal = nullptr;
  int64_t begin = 0, end = 0;      // clip tokens
  int64_t frames = 0;              // the clip's frames (the last window ends there)
  int64_t origin = 0;              // clip frame at which the signal's time 0 sits
  tokenizers::PartTokens context;  // part -> [c] this domain's tokens before `begin` (or empty)
  MotionClip last_frame;           // the frame before `begin` (empty: start standing)
  int64_t ease_frames = 0;         // the first window eases from it (WindowRunner::continue_from)
  MotionClip ease_frame;           // or from this one, `ease_skip` frames into the window
  int64_t ease_skip = 0;
  std::map<std::string, torch::Tensor> forced;  // part -> [end - begin] ids (-1: drawn)
  tokenizers::PartTokens suffix;                // part -> [S] kept tokens after `end` (in-betweening)
  int64_t sample = 0;                           // seeds derive_seed(seed, sample, window)
};

struct SpanOut {
  MotionClip clip;                // frames [begin * f, min(end * f, frames))
  tokenizers::PartTokens tokens;  // part -> [end - begin]
};

// The runner of a span, continuing job.last_frame when there is one; the span's context tokens (0 without it).
int64_t start_runner(SynthesisModel& m, const SpanJob& job, WindowRunner& runner) {
  if (job.last_frame.num_frames() == 0) return 0;
  const std::string& domain = job.signal->domain;
  tokenizers::PartTokens context = job.context;
  for (const auto& p : runner.parts())
    if (!context.count(p)) context[p] = torch::zeros({0}, torch::kLong);
  const auto pose = on_skeleton(job.last_frame, domain_skeleton(m, domain)).rotations[0];
  if (job.ease_skip > 0 && job.ease_frame.num_frames() > 0) {
    const auto ease = on_skeleton(job.ease_frame, domain_skeleton(m, domain));
    runner.continue_from(context, job.last_frame.root_translation[0], pose, job.ease_frames, job.ease_skip,
                         ease.rotations[0], ease.root_translation[0]);
  } else {
    runner.continue_from(context, job.last_frame.root_translation[0], pose, job.ease_frames);
  }
  return job.context.empty() ? 0 : job.context.begin()->second.numel();
}

// The window of a span at token t: context c (up to context_tokens of what precedes), new tokens n (fewer in the
// last one, which leaves room in its positions for `suffix_want` kept tokens after it), and the kept tokens s it
// gets. UserError for a text span longer than the decoder's positions.
struct SpanWindow {
  int64_t c = 0, n = 0, s = 0;
};

// Tokens a window of the span holds, context included: a text span's one pass has every position but SOS's.
int64_t span_window_tokens(SynthesisModel& m, const SpanJob& job, const ComposeOptions& o) {
  return job.signal->domain == "text" ? m.generator->options().decoder.max_tokens - 1
                                      : o.window_frames / m.frames_per_token;
}

SpanWindow plan_span_window(SynthesisModel& m, const SpanJob& job, const ComposeOptions& o, int64_t t, int64_t ctx,
                            int64_t suffix_want) {
  const bool text = job.signal->domain == "text";
  const int64_t f = m.frames_per_token;
  const int64_t positions = m.generator->options().decoder.max_tokens - 1;  // SOS takes one
  const int64_t per_window = span_window_tokens(m, job, o);
  SpanWindow w;
  w.c = std::min(o.context_tokens, ctx + (t - job.begin));
  w.n = per_window - w.c;
  if (!text && o.step_tokens > 0) w.n = std::min(w.n, o.step_tokens);
  w.n = std::min(w.n, job.end - t);
  if (text && t + w.n < job.end)
    throw UserError("compose: a text span of " + std::to_string(job.end - job.begin) + " tokens (" +
                    std::to_string((job.end - job.begin) * f / m.fps) + " s) with " + std::to_string(w.c) +
                    " context tokens exceeds the decoder's " + std::to_string(positions) +
                    " positions (generator.decoder.max_tokens); shorten it");
  if (suffix_want > 0 && t + w.n == job.end) {
    // The last window leads into the kept motion: leave room for it in the window's positions.
    if (w.c + w.n + suffix_want > per_window && w.n > 1 && !text)
      w.n = std::max<int64_t>(1, per_window - w.c - suffix_want);
    if (t + w.n == job.end) w.s = std::min(suffix_want, std::max<int64_t>(0, positions - w.c - w.n));
  }
  return w;
}

SpanOut run_span(SynthesisModel& m, const SpanJob& job, const ComposeOptions& o, std::set<std::string>& paths) {
  const int64_t f = m.frames_per_token;
  WindowRunner runner(m, job.signal->domain, o, job.sample);
  const int64_t ctx = start_runner(m, job, runner);
  const int64_t per_window = span_window_tokens(m, job, o);
  const int64_t suffix_len = job.suffix.empty() ? 0 : job.suffix.begin()->second.numel();
  const int64_t suffix_want = std::min<int64_t>(suffix_len, std::max<int64_t>(1, per_window / 4));
  std::vector<MotionClip> pieces;
  for (int64_t t = job.begin; t < job.end;) {
    const auto p = plan_span_window(m, job, o, t, ctx, suffix_want);
    WindowSpan w;
    w.context_tokens = p.c;
    w.new_tokens = p.n;
    w.begin = t * f;
    w.context_begin = (t - p.c) * f;
    w.end = std::min(job.frames, (t + p.n) * f);
    WindowRunner::Extras extras;
    for (const auto& [part, ids] : job.forced) extras.forced[part] = ids.narrow(0, t - job.begin, p.n);
    if (p.s > 0)
      for (const auto& [part, ids] : job.suffix) extras.suffix[part] = ids.narrow(0, 0, p.s);
    const Condition cond =
        window_condition(*job.signal, m.fps, w.context_begin - job.origin, (t + p.n) * f - job.origin);
    pieces.push_back(runner.run(cond, w, extras));
    t += p.n;
  }
  paths.insert(runner.paths().begin(), runner.paths().end());
  SpanOut out;
  out.clip = join_clips(pieces);
  for (const auto& [part, ids] : runner.tokens())
    out.tokens[part] = ids.narrow(0, ids.size(0) - (job.end - job.begin), job.end - job.begin);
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

// The generated frames [b, e) settle onto the kept frame e after them: the rotations of `joints` slerped towards
// its pose over the last n frames (the nearer it, the fuller), and with `root` the translation offset between it
// and one more step of the generated root ramped in. The kept frames are not touched.
void settle_into(MotionClip& clip, const std::vector<int64_t>& joints, bool root, int64_t b, int64_t e, int64_t n) {
  if (joints.empty() || n <= 0 || e <= b || e >= clip.num_frames()) return;
  const int64_t kept = e, near = e - 1;
  const auto idx = torch::tensor(joints, torch::kLong);
  const auto target = axis_angle_to_quaternion(clip.rotations[kept].index_select(0, idx).to(torch::kDouble));
  torch::Tensor offset;
  if (root) {
    // Where the generated root would be at the kept frame (one more step of its last velocity) against where it is.
    const auto last = clip.root_translation[near].to(torch::kDouble);
    const auto step = near > b ? last - clip.root_translation[near - 1].to(torch::kDouble)
                               : torch::zeros({3}, torch::kDouble);
    offset = clip.root_translation[kept].to(torch::kDouble) - (last + step);
  }
  for (int64_t d = 0; d < std::min(n, e - b); ++d) {
    const int64_t t = e - 1 - d;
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

namespace {

// compose_parts' checks: every route's domain parts (domain_of), and its seconds (the shortest audio when 0).
double check_routes(SynthesisModel& m, const std::vector<PartRoute>& routes, double seconds,
                    std::vector<std::vector<std::string>>& domain_of) {
  if (routes.empty()) throw UserError("--part: at least one route PART=SIGNAL:SOURCE");
  std::vector<std::string> all;
  std::vector<std::pair<std::string, std::string>> pairs;
  domain_of.assign(routes.size(), {});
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
  return length;
}

// The clip of the route with the root part, every other part's joints from its own route's clip (`made`).
MotionClip assemble_routes(SynthesisModel& m, const std::vector<PartRoute>& routes,
                           const std::map<std::string, MotionClip>& made) {
  std::string root_part = routes.front().parts.front();
  for (const auto& r : routes)
    for (const auto& p : r.parts)
      if (is_root_part(m, p, r.signal.domain)) root_part = p;
  MotionClip clip = made.at(root_part);
  const Skeleton& out_skeleton = clip.skeleton;
  for (const auto& r : routes)
    for (const auto& p : r.parts) {
      if (p == root_part) continue;
      copy_joints(clip, on_skeleton(made.at(p), out_skeleton), part_joints(m, p, r.signal.domain, out_skeleton),
                  is_root_part(m, p, r.signal.domain), 0, clip.num_frames());
    }
  return clip;
}

}  // namespace

ComposeResult compose_parts(SynthesisModel& m, const std::vector<PartRoute>& routes, double seconds,
                            const ComposeOptions& o) {
  check(o.sampling);
  std::vector<std::vector<std::string>> domain_of;
  const double length = check_routes(m, routes, seconds, domain_of);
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
  result.clip = assemble_routes(m, routes, made);
  return result;
}

namespace {

// compose_timeline's checks; the (part, domain) pairs of every span.
std::vector<std::pair<std::string, std::string>> check_spans(SynthesisModel& m,
                                                             const std::vector<TimelineSpan>& spans) {
  if (spans.empty()) throw UserError("timeline: no spans");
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
  return pairs;
}

// A span after the first: its context (the previous span's tokens in the same domain, else the motion so far
// re-tokenized), the pose it continues, and its ease.
void continue_span(SynthesisModel& m, SpanJob& job, const ComposeOptions& o, const MotionClip& so_far,
                   const tokenizers::PartTokens& prev_tokens, bool same_domain) {
  const int64_t f = m.frames_per_token;
  const int64_t c =
      std::min(same_domain || o.switch_context_tokens < 0 ? o.context_tokens : o.switch_context_tokens, job.begin);
  if (same_domain && prev_tokens.begin()->second.numel() >= c) {
    for (const auto& [p, ids] : prev_tokens) job.context[p] = ids.narrow(0, ids.size(0) - c, c);
  } else if (c > 0) {
    job.context = retokenize(m, slice(so_far, (job.begin - c) * f, job.begin * f), job.signal->domain, c);
  }
  job.last_frame = slice(so_far, so_far.num_frames() - 1, so_far.num_frames());
  job.ease_frames = std::llround(o.blend_seconds * m.fps);
}

}  // namespace

ComposeResult compose_timeline(SynthesisModel& m, const std::vector<TimelineSpan>& spans, const ComposeOptions& o) {
  check(o.sampling);
  const auto pairs = check_spans(m, spans);
  const int64_t f = m.frames_per_token;
  const int64_t frames = std::max<int64_t>(1, std::llround(spans.back().end * m.fps));
  const int64_t tokens = (frames + f - 1) / f;
  ComposeResult result;
  MotionClip so_far;
  tokenizers::PartTokens prev_tokens;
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
      continue_span(m, job, o, so_far, prev_tokens, s.signal.domain == spans[k - 1].signal.domain);
      result.switch_frames.push_back(job.begin * f);
    }
    auto out = run_span(m, job, o, result.decode_paths);
    prev_tokens = out.tokens;
    if (k == 0) {
      so_far = out.clip;
      continue;
    }
    // Parts this span's domain does not generate were left at rest by its decode: ease them there.
    std::vector<int64_t> absent;
    const auto present = m.generator->parts(s.signal.domain);
    for (const auto& [part, domain] : pairs)
      if (std::find(present.begin(), present.end(), part) == present.end())
        for (const auto j : part_joints(m, part, domain, so_far.skeleton))
          if (std::find(absent.begin(), absent.end(), j) == absent.end()) absent.push_back(j);
    MotionClip joined_clip = join_clips({so_far, on_skeleton(out.clip, so_far.skeleton)});
    ease_in(joined_clip, absent, so_far.num_frames(), std::llround(o.blend_seconds * m.fps));
    so_far = joined_clip;
  }
  result.clip = so_far;
  return result;
}

namespace {

// edit_motion's checks of the input against the model and the signal.
void check_edit_input(SynthesisModel& m, const MotionClip& input, const Signal& signal) {
  check_signal(m, signal, "--edit");
  const auto parts = domain_parts(m, signal.domain, "--edit");
  std::vector<std::pair<std::string, std::string>> pairs;
  for (const auto& p : parts) pairs.emplace_back(p, signal.domain);
  check_one_skeleton(m, pairs, "--edit");
  const auto& skeleton = m.tokenizers->at(parts.front(), signal.domain).skeleton();
  auto a = input.skeleton.joints, b = skeleton.joints;
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  if (a != b)
    throw UserError("--edit: the input's skeleton " + quote(input.skeleton.name) + " (" +
                    std::to_string(input.skeleton.num_joints()) + " joints) does not have the joints of the model's " +
                    quote(skeleton.name) + " (" + std::to_string(skeleton.num_joints()) + "); retarget it first");
  if (std::abs(input.fps - m.fps) > 1e-6)
    throw UserError("--edit: the input runs at " + std::to_string(input.fps) + " fps, the model's tokenizers at " +
                    std::to_string(m.fps) + " fps; resample it first");
  const int64_t frames = input.num_frames();
  const double duration = frames / m.fps;
  if (frames < m.frames_per_token)
    throw UserError("--edit: the input has " + std::to_string(frames) + " frames; at least one token (" +
                    std::to_string(m.frames_per_token) + ") is needed");
  if (signal.domain != "text" && audio_seconds(signal) + 1.0 / m.fps < duration)
    throw UserError("--edit: " + signal.label + " lasts " + std::to_string(audio_seconds(signal)) +
                    " s, shorter than the input's " + std::to_string(duration) + " s");
}

// Which of `frames` frames the spans keep (sorted, checked: past the end, overlapping).
std::vector<bool> kept_frames(std::vector<KeepSpan> spans, int64_t frames, double fps) {
  const double duration = frames / fps;
  std::sort(spans.begin(), spans.end(), [](const KeepSpan& a, const KeepSpan& b) { return a.begin < b.begin; });
  std::vector<bool> kept(static_cast<size_t>(frames), false);
  for (size_t i = 0; i < spans.size(); ++i) {
    auto s = spans[i];
    if (s.end < 0) s.end = duration;
    const std::string piece = std::to_string(s.begin) + "-" + std::to_string(s.end);
    if (s.end > duration + 0.5 / fps)
      throw UserError("--keep-span " + piece + ": past the input's end (" + std::to_string(duration) + " s)");
    if (i > 0 && s.begin < spans[i - 1].end - 1e-9 && spans[i - 1].end >= 0)
      throw UserError("--keep-span: " + std::to_string(spans[i - 1].begin) + "-" + std::to_string(spans[i - 1].end) +
                      " and " + piece + " overlap");
    const int64_t b = std::llround(s.begin * fps),
                  e = std::min(frames, static_cast<int64_t>(std::llround(s.end * fps)));
    for (int64_t t = b; t < e; ++t) kept[static_cast<size_t>(t)] = true;
  }
  return kept;
}

// What an edit generates: the joints of the parts not kept (and the root with them), which frames and tokens
// are kept (a token when all its frames are), this domain's tokens of the input.
struct EditPlan {
  std::vector<int64_t> joints;
  bool root = false;
  std::vector<bool> frame_kept, token_kept;
  tokenizers::PartTokens input_tokens;
};

// The job of the gap of tokens [g0, g1): its context from `sequence`, the pose it continues and eases from, the
// kept parts imposed, the kept tokens after it in the memory where the decoder can read them.
SpanJob gap_job(SynthesisModel& m, const Signal& signal, const EditPlan& plan, const tokenizers::PartTokens& sequence,
                const MotionClip& clip, const std::vector<std::string>& keep_parts, const ComposeOptions& o, int64_t g0,
                int64_t g1, ComposeResult& result) {
  const int64_t f = m.frames_per_token, frames = clip.num_frames();
  const int64_t tokens = static_cast<int64_t>(plan.token_kept.size());
  SpanJob job;
  job.signal = &signal;
  job.begin = g0;
  job.end = g1;
  job.frames = frames;
  const int64_t c = std::min(o.context_tokens, g0);
  for (const auto& [p, ids] : sequence) job.context[p] = ids.narrow(0, g0 - c, c);
  // The generated motion starts on the input's pose: the frame before the gap, or its first.
  const int64_t before = std::max<int64_t>(0, g0 * f - 1);
  job.last_frame = slice(clip, before, before + 1);
  job.ease_frames = g0 > 0 ? std::llround(o.blend_seconds * m.fps) : 0;
  // Kept frames may reach into the gap's first token: ease from the last of them.
  int64_t first = g0 * f;
  while (first < frames && plan.frame_kept[static_cast<size_t>(first)]) ++first;
  if (first > g0 * f) {
    job.ease_skip = first - g0 * f;
    job.ease_frame = slice(clip, first - 1, first);
  }
  for (const auto& p : keep_parts)
    if (plan.input_tokens.count(p)) job.forced[p] = plan.input_tokens.at(p).narrow(0, g0, g1 - g0);
  if (g1 < tokens && o.infill != "off" && m.generator->options().decoder.infill) {
    const int64_t s = std::min<int64_t>(tokens - g1, 10);
    for (const auto& [p, ids] : plan.input_tokens) job.suffix[p] = ids.narrow(0, g1, s);
    result.infill = "suffix memory";
  } else if (g1 < tokens && result.infill.empty()) {
    result.infill = "causal";
  }
  return job;
}

// The generated parts of a gap's frames [fb, fe) (`generated` starts at fb) that are not kept frames, into the
// result, each run of them listed as generated.
void place_gap(ComposeResult& result, const MotionClip& generated, const EditPlan& plan, int64_t fb, int64_t fe) {
  for (int64_t t = fb; t < fe;) {
    int64_t u = t;
    while (u < fe && !plan.frame_kept[static_cast<size_t>(u)]) ++u;
    if (u > t) {
      copy_joints(result.clip, generated, plan.joints, plan.root, t, u, fb);
      result.generated.emplace_back(t, u);
    }
    t = std::max(u, t + 1);
  }
}

}  // namespace

ComposeResult edit_motion(SynthesisModel& m, const MotionClip& input, const Signal& signal,
                          const std::vector<std::string>& keep_parts, const std::vector<KeepSpan>& keep_spans,
                          const ComposeOptions& o) {
  check(o.sampling);
  check_edit_input(m, input, signal);
  const std::string& domain = signal.domain;
  const int64_t f = m.frames_per_token, frames = input.num_frames(), tokens = (frames + f - 1) / f;
  EditPlan plan;
  plan.frame_kept = kept_frames(keep_spans, frames, m.fps);
  plan.token_kept.assign(static_cast<size_t>(tokens), true);
  for (int64_t t = 0; t < frames; ++t)
    if (!plan.frame_kept[static_cast<size_t>(t)]) plan.token_kept[static_cast<size_t>(t / f)] = false;
  for (const auto& p : m.generator->parts(domain)) {
    if (std::find(keep_parts.begin(), keep_parts.end(), p) != keep_parts.end()) continue;
    for (const auto j : part_joints(m, p, domain, input.skeleton)) plan.joints.push_back(j);
    plan.root = plan.root || is_root_part(m, p, domain);
  }
  const bool any_gap = std::find(plan.token_kept.begin(), plan.token_kept.end(), false) != plan.token_kept.end();
  if (plan.joints.empty() || !any_gap)
    throw UserError("--edit: nothing left to generate (every part of the " + domain + " signal is kept" +
                    std::string(any_gap ? "" : " over the whole input") + ")");
  if (o.infill == "on" && !m.generator->options().decoder.infill)
    throw UserError("--infill on: this generator was not trained to see the motion after a gap "
                    "(generator.decoder.infill; configs/compose/stage3_speech_infill.json trains one)");
  plan.input_tokens = retokenize(m, input, domain, tokens);
  tokenizers::PartTokens sequence = plan.input_tokens;  // this domain's tokens: the input's, the gaps' generated
  ComposeResult result;
  result.clip = input;
  result.clip.root_translation = input.root_translation.clone();
  result.clip.rotations = input.rotations.clone();
  int64_t sample = 0;
  for (int64_t g0 = 0; g0 < tokens;) {
    if (plan.token_kept[static_cast<size_t>(g0)]) {
      ++g0;
      continue;
    }
    int64_t g1 = g0;
    while (g1 < tokens && !plan.token_kept[static_cast<size_t>(g1)]) ++g1;
    SpanJob job = gap_job(m, signal, plan, sequence, result.clip, keep_parts, o, g0, g1, result);
    job.sample = sample++;
    auto out = run_span(m, job, o, result.decode_paths);
    const MotionClip generated = on_skeleton(out.clip, input.skeleton);
    for (auto& [p, ids] : sequence) ids.narrow(0, g0, g1 - g0).copy_(out.tokens.at(p));
    place_gap(result, generated, plan, g0 * f, std::min(frames, g1 * f));
    g0 = g1;
  }
  // Seams, on the generated side: a gap starts from the kept frame before it (its first window eased from that
  // pose, WindowRunner::continue_from) and settles onto the kept frame after it.
  const int64_t blend = std::llround(o.blend_seconds * m.fps);
  for (const auto& [b, e] : result.generated)
    if (e < frames) settle_into(result.clip, plan.joints, plan.root, b, e, std::min(blend, (e - b + 1) / 2));
  return result;
}

}  // namespace ude2::generator
