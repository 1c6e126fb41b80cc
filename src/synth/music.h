// Procedural music for the synthetic world (music -> dance): pieces composed from genre rules and rendered with
// real General-MIDI instruments through libfluidsynth, in-process. The timing metadata (beats, downbeats,
// accents) is exact by construction, so the dance written on top of it can land on the beats.
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <string>
#include <vector>

#include "io/audio.h"

namespace ude2::synth {

struct MusicPiece {
  std::string genre;                   // one of music_genres()
  uint64_t seed = 0;                   // the seed it was composed from
  double bpm = 0;                      // beats per minute, constant through the piece
  int beats_per_bar = 4;               // 4, or 3 for the waltz (and some ballet pieces)
  double duration = 0;                 // seconds; audio.size(0) == round(duration * sample_rate)
  std::string key;                     // e.g. "A minor"
  std::vector<double> beat_times;      // seconds, every beat in [0, duration); beat 0 is at 0
  std::vector<double> downbeat_times;  // seconds, the first beat of each bar (a subset of beat_times)
  std::vector<double> accents;         // one per beat, 0..1: phrase starts (every 4 bars) 1, other downbeats
                                       // 0.85, beats of a drum fill 0.9, backbeats 0.6, other beats 0.4
  std::vector<int> fill_bars;          // bars (0-based) that end in a drum fill
  torch::Tensor audio;                 // [N] float32 mono, peak-normalised to 0.9
  int sample_rate = io::kAudioRate;
};

// The genres compose_music accepts, in a fixed order.
std::vector<std::string> music_genres();

// FluidR3_GM.sf2 from Debian's fluid-soundfont-gm; UserError naming the package when it is not installed.
std::string default_soundfont();

// Compose and render one piece: notes are placed on an exact beat grid (swing moves only off-beat 16ths) and
// fluidsynth starts them at its next 64-frame block, i.e. within 1.5 ms. Deterministic: the same genre, seed, duration and soundfont give bit-identical
// samples. Each call loads the soundfont's presets afresh (~0.2 s for FluidR3_GM), so no state carries over.
// UserError for an unknown genre (listing the genres), a duration outside (0, 3600] s, or a soundfont that is
// missing or is not a SoundFont 2 file fluidsynth can load.
MusicPiece compose_music(const std::string& genre, uint64_t seed, double duration_seconds,
                         const std::string& soundfont = default_soundfont());

}  // namespace ude2::synth
