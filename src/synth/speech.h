// Synthetic speech for the synthetic world (speech -> gesture): flite voices run in-process, with word timings
// and per-word emphasis read from the utterance, so gesture strokes can be placed on the words by construction.
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <string>
#include <vector>

#include "io/audio.h"

namespace ude2::synth {

struct SpokenWord {
  std::string text;           // the word as flite normalised it (lower case; numbers spelled out)
  double start = 0;           // seconds: the start of the word's first segment (the previous word's end unless a
                              // pause lies between them)
  double end = 0;             // seconds: the end of the word's last segment
  double emphasis = 0;        // 0..1: function words 0.2, content words 0.5, +0.15 where flite predicts a pitch
                              // accent; at least 0.7 before a pause, 0.85 sentence-final; *marked* words 1
  bool before_pause = false;  // a "pau" segment follows the word (punctuation, or the end of the text)
};

struct SpeechClip {
  int speaker = 0;      // index into speakers()
  std::string text;     // the text as given (with any *emphasis* marks)
  torch::Tensor audio;  // [N] float32 mono in [-1, 1]
  int sample_rate = io::kAudioRate;
  std::vector<SpokenWord> words;  // in order, non-overlapping, inside [0, duration]
  double duration = 0;            // seconds, audio.size(0) / sample_rate
};

struct SpeakerStyle {
  int id = 0;
  std::string voice;        // flite voice: kal (diphone, 8 kHz), awb, rms, slt (clustergen, 16 kHz)
  double f0_mean = 0;       // target mean F0 in Hz (int_f0_target_mean); rms ignores it and keeps its own ~100 Hz
  double f0_stddev = 0;     // target F0 spread in Hz (int_f0_target_stddev)
  double rate = 1;          // speaking rate, > 1 faster (flite's duration_stretch is 1 / rate)
  std::string description;  // one line, for logs and dataset cards
};

// The fixed speaker table (6 speakers from the 4 voices); SpeakerStyle::id is the index.
std::vector<SpeakerStyle> speakers();

// `count` sentences from templates and a vocabulary, drawn from `seed` (same seed, same text). Commas, semicolons,
// dashes and full stops create pauses; some words are marked *like this* for emphasis.
std::string make_sentences(uint64_t seed, int count);

// Speak `text` with speaker `speaker`. Words written *like this* are emphasised (the marks are not spoken).
// Marked words are also made 4 dB louder, so the emphasis is audible. Deterministic: the same text and speaker
// give bit-identical samples (the C library's rand(), from which flite's clustergen voices draw their noise
// excitation, is reseeded from the text under the lock). Thread-safe: calls are serialised, flite voices being
// shared mutable objects. UserError for an unknown speaker or a text with no words.
SpeechClip synthesize_speech(const std::string& text, int speaker);

// Median F0 in Hz over voiced frames (normalised autocorrelation, 40 ms frames, 60-400 Hz); 0 if none is voiced.
double estimate_pitch(const torch::Tensor& audio, int rate);

}  // namespace ude2::synth
