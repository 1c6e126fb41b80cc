#include "synth/music.h"

#include <fluidsynth.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <memory>
#include <mutex>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/runtime.h"
#include "io/audio.h"

namespace ude2::synth {
namespace {

// fluidsynth renders at 44.1 kHz and libsamplerate takes it to 16 kHz: fluidsynth pitches its 44.1 kHz samples
// by interpolation without band-limiting, so rendering at 16 kHz directly folds hi-hat and cymbal energy above
// 8 kHz back into the band. The resampler is deterministic, so this costs only time (~2.75x more rendering).
constexpr int kRenderRate = 44100;
constexpr int kOutputRate = io::kAudioRate;

// SplitMix64: a tiny generator whose sequence is fixed by its definition (std:: distributions are not portable).
class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(seed * 0x9E3779B97F4A7C15ULL + 0x1234567ULL) {}
  uint64_t next() {
    uint64_t z = (state_ += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  }
  int below(int n) { return static_cast<int>(next() % static_cast<uint64_t>(n)); }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }
  double range(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  bool chance(double p) { return uniform() < p; }

 private:
  uint64_t state_;
};

// ---- harmony -------------------------------------------------------------------------------------------------

const std::vector<int> kMajorTriad = {0, 4, 7};
const std::vector<int> kMinorTriad = {0, 3, 7};
const std::vector<int> kMajor7 = {0, 4, 7, 11};
const std::vector<int> kMinor7 = {0, 3, 7, 10};
const std::vector<int> kDominant7 = {0, 4, 7, 10};
const std::vector<int> kPower = {0, 7, 12};

struct Chord {
  int root;                    // semitones above the key's tonic
  std::vector<int> intervals;  // chord tones above the root
};
using Progression = std::vector<Chord>;

const int kMajorScale[7] = {0, 2, 4, 5, 7, 9, 11};
const int kMinorScale[7] = {0, 2, 3, 5, 7, 8, 10};
const char* const kNoteNames[12] = {"C", "C#", "D", "Eb", "E", "F", "F#", "G", "Ab", "A", "Bb", "B"};

// General-MIDI drum keys (channel 10).
// clang-format off: the General-MIDI keys packed as a table
enum Drum : int {
  kKick = 36,
  kKickSoft = 35,
  kSideStick = 37,
  kSnare = 38,
  kClap = 39,
  kSnareElectric = 40,
  kTomLow = 45,
  kTomMid = 47,
  kTomHigh = 50,
  kClosedHat = 42,
  kPedalHat = 44,
  kOpenHat = 46,
  kCrash = 49,
  kRide = 51,
  kTambourine = 54,
  kCowbell = 56,
  kMuteConga = 62,
  kOpenConga = 63,
  kLowConga = 64,
  kMaracas = 70,
  kClaves = 75,
  kTriangle = 81,
};
// clang-format on

// Channels: fixed roles, so the mix levels below apply to every genre.
constexpr int kBassChannel = 0, kChordChannel = 1, kLeadChannel = 2, kPadChannel = 3, kDrumChannel = 9;

struct GenreSpec {
  std::string name;
  double bpm_lo, bpm_hi;    // tempo range, drawn uniformly per piece
  std::vector<int> meters;  // beats per bar, drawn per piece
  int drum_kit;             // GM drum-kit preset (bank 128); -1: no drum kit
  int bass_program;         // GM programs (0-based); -1: part absent
  int chord_program;
  int lead_program;
  int pad_program;
  std::vector<bool> modes;  // allowed modes, true = minor
  std::vector<Progression> progressions;
  std::vector<int> bars_per_chord;
  double swing;        // 0.5 straight; the second 16th of each 8th moves to swing * half a beat
  double fill_chance;  // chance that the last bar of a 4-bar phrase ends in a fill
};

// clang-format off: one row per genre
const std::vector<GenreSpec>& genre_specs() {
  static const std::vector<GenreSpec> specs = {
      {"house",
       120,
       128,
       {4},
       24,
       38,
       1,
       -1,
       89,
       {true, false},
       {{{0, kMinor7}, {8, kMajor7}, {3, kMajor7}, {10, kDominant7}},
        {{0, kMinor7}, {5, kMinor7}, {8, kMajor7}, {7, kMinor7}},
        {{0, kMajor7}, {9, kMinor7}, {2, kMinor7}, {7, kDominant7}}},
       {1, 2},
       0.5,
       0.5},
      {"hiphop",
       85,
       98,
       {4},
       25,
       33,
       4,
       11,
       -1,
       {true},
       {{{0, kMinor7}, {8, kMajor7}, {5, kMinor7}, {7, kMinor7}},
        {{0, kMinor7}, {5, kDominant7}},
        {{2, kMinor7}, {7, kDominant7}, {0, kMajor7}, {0, kMajor7}}},
       {1, 2},
       0.62,
       0.4},
      {"waltz",
       84,
       100,
       {3},
       48,
       45,
       45,
       40,
       48,
       {false, true},
       {{{0, kMajorTriad}, {5, kMajorTriad}, {7, kDominant7}, {0, kMajorTriad}},
        {{0, kMajorTriad}, {9, kMinorTriad}, {2, kMinorTriad}, {7, kDominant7}},
        {{0, kMinorTriad}, {5, kMinorTriad}, {7, kDominant7}, {0, kMinorTriad}}},
       {1, 2},
       0.5,
       0.0},
      {"rock",
       110,
       140,
       {4},
       16,
       34,
       30,
       29,
       -1,
       {false, true},
       {{{0, kPower}, {7, kPower}, {9, kPower}, {5, kPower}},
        {{0, kPower}, {10, kPower}, {5, kPower}, {0, kPower}},
        {{0, kPower}, {8, kPower}, {10, kPower}, {0, kPower}}},
       {1, 2},
       0.5,
       0.7},
      {"salsa",
       90,
       110,
       {4},
       0,
       32,
       0,
       61,
       -1,
       {false, true},
       {{{0, kMajorTriad}, {5, kMajorTriad}, {7, kDominant7}, {5, kMajorTriad}},
        {{2, kMinor7}, {7, kDominant7}, {0, kMajor7}, {0, kMajor7}},
        {{0, kMinorTriad}, {5, kMinorTriad}, {7, kDominant7}, {0, kMinorTriad}}},
       {1},
       0.5,
       0.5},
      {"techno",
       128,
       140,
       {4},
       24,
       39,
       -1,
       81,
       90,
       {true},
       {{{0, kMinorTriad}}, {{0, kMinorTriad}, {8, kMajorTriad}}, {{0, kMinorTriad}, {5, kMinorTriad}}},
       {2, 4},
       0.5,
       0.4},
      {"reggae",
       70,
       90,
       {4},
       0,
       33,
       27,
       -1,
       16,
       {false, true},
       {{{0, kMajorTriad}, {5, kMajorTriad}},
        {{0, kMajorTriad}, {7, kMajorTriad}, {5, kMajorTriad}, {7, kMajorTriad}},
        {{0, kMinorTriad}, {10, kMajorTriad}}},
       {1, 2},
       0.56,
       0.5},
      {"ballet",
       60,
       80,
       {4, 3},
       -1,
       -1,
       0,
       0,
       48,
       {false, true},
       {{{0, kMajorTriad}, {9, kMinorTriad}, {5, kMajorTriad}, {7, kDominant7}},
        {{0, kMajorTriad}, {5, kMajorTriad}, {0, kMajorTriad}, {7, kDominant7}},
        {{9, kMinorTriad}, {5, kMajorTriad}, {0, kMajorTriad}, {7, kMajorTriad}}},
       {1},
       0.5,
       0.0},
  };
  return specs;
}
// clang-format on

// ---- score ---------------------------------------------------------------------------------------------------

struct NoteEvent {
  int64_t frame;  // at kRenderRate
  int order;      // note-offs (0) before note-ons (1) at the same frame, so a repeated key retriggers
  int channel;
  int key;
  int velocity;
};

class Score {
 public:
  Score(double bpm, double swing, int64_t total_frames)
      : seconds_per_beat_(60.0 / bpm), swing_(swing), total_frames_(total_frames) {}

  // `beat`: position in beats from the start of the piece; off-beat 16ths are swung.
  void note(int channel, int key, double beat, double length_beats, int velocity) {
    key = std::clamp(key, 0, 127);
    velocity = std::clamp(velocity, 1, 127);
    const int64_t on = frame_of(swung(beat));
    const int64_t off = std::max(on + 1, frame_of(swung(beat) + length_beats));
    if (on >= total_frames_) return;
    events_.push_back({on, 1, channel, key, velocity});
    events_.push_back({std::min(off, total_frames_), 0, channel, key, 0});
  }
  void hit(int key, double beat, int velocity) { note(kDrumChannel, key, beat, 0.25, velocity); }

  std::vector<NoteEvent> sorted() const {
    auto ev = events_;
    std::stable_sort(ev.begin(), ev.end(), [](const NoteEvent& a, const NoteEvent& b) {
      return a.frame != b.frame ? a.frame < b.frame : a.order < b.order;
    });
    return ev;
  }

 private:
  double swung(double beat) const {
    if (swing_ == 0.5) return beat;
    const double half = std::floor(beat * 2.0) / 2.0;
    const double r = beat - half;  // in [0, 0.5)
    const double split = swing_ * 0.5;
    const double mapped = r < 0.25 ? r * (split / 0.25) : split + (r - 0.25) * ((0.5 - split) / 0.25);
    return half + mapped;
  }
  int64_t frame_of(double beat) const { return std::llround(beat * seconds_per_beat_ * kRenderRate); }

  double seconds_per_beat_;
  double swing_;
  int64_t total_frames_;
  std::vector<NoteEvent> events_;
};

// Everything a bar's patterns need.
struct Bar {
  int index;     // bar number
  double start;  // beat position of the bar's first beat
  int beats;     // beats per bar
  Chord chord;   // the chord of this bar
  int tonic;     // MIDI pitch class of the key
  bool minor;
  bool fill;          // ends in a fill
  bool phrase_start;  // first bar of a 4-bar phrase
  int variant;        // per-piece pattern variant
  int section;        // 0 verse-like, 1 chorus-like (alternates every 8 bars)
};

int jitter(Rng& rng, int velocity, int spread = 6) { return velocity + rng.below(2 * spread + 1) - spread; }

// Chord tones of `c` placed in [low, low + 12), ascending.
std::vector<int> voice_chord(const Chord& c, int tonic, int low) {
  std::vector<int> keys;
  for (int iv : c.intervals) {
    int k = tonic + c.root + iv;
    while (k < low) k += 12;
    while (k >= low + 12) k -= 12;
    keys.push_back(k);
  }
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  return keys;
}
int bass_key(const Bar& b, int low = 33) {
  int k = b.tonic + b.chord.root;
  while (k < low) k += 12;
  while (k >= low + 12) k -= 12;
  return k;
}
void play_chord(Score& s, int channel, const std::vector<int>& keys, double beat, double len, int vel, Rng& rng) {
  for (int k : keys) s.note(channel, k, beat, len, jitter(rng, vel, 4));
}

// A melody that follows the harmony: chord tones on beats, scale steps between, shaped by a per-piece rhythm
// motif so that bars rhyme.
class Melody {
 public:
  Melody(Rng& rng, int beats, int tonic, bool minor, int low) : tonic_(tonic), minor_(minor), low_(low) {
    for (double p = 0; p < beats; p += 0.5) {
      const bool on_beat = std::fmod(p, 1.0) == 0.0;
      if (rng.chance(on_beat ? 0.75 : 0.3)) motif_.push_back(p);
    }
    if (motif_.empty() || motif_[0] != 0.0) motif_.insert(motif_.begin(), 0.0);
    degree_ = 7 + rng.below(3) * 2;
  }
  void play(Score& s, int channel, const Bar& b, Rng& rng, int velocity) {
    for (size_t i = 0; i < motif_.size(); ++i) {
      if (i > 0 && rng.chance(0.15)) continue;  // small variations between repeats
      const double pos = motif_[i];
      const double next = i + 1 < motif_.size() ? motif_[i + 1] : b.beats;
      if (std::fmod(pos, 1.0) == 0.0) {
        degree_ = nearest_chord_degree(b.chord, degree_ + rng.below(5) - 2);
      } else {
        degree_ += rng.chance(0.5) ? 1 : -1;
      }
      degree_ = std::clamp(degree_, 3, 16);
      s.note(channel, pitch(degree_), b.start + pos, (next - pos) * 0.9, jitter(rng, velocity));
    }
  }

 private:
  int pitch(int degree) const {
    const int* scale = minor_ ? kMinorScale : kMajorScale;
    return low_ - 12 + tonic_ + 12 * (degree / 7) + scale[degree % 7];  // degree 7 is the tonic above `low`
  }
  int nearest_chord_degree(const Chord& c, int around) const {
    int best = around, best_d = 99;
    for (int d = around - 3; d <= around + 3; ++d) {
      if (d < 0) continue;
      const int pc = (pitch(d) - low_ - tonic_ - c.root + 120) % 12;
      bool tone = false;
      for (int iv : c.intervals) tone = tone || iv % 12 == pc;
      if (tone && std::abs(d - around) < best_d) best = d, best_d = std::abs(d - around);
    }
    return best;
  }
  int tonic_;
  bool minor_;
  int low_;
  int degree_ = 7;
  std::vector<double> motif_;
};

// A drum fill over the bar's last beat (or last two in rock): 16th notes falling down the toms.
void drum_fill(Score& s, const Bar& b, Rng& rng, int beats) {
  const double from = b.start + b.beats - beats;
  const int toms[4] = {kTomHigh, kTomMid, kTomMid, kTomLow};
  for (int i = 0; i < beats * 4; ++i) {
    const int key = (rng.chance(0.5) || i < 2) ? kSnare : toms[(i * 4) / (beats * 4)];
    s.hit(key, from + i * 0.25, 80 + (i * 40) / (beats * 4));
  }
}

// ---- genre patterns (positions are beats within the bar) --------------------------------------------------------

void play_house(Score& s, const GenreSpec& g, const Bar& b, Rng& r) {
  const double t = b.start;
  if (b.phrase_start && b.index > 0) s.hit(kCrash, t, 100);
  for (int i = 0; i < 4; ++i) {
    s.hit(kKick, t + i, jitter(r, 122, 3));
    if (!(b.fill && i == 3)) s.hit(b.variant == 1 ? kOpenHat : kClosedHat, t + i + 0.5, jitter(r, 88));
    if (b.variant == 2) s.hit(kClosedHat, t + i + 0.25, jitter(r, 45)), s.hit(kClosedHat, t + i + 0.75, jitter(r, 45));
  }
  s.hit(kClap, t + 1, jitter(r, 100));
  s.hit(kClap, t + 3, jitter(r, 100));
  if (b.fill)
    for (int i = 0; i < 4; ++i) s.hit(kSnare, t + 3 + i * 0.25, 70 + 12 * i);
  const int bass = bass_key(b, 36);
  for (int i = 0; i < 4; ++i)
    s.note(kBassChannel, bass + (b.variant == 0 || i % 2 == 0 ? 0 : 12), t + i + 0.5, 0.4, jitter(r, 100));
  const auto keys = voice_chord(b.chord, b.tonic, 60);
  const double stabs[2][3] = {{0.5, 1.75, 2.5}, {0.0, 1.5, 3.0}};
  for (double p : stabs[b.section]) play_chord(s, kChordChannel, keys, t + p, 0.4, 84, r);
  if (g.pad_program >= 0 && b.section == 1) play_chord(s, kPadChannel, voice_chord(b.chord, b.tonic, 55), t, 4, 60, r);
}

void play_hiphop(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody& melody) {
  const double t = b.start;
  const double kicks[2][4] = {{0, 1.75, 2, 2.5}, {0, 0.75, 2, 2.75}};
  for (double p : kicks[b.variant % 2]) s.hit(kKick, t + p, p == std::floor(p) ? jitter(r, 124, 3) : jitter(r, 100));
  s.hit(kSnare, t + 1, jitter(r, 118, 3));
  s.hit(kSnare, t + 3, jitter(r, 118, 3));
  const double step = b.variant == 2 ? 0.25 : 0.5;
  for (double p = 0; p < 4; p += step)
    if (!(b.fill && p >= 3)) s.hit(kClosedHat, t + p, jitter(r, std::fmod(p, 1.0) == 0 ? 80 : 60));
  if (b.fill)
    for (int i = 0; i < 4; ++i) s.hit(i % 2 ? kSnare : kKick, t + 3 + i * 0.25, 90 + 8 * i);
  const int bass = bass_key(b, 31);
  for (double p : kicks[b.variant % 2]) s.note(kBassChannel, bass, t + p, 0.45, jitter(r, 104));
  const auto keys = voice_chord(b.chord, b.tonic, 57);
  play_chord(s, kChordChannel, keys, t, 1.9, 70, r);
  play_chord(s, kChordChannel, keys, t + 2.5, 1.4, 62, r);
  if (b.section == 1) melody.play(s, kLeadChannel, b, r, 76);
}

void play_waltz(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody& melody) {
  const double t = b.start;
  s.hit(kKickSoft, t, jitter(r, 112, 3));  // orchestral bass drum: the "oom"
  if (b.phrase_start && b.index > 0) s.hit(kCrash, t, 70);
  s.note(kBassChannel, bass_key(b, 36), t, 0.9, jitter(r, 112, 3));
  const auto keys = voice_chord(b.chord, b.tonic, 60);
  play_chord(s, kChordChannel, keys, t + 1, 0.5, 100, r);  // pizzicato "pah-pah"
  play_chord(s, kChordChannel, keys, t + 2, 0.5, 96, r);
  s.hit(kTriangle, t + 1, jitter(r, 50));
  s.hit(kTriangle, t + 2, jitter(r, 46));
  play_chord(s, kPadChannel, voice_chord(b.chord, b.tonic, 53), t, 3, 52, r);
  melody.play(s, kLeadChannel, b, r, 84);
}

void play_rock(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody& melody) {
  const double t = b.start;
  if (b.phrase_start && b.index > 0) s.hit(kCrash, t, 110);
  const double kicks[2][3] = {{0, 2, 2.5}, {0, 1.5, 2}};
  for (double p : kicks[b.variant % 2]) s.hit(kKick, t + p, jitter(r, 122, 3));
  const int beats_played = b.fill ? 2 : 4;
  for (int i = 1; i < beats_played; i += 2) s.hit(kSnare, t + i, jitter(r, 122, 3));
  for (double p = 0; p < beats_played; p += 0.5)
    s.hit(b.section == 1 ? kRide : kClosedHat, t + p, jitter(r, std::fmod(p, 1.0) == 0 ? 90 : 70));
  if (b.fill) drum_fill(s, b, r, 2);
  const auto keys = voice_chord(b.chord, b.tonic, 40);
  const int bass = bass_key(b, 28);
  for (double p = 0; p < 4; p += 0.5) {
    const bool strong = std::fmod(p, 1.0) == 0.0;
    play_chord(s, kChordChannel, keys, t + p, 0.45, strong ? 100 : 84, r);
    s.note(kBassChannel, bass, t + p, 0.45, jitter(r, strong ? 108 : 92));
  }
  if (b.section == 1 && b.variant == 2) melody.play(s, kLeadChannel, b, r, 80);
}

void play_salsa(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody& melody) {
  const double t = b.start;
  // Son clave over two bars; variant 1 is 2-3 instead of 3-2.
  const bool three_side = (b.index % 2 == 0) != (b.variant == 1);
  const std::vector<double> clave = three_side ? std::vector<double>{0, 1.5, 3} : std::vector<double>{1, 2};
  for (double p : clave) s.hit(kClaves, t + p, jitter(r, 104));
  for (int i = 0; i < 4; ++i) s.hit(kCowbell, t + i, jitter(r, i == 0 ? 110 : 92));
  s.hit(kKick, t, jitter(r, 118, 3));
  s.hit(kKick, t + 2, jitter(r, 110, 3));
  // Conga tumbao: slap on 2, open tones on 4 and its "and".
  s.hit(kMuteConga, t + 1, jitter(r, 100));
  s.hit(kOpenConga, t + 3, jitter(r, 108));
  s.hit(kOpenConga, t + 3.5, jitter(r, 100));
  s.hit(kLowConga, t + 2.5, jitter(r, 90));
  for (double p = 0; p < 4; p += 0.5) s.hit(kMaracas, t + p, jitter(r, 55));
  if (b.fill)
    for (int i = 0; i < 4; ++i) s.hit(i < 2 ? kOpenConga : kLowConga, t + 3 + i * 0.25, 95 + 5 * i);
  // Anticipated bass: the "and" of 2 and beat 4.
  const int bass = bass_key(b, 33);
  s.note(kBassChannel, bass, t + 1.5, 1.4, jitter(r, 108));
  s.note(kBassChannel, bass + 7, t + 3, 1.0, jitter(r, 100));
  // Piano montuno: octaves and chord tones on syncopated eighths.
  const auto keys = voice_chord(b.chord, b.tonic, 62);
  const double montuno[5] = {0, 1, 1.5, 2.5, 3.5};
  for (int i = 0; i < 5; ++i) {
    if (i % 2 == 0)
      s.note(kChordChannel, keys[0], t + montuno[i], 0.4, jitter(r, 90)),
          s.note(kChordChannel, keys[0] + 12, t + montuno[i], 0.4, jitter(r, 90));
    else play_chord(s, kChordChannel, keys, t + montuno[i], 0.4, 82, r);
  }
  if (b.section == 1) melody.play(s, kLeadChannel, b, r, 82);
}

void play_techno(Score& s, const GenreSpec& g, const Bar& b, Rng& r, Melody&) {
  const double t = b.start;
  if (b.phrase_start && b.index > 0) s.hit(kCrash, t, 90);
  for (int i = 0; i < 4; ++i) {
    s.hit(kKick, t + i, 127);
    s.hit(kOpenHat, t + i + 0.5, jitter(r, 84));
    s.hit(kClosedHat, t + i + 0.25, jitter(r, 42));
    s.hit(kClosedHat, t + i + 0.75, jitter(r, 42));
    if (b.variant == 1) s.hit(kRide, t + i, jitter(r, 60));
  }
  if (b.variant != 0 || b.section == 1) s.hit(kClap, t + 1, jitter(r, 94)), s.hit(kClap, t + 3, jitter(r, 94));
  s.hit(kSideStick, t + 2.75, jitter(r, 70));
  if (b.fill)
    for (int i = 0; i < 4; ++i) s.hit(kSnareElectric, t + 3 + i * 0.25, 70 + 14 * i);
  // Rolling bass on the off-16ths, leaving the beat to the kick.
  const int bass = bass_key(b, 33);
  for (int i = 0; i < 4; ++i)
    for (double p : {0.25, 0.5, 0.75}) s.note(kBassChannel, bass + (p == 0.5 ? 12 : 0), t + i + p, 0.2, jitter(r, 90));
  const auto keys = voice_chord(b.chord, b.tonic, 60);
  if (b.section == 1 && g.lead_program >= 0)
    for (int i = 0; i < 16; ++i)
      s.note(kLeadChannel, keys[i % keys.size()] + ((i / 3) % 2) * 12, t + i * 0.25, 0.2, jitter(r, 58));
  if (g.pad_program >= 0) play_chord(s, kPadChannel, voice_chord(b.chord, b.tonic, 48), t, 4, 48, r);
}

void play_reggae(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody&) {
  const double t = b.start;
  // Steppers (kick on every beat) or rockers (1 and 3); the rim shot marks beat 3 as in the one drop.
  for (int i = 0; i < 4; ++i)
    if (b.variant != 1 || i % 2 == 0) s.hit(kKick, t + i, jitter(r, 122, 3));
  s.hit(kSideStick, t + 2, jitter(r, 112, 3));
  if (b.variant == 1) s.hit(kSnare, t + 1, 70), s.hit(kSnare, t + 3, 70);
  for (double p = 0; p < 4; p += 0.5)
    if (!(b.fill && p >= 3)) s.hit(kClosedHat, t + p, jitter(r, std::fmod(p, 1.0) == 0 ? 72 : 56));
  if (b.fill)
    for (int i = 0; i < 4; ++i) s.hit(i % 2 ? kTomMid : kSnare, t + 3 + i * 0.25, 86 + 8 * i);
  // The skank on the off-beats, the organ bubble on the off-16ths.
  const auto keys = voice_chord(b.chord, b.tonic, 60);
  for (int i = 0; i < 4; ++i) play_chord(s, kChordChannel, keys, t + i + 0.5, 0.2, 92, r);
  const auto organ = voice_chord(b.chord, b.tonic, 55);
  for (int i = 0; i < 4; ++i) play_chord(s, kPadChannel, organ, t + i + 0.25, 0.2, 50, r);
  const int bass = bass_key(b, 33);
  s.note(kBassChannel, bass, t, 1.0, jitter(r, 112, 3));
  s.note(kBassChannel, bass + 7, t + 1.5, 0.5, jitter(r, 100));
  s.note(kBassChannel, bass + 12, t + 2, 0.75, jitter(r, 104));
  s.note(kBassChannel, bass + (b.chord.intervals[1] == 3 ? 3 : 4), t + 3, 0.5, jitter(r, 100));
}

void play_ballet(Score& s, const GenreSpec&, const Bar& b, Rng& r, Melody& melody) {
  const double t = b.start;
  // Left hand: a bass note on the downbeat, chord tones on every other beat (firm, so the pulse is audible),
  // soft alberti eighths between.
  const int bass = bass_key(b, 36);
  const auto keys = voice_chord(b.chord, b.tonic, 48);
  s.note(kChordChannel, bass, t, 1.0, jitter(r, 108, 3));
  for (int i = 1; i < b.beats; ++i) play_chord(s, kChordChannel, keys, t + i, 0.5, 92, r);
  for (int i = 0; i < b.beats; ++i) s.note(kChordChannel, keys.back(), t + i + 0.5, 0.4, jitter(r, 56));
  play_chord(s, kPadChannel, voice_chord(b.chord, b.tonic, 55), t, b.beats, 46, r);
  melody.play(s, kLeadChannel, b, r, 88);
}

// ---- rendering -------------------------------------------------------------------------------------------------

void quiet_fluidsynth_logs() {
  static std::once_flag once;
  // Warnings (missing presets, voice stealing) would go to stderr from a library call; errors still do.
  std::call_once(once, [] {
    fluid_set_log_function(FLUID_WARN, nullptr, nullptr);
    fluid_set_log_function(FLUID_INFO, nullptr, nullptr);
    fluid_set_log_function(FLUID_DBG, nullptr, nullptr);
  });
}

struct FluidDeleter {
  void operator()(fluid_settings_t* s) const { delete_fluid_settings(s); }
  void operator()(fluid_synth_t* s) const { delete_fluid_synth(s); }
};

void select_program(fluid_synth_t* synth, int sfont, int channel, int bank, int program) {
  if (program < 0) return;
  if (fluid_synth_program_select(synth, channel, sfont, bank, program) != FLUID_OK && bank == 128)
    fluid_synth_program_select(synth, channel, sfont, 128, 0);  // a soundfont without that kit: the standard one
}

std::vector<float> render(const std::string& soundfont, const GenreSpec& g, const std::vector<NoteEvent>& events,
                          int64_t total_frames) {
  quiet_fluidsynth_logs();
  std::unique_ptr<fluid_settings_t, FluidDeleter> settings(new_fluid_settings());
  if (!settings) throw std::runtime_error("fluidsynth: cannot create settings");
  fluid_settings_t* st = settings.get();
  // Determinism: one rendering thread, no reverb or chorus (their state would need flushing), float output
  // (dither is applied only to 16-bit output). Polyphony high enough that no voice is stolen.
  fluid_settings_setnum(st, "synth.sample-rate", kRenderRate);
  fluid_settings_setint(st, "synth.cpu-cores", 1);
  fluid_settings_setint(st, "synth.reverb.active", 0);
  fluid_settings_setint(st, "synth.chorus.active", 0);
  fluid_settings_setint(st, "synth.polyphony", 512);
  fluid_settings_setint(st, "synth.lock-memory", 0);
  fluid_settings_setint(st, "synth.dynamic-sample-loading", 1);  // load only the samples of the presets used
  fluid_settings_setnum(st, "synth.gain", 0.4);
  std::unique_ptr<fluid_synth_t, FluidDeleter> synth_ptr;
  {
    // The first synthesizer of the process fills fluidsynth's dither table from rand(): not while flite draws.
    std::lock_guard<std::mutex> lock(runtime::c_rand_mutex());
    synth_ptr.reset(new_fluid_synth(st));
  }
  if (!synth_ptr) throw std::runtime_error("fluidsynth: cannot create a synthesizer");
  fluid_synth_t* synth = synth_ptr.get();
  const int sfont = fluid_synth_sfload(synth, soundfont.c_str(), 0);
  if (sfont == FLUID_FAILED) throw UserError(file_error(soundfont, "fluidsynth cannot load this SoundFont"));

  select_program(synth, sfont, kBassChannel, 0, g.bass_program);
  select_program(synth, sfont, kChordChannel, 0, g.chord_program);
  select_program(synth, sfont, kLeadChannel, 0, g.lead_program);
  select_program(synth, sfont, kPadChannel, 0, g.pad_program);
  if (g.drum_kit >= 0) select_program(synth, sfont, kDrumChannel, 128, g.drum_kit);
  // Mix: drums and bass carry the pulse; harmony sits under them.
  const int volume[16] = {100, 84, 90, 70, 0, 0, 0, 0, 0, 118, 0, 0, 0, 0, 0, 0};
  for (int ch : {kBassChannel, kChordChannel, kLeadChannel, kPadChannel, kDrumChannel}) {
    fluid_synth_cc(synth, ch, 7, volume[ch]);
    fluid_synth_cc(synth, ch, 10, 64);
  }

  std::vector<float> left(static_cast<size_t>(total_frames)), right(static_cast<size_t>(total_frames));
  int64_t done = 0;
  auto render_to = [&](int64_t frame) {
    while (done < frame) {
      const int n = static_cast<int>(std::min<int64_t>(frame - done, 4096));
      fluid_synth_write_float(synth, n, left.data() + done, 0, 1, right.data() + done, 0, 1);
      done += n;
    }
  };
  for (const auto& e : events) {
    render_to(std::min(e.frame, total_frames));
    if (e.velocity > 0) fluid_synth_noteon(synth, e.channel, e.key, e.velocity);
    else fluid_synth_noteoff(synth, e.channel, e.key);
  }
  render_to(total_frames);
  std::vector<float> mono(static_cast<size_t>(total_frames));
  for (size_t i = 0; i < mono.size(); ++i) mono[i] = 0.5f * (left[i] + right[i]);
  return mono;
}

// std::hash is implementation-defined; this one is fixed.
uint64_t fnv1a(const std::string& s) {
  uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : s) h = (h ^ c) * 1099511628211ULL;
  return h;
}

const GenreSpec& find_genre(const std::string& genre) {
  for (const auto& g : genre_specs())
    if (g.name == genre) return g;
  std::string names;
  for (const auto& g : genre_specs()) names += (names.empty() ? "" : ", ") + g.name;
  throw UserError("music genre " + quote(genre) + " is unknown; known genres: " + names);
}

}  // namespace

std::vector<std::string> music_genres() {
  std::vector<std::string> names;
  for (const auto& g : genre_specs()) names.push_back(g.name);
  return names;
}

std::string default_soundfont() {
  const std::string path = "/usr/share/sounds/sf2/FluidR3_GM.sf2";
  if (!fs::exists(path))
    throw UserError(file_error(path,
                               "General-MIDI SoundFont not found; install the Debian package fluid-soundfont-gm"));
  return path;
}

MusicPiece compose_music(const std::string& genre, uint64_t seed, double duration_seconds,
                         const std::string& soundfont) {
  const GenreSpec& g = find_genre(genre);
  if (!(duration_seconds > 0 && duration_seconds <= 3600))
    throw UserError("music duration " + std::to_string(duration_seconds) + " s: expected a value in (0, 3600]");
  if (!fs::exists(soundfont)) throw UserError(file_error(soundfont, "SoundFont not found"));
  // Checked here rather than by fluidsynth, which prints its own errors (and libinstpatch's) for a bad file.
  std::string head(12, '\0');
  std::ifstream file(soundfont, std::ios::binary);
  file.read(&head[0], 12);
  head.resize(static_cast<size_t>(std::max<std::streamsize>(0, file.gcount())));
  if (head.size() < 12 || head.compare(0, 4, "RIFF") != 0 || head.compare(8, 4, "sfbk") != 0)
    throw UserError(file_error(soundfont, "fluidsynth cannot load this SoundFont (not a SoundFont 2 RIFF file)"));

  // Every draw comes from this one generator, in a fixed order: that is what makes a seed a piece.
  Rng rng(seed ^ (fnv1a(g.name) * 0x2545F4914F6CDD1DULL));
  MusicPiece piece;
  piece.genre = g.name;
  piece.seed = seed;
  piece.duration = duration_seconds;
  piece.sample_rate = kOutputRate;
  piece.bpm = std::round(rng.range(g.bpm_lo, g.bpm_hi) * 10.0) / 10.0;
  piece.beats_per_bar = g.meters[rng.below(static_cast<int>(g.meters.size()))];
  const int tonic = rng.below(12);
  const bool minor = g.modes[rng.below(static_cast<int>(g.modes.size()))];
  piece.key = std::string(kNoteNames[tonic]) + (minor ? " minor" : " major");
  // A progression written for the other mode is used as written: the chords carry their own qualities.
  const Progression& prog = g.progressions[rng.below(static_cast<int>(g.progressions.size()))];
  const int bars_per_chord = g.bars_per_chord[rng.below(static_cast<int>(g.bars_per_chord.size()))];
  const int variant = rng.below(3);
  const int lead_low = g.name == "rock" ? 52 : 60;

  const double spb = 60.0 / piece.bpm;
  const int64_t total_frames = std::llround(duration_seconds * kRenderRate);
  const int n_beats = static_cast<int>(std::ceil(duration_seconds / spb - 1e-9));
  const int n_bars = (n_beats + piece.beats_per_bar - 1) / piece.beats_per_bar;
  Score score(piece.bpm, g.swing, total_frames);
  Melody melody(rng, piece.beats_per_bar, tonic, minor, lead_low);

  std::vector<bool> fill_bar(static_cast<size_t>(n_bars), false);
  for (int bar = 0; bar < n_bars; ++bar) {
    Bar b;
    b.index = bar;
    b.start = static_cast<double>(bar * piece.beats_per_bar);
    b.beats = piece.beats_per_bar;
    b.chord = prog[static_cast<size_t>((bar / bars_per_chord) % static_cast<int>(prog.size()))];
    b.tonic = tonic + 48;  // voicing helpers fold into their own octave ranges
    b.minor = minor;
    b.phrase_start = bar % 4 == 0;
    b.fill = bar % 4 == 3 && rng.chance(g.fill_chance);
    b.variant = variant;
    b.section = (bar / 8) % 2;
    fill_bar[static_cast<size_t>(bar)] = b.fill;
    if (b.fill) piece.fill_bars.push_back(bar);
    if (g.name == "house") play_house(score, g, b, rng);
    else if (g.name == "hiphop") play_hiphop(score, g, b, rng, melody);
    else if (g.name == "waltz") play_waltz(score, g, b, rng, melody);
    else if (g.name == "rock") play_rock(score, g, b, rng, melody);
    else if (g.name == "salsa") play_salsa(score, g, b, rng, melody);
    else if (g.name == "techno") play_techno(score, g, b, rng, melody);
    else if (g.name == "reggae") play_reggae(score, g, b, rng, melody);
    else play_ballet(score, g, b, rng, melody);
  }

  // Timing metadata, from the same beat grid the notes were placed on (swing moves only off-beat 16ths).
  const bool backbeat = piece.beats_per_bar == 4 && g.drum_kit >= 0;
  const int fill_beats = g.name == "rock" ? 2 : 1;  // rock fills run over the last two beats, the others one
  for (int i = 0; i < n_beats; ++i) {
    const double t = i * spb;
    if (t >= duration_seconds) break;
    const int bar = i / piece.beats_per_bar, in_bar = i % piece.beats_per_bar;
    piece.beat_times.push_back(t);
    double accent = 0.4;
    if (in_bar == 0) {
      piece.downbeat_times.push_back(t);
      accent = bar % 4 == 0 ? 1.0 : 0.85;
    } else if (fill_bar[static_cast<size_t>(bar)] && in_bar >= piece.beats_per_bar - fill_beats) {
      accent = 0.9;
    } else if (backbeat && in_bar % 2 == 1) {
      accent = 0.6;
    }
    piece.accents.push_back(accent);
  }

  const auto rendered = render(soundfont, g, score.sorted(), total_frames);
  const int64_t out_frames = std::llround(duration_seconds * kOutputRate);
  const torch::Tensor resampled = io::resample(
      torch::from_blob(const_cast<float*>(rendered.data()), {static_cast<int64_t>(rendered.size())}, torch::kFloat32),
      kRenderRate, kOutputRate);
  std::vector<float> audio(static_cast<size_t>(out_frames), 0.0f);
  std::copy_n(resampled.data_ptr<float>(), std::min<int64_t>(out_frames, resampled.size(0)), audio.begin());
  // A 20 ms fade-out: notes cut by the end of the piece would otherwise click.
  const int64_t fade = std::min<int64_t>(out_frames, kOutputRate / 50);
  for (int64_t i = 0; i < fade; ++i) audio[static_cast<size_t>(out_frames - 1 - i)] *= static_cast<float>(i) / fade;
  float peak = 0.0f;
  for (float v : audio) peak = std::max(peak, std::fabs(v));
  if (peak > 0.0f)
    for (float& v : audio) v *= 0.9f / peak;
  piece.audio = torch::from_blob(audio.data(), {out_frames}, torch::kFloat32).clone();
  return piece;
}

}  // namespace ude2::synth
