// Datasets: every loader turns its files into Samples {clip, domain, condition, name, split}.
// A dataset is first an index of cheap SampleRefs (paths, crops, labels), so a config is checked and
// split before anything heavy is parsed; Dataset::load turns one ref into a Sample and is thread-safe,
// so batches can be prepared in the background.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "motion/clip.h"

namespace ude2 {

enum class Domain { text, music, speech };
std::string domain_name(Domain d);
// UserError naming `where` for anything but text, music, speech.
Domain parse_domain(const std::string& name, const std::string& where);

struct Caption {
  std::string text;    // the caption
  std::string tokens;  // HumanML3D's "word/POS" tokens ("" when absent)
  double start = 0.0;  // seconds into the clip this caption covers
  double end = 0.0;    // end in seconds (0: to the end of the clip)
};

struct Word {
  std::string text;
  double start = 0.0;  // seconds
  double end = 0.0;
};

struct Condition {
  Domain domain = Domain::text;
  std::vector<Caption> captions;  // text: several paraphrases
  std::string audio_path;         // music / speech: the audio file
  torch::Tensor waveform;         // [N] float32 mono at 16 kHz (filled when audio is loaded)
  int64_t speaker = -1;           // speech: speaker id
  int64_t emotion = -1;           // speech: emotion id (BEAT's 8; read by the official condition encoder)
  std::vector<Word> words;        // speech: word timings
  std::string genre;              // music: genre label
  std::string content;            // Bandai-Namco: content label (walk, wave-left-hand, ...)
  std::string style;              // style label (active, elderly, ...)
};

// The condition of frames [begin, end) of a clip at `fps`: the waveform's samples of that span (a copy; its
// start clamped into the waveform, at least one sample), the words that overlap the span with their times
// shifted to its start, and no audio_path: the crop's audio is its waveform, and a feature cache keyed by the
// file would give every crop the whole file's features. The one place every window, segment and crop of a
// clip's audio is cut (training windows, evaluator crops, table segments, synthesis windows).
Condition crop_condition(const Condition& c, double fps, int64_t begin, int64_t end);

struct Sample {
  std::string name;
  std::string split;  // train, val, test
  MotionClip clip;    // rotations + root translation (empty for HumanML3D's vector route)
  Condition condition;
  torch::Tensor features;  // the source's own feature vectors when it has them (HumanML3D 263-D) [T, D]
  torch::Tensor joints;    // joint positions [T, J, 3] when the source gives them (HumanML3D)
};

struct SampleRef {
  std::string name;   // unique within the dataset (mirrored copies get an "M" prefix)
  std::string split;  // train, val, test
  Domain domain = Domain::text;
  std::string motion_path;  // motion file
  std::string audio_path;   // audio file ("" for text)
  std::string text_path;    // captions file
  std::string align_path;   // word alignment (TextGrid)
  std::string label_path;   // label file (Bandai-Namco json)
  int64_t begin = 0;        // crop of the source motion, in target-fps frames
  int64_t end = -1;         // -1: to the end
  bool mirror = false;      // load mirrored (left <-> right)
  int64_t speaker = -1;
  std::string genre, content, style;
  int64_t source = 0;  // which of the query's datasets it comes from (data/split.h)
};

struct SplitOptions {
  double val_fraction = 0.1;   // for datasets without split lists: share of clips held out for validation
  double test_fraction = 0.1;  // ... and for testing
  int64_t seed = 1;            // the hold-out draw
};

// synth: the size of a world generated where `root` is missing, and checked where it is there (0: the default, with
// music pieces and speech clips scaled to the text clips as `ude2-data synth --clips` scales them).
struct WorldSize {
  int64_t clips = 0;         // text clips (0: 2000)
  int64_t music_pieces = 0;  // 0: 48 per 2000 text clips
  int64_t speech_clips = 0;  // 0: 384 per 2000 text clips
  bool any() const { return clips > 0 || music_pieces > 0 || speech_clips > 0; }
};

struct DatasetOptions {
  std::string kind;                  // humanml3d, amass, aistpp, beat, bandai, synth (generated when missing)
  std::string root;                  // dataset folder
  std::vector<std::string> domains;  // synth: which domains to read (text, music, speech)
  double fps = 0.0;                  // target frame rate (0: the kind's default)
  int64_t max_clips = 0;             // read at most this many clips per split (0: all)
  bool load_audio = true;            // decode audio into Condition::waveform
  bool mirror = true;                // humanml3d/amass: include the mirrored "M" copies listed in index.csv
  std::string skeleton;              // amass/aistpp/beat npz: skeleton preset (default per kind)
  std::string index;                 // amass: HumanML3D's index.csv (crops and names; "" = every npz whole)
  std::string texts;                 // amass: HumanML3D's texts/ folder of captions
  std::string splits;                // amass: folder with HumanML3D's train/val/test.txt
  std::vector<int64_t> speakers;     // beat: keep only these speaker ids (the first field of the file name;
                                     // empty: all; the paper trains on 2, 4, 6, 8)
  WorldSize world;                   // synth: the world's size (all zero: the default world, whatever is there)
  SplitOptions split;
};

template <class V>
void describe(V& v, SplitOptions& o) {
  v.field("val_fraction", o.val_fraction, config::in_range(0, 0.9));
  v.field("test_fraction", o.test_fraction, config::in_range(0, 0.9));
  v.field("seed", o.seed, config::at_least(0));
}

template <class V>
void describe(V& v, WorldSize& o) {
  v.field("clips", o.clips, config::in_range(0, 10000000));
  v.field("music_pieces", o.music_pieces, config::in_range(0, 1000000));
  v.field("speech_clips", o.speech_clips, config::in_range(0, 10000000));
}

template <class V>
void describe(V& v, DatasetOptions& o) {
  v.field("kind", o.kind, config::one_of({"humanml3d", "amass", "aistpp", "beat", "bandai", "synth"}));
  v.field("root", o.root);
  v.field("domains", o.domains, config::one_of({"text", "music", "speech"}));
  v.field("fps", o.fps, config::in_range(0, 1000));
  v.field("max_clips", o.max_clips, config::at_least(0));
  v.field("load_audio", o.load_audio);
  v.field("mirror", o.mirror);
  v.field("skeleton", o.skeleton, config::one_of({"", "smpl24", "smplx55"}));
  v.field("index", o.index);
  v.field("texts", o.texts);
  v.field("splits", o.splits);
  v.field("speakers", o.speakers, config::at_least(0));
  v.section("world", o.world);
  v.section("split", o.split);
}

class Dataset {
 public:
  virtual ~Dataset() = default;
  virtual std::string kind() const = 0;
  // Every clip of every split.
  const std::vector<SampleRef>& index() const { return index_; }
  // The refs of one split ("train", "val", "test").
  std::vector<SampleRef> split(const std::string& name) const;
  // Parse one clip; thread-safe; UserError naming the file on bad input.
  virtual Sample load(const SampleRef& ref) const = 0;
  double fps() const { return fps_; }

 protected:
  std::vector<SampleRef> index_;
  double fps_ = 30.0;
};

// Check the options (root exists, kind known) and build the index. `where` names the config key for errors.
std::unique_ptr<Dataset> open_dataset(const DatasetOptions& options, const std::string& where);

// synth: a world that is in `options.root` must have the size `options.world` asks for (nothing to check when it
// asks for none, or when the folder is missing and will be generated). UserError "<where>.world.<key> asks for N
// ..., but the world in ROOT has M ..." otherwise: a world of another size would train silently on other data.
void check_world_size(const DatasetOptions& options, const std::string& where);

// Deterministic split of names by hash of (name, seed): the same clip always lands in the same split.
std::string assign_split(const std::string& name, const SplitOptions& o);

// Captions from a HumanML3D texts file: one "caption#tokens#start#end" per line (start/end in seconds, 0 = whole).
std::vector<Caption> read_captions(const std::string& path);

// Natural-language captions for a Bandai-Namco content/style pair, several paraphrases.
std::vector<Caption> bandai_captions(const std::string& content, const std::string& style);

}  // namespace ude2
