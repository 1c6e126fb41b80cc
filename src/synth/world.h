// The synthetic world on disk: text (HumanML3D-like), music (AIST++-like) and speech (BEAT-like) datasets written
// in the layouts the real loaders read, with machine-readable labels, plus pose-strip previews.
//
//   OUT/text/motions/<id>.npz, texts/<id>.txt ("caption#tokens#0.0#0.0"), train.txt, val.txt, test.txt, labels.jsonl
//   OUT/music/motions/g<genre>_s<nn>_m<CODE><nn>_ch01.npz, wav/<CODE><nn>.wav, splits/crossmodal_*.txt, labels.jsonl
//   OUT/speech/<speaker>_<name>_0_<n>_<n>.{bvh,wav,TextGrid}, labels.jsonl
//   OUT/README.txt
// Deterministic: the same options give byte-identical files.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "motion/clip.h"
#include "synth/motion.h"

namespace ude2::synth {

struct SynthOptions {
  std::string out;                                                 // output folder (created)
  std::vector<std::string> domains = {"text", "music", "speech"};  // which domains to write
  int64_t text_clips = 2000;                                       // text: motion clips (1-3 primitives each)
  int64_t music_pieces = 48;                                       // music: pieces (genres in turn) with a dance each
  int64_t speech_clips = 384;                                      // speech: utterances (speakers in turn)
  uint64_t seed = 1;                                               // everything is drawn from this
  double music_seconds = 20;                                       // duration of each music piece
  int speech_sentences = 3;                                        // sentences per utterance (1..n, varies by clip)
  double dance_jitter_ms = 20;                                     // timing jitter of the dance's kinematic beats
  int preview_clips = 0;  // > 0: also write OUT/preview/ with this many per domain
  // Not an option: called before each clip is made, with its domain and index, from the thread that makes it (the
  // tests slow one domain's thread down with it; the bytes must not change).
  std::function<void(const std::string& domain, int64_t index)> before_clip;
};

// UserError naming the option and the rule.
void check(const SynthOptions& o);

// The sizes of `ude2-data synth --clips C --music-pieces M --speech-clips S`: music pieces and speech clips scale with
// the text clips (48 and 384 at 2000) unless given. A negative value is not given (keeps the default).
void set_sizes(SynthOptions& o, int64_t clips, int64_t music_pieces, int64_t speech_clips);

struct SynthSummary {
  int64_t text_clips = 0, music_pieces = 0, speech_clips = 0;      // clips written per domain
  double text_seconds = 0, music_seconds = 0, speech_seconds = 0;  // motion written per domain
  int64_t files = 0;                                               // files written
  std::vector<std::string> previews;                               // preview PNGs written
};

// progress(domain, done, total) after each clip.
using SynthProgress = std::function<void(const std::string& domain, int64_t done, int64_t total)>;

SynthSummary write_synth_world(const SynthOptions& options, const SynthProgress& progress = {});

// The 3-5 paraphrased captions of a clip of primitives, drawn from `rng`.
std::vector<std::string> make_captions(const std::vector<Primitive>& primitives, std::mt19937_64& rng);
// The primitives of text clip `index` of a world with `seed` (odd clips mirror their predecessor's paired
// modifiers: forward <-> backward, left <-> right, clockwise <-> counterclockwise).
std::vector<Primitive> text_clip_primitives(uint64_t seed, int64_t index);

// Previews of `per_domain` clips of each domain found under `out` (spread over the sorted names) into
// `preview_dir`; returns the paths.
std::vector<std::string> write_previews(const std::string& out, const std::string& preview_dir, int per_domain = 3);

}  // namespace ude2::synth
