#include "eval/tables.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <map>
#include <numeric>
#include <optional>
#include <random>
#include <set>
#include <sstream>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "data/humanml3d.h"
#include "data/split.h"
#include "evaluators/emage.h"
#include "evaluators/evaluators.h"
#include "evaluators/t2m_matching.h"
#include "io/audio.h"
#include "metrics/dance_features.h"
#include "motion/rotations.h"
#include "render/video.h"

namespace ude2::eval {

uint64_t mix(uint64_t a, uint64_t b) {
  uint64_t x = a * 0x9E3779B97F4A7C15ull ^ (b + 0x7F4A7C159E3779B9ull + (a << 6) + (a >> 2));
  x ^= x >> 31;
  x *= 0xBF58476D1CE4E5B9ull;
  return x ^ (x >> 29);
}

// A random `fraction` of 0..n-1 (at least `minimum`, at most n), sorted.
torch::Tensor subset(int64_t n, double fraction, int64_t minimum, uint64_t seed) {
  std::vector<int64_t> idx(static_cast<size_t>(n));
  std::iota(idx.begin(), idx.end(), 0);
  std::mt19937_64 rng(seed);
  std::shuffle(idx.begin(), idx.end(), rng);
  const int64_t k = std::min(n, std::max(minimum, static_cast<int64_t>(std::floor(fraction * n))));
  idx.resize(static_cast<size_t>(k));
  std::sort(idx.begin(), idx.end());
  return torch::tensor(idx, torch::kLong);
}

std::vector<int64_t> music_beat_frames(const Condition& c, double fps, int64_t frames) {
  std::vector<int64_t> beats;
  for (double t : io::track_beats(c.waveform, io::kAudioRate).beat_times) {
    const auto f = static_cast<int64_t>(std::lround(t * fps));
    if (f >= 0 && f < frames) beats.push_back(f);
  }
  return beats;
}

namespace {

// A permutation with no fixed point (n >= 2): a random cycle through all items.
std::vector<int64_t> derangement(int64_t n, uint64_t seed) {
  std::vector<int64_t> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::mt19937_64 rng(seed);
  std::shuffle(order.begin(), order.end(), rng);
  std::vector<int64_t> perm(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) perm[order[i]] = order[(i + 1) % n];
  return perm;
}

evaluators::Evaluator& need(const std::unique_ptr<evaluators::Evaluator>& e, const char* what) {
  if (!e) throw UserError(std::string("eval.evaluators.") + what + ": missing; this table needs it");
  return *e;
}

}  // namespace

void check(const EvalTableOptions& o, const std::string& where) {
  if (o.datasets.empty()) throw UserError(where + ".datasets: empty; expected at least one dataset");
  if (!o.t2m_evaluator.empty() && o.domain != "text")
    throw UserError(where + ".t2m_evaluator: set for the " + o.domain + " table; the t2m evaluator scores text");
  if (!o.emage_evaluator.empty() && o.domain != "speech")
    throw UserError(where + ".emage_evaluator: set for the " + o.domain + " table; EMAGE's protocol scores speech");
  if (o.bailando_metrics && o.domain != "music")
    throw UserError(where + ".bailando_metrics: true for the " + o.domain +
                    " table; Bailando's FID_k and FID_g are AIST++'s (the music table)");
  if (o.rows.empty())
    throw UserError(where +
                    ".rows: empty; expected at least one row (e.g. {\"name\": \"GT\", \"source\": \"ground_truth\"})");
  std::set<std::string> names;
  for (size_t i = 0; i < o.rows.size(); ++i) {
    const auto& r = o.rows[i];
    const std::string key = where + ".rows[" + std::to_string(i) + "]";
    if (r.name.empty()) throw UserError(key + ".name: empty; expected the row's label");
    if (!names.insert(r.name).second) throw UserError(key + ".name = \"" + r.name + "\": used by an earlier row");
    if ((r.source == "tokenizer" || r.source == "generator") && r.path.empty())
      throw UserError(key + ".path: missing; a " + r.source + " row needs the run or checkpoint it reads");
  }
  if (o.evaluators.motion_ae.empty())
    throw UserError(where + ".evaluators.motion_ae: missing; expected the motion autoencoder run (FID and Diversity)");
  if (o.domain == "text" && o.evaluators.text_motion.empty())
    throw UserError(where + ".evaluators.text_motion: missing; the text table needs the text-motion alignment model");
  if (o.domain == "music" && o.evaluators.mdsc.empty())
    throw UserError(where + ".evaluators.mdsc: missing; the music table needs the MDSC model");
  if (o.domain == "speech" && o.evaluators.speaker_id.empty())
    throw UserError(where + ".evaluators.speaker_id: missing; the speech table needs the speaker-ID model");
  if (!o.probes.empty() && o.domain != "text")
    throw UserError(where + ".probes: only the text table has prompts to probe");
}

std::vector<EvalItem> load_eval_items(const EvalTableOptions& o, std::vector<EvalItem>* wholes) {
  const Domain domain = parse_domain(o.domain, "eval.domain");
  std::vector<EvalItem> items;
  SplitQuery q;
  q.datasets = o.datasets;
  q.where = "eval.datasets";
  q.split = o.split;
  q.domains = {domain};
  q.workers = o.load_workers;
  using Loaded = std::pair<Sample, int64_t>;  // the clip and the index of its dataset
  std::vector<Loaded> loaded = load_split<Loaded>(q, [](Sample&& s, const SampleRef& ref) {
    return Loaded{std::move(s), ref.source};
  });
  for (auto& [s, source] : loaded) {
    const std::string where = "eval.datasets[" + std::to_string(source) + "]";
    if (s.clip.num_frames() == 0)
      throw UserError(where + ": clip " + s.name + " has no rotations (the tables need motion clips)");
    if (domain == Domain::text || o.segment_seconds <= 0) {
      items.push_back({s.name, std::move(s.clip), std::move(s.condition)});
      continue;
    }
    if (!s.condition.waveform.defined())
      throw UserError(where + ": clip " + s.name + " has no waveform (set load_audio true)");
    const double fps = s.clip.fps;
    const auto seg = static_cast<int64_t>(std::lround(o.segment_seconds * fps));
    const int64_t whole = wholes ? static_cast<int64_t>(wholes->size()) : -1;
    if (wholes) wholes->push_back({s.name, s.clip, s.condition});
    const int64_t frames = s.clip.num_frames();
    const int64_t samples_n = s.condition.waveform.size(0);
    for (int64_t k = 0, begin = 0; begin < frames; ++k, begin += seg) {
      const int64_t end = std::min(frames, begin + seg);
      if (2 * (end - begin) < seg) break;
      const int64_t a0 = std::min(samples_n, static_cast<int64_t>(std::lround(begin / fps * io::kAudioRate)));
      const int64_t a1 = std::min(samples_n, static_cast<int64_t>(std::lround(end / fps * io::kAudioRate)));
      if (a1 - a0 < io::kAudioRate / 2) break;  // the audio ends before the motion
      items.push_back({fmt::format("{}@{}", s.name, k), slice(s.clip, begin, end),
                       crop_condition(s.condition, fps, begin, end), whole, begin});
    }
  }
  if (o.max_items > 0 && static_cast<int64_t>(items.size()) > o.max_items)
    items.resize(static_cast<size_t>(o.max_items));
  if (items.size() < 2)
    throw UserError("eval: the " + o.split + " split has " + std::to_string(items.size()) + " " + o.domain +
                    " items; expected at least 2");
  return items;
}

MotionSource full_then_crop(MotionSource whole_source, const std::vector<EvalItem>& items,
                            const std::vector<EvalItem>& wholes) {
  return [whole_source, &items, &wholes](const std::vector<const Condition*>& cs,
                                         const std::vector<const MotionClip*>& rs, uint64_t seed) {
    (void)rs;
    std::map<int64_t, size_t> slot;  // whole index -> position in the batch of whole clips
    std::vector<const Condition*> whole_cs;
    std::vector<const MotionClip*> whole_rs;
    for (size_t i = 0; i < cs.size(); ++i) {
      const int64_t w = items[i].whole;
      if (w < 0 || slot.count(w)) continue;
      slot[w] = whole_cs.size();
      whole_cs.push_back(&wholes[static_cast<size_t>(w)].condition);
      whole_rs.push_back(&wholes[static_cast<size_t>(w)].motion);
    }
    const auto made = whole_cs.empty() ? std::vector<MotionClip>() : whole_source(whole_cs, whole_rs, seed);
    std::vector<MotionClip> out;
    for (size_t i = 0; i < cs.size(); ++i) {
      const auto& it = items[i];
      if (it.whole < 0) {
        out.push_back(whole_source({cs[i]}, {&it.motion}, seed).at(0));
        continue;
      }
      const MotionClip& m = made.at(slot.at(it.whole));
      const int64_t t = m.num_frames();
      const int64_t b = std::min(it.begin, t - 1), e = std::min(t, b + it.motion.num_frames());
      out.push_back(slice(m, b, e));
    }
    return out;
  };
}

double forward_displacement(const MotionClip& clip) {
  const int64_t t = clip.num_frames();
  if (t < 2) return 0.0;
  const auto r0 = axis_angle_to_matrix(clip.rotations[0][0].to(torch::kDouble));  // [3, 3]
  auto facing = r0.index({torch::indexing::Slice(), 2}).clone();                  // R * +z
  facing[1] = 0;
  const double norm = facing.norm().item<double>();
  if (norm < 1e-8) return 0.0;
  const auto delta = (clip.root_translation[t - 1] - clip.root_translation[0]).to(torch::kDouble);
  return (delta * facing).sum().item<double>() / norm;
}

namespace {

// ----- phase 1: the set every row is scored against

// The items, the evaluators, and what the ground truth gives once: its clips, the conditions' embeddings, their
// class labels and cluster centres (music, speech) and the music beats.
struct TableSet {
  Domain domain = Domain::text;
  std::vector<EvalItem> items;
  std::vector<EvalItem> wholes;  // full_then_crop: the whole clips the items were cut from
  bool crop = false;             // full_then_crop applies (music / speech segments)
  int64_t n = 0;
  std::unique_ptr<evaluators::Evaluator> ae, dm;  // the motion AE and the domain's model
  std::vector<MotionClip> gt;
  std::vector<const Condition*> conditions;
  std::vector<const MotionClip*> reference;
  torch::Tensor gt_ae, cond_emb, labels, centres;
  std::vector<std::vector<int64_t>> beats;            // music: per item, frame indices
  torch::Tensor gt_kinetic, gt_manual;                // music with bailando_metrics: [N, 72], [N, 32]
  std::unique_ptr<evaluators::T2mEvaluator> t2m;      // text with t2m_evaluator
  torch::Tensor gt_t2m, cond_t2m;                     // its motion and caption embeddings of the items
  std::unique_ptr<evaluators::EmageEvaluator> emage;  // speech with emage_evaluator
  torch::Tensor gt_emage;                             // its latents of the items
};

std::vector<std::vector<int64_t>> item_beats(const TableSet& t) {
  std::vector<std::vector<int64_t>> beats;
  std::map<int64_t, std::vector<int64_t>> whole_beats;  // full_then_crop: beats of the whole piece, once each
  for (const auto& it : t.items) {
    if (!t.crop || it.whole < 0) {
      beats.push_back(music_beat_frames(it.condition, it.motion.fps, it.motion.num_frames()));
      continue;
    }
    if (!whole_beats.count(it.whole)) {
      const auto& w = t.wholes[static_cast<size_t>(it.whole)];
      whole_beats[it.whole] = music_beat_frames(w.condition, w.motion.fps, w.motion.num_frames());
    }
    std::vector<int64_t> b;
    for (const int64_t f : whole_beats[it.whole])
      if (f >= it.begin && f < it.begin + it.motion.num_frames()) b.push_back(f - it.begin);
    beats.push_back(std::move(b));
  }
  return beats;
}

// Bailando's kinetic [N, 72] and geometric [N, 32] features of a motion set.
std::pair<torch::Tensor, torch::Tensor> bailando_features(const std::vector<MotionClip>& clips) {
  std::vector<torch::Tensor> k, g;
  for (const auto& c : clips) {
    const auto p = metrics::bailando_positions(smpl_joint_positions(c, 24, 60.0, "eval.bailando_metrics"));
    k.push_back(metrics::bailando_kinetic_features(p));
    g.push_back(metrics::bailando_manual_features(p));
  }
  return {torch::stack(k), torch::stack(g)};
}

std::unique_ptr<TableSet> load_table_set(const EvalTableOptions& o) {
  auto t = std::make_unique<TableSet>();
  t->domain = parse_domain(o.domain, "eval.domain");
  const Domain d = t->domain;
  // full_then_crop: tokenizer and generator rows make each whole clip, and the segments are cropped from it.
  t->crop = o.protocol == "full_then_crop" && d != Domain::text && o.segment_seconds > 0;
  t->items = load_eval_items(o, t->crop ? &t->wholes : nullptr);
  t->n = static_cast<int64_t>(t->items.size());
  if (d == Domain::text && t->n < o.batch)
    throw UserError(fmt::format("eval.batch = {}: the text table has only {} items (R-precision needs a whole batch)",
                                o.batch, t->n));
  const bool fallback = o.evaluators.fallback == "latest";
  t->ae = evaluators::Evaluator::load(o.evaluators.motion_ae, fallback);
  if (d == Domain::text) t->dm = evaluators::Evaluator::load(o.evaluators.text_motion, fallback);
  if (d == Domain::music) t->dm = evaluators::Evaluator::load(o.evaluators.mdsc, fallback);
  if (d == Domain::speech) t->dm = evaluators::Evaluator::load(o.evaluators.speaker_id, fallback);
  evaluators::Evaluator& dm = need(t->dm, d == Domain::text    ? "text_motion"
                                          : d == Domain::music ? "mdsc"
                                                               : "speaker_id");
  for (const auto& it : t->items) {
    t->gt.push_back(it.motion);
    t->conditions.push_back(&it.condition);
  }
  for (const auto& c : t->gt) t->reference.push_back(&c);
  t->gt_ae = t->ae->embed_motion(t->gt);
  t->cond_emb = dm.embed_condition(t->conditions);  // text / music / speech per item
  if (d != Domain::text) {
    std::vector<int64_t> l;
    for (const auto* c : t->conditions) l.push_back(dm.class_of(*c));
    t->labels = torch::tensor(l, torch::kLong);
    if ((t->labels < 0).any().item<bool>())
      throw UserError("eval: a condition's class is unknown to the " + dm.kind() + " model");
    t->centres = dm.centres();
  }
  if (d == Domain::music) t->beats = item_beats(*t);
  if (!o.t2m_evaluator.empty()) {
    t->t2m = std::make_unique<evaluators::T2mEvaluator>(evaluators::T2mEvaluator::load(o.t2m_evaluator));
    t->gt_t2m = t->t2m->embed_clips(t->gt);
    t->cond_t2m = t->t2m->embed_captions(t->conditions);
  }
  if (!o.emage_evaluator.empty()) {
    t->emage = std::make_unique<evaluators::EmageEvaluator>(evaluators::EmageEvaluator::load(o.emage_evaluator));
    t->gt_emage = t->emage->latents(t->gt);
  }
  if (o.bailando_metrics) {
    std::tie(t->gt_kinetic, t->gt_manual) = bailando_features(t->gt);
    const int64_t k = metrics::constant_columns(t->gt_kinetic), g = metrics::constant_columns(t->gt_manual);
    if (k + g > 0)
      log::warn("eval",
                "eval.bailando_metrics: {} kinetic and {} geometric features do not vary over the {} ground-"
                "truth items; Bailando's normalisation divides them by 1e-10, and FID_k / FID_g grow with them",
                k, g, t->n);
  }
  return t;
}

// ----- phase 2: a row's motion

struct RowMotion {
  std::vector<std::vector<MotionClip>> sets;  // one per sample repeat (the ground truth: one)
  std::vector<int64_t> pair;                  // the condition each motion is paired with
  MotionSource source;                        // made rows: makes more (MultiModality, probes)
  std::shared_ptr<DecodeLog> decode;          // generator rows: the decode paths their generations ran
};

RowMotion make_row_motion(const EvalTableOptions& o, const TableSet& t, const EvalRowOptions& row,
                          const SourceFactory& factory) {
  RowMotion m;
  m.pair.resize(static_cast<size_t>(t.n));
  std::iota(m.pair.begin(), m.pair.end(), 0);
  if (row.source == "ground_truth") {
    m.sets.push_back(t.gt);
    return m;
  }
  if (row.source == "shuffled") {
    m.sets.push_back(t.gt);
    m.pair = derangement(t.n, mix(row.seed, 77));
    return m;
  }
  RowSource made = factory(row, o.domain);
  auto produce = std::move(made.produce);
  m.decode = std::move(made.decode);
  const bool reference_skeleton = o.reference_skeleton;
  m.source = [produce, reference_skeleton](const std::vector<const Condition*>& cs,
                                           const std::vector<const MotionClip*>& rs, uint64_t seed) {
    auto clips = produce(cs, rs, seed);
    if (!reference_skeleton) return clips;
    try {
      for (size_t i = 0; i < clips.size() && i < rs.size(); ++i)
        if (rs[i]) clips[i] = retarget(clips[i], rs[i]->skeleton);
    } catch (const UserError& e) {
      throw UserError(std::string("eval.reference_skeleton: ") + e.what() + " (or set it false)");
    }
    return clips;
  };
  if (t.crop) m.source = full_then_crop(m.source, t.items, t.wholes);
  const int64_t s_count = row.source == "generator" ? o.sample_repeats : 1;
  for (int64_t s = 0; s < s_count; ++s) {
    auto clips = m.source(t.conditions, t.reference, static_cast<uint64_t>(row.seed + s));
    if (static_cast<int64_t>(clips.size()) != t.n)
      throw std::logic_error(fmt::format("eval row {}: source gave {} clips for {} conditions", row.name, clips.size(),
                                         t.n));
    m.sets.push_back(std::move(clips));
  }
  return m;
}

// ----- phase 3: scoring, one column table per domain

// One motion set in the evaluators' spaces.
struct SetEmb {
  torch::Tensor ae, dm;
  std::vector<torch::Tensor> joints;             // music: FK joints per clip (BAS)
  torch::Tensor kinetic, manual;                 // music with bailando_metrics
  torch::Tensor t2m;                             // text with t2m_evaluator
  std::optional<evaluators::EmageScores> emage;  // speech with emage_evaluator: FGD, BC, L1div of the set
};

// What one repeat of one row hands the columns: the set of this repeat, its random subsets and seed, and the
// conditions (embeddings, labels, beats) paired with its motions.
struct Repeat {
  const EvalTableOptions& o;
  const TableSet& t;
  const SetEmb& e;
  const std::vector<int64_t>& pair;
  const torch::Tensor& paired_cond;
  const torch::Tensor& mm;      // [C, G, D] MultiModality embeddings (undefined: not a generator row)
  const torch::Tensor& mm_t2m;  // the same in the t2m evaluator's space (undefined without it)
  uint64_t seed = 0;
  torch::Tensor sub, fid_a, fid_b;  // random 80% of the items; FID's fractions of the two sets
  torch::Tensor z, y;               // music / speech: the domain model's motion embeddings and paired labels on `sub`
  mutable std::optional<metrics::RPrecision> rp;  // text: computed once per repeat, read by six columns
  const metrics::RPrecision& r_precision() const {
    if (!rp) rp = metrics::r_precision(paired_cond, e.dm, o.batch, seed);
    return *rp;
  }
  mutable std::optional<metrics::RPrecision> rp_t2m;  // t2m_evaluator: the same in its space
  const metrics::RPrecision& r_precision_t2m() const {
    if (!rp_t2m) rp_t2m = metrics::r_precision(t.cond_t2m.index_select(0, pair_index()), e.t2m, o.batch, seed);
    return *rp_t2m;
  }
  torch::Tensor pair_index() const { return torch::tensor(pair, torch::kLong); }
  mutable std::optional<metrics::DanceQuality> dance;  // bailando_metrics: once per repeat, read by four columns
  const metrics::DanceQuality& bailando() const {
    if (!dance) dance = metrics::bailando_quality(t.gt_kinetic, t.gt_manual, e.kinetic, e.manual);
    return *dance;
  }
};

// A column of a table: its name, whether it prints as a percentage, its chance level where one exists, and its
// value on one repeat (none: no value this repeat). Adding a metric to a table is one entry here.
struct Column {
  std::string name;
  bool percent = false;
  std::function<std::optional<double>(const EvalTableOptions&, const TableSet&)> chance;
  std::function<std::optional<double>(const Repeat&)> value;
};

Column fid_column() {
  return {"FID", false, {}, [](const Repeat& r) -> std::optional<double> {
            return metrics::fid(r.e.ae.index_select(0, r.fid_a), r.t.gt_ae.index_select(0, r.fid_b));
          }};
}
Column diversity_column() {
  return {"Diversity", false, {}, [](const Repeat& r) -> std::optional<double> {
            return metrics::diversity(r.e.ae, std::min(r.o.diversity_pairs, r.t.n), r.seed);
          }};
}
Column mmodality_column() {
  return {"MModality", false, {}, [](const Repeat& r) -> std::optional<double> {
            if (!r.mm.defined()) return std::nullopt;
            return metrics::multimodality(r.mm, std::min(r.o.mm_pairs, r.o.mm_samples), r.seed);
          }};
}
Column i2i_column() {
  return {
      "I2I", false, {}, [](const Repeat& r) -> std::optional<double> { return metrics::i2i(r.z, r.y, r.t.centres); }};
}
Column class_accuracy_column(const std::string& name) {
  return {
      name, true,
      [](const EvalTableOptions&, const TableSet& t) -> std::optional<double> {
        return 1.0 / static_cast<double>(t.centres.size(0));
      },
      [](const Repeat& r) -> std::optional<double> { return metrics::nearest_centre_accuracy(r.z, r.t.centres, r.y); }};
}

const std::vector<Column>& columns_of(Domain domain) {
  static const std::vector<Column> text = [] {
    std::vector<Column> c;
    for (int k = 1; k <= 5; ++k)
      c.push_back({fmt::format("R-Top{}", k), true,
                   [k](const EvalTableOptions& o, const TableSet&) -> std::optional<double> {
                     return std::min(1.0, static_cast<double>(k) / static_cast<double>(o.batch));
                   },
                   [k](const Repeat& r) -> std::optional<double> { return r.r_precision().top[k - 1]; }});
    c.push_back(fid_column());
    c.push_back({"MM-Dist", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return r.r_precision().matching_score;
                 }});
    c.push_back(diversity_column());
    c.push_back(mmodality_column());
    return c;
  }();
  static const std::vector<Column> music = [] {
    std::vector<Column> c;
    c.push_back(class_accuracy_column("MDSC-Acc"));
    c.push_back({"Top1-Retr", true,
                 [](const EvalTableOptions&, const TableSet& t) -> std::optional<double> {
                   return 1.0 / std::floor(0.8 * static_cast<double>(t.n));
                 },
                 [](const Repeat& r) -> std::optional<double> {
                   return metrics::retrieval_top1(r.paired_cond.index_select(0, r.sub), r.z);
                 }});
    c.push_back(i2i_column());
    c.push_back({"Simi", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return metrics::mean_pair_cosine(r.paired_cond.index_select(0, r.sub), r.z);
                 }});
    c.push_back(fid_column());
    c.push_back(diversity_column());
    c.push_back({"BAS", false, {}, [](const Repeat& r) -> std::optional<double> {
                   std::vector<torch::Tensor> js;
                   std::vector<std::vector<int64_t>> bs;
                   const auto sub_v = r.sub.accessor<int64_t, 1>();
                   for (int64_t i = 0; i < r.sub.size(0); ++i) {
                     const auto& b = r.t.beats[static_cast<size_t>(r.pair[sub_v[i]])];
                     if (b.empty()) continue;
                     js.push_back(r.e.joints[sub_v[i]]);
                     bs.push_back(b);
                   }
                   if (bs.empty()) return std::nullopt;
                   return metrics::bas_mean(js, bs);
                 }});
    c.push_back(mmodality_column());
    return c;
  }();
  static const std::vector<Column> speech = [] {
    return std::vector<Column>{class_accuracy_column("ID-Acc"), i2i_column(), fid_column(), diversity_column(),
                               mmodality_column()};
  }();
  if (domain == Domain::text) return text;
  if (domain == Domain::music) return music;
  return speech;
}

// The domain's columns, then the field's: the t2m evaluator's seven (text, eval.t2m_evaluator), EMAGE's three
// (speech, eval.emage_evaluator) and Bailando's four (music, eval.bailando_metrics).
std::vector<Column> columns_for(const EvalTableOptions& o, Domain domain) {
  auto c = columns_of(domain);
  if (!o.t2m_evaluator.empty()) {
    for (int k = 1; k <= 3; ++k)
      c.push_back({fmt::format("R-Top{} (T2M)", k), true,
                   [k](const EvalTableOptions& opt, const TableSet&) -> std::optional<double> {
                     return std::min(1.0, static_cast<double>(k) / static_cast<double>(opt.batch));
                   },
                   [k](const Repeat& r) -> std::optional<double> { return r.r_precision_t2m().top[k - 1]; }});
    c.push_back({"FID (T2M)", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return metrics::fid(r.e.t2m.index_select(0, r.fid_a), r.t.gt_t2m.index_select(0, r.fid_b));
                 }});
    c.push_back({"MM-Dist (T2M)", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return r.r_precision_t2m().matching_score;
                 }});
    c.push_back({"Diversity (T2M)", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return metrics::diversity(r.e.t2m, std::min(r.o.diversity_pairs, r.t.n), r.seed);
                 }});
    c.push_back({"MModality (T2M)", false, {}, [](const Repeat& r) -> std::optional<double> {
                   if (!r.mm_t2m.defined()) return std::nullopt;
                   return metrics::multimodality(r.mm_t2m, std::min(r.o.mm_pairs, r.o.mm_samples), r.seed);
                 }});
  }
  if (!o.emage_evaluator.empty()) {
    c.push_back({"FGD (EMAGE)", false, {}, [](const Repeat& r) -> std::optional<double> { return r.e.emage->fgd; }});
    c.push_back({"BC (EMAGE)", false, {}, [](const Repeat& r) -> std::optional<double> { return r.e.emage->bc; }});
    c.push_back({"L1div (EMAGE)", false, {}, [](const Repeat& r) -> std::optional<double> {
                   return r.e.emage->l1div;
                 }});
  }
  if (!o.bailando_metrics) return c;
  using Q = metrics::DanceQuality;
  for (const auto& [name, field] : std::vector<std::pair<std::string, double Q::*>>{
           {"FID_k", &Q::fid_k}, {"FID_g", &Q::fid_g}, {"Div_k", &Q::div_k}, {"Div_g", &Q::div_g}}) {
    const auto member = field;
    c.push_back({name, false, {}, [member](const Repeat& r) -> std::optional<double> { return r.bailando().*member; }});
  }
  return c;
}

// Every column's values over the repeats of one row.
std::map<std::string, std::vector<double>> score_row(const EvalTableOptions& o, const TableSet& t, const RowMotion& m,
                                                     const EvalRowOptions& row) {
  const auto pair_t = torch::tensor(m.pair, torch::kLong);
  const torch::Tensor paired_cond = t.cond_emb.index_select(0, pair_t);
  const torch::Tensor paired_labels = t.labels.defined() ? t.labels.index_select(0, pair_t) : torch::Tensor();
  std::vector<SetEmb> emb;
  for (const auto& s : m.sets) {
    SetEmb e{t.ae->embed_motion(s), t.dm->embed_motion(s), {}, {}, {}, {}, {}};
    if (t.t2m) e.t2m = t.t2m->embed_clips(s);
    if (t.emage) {
      std::vector<const Condition*> paired;
      for (const int64_t i : m.pair) paired.push_back(t.conditions[static_cast<size_t>(i)]);
      e.emage = t.emage->score(t.gt_emage, s, paired);
    }
    if (t.domain == Domain::music)
      for (const auto& c : s) e.joints.push_back(joint_positions(c));
    if (o.bailando_metrics) std::tie(e.kinetic, e.manual) = bailando_features(s);
    emb.push_back(std::move(e));
  }
  // MultiModality: mm_samples generations for each of the first mm_conditions conditions.
  torch::Tensor mm, mm_t2m;
  if (row.source == "generator" && o.mm_conditions > 0) {
    const int64_t c = std::min(o.mm_conditions, t.n);
    std::vector<const Condition*> cs(t.conditions.begin(), t.conditions.begin() + c);
    std::vector<const MotionClip*> rs(t.reference.begin(), t.reference.begin() + c);
    std::vector<torch::Tensor> per_sample, per_sample_t2m;
    for (int64_t g = 0; g < o.mm_samples; ++g) {
      const auto clips = m.source(cs, rs, static_cast<uint64_t>(row.seed + 1000 + g));
      per_sample.push_back(t.ae->embed_motion(clips));
      if (t.t2m) per_sample_t2m.push_back(t.t2m->embed_clips(clips));
    }
    mm = torch::stack(per_sample, 1);  // [C, G, D]
    if (t.t2m) mm_t2m = torch::stack(per_sample_t2m, 1);
  }
  std::map<std::string, std::vector<double>> values;
  for (int64_t i = 0; i < o.repeats; ++i) {
    const uint64_t seed = mix(static_cast<uint64_t>(o.repeats), static_cast<uint64_t>(i) + 1);
    Repeat r{
        o,  t, emb[static_cast<size_t>(i) % emb.size()], m.pair, paired_cond, mm, mm_t2m, seed, {}, {}, {}, {}, {}, {},
        {}, {}};
    r.sub = subset(t.n, 0.8, 2, seed);
    r.fid_a = subset(t.n, o.fid_fraction, 2, seed);
    r.fid_b = subset(t.n, o.fid_fraction, 2, mix(seed, 1));
    if (t.domain != Domain::text) {
      r.z = r.e.dm.index_select(0, r.sub);
      r.y = paired_labels.index_select(0, r.sub);
    }
    for (const auto& c : columns_for(o, t.domain))
      if (const auto v = c.value(r)) values[c.name].push_back(*v);
  }
  return values;
}

// ----- phase 4: the direction probes (text)

// Ground truth and tokenizer rows: the mean displacement of this row's motions of the items whose captions contain
// a probe's phrase (the reference direction). Generator rows: of probe_samples samples of the probe's text.
std::map<std::string, double> row_probes(const EvalTableOptions& o, const TableSet& t, const RowMotion& m,
                                         const EvalRowOptions& row) {
  std::map<std::string, double> probes;
  if (o.probes.empty()) return probes;
  if (row.source == "ground_truth" || row.source == "tokenizer") {
    for (const auto& p : o.probes) {
      if (p.match.empty()) continue;
      double sum = 0;
      int64_t count = 0;
      for (int64_t i = 0; i < t.n; ++i) {
        const auto& caps = t.items[static_cast<size_t>(i)].condition.captions;
        if (std::none_of(caps.begin(), caps.end(),
                         [&](const Caption& c) { return c.text.find(p.match) != std::string::npos; }))
          continue;
        sum += forward_displacement(m.sets[0][static_cast<size_t>(i)]);
        ++count;
      }
      if (count > 0) probes[p.text] = sum / static_cast<double>(count);
    }
  }
  if (row.source == "generator") {
    for (const auto& p : o.probes) {
      std::vector<Condition> cs(static_cast<size_t>(o.probe_samples));
      std::vector<const Condition*> ptr;
      for (auto& c : cs) {
        c.domain = Domain::text;
        c.captions = {Caption{p.text, "", 0, 0}};
        ptr.push_back(&c);
      }
      std::vector<const MotionClip*> no_ref(cs.size(), nullptr);
      const auto clips = m.source(ptr, no_ref, static_cast<uint64_t>(row.seed + 500));
      double sum = 0;
      for (const auto& c : clips) sum += forward_displacement(c);
      probes[p.text] = sum / static_cast<double>(clips.size());
    }
  }
  return probes;
}

// Percentages print x100 with 2 decimals, distances with 3.
bool is_percent(const std::string& name) {
  for (const Domain domain : {Domain::text, Domain::music, Domain::speech})
    for (const auto& c : columns_of(domain))
      if (c.name == name) return c.percent;
  return false;
}

}  // namespace

namespace {

// eval.videos items, evenly spaced over the n items.
std::vector<int64_t> video_item_indices(const EvalTableOptions& o, int64_t n) {
  std::vector<int64_t> idx;
  const int64_t count = std::min(o.videos, n);
  for (int64_t k = 0; k < count; ++k) idx.push_back(k * n / count);
  return idx;
}

// A file name from an item's name: letters, digits, '-' and '_' kept, anything else '_'.
std::string file_safe(const std::string& s) {
  std::string out;
  for (char c : s) out += std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' ? c : '_';
  return out.substr(0, 60);
}

// One item's rows side by side (GT first, as the rows are listed), with its audio; returns the path.
std::string write_item_video(const EvalTableOptions& o, const TableSet& t, int64_t item, size_t k,
                             const std::vector<MotionClip>& clips) {
  const Condition& c = *t.conditions[static_cast<size_t>(item)];
  std::string caption = t.items[static_cast<size_t>(item)].name;
  if (!c.captions.empty()) caption = c.captions[0].text;
  std::vector<render::VideoPanel> panels;
  for (size_t r = 0; r < clips.size(); ++r) panels.push_back({clips[r], o.rows[r].name, caption});
  render::VideoOptions vo;
  vo.width = 400;
  vo.height = 300;
  const std::string path = fs::join(o.videos_dir, fmt::format("{}_{:02d}_{}.mp4", o.domain, k,
                                                              file_safe(t.items[static_cast<size_t>(item)].name)));
  if (c.waveform.defined() && c.waveform.numel() > 0) render::write_video(panels, path, c.waveform, io::kAudioRate, vo);
  else render::write_video(panels, path, torch::Tensor(), 0, vo);
  return path;
}

}  // namespace

void DecodeLog::add(const std::set<std::string>& labels) {
  std::lock_guard<std::mutex> lock(mutex_);
  labels_.insert(labels.begin(), labels.end());
}

std::string DecodeLog::joined() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::string out;
  for (const auto& l : labels_) out += (out.empty() ? "" : " + ") + l;
  return out;
}

EvalTable evaluate_table(const EvalTableOptions& o, const SourceFactory& factory,
                         const std::function<void(const std::string&)>& progress) {
  check(o);
  if (o.videos > 0 && o.videos_dir.empty())
    throw UserError("eval.videos = " + std::to_string(o.videos) + ": no folder for the videos (eval.videos_dir)");
  torch::NoGradGuard no_grad;
  const auto t = load_table_set(o);
  EvalTable table;
  table.domain = o.domain;
  table.items = t->n;
  table.evaluators["motion_ae"] = t->ae->source();
  table.evaluators[t->dm->kind()] = t->dm->source();
  if (t->t2m) table.evaluators["t2m"] = t->t2m->describe();
  if (t->emage) table.evaluators["emage"] = t->emage->describe();
  if (o.bailando_metrics)
    table.evaluators["bailando"] = "kinetic and geometric features of SMPL's 24 joints at 60 fps (Bailando's code)";
  for (const auto& c : columns_for(o, t->domain)) {
    table.columns.push_back(c.name);
    if (c.chance)
      if (const auto v = c.chance(o, *t)) table.chance[c.name] = *v;
  }
  const auto video_items = video_item_indices(o, t->n);
  std::vector<std::vector<MotionClip>> video_clips(video_items.size());  // [item][row]
  for (const auto& row : o.rows) {
    const auto t0 = std::chrono::steady_clock::now();
    const RowMotion m = make_row_motion(o, *t, row, factory);
    for (size_t k = 0; k < video_items.size(); ++k) {  // the motion paired with the item's own condition
      const auto at = std::find(m.pair.begin(), m.pair.end(), video_items[k]) - m.pair.begin();
      video_clips[k].push_back(m.sets[0][static_cast<size_t>(at)]);
    }
    EvalRowResult result{row.name, row.source, {}, {}, 0, ""};
    for (const auto& [k, v] : score_row(o, *t, m, row)) result.metrics[k] = metrics::summarize(v);
    result.probes = row_probes(o, *t, m, row);
    if (m.decode) result.decode = m.decode->joined();
    result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (progress)
      progress(fmt::format("{}: {} items x {} repeats in {:.1f} s{}", row.name, t->n, o.repeats, result.seconds,
                           result.decode.empty() ? "" : ", decode " + result.decode));
    table.rows.push_back(std::move(result));
  }
  for (size_t k = 0; k < video_items.size(); ++k) {
    const auto t0 = std::chrono::steady_clock::now();
    table.videos.push_back(write_item_video(o, *t, video_items[k], k, video_clips[k]));
    if (progress)
      progress(fmt::format("video {} in {:.1f} s", table.videos.back(),
                           std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()));
  }
  table.markdown = table_markdown(table);
  table.csv = table_csv(table);
  table.json = table_json(table);
  return table;
}

std::string table_markdown(const EvalTable& t) {
  std::ostringstream s;
  const char* title = t.domain == "text"    ? "Table 1 (text-to-motion)"
                      : t.domain == "music" ? "Table 2 (music-to-dance)"
                                            : "Table 3 (speech-to-gesture)";
  const int64_t repeats = t.rows.empty() || t.rows[0].metrics.empty()
                              ? 0
                              : static_cast<int64_t>(t.rows[0].metrics.begin()->second.values.size());
  bool decoded = false;  // a Decode column when a row generated (the path its token steps ran)
  for (const auto& r : t.rows) decoded = decoded || !r.decode.empty();
  s << "### " << title << ": " << t.items << " items, mean ± 1.96 sd / sqrt(" << repeats << ")\n\n| Method |";
  for (const auto& c : t.columns) s << " " << c << (is_percent(c) ? " (%)" : "") << " |";
  if (decoded) s << " Decode |";
  s << "\n|---|";
  for (size_t i = 0; i < t.columns.size() + (decoded ? 1 : 0); ++i) s << "---|";
  s << "\n";
  for (const auto& r : t.rows) {
    s << "| " << r.name << " |";
    for (const auto& c : t.columns) {
      auto it = r.metrics.find(c);
      if (it == r.metrics.end()) {
        s << " - |";
        continue;
      }
      s << " " << format_ci(it->second, is_percent(c) ? 2 : 3, is_percent(c) ? 100 : 1) << " |";
    }
    if (decoded) s << " " << (r.decode.empty() ? std::string("-") : r.decode) << " |";
    s << "\n";
  }
  if (!t.chance.empty()) {
    s << "| chance |";
    for (const auto& c : t.columns) {
      auto it = t.chance.find(c);
      s << " " << (it == t.chance.end() ? std::string("-") : fmt::format("{:.2f}", it->second * 100)) << " |";
    }
    if (decoded) s << " - |";
    s << "\n";
  }
  if (!t.evaluators.empty()) {
    std::string list;
    for (const auto& [role, where] : t.evaluators) list += (list.empty() ? "" : "; ") + role + " " + where;
    s << "\nEvaluators: " << list << "\n";
  }
  bool probes = false;
  for (const auto& r : t.rows) probes = probes || !r.probes.empty();
  if (probes) {
    s << "\n| Method | prompt | displacement along the first frame's facing (m) |\n|---|---|---|\n";
    for (const auto& r : t.rows)
      for (const auto& [text, d] : r.probes)
        s << "| " << r.name << " | " << text << " | " << fmt::format("{:+.3f}", d) << " |\n";
  }
  return s.str();
}

std::string table_csv(const EvalTable& t) {
  std::ostringstream s;
  s << "method,source,decode";
  for (const auto& c : t.columns) s << "," << c << "," << c << "_ci95";
  s << "\n";
  for (const auto& r : t.rows) {
    s << "\"" << r.name << "\"," << r.source << ",\"" << r.decode << "\"";
    for (const auto& c : t.columns) {
      auto it = r.metrics.find(c);
      if (it == r.metrics.end()) s << ",,";
      else s << "," << fmt::format("{:.6g}", it->second.mean) << "," << fmt::format("{:.6g}", it->second.ci95);
    }
    s << "\n";
  }
  return s.str();
}

Json table_json(const EvalTable& t) {
  Json j;
  j["domain"] = t.domain;
  j["items"] = t.items;
  j["columns"] = t.columns;
  j["chance"] = t.chance;
  j["evaluators"] = t.evaluators;
  j["rows"] = Json::array();
  for (const auto& r : t.rows) {
    Json row;
    row["name"] = r.name;
    row["source"] = r.source;
    row["seconds"] = r.seconds;
    if (!r.decode.empty()) row["decode"] = r.decode;
    for (const auto& [k, v] : r.metrics) row["metrics"][k] = {{"mean", v.mean}, {"ci95", v.ci95}, {"values", v.values}};
    if (!r.probes.empty()) row["probes"] = r.probes;
    j["rows"].push_back(row);
  }
  if (!t.videos.empty()) j["videos"] = t.videos;
  return j;
}

}  // namespace ude2::eval
