// Audio front ends: analytic and hand-computed cases, the tempo of a real loop, onsets of a click track,
// and the on-disk feature cache.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <torch/torch.h>

#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "encoders/audio_features.h"
#include "encoders/feature_cache.h"
#include "helpers.h"
#include "io/audio.h"

using namespace ude2::encoders;

namespace {

torch::Tensor tone(double hz, double seconds, int rate = 16000, double amplitude = 0.5) {
  const auto n = static_cast<int64_t>(seconds * rate);
  return (torch::sin(torch::arange(n, torch::kFloat64) * (2 * M_PI * hz / rate)) * amplitude).to(torch::kFloat32);
}

// Local maxima of `x` above `threshold`, as indices.
std::vector<int64_t> peaks(const torch::Tensor& x, double threshold) {
  std::vector<int64_t> out;
  auto a = x.accessor<float, 1>();
  for (int64_t i = 1; i + 1 < x.size(0); ++i)
    if (a[i] > threshold && a[i] >= a[i - 1] && a[i] > a[i + 1]) out.push_back(i);
  return out;
}

}  // namespace

TEST_CASE("[features] mel scales at hand-computed points", "[features]") {
  // Slaney: 200/3 Hz per mel below 1 kHz, then 27 mels per factor 6.4.
  CHECK(hz_to_mel(1000, "slaney") == Approx(15.0));
  CHECK(hz_to_mel(500, "slaney") == Approx(7.5));
  CHECK(hz_to_mel(6400, "slaney") == Approx(15.0 + 27.0));
  CHECK(mel_to_hz(42.0, "slaney") == Approx(6400.0));
  // HTK: 2595 log10(1 + f / 700); f = 700 gives 2595 log10(2).
  CHECK(hz_to_mel(700, "htk") == Approx(781.1712));
  CHECK(mel_to_hz(hz_to_mel(3210.0, "htk"), "htk") == Approx(3210.0));
  CHECK(mel_to_hz(hz_to_mel(3210.0, "slaney"), "slaney") == Approx(3210.0));
}

TEST_CASE("[features] mel filterbank shapes and normalisation", "[features]") {
  AudioFrontEndOptions o;  // 16 kHz, n_fft 1024, 80 slaney bands
  const auto fb = mel_filterbank(o);
  REQUIRE(fb.sizes() == torch::IntArrayRef({80, 513}));
  CHECK(fb.min().item<float>() >= 0.0f);
  // Slaney triangles have unit area in Hz: sum of weights x bin width ~ 1 for bands several bins wide.
  const double df = 16000.0 / 1024;
  for (int64_t m = 60; m < 80; ++m) CHECK(fb[m].sum().item<double>() * df == Approx(1.0).epsilon(0.03));
  o.mel_scale = "htk";
  const auto htk = mel_filterbank(o);
  // HTK triangles peak at 1 (reached within a bin of the centre for the wide upper bands).
  CHECK(htk.max().item<float>() <= 1.0f + 1e-6f);
  CHECK(htk[79].max().item<float>() > 0.95f);
  const auto centers = mel_band_centers(o);
  REQUIRE(centers.size() == 80);
  CHECK(centers.back() < 8000.0);
}

TEST_CASE("[features] a pure tone lands in the right STFT bin, mel band and chroma class", "[features]") {
  AudioFrontEndOptions o;
  const auto wave = tone(1000.0, 1.0);
  const auto power = power_spectrogram(wave, o);
  REQUIRE(power.sizes() == torch::IntArrayRef({513, 101}));  // 1 + 16000 / 160 centred frames
  // 1000 Hz * 1024 / 16000 = bin 64 exactly.
  CHECK(power.mean(1).argmax().item<int64_t>() == 64);
  for (double hz : {300.0, 1000.0, 3000.0}) {
    const auto lm = log_mel(power_spectrogram(tone(hz, 1.0), o), o);
    const int64_t band = lm.narrow(1, 5, 90).mean(1).argmax().item<int64_t>();
    const auto centers = mel_band_centers(o);
    int64_t nearest = 0;
    for (size_t m = 0; m < centers.size(); ++m)
      if (std::abs(centers[m] - hz) < std::abs(centers[static_cast<size_t>(nearest)] - hz))
        nearest = static_cast<int64_t>(m);
    INFO(hz << " Hz: band " << band << " nearest centre band " << nearest);
    CHECK(std::abs(band - nearest) <= 1);
  }
  // Chroma: A4 = 440 Hz is class 9, C4 = 261.63 Hz class 0, G4 = 392 Hz class 7 (C = 0).
  for (auto [hz, cls] : {std::pair<double, int64_t>{440.0, 9}, {261.63, 0}, {392.0, 7}, {880.0, 9}}) {
    o.n_fft = 4096;  // semitone resolution at 262 Hz needs ~4 Hz bins
    const auto c = chroma(power_spectrogram(tone(hz, 1.0), o), o);
    REQUIRE(c.size(0) == 12);
    const auto mid = c.narrow(1, 10, c.size(1) - 20);
    INFO(hz << " Hz");
    CHECK((mid.argmax(0) == cls).all().item<bool>());
    CHECK(mid.max().item<float>() == Approx(1.0f));  // each frame scaled to a maximum of 1
  }
}

TEST_CASE("[features] DCT-II orthonormal and MFCC of a flat spectrum", "[features]") {
  const auto d = dct_matrix(8, 8);
  CHECK(torch::allclose(torch::matmul(d, d.t()), torch::eye(8), 1e-5, 1e-5));
  // Hand-computed: row 0 = 1/sqrt(8), row 1 entry 0 = sqrt(2/8) cos(pi/16).
  CHECK(d[0][3].item<float>() == Approx(1.0 / std::sqrt(8.0)));
  CHECK(d[1][0].item<float>() == Approx(0.5 * std::cos(M_PI / 16)));
  // A flat log-mel of -20 dB in 40 bands: c0 = sqrt(40) * -20, every other coefficient 0.
  const auto flat = torch::full({40, 3}, -20.0f);
  const auto c = mfcc(flat, 13);
  REQUIRE(c.sizes() == torch::IntArrayRef({13, 3}));
  CHECK(c[0][1].item<float>() == Approx(std::sqrt(40.0) * -20.0).epsilon(1e-5));
  CHECK(c.narrow(0, 1, 12).abs().max().item<float>() < 1e-3f);
}

TEST_CASE("[features] onsets of a synthetic click track land on the clicks", "[features]") {
  AudioFrontEndOptions o;  // 100 frames/s
  const int rate = 16000;
  auto wave = torch::randn({3 * rate}) * 1e-4;  // faint noise floor
  const std::vector<double> clicks = {0.31, 0.75, 1.2, 1.83, 2.5};
  for (double t : clicks) {
    const auto at = static_cast<int64_t>(t * rate);
    wave.narrow(0, at, 80).copy_(torch::randn({80}) * 0.5);  // a 5 ms burst
  }
  const auto env = onset_strength(log_mel(power_spectrogram(wave, o), o), o);
  const auto found = peaks(env, 0.3 * env.max().item<float>());
  REQUIRE(found.size() == clicks.size());
  for (size_t i = 0; i < clicks.size(); ++i) {
    INFO("click at " << clicks[i] << " s, onset peak at frame " << found[i]);
    CHECK(std::abs(static_cast<double>(found[i]) / stft_fps(o) - clicks[i]) <= 0.0201);  // within 2 frames
  }
}

TEST_CASE("[features] frames resampled to the motion frame rate", "[features]") {
  // A ramp 0..9 at 10 fps to 20 fps: frame i at time i / 20 s, i.e. source position i / 2.
  const auto ramp = torch::arange(10, torch::kFloat32).unsqueeze(1);
  const auto up = resample_frames(ramp, 10, 20);
  REQUIRE(up.sizes() == torch::IntArrayRef({20, 1}));
  CHECK(up[3][0].item<float>() == Approx(1.5f));
  CHECK(up[18][0].item<float>() == Approx(9.0f));
  CHECK(up[19][0].item<float>() == Approx(9.0f));  // past the last source frame: held
  const auto down = resample_frames(ramp, 10, 4);
  REQUIRE(down.size(0) == 4);
  CHECK(down[1][0].item<float>() == Approx(2.5f));

  AudioFrontEndOptions o;
  o.features = {"log_mel", "mfcc", "chroma", "onset", "beat"};
  const auto f = compute_features(tone(440.0, 2.0), o);
  CHECK(f.fps == 30.0);
  CHECK(f.frames.sizes() == torch::IntArrayRef({60, 80 + 20 + 12 + 1 + 1}));  // round(201 * 30 / 100)
  CHECK(feature_channels(o) == 114);
}

TEST_CASE("[features] tempo of the amen loop is 140 bpm", "[features]") {
  const std::string root = ude2::test::shared_data();
  if (!ude2::test::have_input(!root.empty(), "../shared/data")) return;
  const auto clip = ude2::io::decode_audio(root + "/music/loop_amen_full.flac", 16000);
  const auto beats = ude2::io::track_beats(clip.samples, 16000);
  INFO("aubio tempo " << beats.bpm << " bpm, " << beats.beat_times.size() << " beats");
  CHECK(beats.bpm == Approx(140.0).epsilon(0.03));
  REQUIRE(beats.beat_times.size() >= 8);
  // The beats it reports are spaced by one period (60 / 140 s) too.
  std::vector<double> gaps;
  for (size_t i = 1; i < beats.beat_times.size(); ++i) gaps.push_back(beats.beat_times[i] - beats.beat_times[i - 1]);
  std::nth_element(gaps.begin(), gaps.begin() + static_cast<long>(gaps.size() / 2), gaps.end());
  CHECK(gaps[gaps.size() / 2] == Approx(60.0 / 140.0).epsilon(0.05));
}

TEST_CASE("[features] option rules name the key", "[features]") {
  AudioFrontEndOptions o;
  o.n_mfcc = 90;
  CHECK(ude2::test::error_of([&] { check(o, "encoders.music.front_end"); }) ==
        "encoders.music.front_end: n_mfcc 90 must be <= n_mels 80");
  o = {};
  o.f_max = 9000;
  CHECK_THAT(ude2::test::error_of([&] { check(o, "x"); }), Catch::Contains("above the Nyquist frequency 8000 Hz"));
  o = {};
  o.win_length = 2048;
  CHECK_THAT(ude2::test::error_of([&] { check(o, "x"); }), Catch::Contains("win_length 2048 must be <= n_fft 1024"));
  CHECK_THAT(ude2::test::error_of([&] {
               power_spectrogram(torch::zeros({2, 100}), AudioFrontEndOptions{});
             }),
             Catch::Contains("expected a mono waveform [N], got 2 dimensions"));
  const auto doc = ude2::config::from_string(R"({"n_mels": 40, "mel_scale": "mel"})", "fe.json");
  CHECK_THAT(ude2::test::error_of([&] { ude2::config::parse<AudioFrontEndOptions>(doc); }),
             Catch::Contains("mel_scale") && Catch::Contains("slaney"));
}

TEST_CASE("[features] the feature cache: a second call hits, a config change misses", "[features]") {
  ude2::test::TempDir dir("feature-cache");
  const std::string wav = dir.file("tone.wav");
  ude2::io::write_wav(wav, tone(330.0, 1.0), 16000);
  FeatureCache cache(dir.file("cache"));
  AudioFrontEndOptions o;
  o.features = {"log_mel", "onset"};
  int computed = 0;
  auto compute = [&] {
    ++computed;
    return compute_features(ude2::io::decode_audio(wav, 16000).samples, o);
  };
  const auto first = cache.get(wav, o, compute);
  CHECK(computed == 1);
  CHECK(cache.misses() == 1);
  const auto second = cache.get(wav, o, compute);
  CHECK(computed == 1);  // not decoded again
  CHECK(cache.hits() == 1);
  CHECK(torch::equal(first.frames, second.frames));
  CHECK(second.fps == 30.0);
  // The same bytes under another name hit (content hash, not path).
  const std::string copy = dir.file("copy.wav");
  std::filesystem::copy_file(wav, copy);
  cache.get(copy, o, compute);
  CHECK(computed == 1);
  // Another front-end config misses.
  AudioFrontEndOptions other = o;
  other.n_mels = 40;
  const auto third = cache.get(wav, other, [&] {
    ++computed;
    return compute_features(ude2::io::decode_audio(wav, 16000).samples, other);
  });
  CHECK(computed == 2);
  CHECK(third.frames.size(1) == 41);
  // Other audio misses.
  ude2::io::write_wav(wav, tone(440.0, 1.0), 16000);
  cache.get(wav, o, compute);
  CHECK(computed == 3);
  // A corrupt entry is recomputed and rewritten.
  const std::string entry = cache.entry(wav, o);
  REQUIRE(ude2::fs::exists(entry));
  ude2::fs::write_file_atomic(entry, "not an npz");
  const auto again = cache.get(wav, o, compute);
  CHECK(computed == 4);
  CHECK(again.frames.size(1) == 81);
  cache.get(wav, o, compute);
  CHECK(computed == 4);
}
