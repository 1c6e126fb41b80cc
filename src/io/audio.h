// Audio decoding for the speech and music conditions: any container libsndfile reads (WAV PCM/float,
// FLAC, Ogg Vorbis/Opus, MP3, AIFF, ...), detected from the file's content, never its name (BEAT ships an
// MP3 stream named .wav). The result is mono float32 at the rate the encoders expect (16 kHz by default).
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <string>
#include <vector>

namespace ude2::io {

// The rate of every waveform inside ude2 (Condition::waveform, the audio encoders' input, the synthetic
// world's renders): 16 kHz.
inline constexpr int kAudioRate = 16000;

struct AudioClip {
  torch::Tensor samples;        // [N] float32, mono (channels averaged), nominally in [-1, 1], at `rate`
  int rate = 0;                 // sample rate of `samples` (the requested target rate)
  int original_rate = 0;        // sample rate of the file
  int channels = 0;             // channels in the file
  int64_t original_frames = 0;  // frames decoded from the file, at original_rate
  std::string format;           // what libsndfile found, e.g. "WAV (Microsoft) / Signed 16 bit PCM"
  double duration() const { return rate > 0 ? static_cast<double>(samples.size(0)) / rate : 0.0; }
  double original_duration() const {
    return original_rate > 0 ? static_cast<double>(original_frames) / original_rate : 0.0;
  }
};

// Decode `path`, downmix by averaging channels, resample to `target_rate` with libsamplerate
// (SRC_SINC_MEDIUM_QUALITY: the same 97 dB stop band as BEST with a 90% instead of 97% pass band, ~3x faster;
// what is lost is above 0.45 * target_rate, i.e. 7.2-8 kHz at 16 kHz, where speech and music features
// put almost no weight). UserError "PATH: not a recognised audio file (...)" for anything else.
AudioClip decode_audio(const std::string& path, int target_rate = kAudioRate);

// Resample mono `samples` ([N], any float type) from `from_rate` to `to_rate` Hz with libsamplerate at the
// quality decode_audio uses (SRC_SINC_MEDIUM_QUALITY). The result is [round(N * to_rate / from_rate)] float32:
// the converter's flushed tail is padded with zeros or trimmed to that length. Equal rates return a float32 copy.
// UserError for a rate <= 0 or input that is not 1-D.
torch::Tensor resample(const torch::Tensor& samples, double from_rate, double to_rate);

enum class WavEncoding { pcm16, pcm24, pcm32, float32 };

// Write a WAV atomically (temporary name + rename). `samples`: [N] mono or [C, N] channels-first,
// any float type, values in [-1, 1] (PCM encodings clip beyond that).
void write_wav(const std::string& path, const torch::Tensor& samples, int rate,
               WavEncoding encoding = WavEncoding::pcm16);

// Beats and tempo of a mono waveform [N] at `sample_rate` by aubio's tempo tracker ("default" method, window
// 1024, hop 512) on the waveform resampled to 44.1 kHz. The one beat tracker of ude2: the music encoder's
// beat channel, BAS's music beats and the synthetic world's checks all use it. UserError for a waveform that is
// not 1-D or is empty.
struct BeatTrack {
  double bpm = 0;                  // aubio's final tempo estimate (0: no beat found)
  std::vector<double> beat_times;  // seconds
};
BeatTrack track_beats(const torch::Tensor& wave, int64_t sample_rate);

}  // namespace ude2::io
