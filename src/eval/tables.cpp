#include "eval/tables.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <map>
#include <mutex>
#include <numeric>
#include <random>
#include <set>
#include <sstream>
#include <thread>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "core/log.h"
#include "eval/evaluators.h"
#include "motion/rotations.h"
#include "synth/music.h"

namespace ude2::eval {

namespace {

constexpr int kAudioRate = 16000;  // Condition::waveform

std::vector<std::string> columns_of(const std::string& domain) {
  if (domain == "text") return {"R-Top1", "R-Top2", "R-Top3", "R-Top4", "R-Top5", "FID", "MM-Dist", "Diversity", "MModality"};
  if (domain == "music") return {"MDSC-Acc", "Top1-Retr", "I2I", "Simi", "FID", "Diversity", "BAS", "MModality"};
  return {"ID-Acc", "I2I", "FID", "Diversity", "MModality"};
}

// Percentages print x100 with 2 decimals, distances with 3.
bool is_percent(const std::string& c) { return c.rfind("R-Top", 0) == 0 || c == "MDSC-Acc" || c == "Top1-Retr" || c == "ID-Acc"; }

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

std::vector<int64_t> music_beat_frames(const Condition& c, double fps, int64_t frames) {
  std::vector<int64_t> beats;
  for (double t : synth::detect_beats(c.waveform, kAudioRate)) {
    const auto f = static_cast<int64_t>(std::lround(t * fps));
    if (f >= 0 && f < frames) beats.push_back(f);
  }
  return beats;
}

Evaluator& need(const std::unique_ptr<Evaluator>& e, const char* what) {
  if (!e) throw UserError(std::string("eval.evaluators.") + what + ": missing; this table needs it");
  return *e;
}

}  // namespace

void validate(const EvalTableOptions& o, const std::string& where) {
  if (o.datasets.empty()) throw UserError(where + ".datasets: empty; expected at least one dataset");
  if (o.rows.empty()) throw UserError(where + ".rows: empty; expected at least one row (e.g. {\"name\": \"GT\", \"source\": \"ground_truth\"})");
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
  if (!o.probes.empty() && o.domain != "text") throw UserError(where + ".probes: only the text table has prompts to probe");
}

std::vector<EvalItem> load_eval_items(const EvalTableOptions& o, std::vector<EvalItem>* wholes) {
  const Domain domain = parse_domain(o.domain, "eval.domain");
  std::vector<EvalItem> items;
  for (size_t d = 0; d < o.datasets.size(); ++d) {
    const std::string where = "eval.datasets[" + std::to_string(d) + "]";
    auto ds = open_dataset(o.datasets[d], where);
    std::vector<SampleRef> refs;
    for (const auto& r : ds->split(o.split))
      if (r.domain == domain) refs.push_back(r);
    std::vector<Sample> samples(refs.size());
    std::atomic<size_t> next{0};
    std::mutex error_mutex;
    std::string error;
    auto work = [&] {
      for (size_t i = next++; i < refs.size(); i = next++) {
        try {
          samples[i] = ds->load(refs[i]);
        } catch (const std::exception& e) {
          std::lock_guard<std::mutex> lock(error_mutex);
          if (error.empty()) error = e.what();
        }
      }
    };
    std::vector<std::thread> pool;
    for (int64_t w = 0; w < o.load_workers; ++w) pool.emplace_back(work);
    for (auto& t : pool) t.join();
    if (!error.empty()) throw UserError(error);
    for (auto& s : samples) {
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
        const int64_t a0 = std::min(samples_n, static_cast<int64_t>(std::lround(begin / fps * kAudioRate)));
        const int64_t a1 = std::min(samples_n, static_cast<int64_t>(std::lround(end / fps * kAudioRate)));
        if (a1 - a0 < kAudioRate / 2) break;  // the audio ends before the motion
        EvalItem item{fmt::format("{}@{}", s.name, k), slice(s.clip, begin, end), s.condition, whole, begin};
        item.condition.waveform = s.condition.waveform.slice(0, a0, a1).clone();
        item.condition.audio_path.clear();  // a segment is not the file (caches key on files)
        std::vector<Word> words;
        for (const auto& w : s.condition.words)
          if (w.end * fps > begin && w.start * fps < end)
            words.push_back({w.text, std::max(0.0, w.start - begin / fps), w.end - begin / fps});
        item.condition.words = std::move(words);
        items.push_back(std::move(item));
      }
    }
  }
  if (o.max_items > 0 && static_cast<int64_t>(items.size()) > o.max_items) items.resize(static_cast<size_t>(o.max_items));
  if (items.size() < 2)
    throw UserError("eval: the " + o.split + " split has " + std::to_string(items.size()) + " " + o.domain +
                    " items; expected at least 2");
  return items;
}

MotionSource full_then_crop(MotionSource whole_source, const std::vector<EvalItem>& items,
                         const std::vector<EvalItem>& wholes) {
  return [whole_source, &items, &wholes](const std::vector<const Condition*>& cs, const std::vector<const MotionClip*>& rs,
                                         uint64_t seed) {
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
  auto facing = r0.index({torch::indexing::Slice(), 2}).clone();                 // R * +z
  facing[1] = 0;
  const double norm = facing.norm().item<double>();
  if (norm < 1e-8) return 0.0;
  const auto delta = (clip.root_translation[t - 1] - clip.root_translation[0]).to(torch::kDouble);
  return (delta * facing).sum().item<double>() / norm;
}

EvalTable evaluate_table(const EvalTableOptions& o, const SourceFactory& factory,
                         const std::function<void(const std::string&)>& progress) {
  validate(o);
  torch::NoGradGuard no_grad;
  // full_then_crop: tokenizer and generator rows make each whole clip, and the segments are cropped from it.
  const bool crop = o.protocol == "full_then_crop" && o.domain != "text" && o.segment_seconds > 0;
  std::vector<EvalItem> wholes;
  auto items = load_eval_items(o, crop ? &wholes : nullptr);
  const auto n = static_cast<int64_t>(items.size());
  if (o.domain == "text" && n < o.batch)
    throw UserError(fmt::format("eval.batch = {}: the text table has only {} items (R-precision needs a whole batch)",
                                o.batch, n));

  std::unique_ptr<Evaluator> ae_model = Evaluator::load(o.evaluators.motion_ae);
  Evaluator& ae = *ae_model;
  std::unique_ptr<Evaluator> domain_model;
  if (o.domain == "text") domain_model = Evaluator::load(o.evaluators.text_motion);
  if (o.domain == "music") domain_model = Evaluator::load(o.evaluators.mdsc);
  if (o.domain == "speech") domain_model = Evaluator::load(o.evaluators.speaker_id);
  Evaluator& dm = need(domain_model, o.domain == "text" ? "text_motion" : o.domain == "music" ? "mdsc" : "speaker_id");

  std::vector<MotionClip> gt;
  std::vector<const Condition*> conditions;
  std::vector<const MotionClip*> reference;
  for (const auto& it : items) {
    gt.push_back(it.motion);
    conditions.push_back(&it.condition);
  }
  for (const auto& c : gt) reference.push_back(&c);
  const torch::Tensor gt_ae = ae.embed_motion(gt);
  const torch::Tensor cond_emb = dm.embed_condition(conditions);  // text / music / speech per item
  torch::Tensor labels, centres;
  std::vector<std::vector<int64_t>> beats;
  if (o.domain != "text") {
    std::vector<int64_t> l;
    for (const auto* c : conditions) l.push_back(dm.class_of(*c));
    labels = torch::tensor(l, torch::kLong);
    if ((labels < 0).any().item<bool>()) throw UserError("eval: a condition's class is unknown to the " + dm.kind() + " model");
    centres = dm.centres();
  }
  if (o.domain == "music") {
    std::map<int64_t, std::vector<int64_t>> whole_beats;  // full_then_crop: beats of the whole piece, once each
    for (const auto& it : items) {
      if (!crop || it.whole < 0) {
        beats.push_back(music_beat_frames(it.condition, it.motion.fps, it.motion.num_frames()));
        continue;
      }
      if (!whole_beats.count(it.whole)) {
        const auto& w = wholes[static_cast<size_t>(it.whole)];
        whole_beats[it.whole] = music_beat_frames(w.condition, w.motion.fps, w.motion.num_frames());
      }
      std::vector<int64_t> b;
      for (const int64_t f : whole_beats[it.whole])
        if (f >= it.begin && f < it.begin + it.motion.num_frames()) b.push_back(f - it.begin);
      beats.push_back(std::move(b));
    }
  }

  EvalTable table;
  table.domain = o.domain;
  table.columns = columns_of(o.domain);
  table.items = n;
  if (o.domain == "text")
    for (int k = 1; k <= 5; ++k)
      table.chance[fmt::format("R-Top{}", k)] = std::min(1.0, static_cast<double>(k) / static_cast<double>(o.batch));
  if (o.domain != "text") {
    const double c = 1.0 / static_cast<double>(centres.size(0));
    table.chance[o.domain == "music" ? "MDSC-Acc" : "ID-Acc"] = c;
    if (o.domain == "music") table.chance["Top1-Retr"] = 1.0 / std::floor(0.8 * n);
  }

  for (size_t ri = 0; ri < o.rows.size(); ++ri) {
    const auto& row = o.rows[ri];
    const auto t0 = std::chrono::steady_clock::now();
    // Motion sets and the condition each motion is paired with.
    std::vector<std::vector<MotionClip>> sets;
    std::vector<int64_t> pair(static_cast<size_t>(n));
    std::iota(pair.begin(), pair.end(), 0);
    MotionSource source;
    if (row.source == "ground_truth") {
      sets.push_back(gt);
    } else if (row.source == "shuffled") {
      sets.push_back(gt);
      pair = derangement(n, mix(row.seed, 77));
    } else {
      auto produce = factory(row, o.domain);
      source = [produce, &o](const std::vector<const Condition*>& cs, const std::vector<const MotionClip*>& rs,
                             uint64_t seed) {
        auto clips = produce(cs, rs, seed);
        if (!o.reference_skeleton) return clips;
        try {
          for (size_t i = 0; i < clips.size() && i < rs.size(); ++i)
            if (rs[i]) clips[i] = retarget(clips[i], rs[i]->skeleton);
        } catch (const UserError& e) {
          throw UserError(std::string("eval.reference_skeleton: ") + e.what() + " (or set it false)");
        }
        return clips;
      };
      if (crop) source = full_then_crop(source, items, wholes);
      const int64_t s_count = row.source == "generator" ? o.sample_repeats : 1;
      for (int64_t s = 0; s < s_count; ++s) {
        auto clips = source(conditions, reference, static_cast<uint64_t>(row.seed + s));
        if (static_cast<int64_t>(clips.size()) != n)
          throw std::logic_error(fmt::format("eval row {}: source gave {} clips for {} conditions", row.name, clips.size(), n));
        sets.push_back(std::move(clips));
      }
    }
    const auto pair_t = torch::tensor(pair, torch::kLong);
    const torch::Tensor paired_cond = cond_emb.index_select(0, pair_t);
    const torch::Tensor paired_labels = labels.defined() ? labels.index_select(0, pair_t) : torch::Tensor();

    struct SetEmb {
      torch::Tensor ae, dm;
      std::vector<torch::Tensor> joints;
    };
    std::vector<SetEmb> emb;
    for (const auto& s : sets) {
      SetEmb e{ae.embed_motion(s), dm.embed_motion(s), {}};
      if (o.domain == "music")
        for (const auto& c : s) e.joints.push_back(joint_positions(c));
      emb.push_back(std::move(e));
    }

    // MultiModality: mm_samples generations for each of the first mm_conditions conditions.
    torch::Tensor mm;
    if (row.source == "generator" && o.mm_conditions > 0) {
      const int64_t c = std::min(o.mm_conditions, n);
      std::vector<const Condition*> cs(conditions.begin(), conditions.begin() + c);
      std::vector<const MotionClip*> rs(reference.begin(), reference.begin() + c);
      std::vector<torch::Tensor> per_sample;
      for (int64_t g = 0; g < o.mm_samples; ++g)
        per_sample.push_back(ae.embed_motion(source(cs, rs, static_cast<uint64_t>(row.seed + 1000 + g))));
      mm = torch::stack(per_sample, 1);  // [C, G, D]
    }

    std::map<std::string, std::vector<double>> values;
    for (int64_t r = 0; r < o.repeats; ++r) {
      const uint64_t seed = mix(static_cast<uint64_t>(o.repeats), static_cast<uint64_t>(r) + 1);
      const SetEmb& e = emb[static_cast<size_t>(r) % emb.size()];
      const auto sub = subset(n, 0.8, 2, seed);
      const auto fid_a = subset(n, o.fid_fraction, 2, seed), fid_b = subset(n, o.fid_fraction, 2, mix(seed, 1));
      values["FID"].push_back(fid(e.ae.index_select(0, fid_a), gt_ae.index_select(0, fid_b)));
      values["Diversity"].push_back(diversity(e.ae, std::min(o.diversity_pairs, n), seed));
      if (o.domain == "text") {
        const auto rp = r_precision(paired_cond, e.dm, o.batch, seed);
        for (int k = 0; k < 5; ++k) values[fmt::format("R-Top{}", k + 1)].push_back(rp.top[k]);
        values["MM-Dist"].push_back(rp.matching_score);
      } else {
        const auto z = e.dm.index_select(0, sub);
        const auto y = paired_labels.index_select(0, sub);
        values[o.domain == "music" ? "MDSC-Acc" : "ID-Acc"].push_back(nearest_centre_accuracy(z, centres, y));
        values["I2I"].push_back(i2i(z, y, centres));
        if (o.domain == "music") {
          const auto m = paired_cond.index_select(0, sub);
          values["Top1-Retr"].push_back(retrieval_top1(m, z));
          values["Simi"].push_back(mean_pair_cosine(m, z));
          std::vector<torch::Tensor> js;
          std::vector<std::vector<int64_t>> bs;
          const auto sub_v = sub.accessor<int64_t, 1>();
          for (int64_t i = 0; i < sub.size(0); ++i) {
            const auto& b = beats[static_cast<size_t>(pair[sub_v[i]])];
            if (b.empty()) continue;
            js.push_back(e.joints[sub_v[i]]);
            bs.push_back(b);
          }
          if (!bs.empty()) values["BAS"].push_back(bas_mean(js, bs));
        }
      }
      if (mm.defined()) values["MModality"].push_back(multimodality(mm, std::min(o.mm_pairs, o.mm_samples), seed));
    }

    EvalRowResult result{row.name, row.source, {}, {}, 0};
    for (const auto& [k, v] : values) result.metrics[k] = summarize(v);

    if ((row.source == "ground_truth" || row.source == "tokenizer") && !o.probes.empty()) {
      // The reference direction: this row's motions of the items whose captions contain the probe's phrase.
      for (const auto& p : o.probes) {
        if (p.match.empty()) continue;
        double sum = 0;
        int64_t count = 0;
        for (int64_t i = 0; i < n; ++i) {
          const auto& caps = items[static_cast<size_t>(i)].condition.captions;
          if (std::none_of(caps.begin(), caps.end(), [&](const Caption& c) { return c.text.find(p.match) != std::string::npos; }))
            continue;
          sum += forward_displacement(sets[0][static_cast<size_t>(i)]);
          ++count;
        }
        if (count > 0) result.probes[p.text] = sum / static_cast<double>(count);
      }
    }
    if (row.source == "generator" && !o.probes.empty()) {
      for (const auto& p : o.probes) {
        std::vector<Condition> cs(static_cast<size_t>(o.probe_samples));
        std::vector<const Condition*> ptr;
        for (auto& c : cs) {
          c.domain = Domain::text;
          c.captions = {Caption{p.text, "", 0, 0}};
          ptr.push_back(&c);
        }
        std::vector<const MotionClip*> no_ref(cs.size(), nullptr);
        const auto clips = source(ptr, no_ref, static_cast<uint64_t>(row.seed + 500));
        double sum = 0;
        for (const auto& c : clips) sum += forward_displacement(c);
        result.probes[p.text] = sum / static_cast<double>(clips.size());
      }
    }
    result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (progress) progress(fmt::format("{}: {} items x {} repeats in {:.1f} s", row.name, n, o.repeats, result.seconds));
    table.rows.push_back(std::move(result));
  }
  table.markdown = table_markdown(table);
  table.csv = table_csv(table);
  table.json = table_json(table);
  return table;
}

std::string table_markdown(const EvalTable& t) {
  std::ostringstream s;
  const char* title = t.domain == "text" ? "Table 1 (text-to-motion)" : t.domain == "music" ? "Table 2 (music-to-dance)"
                                                                                           : "Table 3 (speech-to-gesture)";
  const int64_t repeats = t.rows.empty() || t.rows[0].metrics.empty() ? 0
                            : static_cast<int64_t>(t.rows[0].metrics.begin()->second.values.size());
  s << "### " << title << ": " << t.items << " items, mean ± 1.96 sd / sqrt(" << repeats << ")\n\n| Method |";
  for (const auto& c : t.columns) s << " " << c << (is_percent(c) ? " (%)" : "") << " |";
  s << "\n|---|";
  for (size_t i = 0; i < t.columns.size(); ++i) s << "---|";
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
    s << "\n";
  }
  if (!t.chance.empty()) {
    s << "| chance |";
    for (const auto& c : t.columns) {
      auto it = t.chance.find(c);
      s << " " << (it == t.chance.end() ? std::string("-") : fmt::format("{:.2f}", it->second * 100)) << " |";
    }
    s << "\n";
  }
  bool probes = false;
  for (const auto& r : t.rows) probes = probes || !r.probes.empty();
  if (probes) {
    s << "\n| Method | prompt | displacement along the first frame's facing (m) |\n|---|---|---|\n";
    for (const auto& r : t.rows)
      for (const auto& [text, d] : r.probes) s << "| " << r.name << " | " << text << " | " << fmt::format("{:+.3f}", d) << " |\n";
  }
  return s.str();
}

std::string table_csv(const EvalTable& t) {
  std::ostringstream s;
  s << "method,source";
  for (const auto& c : t.columns) s << "," << c << "," << c << "_ci95";
  s << "\n";
  for (const auto& r : t.rows) {
    s << "\"" << r.name << "\"," << r.source;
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
  j["rows"] = Json::array();
  for (const auto& r : t.rows) {
    Json row;
    row["name"] = r.name;
    row["source"] = r.source;
    row["seconds"] = r.seconds;
    for (const auto& [k, v] : r.metrics) row["metrics"][k] = {{"mean", v.mean}, {"ci95", v.ci95}, {"values", v.values}};
    if (!r.probes.empty()) row["probes"] = r.probes;
    j["rows"].push_back(row);
  }
  return j;
}

}  // namespace ude2::eval
