#include "eval/compose.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <numeric>
#include <optional>
#include <set>
#include <sstream>
#include <tuple>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "evaluators/evaluators.h"
#include "generator/compose.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "io/audio.h"
#include "motion/parts.h"

namespace ude2::eval {

void check(const ComposeEvalOptions& o, const std::string& where) {
  if (o.datasets.empty())
    throw UserError(where + ".datasets: empty; expected the dataset of the music and speech clips");
  if (o.path.empty()) throw UserError(where + ".path: missing; expected the generator run or checkpoint to evaluate");
  if (o.sections.empty())
    throw UserError(where + ".sections: empty; expected some of \"parts\", \"timeline\", \"edits\"");
  std::set<std::string> seen;
  for (size_t i = 0; i < o.sections.size(); ++i)
    if (!seen.insert(o.sections[i]).second)
      throw UserError(fmt::format("{}.sections[{}] = \"{}\": listed twice", where, i, o.sections[i]));
  const bool music = seen.count("parts") || seen.count("timeline");
  if (o.evaluators.speaker_id.empty())
    throw UserError(where + ".evaluators.speaker_id: missing; every section scores speech with the speaker-ID model");
  if (music && o.evaluators.mdsc.empty())
    throw UserError(where + ".evaluators.mdsc: missing; the parts and timeline sections score music with MDSC");
  if ((seen.count("parts") || seen.count("edits")) && o.evaluators.motion_ae.empty())
    throw UserError(where + ".evaluators.motion_ae: missing; the parts and edits sections' FID needs the motion "
                            "autoencoder");
  if (2 * o.switch_seconds >= o.segment_seconds)
    throw UserError(fmt::format("{}.switch_seconds = {}: expected less than half of segment_seconds ({})", where,
                                o.switch_seconds, o.segment_seconds));
  if (!(o.gap_begin < o.gap_end && o.gap_end < o.edit_seconds))
    throw UserError(fmt::format("{}.gap_end = {}: expected gap_begin ({}) < gap_end < edit_seconds ({})", where,
                                o.gap_end, o.gap_begin, o.edit_seconds));
}

// ----- the motion figures

torch::Tensor joints_in_metres(const MotionClip& clip) {
  return joint_positions(clip).to(torch::kDouble) * clip.skeleton.metres_per_unit;
}

namespace {

void check_joints(const torch::Tensor& joints, const char* what) {
  if (!joints.defined() || joints.dim() != 3 || joints.size(2) != 3)
    throw UserError(std::string(what) + ": expected joint positions [T, J, 3]");
}

// mean_j |d[t, j]| for differences d [n, J, 3] -> [n].
torch::Tensor mean_norm(const torch::Tensor& d) { return d.norm(2, -1).mean(-1); }

torch::Tensor frame_diff(const torch::Tensor& x) { return x.slice(0, 1) - x.slice(0, 0, x.size(0) - 1); }

}  // namespace

Jumps switch_jumps(const torch::Tensor& joints, double fps, int64_t frame, int64_t half_window) {
  check_joints(joints, "switch_jumps");
  const int64_t t = joints.size(0);
  const int64_t lo = std::max<int64_t>(frame - half_window, 3), hi = std::min<int64_t>(frame + half_window, t - 1);
  if (lo > hi)
    throw UserError(fmt::format("switch_jumps: no frame t with 3 <= t < {} within {} frames of frame {}", t,
                                half_window, frame));
  const auto x = joints.to(torch::kDouble).slice(0, lo - 3, hi + 1);  // frames lo-3 .. hi
  const auto d2 = frame_diff(frame_diff(x));                          // d2[k]: frame lo - 1 + k
  const auto d3 = frame_diff(d2);                                     // d3[k]: frame lo + k
  Jumps j;
  j.velocity = mean_norm(d2.slice(0, 1)).max().item<double>() * fps;
  j.acceleration = mean_norm(d3).max().item<double>() * fps * fps;
  return j;
}

double seam_jerk(const torch::Tensor& joints, double fps, int64_t seam, int64_t half_window) {
  check_joints(joints, "seam_jerk");
  const int64_t t = joints.size(0);
  const int64_t lo = std::max<int64_t>(seam - half_window + 3, 3), hi = std::min<int64_t>(seam + half_window, t - 1);
  if (lo > hi)
    throw UserError(fmt::format("seam_jerk: no third difference of {} frames lies within {} frames of frame {}", t,
                                half_window, seam));
  const auto d3 = frame_diff(frame_diff(frame_diff(joints.to(torch::kDouble).slice(0, lo - 3, hi + 1))));
  return mean_norm(d3).mean().item<double>() * fps * fps * fps;
}

double kept_max_error(const MotionClip& out, const MotionClip& in, const std::vector<int64_t>& joints, bool root,
                      const std::vector<std::pair<int64_t, int64_t>>& frames) {
  if (out.num_frames() != in.num_frames() || out.skeleton.joints != in.skeleton.joints)
    throw UserError(fmt::format("kept_max_error: {} frames of {} joints against {} frames of {} joints (the same "
                                "joints in the same order expected)",
                                out.num_frames(), out.skeleton.num_joints(), in.num_frames(),
                                in.skeleton.num_joints()));
  double worst = 0;
  const auto index = torch::tensor(joints, torch::kLong);
  for (const auto& [b, e] : frames) {
    if (b < 0 || e > out.num_frames() || b > e)
      throw UserError(fmt::format("kept_max_error: frames [{}, {}) outside the clip's {}", b, e, out.num_frames()));
    if (b == e) continue;
    if (!joints.empty()) {
      const auto r_out = out.rotations.slice(0, b, e).index_select(1, index).to(torch::kDouble);
      const auto r_in = in.rotations.slice(0, b, e).index_select(1, index).to(torch::kDouble);
      worst = std::max(worst, (r_out - r_in).abs().max().item<double>());
    }
    if (root) {
      const auto d = out.root_translation.slice(0, b, e).to(torch::kDouble) -
                     in.root_translation.slice(0, b, e).to(torch::kDouble);
      worst = std::max(worst, d.abs().max().item<double>());
    }
  }
  return worst;
}

namespace {

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// ----- the items

struct DomainItems {
  std::vector<EvalItem> segments;  // exactly segment_seconds long, their audio as long
  std::vector<EvalItem> wholes;    // the whole clips
};

bool audio_covers(const Condition& c, double seconds) {
  return c.waveform.defined() && c.waveform.size(0) >= std::llround(seconds * io::kAudioRate);
}

DomainItems load_domain(const ComposeEvalOptions& o, const std::string& domain) {
  EvalTableOptions q;
  q.domain = domain;
  q.datasets = o.datasets;
  q.split = o.split;
  q.segment_seconds = o.segment_seconds;
  q.load_workers = o.load_workers;
  DomainItems d;
  for (auto& it : load_eval_items(q, &d.wholes)) {
    const int64_t frames = std::lround(o.segment_seconds * it.motion.fps);
    if (it.motion.num_frames() == frames && audio_covers(it.condition, o.segment_seconds))
      d.segments.push_back(std::move(it));
  }
  if (d.segments.size() < 2)
    throw UserError(fmt::format("compose.datasets: the {} split has {} {} segments of {} s with their audio; expected "
                                "at least 2",
                                o.split, d.segments.size(), domain, o.segment_seconds));
  return d;
}

// ----- the models

// A loaded generator (kept in place: its synthesis model points into it) and its sampling.
struct Generation {
  std::unique_ptr<generator::LoadedGenerator> loaded;
  generator::SynthesisModel model;
  generator::SynthesisOptions options;
};

std::unique_ptr<Generation> load_generation(const std::string& path, const Json& sample, const std::string& where) {
  auto g = std::make_unique<Generation>();
  g->loaded = std::make_unique<generator::LoadedGenerator>(generator::load_generator(path));
  const auto base = generator::synthesis_options_from(g->loaded->config.value("sample", Json::object()),
                                                      g->loaded->checkpoint + "/config.json: sample");
  g->options = generator::synthesis_options_from(sample, where, base);
  g->options.num_samples = 1;
  g->model = generator::synthesis_model(*g->loaded);
  return g;
}

int64_t item_seed(const ComposeEvalOptions& o, size_t i) {
  return static_cast<int64_t>((static_cast<uint64_t>(o.seed) * 1000003ull + i) & 0x7fffffffffffull);
}

generator::ComposeOptions compose_options(const ComposeEvalOptions& o, const Generation& g, int64_t seed,
                                          const std::string& infill = "auto") {
  generator::ComposeOptions c;
  static_cast<generator::SynthesisOptions&>(c) = g.options;
  c.seed = seed;
  c.seconds = 0;
  c.infill = infill;
  c.switch_context_tokens = o.switch_context_tokens;
  c.blend_seconds = o.blend_seconds;
  return c;
}

MotionClip synthesize_one(Generation& g, const Condition& c, const std::string& domain, double seconds, int64_t seed) {
  auto o = g.options;
  o.seed = seed;
  o.seconds = seconds;
  return std::move(generator::synthesize(g.model, c, domain, o).clips.at(0));
}

generator::Signal signal_of(const EvalItem& it, const std::string& domain) { return {domain, it.condition, it.name}; }

struct Judges {
  std::unique_ptr<evaluators::Evaluator> ae, mdsc, sid;
};

torch::Tensor labels_of(evaluators::Evaluator& e, const std::vector<const Condition*>& cs) {
  std::vector<int64_t> l;
  for (const auto* c : cs) {
    l.push_back(e.class_of(*c));
    if (l.back() < 0) throw UserError("compose: a condition's class is unknown to the " + e.kind() + " model");
  }
  return torch::tensor(l, torch::kLong);
}

// ----- replication (the tables' convention: repeat r on a random 80% of the items, seed mix(R, r + 1))

metrics::Repeated replicate(int64_t n, int64_t repeats, const std::function<double(const torch::Tensor& sub)>& figure) {
  std::vector<double> v;
  for (int64_t r = 0; r < repeats; ++r) {
    const uint64_t seed = mix(static_cast<uint64_t>(repeats), static_cast<uint64_t>(r) + 1);
    v.push_back(figure(subset(n, 0.8, 2, seed)));
  }
  return metrics::summarize(v);
}

metrics::Repeated replicate_mean(const std::vector<double>& x, int64_t repeats) {
  const auto t = torch::tensor(x, torch::kDouble);
  return replicate(static_cast<int64_t>(x.size()), repeats,
                   [&](const torch::Tensor& sub) { return t.index_select(0, sub).mean().item<double>(); });
}

ComposeCell plain(double v) { return {metrics::summarize({v}), ""}; }

// Nearest-centre accuracy and I2I of clips against the classes of their conditions.
struct ClassFigures {
  metrics::Repeated accuracy, i2i;
};

ClassFigures class_figures(evaluators::Evaluator& e, const std::vector<MotionClip>& clips,
                           const std::vector<const Condition*>& conditions, int64_t repeats) {
  const auto z = e.embed_motion(clips);
  const auto y = labels_of(e, conditions);
  const auto centres = e.centres();
  const auto n = static_cast<int64_t>(clips.size());
  ClassFigures f;
  f.accuracy = replicate(n, repeats, [&](const torch::Tensor& sub) {
    return metrics::nearest_centre_accuracy(z.index_select(0, sub), centres, y.index_select(0, sub));
  });
  f.i2i = replicate(n, repeats, [&](const torch::Tensor& sub) {
    return metrics::i2i(z.index_select(0, sub), y.index_select(0, sub), centres);
  });
  return f;
}

// BAS of clips against music beats (items without beats left out); none when fewer than 2 have beats.
std::optional<metrics::Repeated> bas_figure(const std::vector<MotionClip>& clips,
                                            const std::vector<std::vector<int64_t>>& beats, int64_t repeats) {
  std::vector<torch::Tensor> joints;
  std::vector<std::vector<int64_t>> kept;
  for (size_t i = 0; i < clips.size(); ++i) {
    if (beats[i].empty()) continue;
    joints.push_back(joint_positions(clips[i]));
    kept.push_back(beats[i]);
  }
  if (kept.size() < 2) return std::nullopt;
  return replicate(static_cast<int64_t>(kept.size()), repeats, [&](const torch::Tensor& sub) {
    std::vector<torch::Tensor> js;
    std::vector<std::vector<int64_t>> bs;
    const auto s = sub.accessor<int64_t, 1>();
    for (int64_t k = 0; k < sub.size(0); ++k) {
      js.push_back(joints[static_cast<size_t>(s[k])]);
      bs.push_back(kept[static_cast<size_t>(s[k])]);
    }
    return metrics::bas_mean(js, bs);
  });
}

// FID of a set against a reference set, each repeat on random shares of both (as the tables' FID column).
metrics::Repeated fid_figure(const torch::Tensor& a, const torch::Tensor& b, int64_t repeats) {
  std::vector<double> v;
  for (int64_t r = 0; r < repeats; ++r) {
    const uint64_t seed = mix(static_cast<uint64_t>(repeats), static_cast<uint64_t>(r) + 1);
    v.push_back(metrics::fid(a.index_select(0, subset(a.size(0), 0.8, 2, seed)),
                             b.index_select(0, subset(b.size(0), 0.8, 2, mix(seed, 1)))));
  }
  return metrics::summarize(v);
}

// `clip` performed by `target`, a body with the same joint names in any order (the music and speech tokenizers
// decode onto the joint orders of their datasets): the rotations reordered by name, then retarget().
MotionClip performed_on(const MotionClip& clip, const Skeleton& target) {
  const Skeleton& from = clip.skeleton;
  if (from.joints == target.joints) return retarget(clip, target);
  if (from.num_joints() != target.num_joints())
    throw UserError("compose: skeleton " + quote(from.name) + " and " + quote(target.name) + " differ in their joints");
  std::vector<int64_t> order;
  for (const auto& j : target.joints) order.push_back(from.require(j));
  const auto index = torch::tensor(order, torch::kLong);
  MotionClip re = clip;
  re.skeleton.joints = target.joints;
  re.skeleton.parents = target.parents;
  re.skeleton.offsets = from.offsets.index_select(0, index);
  if (!from.end_sites.empty()) {
    re.skeleton.end_sites.clear();
    for (const int64_t k : order) re.skeleton.end_sites.push_back(from.end_sites[static_cast<size_t>(k)]);
  }
  for (size_t i = 0; i < order.size(); ++i) {
    const int64_t p = target.parents[i];
    if ((p < 0) != (from.parents[static_cast<size_t>(order[i])] < 0) ||
        (p >= 0 && from.parents[static_cast<size_t>(order[i])] != order[static_cast<size_t>(p)]))
      throw UserError("compose: skeleton " + quote(from.name) + " and " + quote(target.name) +
                      " differ in the parent of " + target.joints[i]);
  }
  re.rotations = clip.rotations.index_select(1, index);
  if (clip.joint_offsets.defined()) re.joint_offsets = clip.joint_offsets.index_select(1, index);
  return retarget(re, target);
}

std::vector<MotionClip> performed_by(const std::vector<MotionClip>& clips, const std::vector<const EvalItem*>& items) {
  std::vector<MotionClip> out;
  for (size_t i = 0; i < clips.size(); ++i) out.push_back(performed_on(clips[i], items[i]->motion.skeleton));
  return out;
}

std::vector<const Condition*> conditions_of(const std::vector<const EvalItem*>& items) {
  std::vector<const Condition*> cs;
  for (const auto* it : items) cs.push_back(&it->condition);
  return cs;
}

// `body` with the rotations of the hand joints (motion/parts.h default_parts) of `hands`, matched by name, on the
// frames both clips have. UserError when the body's skeleton has no hands.
MotionClip with_hands_of(const MotionClip& body, const MotionClip& hands) {
  MotionClip out = body;
  out.rotations = body.rotations.clone();
  const int64_t t = std::min(body.num_frames(), hands.num_frames());
  int64_t copied = 0;
  for (const auto& p : default_parts(body.skeleton)) {
    if (p.name != "left_hand" && p.name != "right_hand") continue;
    for (const auto& name : p.joints) {
      if (name.empty()) continue;
      const int64_t j = body.skeleton.require(name), k = hands.skeleton.require(name);
      out.rotations.select(1, j).slice(0, 0, t).copy_(hands.rotations.select(1, k).slice(0, 0, t));
      ++copied;
    }
  }
  if (copied == 0) throw UserError("compose: skeleton " + quote(body.skeleton.name) + " has no hand joints");
  return out;
}

// ----- section 1: part-routed

ComposeTable parts_section(const ComposeEvalOptions& o, Generation& g, Judges& j, const DomainItems& music,
                           const DomainItems& speech, const std::function<void(const std::string&)>& progress) {
  ComposeTable t;
  t.key = "parts";
  const auto n = static_cast<int64_t>(std::min<size_t>(static_cast<size_t>(o.max_items), music.segments.size()));
  t.items = n;
  t.repeats = o.repeats;
  t.title = fmt::format("Compose, part-routed (torso: music, hands: speech): {} items of {} s", n, o.segment_seconds);
  t.columns = {{"Torso MDSC-Acc", true, true}, {"Torso BAS", false, true},        {"Hands ID-Acc", true, true},
               {"Hands I2I", false, true},     {"Hands-only ID-Acc", true, true}, {"Hands-only FID", false, true}};
  t.chance["Torso MDSC-Acc"] = 1.0 / static_cast<double>(j.mdsc->centres().size(0));
  t.chance["Hands ID-Acc"] = t.chance["Hands-only ID-Acc"] = 1.0 / static_cast<double>(j.sid->centres().size(0));
  std::vector<const EvalItem*> m_items, s_items;
  for (int64_t i = 0; i < n; ++i) {
    m_items.push_back(&music.segments[static_cast<size_t>(i)]);
    s_items.push_back(&speech.segments[static_cast<size_t>(i) % speech.segments.size()]);
  }
  std::vector<std::vector<int64_t>> beats;
  for (const auto* m : m_items) beats.push_back(music_beat_frames(m->condition, m->motion.fps, m->motion.num_frames()));
  const auto m_conditions = conditions_of(m_items), s_conditions = conditions_of(s_items);
  std::vector<MotionClip> s_truth;
  for (const auto* it : s_items) s_truth.push_back(it->motion);
  const auto s_truth_ae = j.ae->embed_motion(s_truth);

  bool bas_missing = false;
  // Each row: the clip scored against the music (on the music clip's body) and the one scored against the
  // speaker (on the speech clip's body).
  const auto score = [&](const std::string& name, const std::vector<MotionClip>& torso_view,
                         const std::vector<MotionClip>& hands_view, Clock::time_point t0) {
    ComposeRow row{name, {}, 0};
    const auto m = class_figures(*j.mdsc, torso_view, m_conditions, o.repeats);
    row.cells["Torso MDSC-Acc"].value = m.accuracy;
    if (const auto bas = bas_figure(torso_view, beats, o.repeats)) row.cells["Torso BAS"].value = *bas;
    else bas_missing = true;
    const auto s = class_figures(*j.sid, hands_view, s_conditions, o.repeats);
    row.cells["Hands ID-Acc"].value = s.accuracy;
    row.cells["Hands I2I"].value = s.i2i;
    std::vector<MotionClip> hands_only;  // the row's hands on the speech clip's own torso and root
    for (size_t i = 0; i < hands_view.size(); ++i)
      hands_only.push_back(with_hands_of(s_items[i]->motion, hands_view[i]));
    row.cells["Hands-only ID-Acc"].value = class_figures(*j.sid, hands_only, s_conditions, o.repeats).accuracy;
    row.cells["Hands-only FID"].value = fid_figure(j.ae->embed_motion(hands_only), s_truth_ae, o.repeats);
    row.seconds = since(t0);
    if (progress) progress(fmt::format("parts: {}: {} items in {:.1f} s", name, n, row.seconds));
    t.rows.push_back(std::move(row));
  };
  const auto made = [&](const std::string& name, const std::function<MotionClip(size_t)>& make) {
    const auto t0 = Clock::now();
    std::vector<MotionClip> clips;
    for (size_t i = 0; i < m_items.size(); ++i) clips.push_back(make(i));
    score(name, performed_by(clips, m_items), performed_by(clips, s_items), t0);
  };

  {
    const auto t0 = Clock::now();
    std::vector<MotionClip> m_gt, s_gt;
    for (size_t i = 0; i < m_items.size(); ++i) {
      m_gt.push_back(m_items[i]->motion);
      s_gt.push_back(s_items[i]->motion);
    }
    score("GT (music clip; speech clip)", m_gt, s_gt, t0);
  }
  made("GT splice (music clip, speech clip's hands)",
       [&](size_t i) { return with_hands_of(m_items[i]->motion, s_items[i]->motion); });
  made("Music only",
       [&](size_t i) { return synthesize_one(g, m_items[i]->condition, "music", o.segment_seconds, item_seed(o, i)); });
  made("Speech only", [&](size_t i) {
    return synthesize_one(g, s_items[i]->condition, "speech", o.segment_seconds, item_seed(o, i));
  });
  // PartRoute::parts documents "hands", but compose_parts reads part names as they are: expanded here.
  const auto hands = generator::expand_parts(g.model, {"hands"}, "compose");
  for (const bool couple : {false, true}) {
    made(couple ? "Part-routed (couple)" : "Splice (couple false)", [&](size_t i) {
      const std::vector<generator::PartRoute> routes = {{{"torso"}, signal_of(*m_items[i], "music")},
                                                        {hands, signal_of(*s_items[i], "speech")}};
      auto c = compose_options(o, g, item_seed(o, i));
      c.couple = couple;
      return generator::compose_parts(g.model, routes, o.segment_seconds, c).clip;
    });
  }
  t.notes = {
      fmt::format("Item i: test music segment i with test speech segment i mod {} ({} s each); every row's clip is "
                  "scored against the music on the music clip's body and against the speaker on the speech clip's "
                  "body (generated clips retargeted: rotations kept, offsets replaced, joints matched by name).",
                  speech.segments.size(), o.segment_seconds),
      "Torso MDSC-Acc: the MDSC model reads the torso joints only (its motion AE has no hands); Torso BAS reads every "
      "joint's positions (Table 2's BAS, beats tracked on the segment's audio).",
      "Hands ID-Acc / I2I: the speaker-ID model reads the torso and the hands together, so a clip whose torso "
      "follows the music is scored with that torso; the GT splice row shows what that costs the ground truth. "
      "Hands-only ID-Acc: the row's hand rotations on the speech clip's own torso and root (its ground truth), so "
      "that only the hands differ from the GT row; Hands-only FID: those clips against the speech clips in the "
      "motion AE's space (the GT row: two random shares of the speech clips).",
      "GT row: the music clip against its music, the speech clip against its speaker (two clips); Music only and "
      "Speech only: one single-signal clip scored both ways (the other signal is their chance reference)."};
  if (bas_missing) t.notes.push_back("Torso BAS: not printed, fewer than 2 music segments have tracked beats.");
  return t;
}

// ----- section 2: timelines

// Clips on one body one after another, each later one's root moved on the floor to continue from the previous
// one's last position (no turn, no blend): a hard cut.
MotionClip hard_cut(const std::vector<MotionClip>& clips) {
  MotionClip out = clips.at(0);
  std::vector<torch::Tensor> rot, trans, offsets;
  torch::Tensor last;
  bool all_offsets = true;
  for (const auto& c : clips) {
    auto tr = c.root_translation.clone();
    if (last.defined()) {
      auto shift = last - tr[0];
      shift[1] = 0;
      tr += shift;
    }
    last = tr[tr.size(0) - 1].clone();
    rot.push_back(c.rotations);
    trans.push_back(tr);
    all_offsets = all_offsets && c.joint_offsets.defined();
    if (c.joint_offsets.defined()) offsets.push_back(c.joint_offsets);
  }
  out.rotations = torch::cat(rot);
  out.root_translation = torch::cat(trans);
  out.joint_offsets = all_offsets ? torch::cat(offsets) : torch::Tensor();
  return out;
}

struct JumpSet {
  std::vector<double> velocity, acceleration;
  void add(const Jumps& j) {
    velocity.push_back(j.velocity);
    acceleration.push_back(j.acceleration);
  }
};

// What the timelines give: the jumps of each kind of window, and each span's clip (timeline and single-signal) with
// the segment it was made from.
struct TimelineRuns {
  int64_t n = 0;
  JumpSet to_music, to_speech, interior, cut;
  std::vector<MotionClip> tl_speech, tl_music, off_speech, off_music;  // on their segments' bodies
  std::vector<const EvalItem*> speech_items, music_items;
  std::set<std::string> notes;  // switch frames other than the spans' boundaries
  double tl_seconds = 0, off_seconds = 0;
};

// One timeline (a, b, c: speech, music, speech) and the single-signal generations of its three segments.
void add_timeline(TimelineRuns& runs, const ComposeEvalOptions& o, Generation& g, const EvalItem& a, const EvalItem& b,
                  const EvalItem& c, int64_t seed) {
  const double seg = o.segment_seconds, fps = a.motion.fps;
  const auto half = static_cast<int64_t>(std::lround(o.switch_seconds * fps));
  auto t0 = Clock::now();
  const std::vector<generator::TimelineSpan> spans = {{0, seg, signal_of(a, "speech")},
                                                      {seg, 2 * seg, signal_of(b, "music")},
                                                      {2 * seg, 3 * seg, signal_of(c, "speech")}};
  const auto r = generator::compose_timeline(g.model, spans, compose_options(o, g, seed));
  runs.tl_seconds += since(t0);
  const int64_t frames = r.clip.num_frames();
  const auto expect = static_cast<int64_t>(std::lround(seg * fps));
  if (r.switch_frames.size() != 2)
    throw std::logic_error(fmt::format("compose_timeline gave {} switch frames for 3 spans", r.switch_frames.size()));
  const int64_t s0 = r.switch_frames[0], s1 = r.switch_frames[1];
  if (s0 != expect || s1 != 2 * expect || frames != 3 * expect)
    runs.notes.insert(fmt::format("switch frames {} and {} of {} (expected {}, {} of {})", s0, s1, frames, expect,
                                  2 * expect, 3 * expect));
  const auto joints = joints_in_metres(performed_on(r.clip, a.motion.skeleton));
  runs.to_music.add(switch_jumps(joints, fps, s0, half));
  runs.to_speech.add(switch_jumps(joints, fps, s1, half));
  for (const int64_t mid : {s0 / 2, (s0 + s1) / 2, (s1 + frames) / 2})
    runs.interior.add(switch_jumps(joints, fps, mid, half));
  runs.tl_speech.push_back(performed_on(slice(r.clip, 0, s0), a.motion.skeleton));
  runs.tl_speech.push_back(performed_on(slice(r.clip, s1, frames), c.motion.skeleton));
  runs.tl_music.push_back(performed_on(slice(r.clip, s0, s1), b.motion.skeleton));
  t0 = Clock::now();
  const auto oa = synthesize_one(g, a.condition, "speech", seg, seed);
  const auto ob = synthesize_one(g, b.condition, "music", seg, seed);
  const auto oc = synthesize_one(g, c.condition, "speech", seg, seed);
  runs.off_seconds += since(t0);
  const auto& body = a.motion.skeleton;
  const auto cut = joints_in_metres(hard_cut({performed_on(oa, body), performed_on(ob, body), performed_on(oc, body)}));
  runs.cut.add(switch_jumps(cut, fps, oa.num_frames(), half));
  runs.cut.add(switch_jumps(cut, fps, oa.num_frames() + ob.num_frames(), half));
  runs.off_speech.push_back(performed_on(oa, a.motion.skeleton));
  runs.off_speech.push_back(performed_on(oc, c.motion.skeleton));
  runs.off_music.push_back(performed_on(ob, b.motion.skeleton));
  runs.speech_items.insert(runs.speech_items.end(), {&a, &c});
  runs.music_items.push_back(&b);
}

// The ground truth at the switches' frames: every whole test clip (speech and music) at seg and 2 seg.
JumpSet ground_truth_jumps(const ComposeEvalOptions& o, const DomainItems& music, const DomainItems& speech) {
  JumpSet gt;
  for (const auto* wholes : {&speech.wholes, &music.wholes})
    for (const auto& w : *wholes) {
      const double fps = w.motion.fps;
      const auto half = static_cast<int64_t>(std::lround(o.switch_seconds * fps));
      const auto joints = joints_in_metres(w.motion);
      for (const int64_t k : {1, 2}) {
        const auto f = static_cast<int64_t>(std::lround(k * o.segment_seconds * fps));
        if (f - half >= 3 && f + half < w.motion.num_frames()) gt.add(switch_jumps(joints, fps, f, half));
      }
    }
  if (gt.velocity.size() < 2)
    throw UserError(fmt::format("compose.datasets: the {} split's clips give {} ground-truth windows at {} s and {} s; "
                                "expected at least 2",
                                o.split, gt.velocity.size(), o.segment_seconds, 2 * o.segment_seconds));
  return gt;
}

ComposeTable switch_table(const ComposeEvalOptions& o, const TimelineRuns& runs, const JumpSet& gt) {
  const double seg = o.segment_seconds;
  ComposeTable t;
  t.key = "timeline_switches";
  t.items = runs.n;
  t.repeats = o.repeats;
  t.title = fmt::format("Compose, timelines (speech, music, speech; {} s each): jumps within {} s of a switch, {} "
                        "timelines",
                        seg, o.switch_seconds, runs.n);
  t.columns = {{"Vel-jump (m/s)", false, true},   {"Vel-jump p95 (m/s)", false, false},
               {"Acc-jump (m/s²)", false, true},  {"Acc-jump p95 (m/s²)", false, false},
               {"Vel-jump / GT", false, false},   {"Acc-jump / GT", false, false},
               {"Vel-jump > GT p95", true, false}};
  const double gt_v = metrics::summarize(gt.velocity).mean, gt_a = metrics::summarize(gt.acceleration).mean;
  const double gt_p95 = generator::nearest_rank(gt.velocity, 0.95);
  const auto jump_row = [&](const std::string& name, const JumpSet& s, double seconds) {
    ComposeRow row{name, {}, seconds};
    row.cells["Vel-jump (m/s)"].value = replicate_mean(s.velocity, o.repeats);
    row.cells["Vel-jump p95 (m/s)"] = plain(generator::nearest_rank(s.velocity, 0.95));
    row.cells["Acc-jump (m/s²)"].value = replicate_mean(s.acceleration, o.repeats);
    row.cells["Acc-jump p95 (m/s²)"] = plain(generator::nearest_rank(s.acceleration, 0.95));
    row.cells["Vel-jump / GT"] = plain(metrics::summarize(s.velocity).mean / gt_v);
    row.cells["Acc-jump / GT"] = plain(metrics::summarize(s.acceleration).mean / gt_a);
    const auto above = std::count_if(s.velocity.begin(), s.velocity.end(), [&](double v) { return v > gt_p95; });
    row.cells["Vel-jump > GT p95"] = plain(static_cast<double>(above) / static_cast<double>(s.velocity.size()));
    t.rows.push_back(std::move(row));
  };
  jump_row(fmt::format("GT (test clips at {} s and {} s)", seg, 2 * seg), gt, 0);
  jump_row("Timeline: speech → music switch", runs.to_music, runs.tl_seconds);
  jump_row("Timeline: music → speech switch", runs.to_speech, 0);
  jump_row("Timeline: mid-span (no switch)", runs.interior, 0);
  jump_row("Hard cut of the single-signal clips", runs.cut, runs.off_seconds);
  t.notes = {
      fmt::format("Per frame t, from forward kinematics in metres: velocity jump mean_j |v_t - v_t-1| (v in m/s), "
                  "acceleration jump mean_j |a_t - a_t-1| (a in m/s²); each figure is the largest over the frames "
                  "within {} s of the switch (mid-span: of the span's middle frame).",
                  o.switch_seconds),
      fmt::format("GT: {} windows of the {} split's whole speech and music clips at the same frames ({} s and {} s "
                  "from their start), a distribution of natural motion with no switch; / GT is the row's mean over "
                  "the GT mean; Vel-jump > GT p95: the share of the row's windows whose velocity jump exceeds the "
                  "GT's 95th percentile ({:.3f} m/s).",
                  gt.velocity.size(), o.split, seg, 2 * seg, gt_p95),
      "Hard cut: the three single-signal clips (synthesize(), same seeds) one after another, each root moved on the "
      "floor to continue from the previous clip's last position, no turn and no blend (the naive baseline).",
      "p95 and the ratios are figures over all windows (no interval)."};
  for (const auto& s : runs.notes) t.notes.push_back("compose_timeline returned " + s + ".");
  return t;
}

ComposeTable span_table(const ComposeEvalOptions& o, Judges& j, const TimelineRuns& runs) {
  ComposeTable t;
  t.key = "timeline_spans";
  t.items = runs.n;
  t.repeats = o.repeats;
  t.title =
      fmt::format("Compose, timelines: each span's own figure ({} speech spans, {} music spans)", 2 * runs.n, runs.n);
  t.columns = {{"Speech ID-Acc", true, true}, {"Music MDSC-Acc", true, true}, {"Music BAS", false, true}};
  t.chance["Speech ID-Acc"] = 1.0 / static_cast<double>(j.sid->centres().size(0));
  t.chance["Music MDSC-Acc"] = 1.0 / static_cast<double>(j.mdsc->centres().size(0));
  std::vector<std::vector<int64_t>> beats;
  for (const auto* m : runs.music_items)
    beats.push_back(music_beat_frames(m->condition, m->motion.fps, m->motion.num_frames()));
  const auto s_cond = conditions_of(runs.speech_items), m_cond = conditions_of(runs.music_items);
  bool bas_missing = false;
  const auto span_row = [&](const std::string& name, const std::vector<MotionClip>& s_clips,
                            const std::vector<MotionClip>& m_clips) {
    ComposeRow row{name, {}, 0};
    row.cells["Speech ID-Acc"].value = class_figures(*j.sid, s_clips, s_cond, o.repeats).accuracy;
    row.cells["Music MDSC-Acc"].value = class_figures(*j.mdsc, m_clips, m_cond, o.repeats).accuracy;
    if (const auto bas = bas_figure(m_clips, beats, o.repeats)) row.cells["Music BAS"].value = *bas;
    else bas_missing = true;
    t.rows.push_back(std::move(row));
  };
  std::vector<MotionClip> gt_speech, gt_music;
  for (const auto* it : runs.speech_items) gt_speech.push_back(it->motion);
  for (const auto* it : runs.music_items) gt_music.push_back(it->motion);
  span_row("GT", gt_speech, gt_music);
  span_row("Single-signal (synthesize)", runs.off_speech, runs.off_music);
  span_row("Timeline spans", runs.tl_speech, runs.tl_music);
  t.notes = {"Timeline spans: the timeline's frames between its switch frames, scored against the span's own "
             "signal (speech spans: their speaker; the music span: its music, BAS with the segment's beats); "
             "single-signal: the same segment generated on its own with the same seed."};
  if (bas_missing) t.notes.push_back("Music BAS: not printed, fewer than 2 music spans have tracked beats.");
  return t;
}

std::vector<ComposeTable> timeline_section(const ComposeEvalOptions& o, Generation& g, Judges& j,
                                           const DomainItems& music, const DomainItems& speech,
                                           const std::function<void(const std::string&)>& progress) {
  const auto t0 = Clock::now();
  TimelineRuns runs;
  runs.n = static_cast<int64_t>(std::min<size_t>(static_cast<size_t>(o.max_items), speech.segments.size() / 2));
  if (runs.n < 2)
    throw UserError(fmt::format("compose.datasets: {} speech segments make {} timelines; expected at least 2",
                                speech.segments.size(), runs.n));
  for (int64_t k = 0; k < runs.n; ++k)
    add_timeline(runs, o, g, speech.segments[static_cast<size_t>(2 * k)],
                 music.segments[static_cast<size_t>(k) % music.segments.size()],
                 speech.segments[static_cast<size_t>(2 * k + 1)], item_seed(o, static_cast<size_t>(k)));
  const JumpSet gt = ground_truth_jumps(o, music, speech);
  std::vector<ComposeTable> tables = {switch_table(o, runs, gt), span_table(o, j, runs)};
  if (progress)
    progress(fmt::format("timeline: {} timelines in {:.1f} s (compose {:.1f} s, single-signal {:.1f} s)", runs.n,
                         since(t0), runs.tl_seconds, runs.off_seconds));
  return tables;
}

// ----- section 3: edits

struct EditItem {
  MotionClip motion;    // the ground truth, edit_seconds long, on its own body
  Condition condition;  // its speech
  std::string name;
};

struct EditMode {
  std::string name;
  std::vector<std::string> keep_parts;
  std::vector<generator::KeepSpan> keep_spans;
  std::string infill;  // ComposeOptions::infill
  Generation* g = nullptr;
  bool other_speaker = false;        // the signal: another speaker's clip (else the clip's own speech)
  std::vector<int64_t> kept_joints;  // on the input's skeleton: the joints of keep_parts' speech tokenizers
  bool kept_root = false;            // one of them carries the root
};

// The joints (on `skeleton`) that the speech tokenizers of `parts` write, and whether one carries the root.
std::pair<std::vector<int64_t>, bool> tokenizer_joints(generator::SynthesisModel& m,
                                                       const std::vector<std::string>& parts,
                                                       const Skeleton& skeleton) {
  std::vector<int64_t> joints;
  bool root = false;
  if (parts.empty()) return {joints, root};
  for (const auto& p : generator::expand_parts(m, parts, "compose")) {
    const auto& spec = m.tokenizers->at(p, "speech").part();
    for (const auto& j : spec.joints)
      if (!j.empty()) joints.push_back(skeleton.require(j));
    root = root || spec.root;
  }
  return {joints, root};
}

std::vector<std::pair<int64_t, int64_t>> span_frames(const std::vector<generator::KeepSpan>& spans, double fps,
                                                     int64_t frames) {
  std::vector<std::pair<int64_t, int64_t>> out;
  for (const auto& s : spans)
    out.emplace_back(std::min(frames, static_cast<int64_t>(std::lround(s.begin * fps))),
                     std::min(frames, static_cast<int64_t>(std::lround(s.end * fps))));
  return out;
}

// What one mode's edits give, over the clips.
struct EditTally {
  double worst = 0;                       // kept joints' largest difference from the input
  int64_t mismatched = 0;                 // clips whose generated ranges are not the complement of the kept frames
  std::vector<double> jerk, gt_jerk;      // per clip with seams: the mean over its seams
  std::vector<MotionClip> made, truth;    // the generated frame ranges and the input's same frames, on its body
  std::vector<const Condition*> signals;  // the driving speech of each range
  std::set<std::string> gaps;             // ComposeResult::infill
};

// Whether ComposeResult::generated covers exactly the frames that were not kept (kept parts: every frame).
bool generated_as_asked(const generator::ComposeResult& r, const EditMode& mode,
                        const std::vector<std::pair<int64_t, int64_t>>& kept, int64_t frames) {
  std::vector<bool> expect(static_cast<size_t>(frames), true), made(static_cast<size_t>(frames), false);
  if (mode.keep_parts.empty())
    for (const auto& [b, e] : kept)
      for (int64_t f = b; f < e; ++f) expect[static_cast<size_t>(f)] = false;
  for (const auto& [b, e] : r.generated)
    for (int64_t f = std::max<int64_t>(b, 0); f < std::min(e, frames); ++f) made[static_cast<size_t>(f)] = true;
  return expect == made;
}

void tally_edit(EditTally& tally, const EditMode& mode, const EditItem& item, const EditItem& source,
                const MotionClip& input, const generator::ComposeResult& r, int64_t seam_frames) {
  const double fps = item.motion.fps;
  const int64_t frames = item.motion.num_frames();
  const auto kept = span_frames(mode.keep_spans, fps, frames);
  std::vector<int64_t> every(static_cast<size_t>(input.skeleton.num_joints()));
  std::iota(every.begin(), every.end(), 0);
  tally.worst = std::max({tally.worst, kept_max_error(r.clip, input, mode.kept_joints, mode.kept_root, {{0, frames}}),
                          kept_max_error(r.clip, input, every, true, kept)});
  tally.mismatched += generated_as_asked(r, mode, kept, frames) ? 0 : 1;
  const auto out = performed_on(r.clip, item.motion.skeleton);
  const auto x_out = joints_in_metres(out), x_gt = joints_in_metres(item.motion);
  double jerk = 0, gt_jerk = 0;
  int64_t seams = 0;
  for (const auto& [b, e] : r.generated) {
    for (const int64_t s : {b, e}) {
      if (s <= 0 || s >= frames) continue;  // the clip's own ends are no seams
      jerk += seam_jerk(x_out, fps, s, seam_frames);
      gt_jerk += seam_jerk(x_gt, fps, s, seam_frames);
      ++seams;
    }
    if (e - b < 2) continue;
    tally.made.push_back(slice(out, b, e));
    tally.truth.push_back(slice(item.motion, b, e));
    tally.signals.push_back(&source.condition);
  }
  if (seams > 0) {
    tally.jerk.push_back(jerk / static_cast<double>(seams));
    tally.gt_jerk.push_back(gt_jerk / static_cast<double>(seams));
  }
  tally.gaps.insert(r.infill.empty() ? "-" : r.infill);
}

ComposeRow edit_row(const EditMode& mode, const EditTally& tally, Judges& j, int64_t repeats) {
  ComposeRow row{mode.name, {}, 0};
  row.cells["Kept max abs err"] = plain(tally.worst);
  if (tally.jerk.size() >= 2) {
    row.cells["Seam jerk (m/s³)"].value = replicate_mean(tally.jerk, repeats);
    row.cells["GT seam jerk (m/s³)"].value = replicate_mean(tally.gt_jerk, repeats);
  }
  if (tally.made.size() >= 2) {
    const auto made = j.ae->embed_motion(tally.made), truth = j.ae->embed_motion(tally.truth);
    row.cells["FID"].value = fid_figure(made, truth, repeats);
    row.cells["GT FID"].value = fid_figure(truth, truth, repeats);
    row.cells["ID-Acc"].value = class_figures(*j.sid, tally.made, tally.signals, repeats).accuracy;
    row.cells["GT ID-Acc"].value = class_figures(*j.sid, tally.truth, tally.signals, repeats).accuracy;
  }
  std::string gap;
  for (const auto& s : tally.gaps) gap += (gap.empty() ? "" : " + ") + s;
  row.cells["Gap"].text = gap;
  return row;
}

ComposeTable edits_section(const ComposeEvalOptions& o, Generation& g, Generation* infill, Judges& j,
                           const DomainItems& speech, const std::function<void(const std::string&)>& progress) {
  std::vector<EditItem> all;
  for (const auto& w : speech.wholes) {
    const auto f = static_cast<int64_t>(std::lround(o.edit_seconds * w.motion.fps));
    if (w.motion.num_frames() < f || !audio_covers(w.condition, o.edit_seconds)) continue;
    all.push_back({slice(w.motion, 0, f), crop_condition(w.condition, w.motion.fps, 0, f), w.name});
  }
  if (all.size() < 2)
    throw UserError(fmt::format("compose.edit_seconds = {}: the {} split has {} speech clips that long (with their "
                                "audio); expected at least 2",
                                o.edit_seconds, o.split, all.size()));
  const size_t n = std::min<size_t>(static_cast<size_t>(o.max_items), all.size());
  ComposeTable t;
  t.key = "edits";
  t.items = static_cast<int64_t>(n);
  t.repeats = o.repeats;
  t.title =
      fmt::format("Compose, edits of the user's motion ({} test speech clips, their first {} s)", n, o.edit_seconds);
  t.columns = {{"Kept max abs err", false, false},
               {"Seam jerk (m/s³)", false, true},
               {"GT seam jerk (m/s³)", false, true},
               {"FID", false, true},
               {"GT FID", false, true},
               {"ID-Acc", true, true},
               {"GT ID-Acc", true, true},
               {"Gap", false, false}};
  t.chance["ID-Acc"] = t.chance["GT ID-Acc"] = 1.0 / static_cast<double>(j.sid->centres().size(0));
  const Skeleton tok_skeleton = [&] {
    for (const auto& [part, domain] : g.model.tokenizers->keys())
      if (domain == "speech") return g.model.tokenizers->at(part, domain).skeleton();
    throw UserError("compose.path: the generator has no speech tokenizer");
  }();
  const double half_seconds = o.edit_seconds / 2;
  const std::vector<generator::KeepSpan> ends = {{0, o.gap_begin}, {o.gap_end, o.edit_seconds}};
  std::vector<EditMode> modes;
  const auto add = [&](std::string name, std::vector<std::string> parts, std::vector<generator::KeepSpan> spans,
                       std::string infill_mode, Generation* gen, bool other_speaker) {
    EditMode m;
    m.name = std::move(name);
    m.keep_parts = std::move(parts);
    m.keep_spans = std::move(spans);
    m.infill = std::move(infill_mode);
    m.g = gen;
    m.other_speaker = other_speaker;
    std::tie(m.kept_joints, m.kept_root) = tokenizer_joints(gen->model, m.keep_parts, tok_skeleton);
    modes.push_back(std::move(m));
  };
  add(fmt::format("Continuation (keep 0-{} s)", half_seconds), {}, {{0, half_seconds}}, "auto", &g, false);
  add(fmt::format("In-betweening, causal (keep 0-{} s, {}-{} s)", o.gap_begin, o.gap_end, o.edit_seconds), {}, ends,
      "off", &g, false);
  if (infill) {
    add("In-betweening, causal, infill checkpoint", {}, ends, "off", infill, false);
    add("In-betweening, infill checkpoint (suffix memory)", {}, ends, "on", infill, false);
  } else {
    t.notes.push_back("In-betweening with the infill checkpoint: skipped, compose.infill_path is empty.");
  }
  add("Keep torso, hands under another speaker", {"torso"}, {}, "auto", &g, true);

  // (d)'s signal: the next clip (cyclically, over every long clip) of another speaker.
  std::vector<int64_t> other(n, -1);
  for (size_t i = 0; i < n; ++i)
    for (size_t d = 1; d < all.size() && other[i] < 0; ++d) {
      const size_t k = (i + d) % all.size();
      if (all[k].condition.speaker != all[i].condition.speaker) other[i] = static_cast<int64_t>(k);
    }
  std::vector<MotionClip> inputs;  // on the tokenizers' skeleton
  for (size_t i = 0; i < n; ++i) inputs.push_back(performed_on(all[i].motion, tok_skeleton));

  for (const auto& mode : modes) {
    const auto t0 = Clock::now();
    if (mode.other_speaker && std::count(other.begin(), other.end(), -1) > 0) {
      t.notes.push_back(mode.name + ": skipped, the split's long clips have one speaker.");
      continue;
    }
    EditTally tally;
    for (size_t i = 0; i < n; ++i) {
      const EditItem& source = mode.other_speaker ? all[static_cast<size_t>(other[i])] : all[i];
      const generator::Signal signal{"speech", source.condition, source.name};
      const auto r = generator::edit_motion(mode.g->model, inputs[i], signal, mode.keep_parts, mode.keep_spans,
                                            compose_options(o, *mode.g, item_seed(o, i), mode.infill));
      tally_edit(tally, mode, all[i], source, inputs[i], r, o.seam_frames);
    }
    t.rows.push_back(edit_row(mode, tally, j, o.repeats));
    t.rows.back().seconds = since(t0);
    if (tally.mismatched > 0)
      t.notes.push_back(fmt::format("{}: on {} of {} clips ComposeResult::generated is not the complement of the kept "
                                    "spans (kept parts: every frame).",
                                    mode.name, tally.mismatched, n));
    if (progress) progress(fmt::format("edits: {}: {} clips in {:.1f} s", mode.name, n, t.rows.back().seconds));
  }
  t.notes.insert(
      t.notes.begin(),
      {"The input: the clip retargeted onto the tokenizers' skeleton (compose's input); Kept max abs err: the largest "
       "absolute difference of the output from it over the kept joints' axis-angle rotations and the root "
       "translation, on every kept frame (kept spans: every joint; kept torso: its joints and the root, every "
       "frame). 0 means exact.",
       fmt::format("Seam jerk: mean_j |third difference of joint positions| (m/s³, forward kinematics on the clip's "
                   "own body) over the third differences within {} frames of each boundary between kept and "
                   "generated frames, averaged over the clip's seams; GT: the input at the same frames. Keep torso "
                   "has no seam in time.",
                   o.seam_frames),
       "FID (motion AE) and ID-Acc (speaker-ID model, against the driving speech's speaker: for keep torso the "
       "other speaker, whose speech drove the hands) of the generated frame ranges (ComposeResult::generated), "
       "against the input's same frames (GT FID: two random 80% shares of the input's frames; GT ID-Acc: the "
       "input's frames against the same speaker). Keep torso's range is the whole clip, its kept torso included.",
       "Gap: ComposeResult::infill of the rows' generations (suffix memory | causal; - without a gap that has "
       "kept motion after it)."});
  return t;
}

// ----- printing

std::string cell_text(const ComposeColumn& c, const ComposeCell& cell) {
  if (!cell.text.empty()) return cell.text;
  if (!c.interval)
    return c.percent ? fmt::format("{:.2f}", cell.value.mean * 100) : fmt::format("{:.4g}", cell.value.mean);
  return metrics::format_ci(cell.value, c.percent ? 2 : 3, c.percent ? 100 : 1);
}

}  // namespace

ComposeEvalResult evaluate_compose(const ComposeEvalOptions& o,
                                   const std::function<void(const std::string&)>& progress) {
  check(o);
  const auto t0 = Clock::now();
  torch::NoGradGuard no_grad;
  const auto has = [&](const char* s) {
    return std::find(o.sections.begin(), o.sections.end(), s) != o.sections.end();
  };
  const bool need_music = has("parts") || has("timeline");
  ComposeEvalResult result;
  const bool fallback = o.evaluators.fallback == "latest";
  Judges j;
  j.sid = evaluators::Evaluator::load(o.evaluators.speaker_id, fallback);
  result.sources["speaker_id"] = j.sid->source();
  if (need_music) {
    j.mdsc = evaluators::Evaluator::load(o.evaluators.mdsc, fallback);
    result.sources["mdsc"] = j.mdsc->source();
  }
  if (has("parts") || has("edits")) {
    j.ae = evaluators::Evaluator::load(o.evaluators.motion_ae, fallback);
    result.sources["motion_ae"] = j.ae->source();
  }
  auto g = load_generation(o.path, o.sample, "compose.sample");
  result.sources["generator"] = g->loaded->checkpoint;
  std::unique_ptr<Generation> infill;
  if (has("edits") && !o.infill_path.empty()) {
    infill = load_generation(o.infill_path, o.sample, "compose.sample");
    result.sources["infill generator"] = infill->loaded->checkpoint;
  }
  const DomainItems speech = load_domain(o, "speech");
  const DomainItems music = need_music ? load_domain(o, "music") : DomainItems{};
  if (progress)
    progress(fmt::format("loaded {} speech and {} music segments of {} s in {:.1f} s", speech.segments.size(),
                         music.segments.size(), o.segment_seconds, since(t0)));
  for (const auto& s : o.sections) {
    if (s == "parts") result.tables.push_back(parts_section(o, *g, j, music, speech, progress));
    if (s == "timeline")
      for (auto& t : timeline_section(o, *g, j, music, speech, progress)) result.tables.push_back(std::move(t));
    if (s == "edits") result.tables.push_back(edits_section(o, *g, infill.get(), j, speech, progress));
  }
  result.seconds = since(t0);
  result.markdown = compose_markdown(result);
  result.csv = compose_csv(result);
  result.json = compose_json(result);
  return result;
}

std::string compose_markdown(const ComposeEvalResult& r) {
  std::ostringstream s;
  for (const auto& t : r.tables) {
    s << "### " << t.title << ", mean ± 1.96 sd / sqrt(" << t.repeats << ")\n\n| Method |";
    for (const auto& c : t.columns) s << " " << c.name << (c.percent ? " (%)" : "") << " |";
    s << "\n|---|";
    for (size_t i = 0; i < t.columns.size(); ++i) s << "---|";
    s << "\n";
    for (const auto& row : t.rows) {
      s << "| " << row.name << " |";
      for (const auto& c : t.columns) {
        const auto it = row.cells.find(c.name);
        s << " " << (it == row.cells.end() ? std::string("-") : cell_text(c, it->second)) << " |";
      }
      s << "\n";
    }
    if (!t.chance.empty()) {
      s << "| chance |";
      for (const auto& c : t.columns) {
        const auto it = t.chance.find(c.name);
        s << " " << (it == t.chance.end() ? std::string("-") : fmt::format("{:.2f}", it->second * 100)) << " |";
      }
      s << "\n";
    }
    if (!t.notes.empty()) s << "\n";
    for (const auto& n : t.notes) s << "- " << n << "\n";
    s << "\n";
  }
  std::string list;
  for (const auto& [role, where] : r.sources) list += (list.empty() ? "" : "; ") + role + " " + where;
  s << "Models: " << list << "\n\n";
  s << fmt::format("Wall time: {:.1f} s ({} threads)\n", r.seconds, at::get_num_threads());
  return s.str();
}

std::string compose_csv(const ComposeEvalResult& r) {
  std::ostringstream s;
  s << "section,method,metric,mean,ci95,text\n";
  for (const auto& t : r.tables)
    for (const auto& row : t.rows)
      for (const auto& c : t.columns) {
        const auto it = row.cells.find(c.name);
        if (it == row.cells.end()) continue;
        s << t.key << ",\"" << row.name << "\",\"" << c.name << "\",";
        if (it->second.text.empty()) s << fmt::format("{:.6g},{:.6g},", it->second.value.mean, it->second.value.ci95);
        else s << ",,\"" << it->second.text << "\"";
        s << "\n";
      }
  return s.str();
}

Json compose_json(const ComposeEvalResult& r) {
  Json j;
  j["sources"] = r.sources;
  j["seconds"] = r.seconds;
  j["tables"] = Json::array();
  for (const auto& t : r.tables) {
    Json table;
    table["key"] = t.key;
    table["title"] = t.title;
    table["items"] = t.items;
    table["repeats"] = t.repeats;
    table["chance"] = t.chance;
    table["notes"] = t.notes;
    table["columns"] = Json::array();
    for (const auto& c : t.columns) table["columns"].push_back(c.name);
    table["rows"] = Json::array();
    for (const auto& row : t.rows) {
      Json rj;
      rj["name"] = row.name;
      rj["seconds"] = row.seconds;
      rj["cells"] = Json::object();
      for (const auto& [k, v] : row.cells) {
        if (!v.text.empty()) rj["cells"][k] = {{"text", v.text}};
        else rj["cells"][k] = {{"mean", v.value.mean}, {"ci95", v.value.ci95}, {"values", v.value.values}};
      }
      table["rows"].push_back(rj);
    }
    j["tables"].push_back(table);
  }
  return j;
}

}  // namespace ude2::eval
