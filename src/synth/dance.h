// Dances for the synthetic world (music -> dance): a genre-specific move vocabulary whose kinematic beats (the
// keys of the movement, where every joint comes to rest before the next move) are placed on the piece's beats
// with a human-like timing jitter, bigger moves on accents and downbeats.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "motion/clip.h"
#include "synth/music.h"

namespace ude2::synth {

// Two-letter music-id code of a genre ("house" -> "HO"); UserError for a genre without one.
std::string genre_code(const std::string& genre);

// The moves a genre's dances are made of (names, for labels and dataset cards).
std::vector<std::string> dance_moves(const std::string& genre);

struct Dance {
  MotionClip clip;                 // 30 fps, smplx55 with per-dancer proportions, round(duration * 30) frames
  std::vector<double> key_times;   // seconds: the kinematic beats (a music beat + jitter each)
  std::vector<std::string> moves;  // the move of each bar
};

// A dance for `piece`, a pure function of (piece timing, genre, seed). `jitter_ms`: standard deviation of the
// key times around the beats.
Dance make_dance(const MusicPiece& piece, uint64_t seed, double jitter_ms = 20.0);

}  // namespace ude2::synth
