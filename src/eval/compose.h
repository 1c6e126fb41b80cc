// The compose evaluation (ude2-eval --config configs/eval/compose.json): the generations of generator/compose.h
// scored with the evaluators and conventions of Tables 2 and 3 (eval/tables.h), in three sections.
//
//   parts     item i: test music segment i and test speech segment i mod n (both segment_seconds long). Rows:
//             the ground truth, the ground-truth splice (the music clip with the speech clip's hand rotations),
//             single-signal music and speech generations, the generated splice (compose_parts, couple false) and
//             part-routed generation (couple true). Every row's clip is scored twice: against the music (MDSC-Acc
//             and I2I with the MDSC model, which reads the torso joints only; BAS, which reads every joint's
//             positions) and against the speaker (ID-Acc and I2I with the speaker-ID model, which reads the torso
//             and the hands). The GT row scores the music clip against its music, the speech clip against its
//             speaker.
//   timeline  item k: speech segment 2k, music segment k, speech segment 2k+1, one span each (compose_timeline).
//             The jumps at the switches (switch_jumps below, within switch_seconds of each switch), beside the
//             same figure on the same clips away from the switches, on a hard cut of the three single-signal
//             generations, and on the test clips of the ground truth at the same frames (its mean and 95th
//             percentile); and each span's own figure (ID-Acc, MDSC-Acc, BAS) beside single-signal generation.
//   edits     the first edit_seconds of every test speech clip that long, as the user's motion (on the
//             tokenizers' skeleton): continuation (keep the first half), in-betweening causal (keep all but
//             [gap_begin, gap_end)), in-betweening with the infill checkpoint (infill_path; skipped when empty),
//             and keep the torso under another speaker's speech. The kept joints' largest difference from the
//             input (0 exactly when compose keeps its promise), the jerk at the seams beside the input's, FID and
//             ID-Acc of the generated frame ranges beside the input's same frames.
// Mean +- 1.96 sd / sqrt(R) over R repeats, each on a random 80% of the items (FID: of both sets), as the tables.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "data/dataset.h"
#include "eval/tables.h"
#include "metrics/metrics.h"
#include "motion/clip.h"

namespace ude2::eval {

struct ComposeEvalOptions {
  std::vector<DatasetOptions> datasets;                                // their music and speech clips of `split`
  std::string split = "test";                                          // the conditions evaluated
  std::vector<std::string> sections = {"parts", "timeline", "edits"};  // which sections run, in this order
  double segment_seconds = 4.0;  // parts and timeline: length of a segment (a timeline span)
  int64_t max_items = 20;        // items per section at most
  int64_t repeats = 5;           // R
  EvaluatorPaths evaluators;     // motion_ae (FID), mdsc, speaker_id (text_motion: not read)
  std::string path;              // the generator run or checkpoint evaluated
  std::string infill_path;       // edits: a generator trained with decoder.infill ("": that row is skipped)
  Json sample = Json::object();  // overrides of the checkpoints' "sample" sections
  int64_t seed = 1;              // item i draws with seed * 1000003 + i (the same seeds in every row)
  double switch_seconds = 0.5;   // timeline: the jumps are the largest within this far of a switch
  int64_t seam_frames = 3;       // edits: the jerk is averaged over third differences within this many frames
  double edit_seconds = 8.0;     // edits: clip length (test speech clips at least this long, cut to it)
  double gap_begin = 2.5;        // edits: in-betweening regenerates [gap_begin, gap_end) seconds
  double gap_end = 5.5;
  int64_t load_workers = 2;
  int64_t switch_context_tokens = 2;  // ComposeOptions::switch_context_tokens (-1: the sample's context_tokens)
  double blend_seconds = 0.25;        // ComposeOptions::blend_seconds
};

template <class V>
void describe(V& v, ComposeEvalOptions& o) {
  v.sections("datasets", o.datasets);
  v.field("split", o.split, config::one_of({"train", "val", "test"}));
  v.field("sections", o.sections, config::one_of({"parts", "timeline", "edits"}));
  v.field("segment_seconds", o.segment_seconds, config::in_range(0.5, 60));
  v.field("max_items", o.max_items, config::in_range(2, 100000));
  v.field("repeats", o.repeats, config::in_range(1, 10000));
  v.section("evaluators", o.evaluators);
  v.field("path", o.path);
  v.field("infill_path", o.infill_path);
  v.field("sample", o.sample);
  v.field("seed", o.seed, config::at_least(0));
  v.field("switch_seconds", o.switch_seconds, config::in_range(0.05, 10));
  v.field("seam_frames", o.seam_frames, config::in_range(1, 100));
  v.field("edit_seconds", o.edit_seconds, config::in_range(1, 600));
  v.field("gap_begin", o.gap_begin, config::greater_than(0));
  v.field("gap_end", o.gap_end, config::greater_than(0));
  v.field("load_workers", o.load_workers, config::in_range(1, 64));
  v.field("switch_context_tokens", o.switch_context_tokens, config::in_range(-1, 1 << 16));
  v.field("blend_seconds", o.blend_seconds, config::in_range(0, 10));
}

// UserError naming the key: no datasets, no checkpoint, a missing evaluator a section needs, a section twice,
// a gap that is not inside the edit clip.
void check(const ComposeEvalOptions& o, const std::string& where = "compose");

// ----- the motion figures (pure functions of joint positions [T, J, 3] in metres)

// At frame t >= 3 the velocity jump is mean_j |v_t,j - v_t-1,j| with v_t = (x_t - x_t-1) fps (m/s), the
// acceleration jump mean_j |a_t,j - a_t-1,j| with a_t = (v_t - v_t-1) fps (m/s^2).
struct Jumps {
  double velocity = 0;      // m/s
  double acceleration = 0;  // m/s^2
};
// The largest of each over the frames 3 <= t < T with |t - frame| <= half_window. UserError when there is none.
Jumps switch_jumps(const torch::Tensor& joints, double fps, int64_t frame, int64_t half_window);
// The mean over the third differences x_t - 3 x_t-1 + 3 x_t-2 - x_t-3 whose four frames all lie within
// half_window frames of `seam` of mean_j |.| fps^3 (m/s^3). UserError when there is none.
double seam_jerk(const torch::Tensor& joints, double fps, int64_t seam, int64_t half_window);
// Global joint positions [T, J, 3] of a clip in metres (double).
torch::Tensor joints_in_metres(const MotionClip& clip);
// The largest absolute difference between `out` and `in` (same skeleton) over the kept joints and frames: the
// axis-angle rotations of `joints` on `frames` ([begin, end) ranges) and, with `root`, the root translation on
// them. 0 for nothing kept. UserError when the clips differ in joints or frames.
double kept_max_error(const MotionClip& out, const MotionClip& in, const std::vector<int64_t>& joints, bool root,
                      const std::vector<std::pair<int64_t, int64_t>>& frames);

// ----- the result

struct ComposeColumn {
  std::string name;
  bool percent = false;  // printed x100 with 2 decimals
  bool interval = true;  // mean +- ci over the repeats; false: one figure, printed with 4 significant digits
};

struct ComposeCell {
  metrics::Repeated value;  // over the repeats (a plain figure: its one value)
  std::string text;         // a text cell (the gap's generation); printed instead of the value when set
};

struct ComposeRow {
  std::string name;
  std::map<std::string, ComposeCell> cells;  // column -> cell; a column without one prints "-"
  double seconds = 0;                        // time spent making and scoring the row
};

struct ComposeTable {
  std::string key;    // parts | timeline_switches | timeline_spans | edits
  std::string title;  // the Markdown heading
  int64_t items = 0;
  int64_t repeats = 0;
  std::vector<ComposeColumn> columns;
  std::vector<ComposeRow> rows;
  std::map<std::string, double> chance;  // column -> chance level
  std::vector<std::string> notes;        // what the figures are, and why a figure is missing
};

struct ComposeEvalResult {
  std::vector<ComposeTable> tables;
  std::map<std::string, std::string> sources;  // role -> the checkpoint it loaded
  double seconds = 0;                          // the whole evaluation, loading included
  std::string markdown, csv;
  Json json;
};

// The three sections (o.sections); `progress` gets a line per finished row.
ComposeEvalResult evaluate_compose(const ComposeEvalOptions& o,
                                   const std::function<void(const std::string&)>& progress = {});

// Markdown (one table per ComposeTable, with its notes), CSV (section,method,metric,mean,ci95,text) and JSON.
std::string compose_markdown(const ComposeEvalResult& r);
std::string compose_csv(const ComposeEvalResult& r);
Json compose_json(const ComposeEvalResult& r);

}  // namespace ude2::eval
