// From conditions to motion clips: the generation path of ude2-generate, the evaluators and the benchmark.
//
// Text: one pass of the generator until the lead part's EOS (min/max tokens from the options), or a fixed
// length when `seconds` is given; the ids of every part of the domain are decoded by the tokenizers.
//
// Music and speech of any length: sliding windows. The clip's F = round(seconds * fps) frames are N =
// ceil(F / frames_per_token) tokens per part. A window spans W = window_frames / frames_per_token tokens, the
// length the generator was trained on (REFERENCE: 160 frames), its context included: the first window generates
// W tokens from SOS; every later one takes as decoder prefix the last c = min(context_tokens, so far) tokens
// generated (every part) and generates the W - c tokens after them (fewer at the end), with `length` fixed. Its
// condition is the audio of the frames its context and new tokens cover, [first context frame, last new frame],
// encoded on its own, so consecutive windows overlap by the context. Joins:
//   - each window is decoded with its context (context + new ids, (c + n) f frames) and only the new frames are
//     kept, so the decoder sees the motion that precedes the seam;
//   - the root: the tokenizer gives the translation relative to the decoded span's first frame; the window is
//     re-anchored at the seam frame (its last context frame, the frame the output already ends with): its
//     heading (yaw about +y) is turned to the previous output's last heading and its translation continues from
//     the previous output's last root position, trans_t = prev + R_yaw (x_t - x_seam). The first window starts at
//     the standing height of the skeleton above the origin.
// Every part of the domain is generated and assembled into one whole-body clip on the tokenizers' skeleton.
//
// Samples: sample i of a condition draws with seeds derived from (seed, i, window), so the same seed gives
// the same clips and sample i does not depend on how many samples are asked for.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "data/dataset.h"
#include "generator/generator.h"
#include "io/motion_file.h"
#include "motion/clip.h"
#include "tokenizers/tokenizer.h"

namespace ude2::generator {

// One condition (batch 1) -> the adapted states the generator reads (the trained encoders + adapters).
using ConditionEncodeFn = std::function<ConditionInput(const Condition& condition, const std::string& domain)>;

// How ude2-generate, the evaluators and the benchmark generate: the decoding (sampling semantic-aware, t 2.0,
// top-k 20 by default; `seed` the base seed of every sample and window), and the samples and windows.
struct SynthesisOptions : DecodeOptions {
  int64_t num_samples = 1;           // clips per condition, each with its own seeds
  int64_t window_frames = 160;       // music, speech: frames a window spans, context included (a multiple of the
                                     // frames per token; the generator's training window)
  int64_t context_tokens = 10;       // music, speech: cap on the decoder prefix taken from the motion so far (below
                                     // the window's tokens; 10 tokens = 40 frames). Ours: the paper gives no context,
                                     // the official code slides one token at a time over up to 40 tokens of context
  int64_t step_tokens = 0;           // music, speech: at most this many new tokens per window (0: as many as the
                                     // window holds after its context); ude2-generate --stream's latency
  double seconds = 0.0;              // > 0: this many seconds (audio: at most its duration; text: a fixed length)
  std::string schedule = "windows";  // windows (above; ours) | official: the official code's loops
                                     // (generator/official_loop.h: text from SOS to at most 54 tokens; music and
                                     // speech 40 tokens, then one per step over a sliding window)
  // Called as the work goes on with the share done, in (0, 1]: after each text sample, after each window of an
  // audio sample (the windows schedule). What it throws ends the generation (ude2-serve cancels a job so).
  std::function<void(double)> progress;
};

// The keys of the checkpoint's "sample" section this reads (the sampling fields flattened).
template <class V>
void describe(V& v, SynthesisOptions& o) {
  describe(v, static_cast<DecodeOptions&>(o));
  v.field("num_samples", o.num_samples, config::in_range(1, 100000));
  v.field("window_frames", o.window_frames, config::in_range(1, 1 << 20));
  v.field("context_tokens", o.context_tokens, config::in_range(0, 1 << 16));
  v.field("step_tokens", o.step_tokens, config::in_range(0, 1 << 16));
  v.field("seconds", o.seconds, config::at_least(0));
  v.field("schedule", o.schedule, config::one_of({"windows", "official"}));
}

// `base` with the keys of a "sample" section that SynthesisOptions knows (type and range checked, errors name
// `where`.key); keys it does not know are left alone (a checkpoint's section may carry keys of other readers).
// `strict`: an unknown key is a UserError with the closest known name; the generator kind checks its config's
// section so when it is planned, so a typo fails before training, not at the first generation.
SynthesisOptions synthesis_options_from(const Json& sample, const std::string& where, SynthesisOptions base = {},
                                        bool strict = false);

// What generation needs: the generator, the tokenizers of its (part, domain) pairs and the condition encoder.
struct SynthesisModel {
  Generator generator{nullptr};
  tokenizers::TokenizerSet* tokenizers = nullptr;  // not owned
  ConditionEncodeFn encode;
  double fps = 30.0;             // motion frame rate of the tokenizers
  int64_t frames_per_token = 4;  // the tokenizers' temporal factor
};

struct LoadedGenerator;
// The synthesis model of a loaded generator (which must outlive it): its generator, tokenizers and condition
// encoder, at its tokenizers' frame rate and temporal factor.
SynthesisModel synthesis_model(LoadedGenerator& g);

// One window of a long generation, in frames of the output clip.
struct WindowSpan {
  int64_t context_begin = 0;   // first frame of its context (= begin for the first window)
  int64_t begin = 0;           // first new frame
  int64_t end = 0;             // one past its last new frame (the last window ends at the clip's end)
  int64_t context_tokens = 0;  // tokens of its decoder prefix
  int64_t new_tokens = 0;      // tokens it generates
};

// The windows of a clip of `frames` frames (see the file comment), each adding at most step_tokens new tokens
// (0: no cap). UserError for window_frames that is not a positive multiple of frames_per_token, or a context
// that leaves a window no new token.
std::vector<WindowSpan> plan_windows(int64_t frames, int64_t frames_per_token, int64_t window_frames,
                                     int64_t context_tokens, int64_t step_tokens = 0);

// A seed for (sample, window) of a run seeded with `seed`: the same on every platform (seed_seq is specified).
int64_t derive_seed(int64_t seed, int64_t sample, int64_t window);

struct SynthesisResult {
  std::vector<MotionClip> clips;               // one per sample, whole body on the tokenizers' skeleton
  std::vector<tokenizers::PartTokens> tokens;  // one per sample: part -> [N] motion ids of the whole clip
  std::vector<WindowSpan> windows;             // music, speech: the windows (empty for text)
  std::set<std::string> decode_paths;          // DecodePath::label() of every generation it ran (one, unless a
                                               // window of one token ran its first pass only)
  // schedule "official": one per sample, part -> its decoded features [T, C] as demo.py saves them (the torso's
  // 75 un-normalised values at the origin, a hand's 12 MANO PCA coefficients)
  std::vector<std::map<std::string, torch::Tensor>> features;
};

// Generate `options.num_samples` clips for one condition of `domain` (text | music | speech; audio from
// condition.waveform, [N] 16 kHz). UserError for a missing waveform or caption, seconds beyond the audio, or
// a model without the domain.
SynthesisResult synthesize(SynthesisModel& model, const Condition& condition, const std::string& domain,
                           const SynthesisOptions& options);

class WindowRunner;  // generator/window_runner.h: one window after another

// Streaming generation for music and speech: audio arrives in pieces (push), and the frames of each window
// leave as soon as the audio of its last new frame has arrived. The windows and their audio are the ones
// synthesize() computes for the whole recording with the same options (the offline path is causal at the
// window level: a window's condition is the audio of its own frames, never later audio), so the streamed clip
// equals the offline clip frame for frame. What sets the latency is how many new frames a window waits for:
// options.step_tokens (with a context of window tokens - step_tokens, the longest the window leaves).
// Where a window's time goes (seconds, summed over the windows so far): the modality encoder (SynthesisModel::encode),
// the generator (its condition encoder, the prefix pass and the token steps), the tokenizers' decode and the rest.
struct WindowTimes {
  int64_t windows = 0;
  double encode = 0, generate = 0, decode = 0, total = 0;
};

class StreamingSynthesis {
 public:
  // `base` carries the speaker; its waveform is ignored. UserError for text, for num_samples > 1, or a model
  // without the domain.
  StreamingSynthesis(SynthesisModel& model, const Condition& base, const std::string& domain,
                     const SynthesisOptions& options);
  ~StreamingSynthesis();
  // Append `n` samples at 16 kHz; returns the frames of every window that became ready (in order; maybe none).
  std::vector<MotionClip> push(const float* samples, int64_t n);
  // The audio has ended: the remaining windows (the last one covers the final partial token).
  std::vector<MotionClip> finish();
  // Switch the signal (a timeline as it is recorded; docs/compose.md): the tokens whose audio has all arrived are
  // generated under the old signal (returned), then `domain` with `base` (its speaker) drives the rest, on one
  // context: its first window's prefix is the motion so far re-tokenized by the new domain's tokenizers, re-anchored
  // on its last pose; the audio from this moment on is the new signal's (the old one's before it is silence to it).
  // Every frame stays on the stream's first skeleton (compose.h's on_skeleton); parts the new signal does not
  // drive ease to rest over 0.25 s. UserError for text or a domain the model lacks.
  std::vector<MotionClip> switch_signal(const Condition& base, const std::string& domain);
  const std::string& domain() const { return domain_; }
  int64_t samples() const { return received_; }
  int64_t frames() const { return emitted_frames_; }
  // DecodePath::label() of every window generated so far.
  std::set<std::string> decode_paths() const;
  // Stream sample index of the audio at output frame f (where its latency is measured from).
  int64_t sample_of_frame(int64_t f) const;
  // The windows' time so far, by stage.
  WindowTimes times() const;

 private:
  std::vector<MotionClip> run_ready(int64_t frames, int64_t total_tokens);
  void ease_absent(MotionClip& clip);  // absent_joints_' ease, on the frames as they leave
  SynthesisModel& model_;
  Condition base_;
  std::string domain_;
  SynthesisOptions options_;
  int64_t per_window_ = 0;
  std::unique_ptr<WindowRunner> runner_;
  std::vector<float> audio_;  // samples [offset_, received_)
  int64_t offset_ = 0, received_ = 0;
  int64_t switch_sample_ = 0;  // the current signal's first sample (switch_signal)
  Skeleton skeleton_;          // the first signal's: every frame leaves on it
  MotionClip tail_;            // the last frames emitted (a window's worth), for a switch's context
  // After a switch: the joints of parts the new signal does not drive (the hands under music), eased from their
  // last pose to the rest pose the new domain leaves them in, over absent_frames_ frames (compose.h's timeline).
  std::vector<int64_t> absent_joints_;
  torch::Tensor absent_from_;  // [A, 4] their last quaternions
  int64_t absent_frames_ = 0, absent_done_ = 0;
  int64_t next_token_ = 0, emitted_frames_ = 0;
  bool finished_ = false;
};

// When a stream's audio arrived, for the latency of its frames (ude2-generate --stream, ude2-serve's stream): from
// the arrival of the sample at a frame's time to the moment the frame leaves.
class ArrivalLog {
 public:
  using Clock = std::chrono::steady_clock;
  // `total` samples of the stream have arrived by `when` (totals grow).
  void arrived(int64_t total, Clock::time_point when) { arrivals_.emplace_back(total, when); }
  bool empty() const { return arrivals_.empty(); }
  // Milliseconds from the arrival of stream sample `s` (the last arrival when it came after) to `now`.
  double latency_ms(int64_t s, Clock::time_point now) const;

 private:
  std::vector<std::pair<int64_t, Clock::time_point>> arrivals_;
};

// Consecutive pieces of one motion (one skeleton and frame rate) as one clip: their frames in order.
MotionClip join_clips(const std::vector<MotionClip>& pieces);

// The q-quantile of `v` by nearest rank (q 0.5: the median, 1: the max); 0 for none.
double nearest_rank(std::vector<double> v, double q);

// Output files of ude2-generate.
// "out.bvh" with n == 1 -> {"out.bvh"}; n > 1 -> {"out_000.bvh", "out_001.bvh", ...} (the number goes before
// the whole motion extension: "out_000.smplx.npz").
std::vector<std::string> numbered_paths(const std::string& path, int64_t n);
// The format of an output path by its name (io::motion_format): "bvh" | "npz" | "smplx"; UserError naming
// --out and the path otherwise.
std::string motion_format(const std::string& path);
// Before anything is generated: whether --out's format can hold the motion of `domain` (SMPL-X output needs the
// SMPL-X joints, io::smplx_joint_order, of the skeleton the domain's tokenizers decode onto); UserError naming
// --out otherwise. "-" (BVH on stdout) always can.
void check_output(SynthesisModel& model, const std::string& domain, const std::string& path);
// Write a clip as --out names it (io::write_motion): BVH, ude2's one motion npz layout with the FK joints
// (io::write_motion_npz), SMPL-X npz (io::write_smplx_npz) or glTF 2.0 (io::write_gltf, `info` in its extras).
void write_motion(const std::string& path, const MotionClip& clip, const io::MotionFileInfo& info = {});

}  // namespace ude2::generator
