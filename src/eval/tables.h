// The paper's metric tables (Tables 1-3): one domain's test conditions, several rows of motion (ground truth, a
// tokenizer's reconstructions, a generator's samples, ground truth with shuffled conditions), each scored by the
// trained evaluators and printed as Markdown, JSON and CSV.
//
//   text   (Table 1): R-precision top-1..5, FID, matching score (MM-Dist), Diversity, MultiModality
//   music  (Table 2): MDSC Acc, Top-1 retrieval, I2I, Simi, FID, Diversity, BAS, MultiModality
//   speech (Table 3): ID Acc, I2I, FID, Diversity, MultiModality
//
// Choices (documented in docs/architecture.md): FID, Diversity and MultiModality use the motion autoencoder's mu; R-precision
// and the matching score use the text-motion alignment model's two embeddings; MDSC and ID use their models'
// motion embeddings against their learned cluster centres (Acc: nearest centre; I2I: metrics.h i2i with the
// centres; MDSC Top-1 and Simi: the music embedding of the paired condition against the dance embedding). Every figure is repeated R times: R-precision re-draws its batches, Diversity and
// MultiModality their pairs, and every other figure is computed on a random 80% of the items (FID: of both sets),
// so each has a spread; a generator row samples `sample_repeats` times with different seeds and repeat r uses
// sample set r mod sample_repeats. Mean +- 1.96 sd / sqrt(R).
//
// Music and speech clips are cut into consecutive segments of segment_seconds (the tail shorter than half a
// segment is dropped) with the matching span of the waveform, so a few long pieces give many items. How a
// tokenizer or generator row makes a segment's motion is eval.protocol:
//   "segments" (ours, the synthetic world's tables): each segment's condition on its own (a generator starts it
//     from SOS), music beats tracked on the segment's audio;
//   "full_then_crop" (the paper): each whole clip is generated (reconstructed) as long as its input, then the
//     consecutive segments are cropped from it; music beats are tracked on the whole piece, then cropped.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <vector>

#include "core/config.h"
#include "data/dataset.h"
#include "metrics/metrics.h"
#include "motion/clip.h"

namespace ude2::eval {

struct EvalRowOptions {
  std::string name;    // row label ("GT", "Ours", "Ours w/o SaS", ...)
  std::string source;  // ground_truth | shuffled | tokenizer | generator
  std::string path;    // tokenizer: a tokenizer set / run / generator checkpoint; generator: its run or checkpoint
  Json sample = Json::object();  // generator: overrides of the checkpoint's "sample" section (e.g. {"kind": "topk"})
  int64_t seed = 1;              // generator: the first sampling seed
};

template <class V>
void describe(V& v, EvalRowOptions& o) {
  v.field("name", o.name);
  v.field("source", o.source, config::one_of({"ground_truth", "shuffled", "tokenizer", "generator"}));
  v.field("path", o.path);
  v.field("sample", o.sample);
  v.field("seed", o.seed, config::at_least(0));
}

struct EvaluatorPaths {
  std::string motion_ae;          // FID / Diversity / MultiModality space
  std::string text_motion;        // text: R-precision, matching score
  std::string mdsc;               // music: MDSC
  std::string speaker_id;         // speech: ID consistency
  std::string fallback = "none";  // a run directory's best checkpoint that fails its check: none (exit 2 naming
                                  // the file) | latest (the latest checkpoint instead, warned and printed with
                                  // the table)
};

template <class V>
void describe(V& v, EvaluatorPaths& o) {
  v.field("motion_ae", o.motion_ae);
  v.field("text_motion", o.text_motion);
  v.field("mdsc", o.mdsc);
  v.field("speaker_id", o.speaker_id);
  v.field("fallback", o.fallback, config::one_of({"none", "latest"}));
}

struct ProbeOptions {
  std::string text;   // a prompt ("a person walks forward")
  double sign = 0;    // expected direction of travel along the first frame's facing (+1, -1; 0: report only)
  std::string match;  // the reference: ground-truth and tokenizer rows report the mean over the test items with
                      // a caption containing this phrase ("walks forward"; "" = generator rows only)
};

template <class V>
void describe(V& v, ProbeOptions& o) {
  v.field("text", o.text);
  v.field("sign", o.sign, config::in_range(-1, 1));
  v.field("match", o.match);
}

struct EvalTableOptions {
  std::string domain = "text";  // which table
  std::vector<DatasetOptions> datasets;
  std::string split = "test";         // the conditions evaluated
  int64_t max_items = 0;              // at most this many items (clips or segments; 0: all)
  double segment_seconds = 5.0;       // music / speech: segment length (0: whole clips)
  std::string protocol = "segments";  // music / speech: segments (each on its own) | full_then_crop (the paper)
  EvaluatorPaths evaluators;
  std::vector<EvalRowOptions> rows;
  int64_t repeats = 20;                      // R
  int64_t batch = 32;                        // R-precision batch (1 true + batch-1 others)
  int64_t diversity_pairs = 300;             // Diversity pairs (capped by the items)
  int64_t sample_repeats = 1;                // generator rows: sample sets with different seeds (the paper: = repeats,
                                             // every replication regenerates; costs sample_repeats x the generation)
  double fid_fraction = 0.8;                 // FID of each replication on this random share of both sets (1: the full
                                             // sets, the paper's; its spread then comes from regeneration only)
  int64_t mm_conditions = 0;                 // MultiModality: conditions (0: off)
  int64_t mm_samples = 10;                   // ... samples per condition
  int64_t mm_pairs = 10;                     // ... pairs per condition
  std::vector<ProbeOptions> probes;          // text: prompts whose direction of travel is checked per generator row
  int64_t probe_samples = 8;                 // samples per probe
  std::vector<std::string> figure_captions;  // text: Fig. 11, cosine similarity of these captions' embeddings
  int64_t load_workers = 2;
  // Tokenizer and generator rows are performed by the body of the item's ground-truth clip (retarget(): rotations
  // kept, offsets replaced, root translation scaled by the height ratio) before they are embedded, so that FID,
  // Diversity and the evaluators compare motion, not body proportions (the tokenizers decode onto one skeleton,
  // the datasets have many; HumanML3D normalises every motion to one skeleton for the same reason).
  bool reference_skeleton = true;
  // Side-by-side videos of this many test items (evenly spaced over them): every row's motion for the same item,
  // GT first, with the item's music or speech, into videos_dir (ude2-eval: run.out_dir/videos). 0: none.
  int64_t videos = 0;
  std::string videos_dir;  // not a config key: the program sets it
  // Music (ours, not the paper's Table 2): also AIST++'s standard FID_k, FID_g, Div_k and Div_g, Bailando's
  // kinetic and geometric features of SMPL's 24 joints at 60 fps (metrics/dance_features.h), on the full sets.
  bool bailando_metrics = false;
  // Text (ours, not the paper's Table 1): an evaluator directory of the field's HumanML3D evaluator (ude2-data
  // import-t2m-evaluator); its R-Top1-3, FID, MM-Dist, Diversity and MModality are added as columns "... (T2M)".
  std::string t2m_evaluator;
  // Speech (ours, not the paper's Table 3): an evaluator directory of EMAGE's BEAT2 protocol (ude2-data
  // import-emage-evaluator); FGD in its autoencoder's latent space, BC against librosa's audio onsets and L1div are
  // added as columns "... (EMAGE)", on the table's items (segment_seconds 0: whole sequences, EMAGE's protocol).
  std::string emage_evaluator;
};

template <class V>
void describe(V& v, EvalTableOptions& o) {
  v.field("domain", o.domain, config::one_of({"text", "music", "speech"}));
  v.sections("datasets", o.datasets);
  v.field("split", o.split, config::one_of({"train", "val", "test"}));
  v.field("max_items", o.max_items, config::at_least(0));
  v.field("segment_seconds", o.segment_seconds, config::in_range(0, 3600));
  v.field("protocol", o.protocol, config::one_of({"segments", "full_then_crop"}));
  v.section("evaluators", o.evaluators);
  v.sections("rows", o.rows);
  v.field("repeats", o.repeats, config::in_range(1, 10000));
  v.field("batch", o.batch, config::in_range(2, 4096));
  v.field("diversity_pairs", o.diversity_pairs, config::at_least(1));
  v.field("sample_repeats", o.sample_repeats, config::in_range(1, 1000));
  v.field("fid_fraction", o.fid_fraction, config::in_range(0.1, 1));
  v.field("mm_conditions", o.mm_conditions, config::at_least(0));
  v.field("mm_samples", o.mm_samples, config::in_range(2, 1000));
  v.field("mm_pairs", o.mm_pairs, config::at_least(1));
  v.sections("probes", o.probes);
  v.field("probe_samples", o.probe_samples, config::in_range(1, 1000));
  v.field("figure_captions", o.figure_captions);
  v.field("load_workers", o.load_workers, config::in_range(1, 64));
  v.field("reference_skeleton", o.reference_skeleton);
  v.field("videos", o.videos, config::in_range(0, 1000));
  v.field("bailando_metrics", o.bailando_metrics);
  v.field("t2m_evaluator", o.t2m_evaluator);
  v.field("emage_evaluator", o.emage_evaluator);
}

// UserError naming the key: no rows, a row without a path where it needs one, a missing evaluator the domain
// needs, duplicate row names.
void check(const EvalTableOptions& o, const std::string& where = "eval");

// One item of the table: a ground-truth clip (or segment) and its condition.
struct EvalItem {
  std::string name;
  MotionClip motion;
  Condition condition;
  int64_t whole = -1;  // a segment: index of its whole clip (load_eval_items' `wholes`); -1: the item is whole
  int64_t begin = 0;   // a segment: its first frame in the whole clip
};

// The items of the options' domain and split (segmented), in a fixed order; with `wholes`, also the whole clips
// the segments were cut from (EvalItem::whole indexes them).
std::vector<EvalItem> load_eval_items(const EvalTableOptions& o, std::vector<EvalItem>* wholes = nullptr);

// Motion for a row: `conditions` -> one clip per condition, drawn with `seed`. `reference` holds the ground-truth
// clip of each condition (a tokenizer row reconstructs them; a generator row may use their length).
using MotionSource = std::function<std::vector<MotionClip>(
    const std::vector<const Condition*>& conditions, const std::vector<const MotionClip*>& reference, uint64_t seed)>;
// eval.protocol "full_then_crop": a source for the first k items (k <= items.size(); the conditions and references
// it is called with are those items' own) that runs `whole_source` once on the whole clips the items were cut from
// (EvalItem::whole into `wholes`) and crops each item's segment out of its whole clip's motion (clamped where the
// made motion is shorter than the ground truth). Items that are whole are made on their own.
MotionSource full_then_crop(MotionSource whole_source, const std::vector<EvalItem>& items,
                            const std::vector<EvalItem>& wholes);
// Builds the source of a tokenizer or generator row: eval::row_source (eval/rows.h) for the programs; tests pass
// sources of their own.
// The decode paths a generator row's generations ran (generator::DecodePath::label()), collected as it runs.
class DecodeLog {
 public:
  void add(const std::set<std::string>& labels);
  std::string joined() const;  // "packed fp32", or several joined by " + "; "" when nothing was generated
 private:
  mutable std::mutex mutex_;
  std::set<std::string> labels_;
};
// What a factory makes of a row: its motion, and for a generator row the log of its decode paths.
struct RowSource {
  RowSource(MotionSource produce) : produce(std::move(produce)) {}  // NOLINT: a plain source converts
  RowSource(MotionSource produce, std::shared_ptr<DecodeLog> decode)
      : produce(std::move(produce)), decode(std::move(decode)) {}
  MotionSource produce;
  std::shared_ptr<DecodeLog> decode;  // null for rows that decode nothing
};
using SourceFactory = std::function<RowSource(const EvalRowOptions& row, const std::string& domain)>;

struct EvalRowResult {
  std::string name, source;
  std::map<std::string, metrics::Repeated> metrics;  // column -> mean +- ci
  std::map<std::string, double> probes;              // probe text -> mean displacement along the facing (m)
  double seconds = 0;                                // time spent producing and scoring the row
  std::string decode;                                // generator rows: the decode paths that ran ("" otherwise)
};

struct EvalTable {
  std::string domain;
  std::vector<std::string> columns;  // in print order
  std::vector<EvalRowResult> rows;
  int64_t items = 0;
  std::map<std::string, double> chance;           // column -> chance level (where one exists)
  std::map<std::string, std::string> evaluators;  // kind -> the checkpoint it loaded (and any fallback taken)
  std::vector<std::string> videos;                // eval.videos: the files written
  std::string markdown;
  std::string csv;
  Json json;
};

// Score every row; `progress` gets a line per finished row.
EvalTable evaluate_table(const EvalTableOptions& o, const SourceFactory& factory,
                         const std::function<void(const std::string&)>& progress = {});

// The table as Markdown (also in EvalTable::markdown), CSV and JSON.
std::string table_markdown(const EvalTable& t);
std::string table_csv(const EvalTable& t);
Json table_json(const EvalTable& t);

// Displacement of the root from the first to the last frame along the first frame's facing (the rest pose faces
// +z, y up), in the skeleton's units.
double forward_displacement(const MotionClip& clip);

// The tables' replication pieces, shared with the compose evaluation (eval/compose.h) so that its figures are
// drawn as these tables draw theirs. Repeat r of R draws with seed mix(R, r + 1).
uint64_t mix(uint64_t a, uint64_t b);
// A random `fraction` of 0..n-1 (at least `minimum`, at most n), sorted, as a [k] long tensor.
torch::Tensor subset(int64_t n, double fraction, int64_t minimum, uint64_t seed);
// BAS's music beats: the beats tracked on the condition's waveform, as frame indices in [0, frames) at `fps`.
std::vector<int64_t> music_beat_frames(const Condition& c, double fps, int64_t frames);

}  // namespace ude2::eval
