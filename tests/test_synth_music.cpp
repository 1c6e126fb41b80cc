#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <set>
#include <torch/torch.h>

#include "core/error.h"
#include "helpers.h"
#include "io/audio.h"
#include "synth/music.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

double median(std::vector<double> v) {
  if (v.empty()) return 1e9;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// Distance from each detected beat (after the tracker's warm-up) to the nearest point of `grid`.
double median_distance(const std::vector<double>& detected, const std::vector<double>& grid, double skip) {
  std::vector<double> d;
  for (double t : detected) {
    if (t < skip) continue;
    double best = 1e9;
    for (double g : grid) best = std::min(best, std::fabs(t - g));
    d.push_back(best);
  }
  return median(d);
}
}  // namespace

TEST_CASE("music: the genre list, and errors for an unknown genre, a bad duration, a missing soundfont", "[music]") {
  const auto genres = synth::music_genres();
  CHECK(genres.size() >= 6);
  CHECK(std::find(genres.begin(), genres.end(), "waltz") != genres.end());
  CHECK_THAT(error_of([] { synth::compose_music("polka", 1, 2.0); }),
             Contains("'polka'") && Contains("house") && Contains("ballet"));
  CHECK_THAT(error_of([] { synth::compose_music("house", 1, 0.0); }), Contains("duration") && Contains("(0, 3600]"));
  CHECK_THAT(error_of([] { synth::compose_music("house", 1, 2.0, "/nonexistent/gm.sf2"); }),
             Contains("/nonexistent/gm.sf2") && Contains("SoundFont not found"));
  test::TempDir dir("synth-music-badsf");
  const auto bad = dir.write("bad.sf2", "this is not a soundfont");
  CHECK_THAT(error_of([&] { synth::compose_music("house", 1, 2.0, bad); }), Contains(bad) && Contains("cannot load"));
  CHECK_THAT(synth::default_soundfont(), Contains("FluidR3_GM.sf2"));
}

TEST_CASE("music: timing metadata is exact and consistent with the audio", "[music]") {
  const auto p = synth::compose_music("waltz", 11, 6.0);
  CHECK(p.genre == "waltz");
  CHECK(p.beats_per_bar == 3);
  CHECK(p.bpm >= 84);
  CHECK(p.bpm <= 100);
  CHECK(p.sample_rate == 16000);
  REQUIRE(p.audio.dim() == 1);
  CHECK(p.audio.size(0) == 96000);
  CHECK(p.audio.dtype() == torch::kFloat32);
  CHECK(torch::isfinite(p.audio).all().item<bool>());
  CHECK(p.audio.abs().max().item<float>() == Approx(0.9f).margin(1e-4));
  REQUIRE(!p.beat_times.empty());
  const double spb = 60.0 / p.bpm;
  CHECK(p.beat_times.front() == 0.0);
  CHECK(p.beat_times.back() < p.duration);
  CHECK(p.beat_times.back() + spb >= p.duration - 1e-9);  // every beat in [0, duration)
  for (size_t i = 1; i < p.beat_times.size(); ++i) CHECK(p.beat_times[i] - p.beat_times[i - 1] == Approx(spb));
  REQUIRE(p.accents.size() == p.beat_times.size());
  for (double a : p.accents) CHECK((a >= 0.0 && a <= 1.0));
  CHECK(p.accents[0] == 1.0);
  REQUIRE(p.downbeat_times.size() == (p.beat_times.size() + 2) / 3);
  for (size_t b = 0; b < p.downbeat_times.size(); ++b) CHECK(p.downbeat_times[b] == p.beat_times[b * 3]);
  CHECK_THAT(p.key, Contains("major") || Contains("minor"));
  // Written out it decodes to the same length (what the AIST++-style writer will do with it).
  test::TempDir dir("synth-music-wav");
  io::write_wav(dir.file("waltz.wav"), p.audio, p.sample_rate);
  CHECK(io::decode_audio(dir.file("waltz.wav")).samples.size(0) == 96000);
}

TEST_CASE("music: accents mark phrases, downbeats, backbeats and fills", "[music]") {
  bool found_fill = false;
  for (uint64_t seed = 0; seed < 6 && !found_fill; ++seed) {
    const auto p = synth::compose_music("rock", seed, 8.0);  // 4 bars or more: bar 3 may end in a fill
    REQUIRE(p.beat_times.size() >= 16);
    const std::set<int> fills(p.fill_bars.begin(), p.fill_bars.end());
    for (size_t i = 0; i < 16; ++i) {
      const int bar = static_cast<int>(i / 4), beat = static_cast<int>(i % 4);
      INFO("seed " << seed << " beat " << i);
      if (beat == 0) CHECK(p.accents[i] == (bar == 0 ? 1.0 : 0.85));
      else if (fills.count(bar) && beat >= 2) CHECK(p.accents[i] == 0.9);
      else CHECK(p.accents[i] == (beat % 2 == 1 ? 0.6 : 0.4));
    }
    for (int b : p.fill_bars) CHECK(b % 4 == 3);
    found_fill = !fills.empty();
  }
  CHECK(found_fill);
}

TEST_CASE("music: the same seed gives bit-identical samples, another seed another piece", "[music]") {
  const auto a = synth::compose_music("salsa", 5, 3.0);
  const auto b = synth::compose_music("salsa", 5, 3.0);
  const auto c = synth::compose_music("salsa", 6, 3.0);
  CHECK(torch::equal(a.audio, b.audio));
  CHECK(a.bpm == b.bpm);
  CHECK(a.key == b.key);
  CHECK(a.beat_times == b.beat_times);
  REQUIRE(c.audio.size(0) == a.audio.size(0));
  CHECK_FALSE(torch::equal(a.audio, c.audio));
}

TEST_CASE("music: tempo follows each genre's range and varies with the seed", "[music]") {
  // The metadata is fixed before rendering, so a very short piece is enough to see each genre's draws.
  for (const auto& genre : synth::music_genres()) {
    std::vector<double> bpms;
    for (uint64_t seed = 0; seed < 2; ++seed) bpms.push_back(synth::compose_music(genre, seed, 0.25).bpm);
    INFO(genre);
    const auto [lo, hi] = std::minmax_element(bpms.begin(), bpms.end());
    CHECK(*lo >= 60);
    CHECK(*hi <= 140);
    CHECK(*hi > *lo);
  }
  CHECK(synth::compose_music("techno", 1, 0.25).bpm >= 128);
  CHECK(synth::compose_music("reggae", 1, 0.25).bpm <= 90);
}

TEST_CASE("music: aubio finds each genre's composed tempo and beats", "[music][slow]") {
  std::printf("\n%-8s %6s %6s %6s %9s %9s %6s\n", "genre", "bpm", "aubio", "ratio", "beats", "median_ms", "level");
  for (uint64_t seed : {7, 21, 1234})
    for (const auto& genre : synth::music_genres()) {
      const auto p = synth::compose_music(genre, seed, 25.0);
      const auto track = io::track_beats(p.audio, p.sample_rate);
      const double bpm = track.bpm;
      const auto& detected = track.beat_times;
      const double ratio = bpm / p.bpm;
      // aubio may lock on the beat, twice it or half it; beats are compared at the level it chose.
      const bool doubled = std::fabs(ratio - 2.0) <= 0.1;
      std::vector<double> grid = p.beat_times;
      if (doubled)
        for (double t : p.beat_times) grid.push_back(t + 30.0 / p.bpm);
      const double dist = median_distance(detected, grid, 3.0);
      std::printf("%-8s %6.1f %6.1f %6.3f %9zu %9.1f %6s\n", genre.c_str(), p.bpm, bpm, ratio, detected.size(),
                  dist * 1000, doubled ? "x2" : (std::fabs(ratio - 0.5) <= 0.025 ? "x0.5" : "x1"));
      INFO(genre << " seed " << seed << ": composed " << p.bpm << " bpm, aubio " << bpm << " bpm, median beat distance "
                 << dist * 1000 << " ms");
      const bool tempo_ok = std::fabs(ratio - 1.0) <= 0.05 || doubled || std::fabs(ratio - 0.5) <= 0.025;
      CHECK(tempo_ok);
      CHECK(detected.size() >= 10);
      CHECK(dist < 0.070);
    }
}
