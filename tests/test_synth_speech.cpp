#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <set>
#include <torch/torch.h>

#include "core/error.h"
#include "helpers.h"
#include "io/audio.h"
#include "synth/speech.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

// Mean squared sample over [a, b) seconds.
double power(const torch::Tensor& audio, int rate, double a, double b) {
  const auto i = static_cast<int64_t>(a * rate), j = static_cast<int64_t>(b * rate);
  if (j <= i) return 0.0;
  return audio.slice(0, i, j).pow(2).mean().item<double>();
}

void check_word_timings(const synth::SpeechClip& clip) {
  REQUIRE(!clip.words.empty());
  CHECK(clip.duration == Approx(static_cast<double>(clip.audio.size(0)) / clip.sample_rate));
  double previous_end = 0;
  for (const auto& w : clip.words) {
    INFO(w.text << " [" << w.start << ", " << w.end << "]");
    CHECK(w.start >= previous_end - 1e-9);
    CHECK(w.end > w.start);
    CHECK(w.end <= clip.duration + 1e-9);
    CHECK((w.emphasis >= 0.0 && w.emphasis <= 1.0));
    previous_end = w.end;
  }
  CHECK(clip.words.back().before_pause);  // the utterance ends in silence
}
}  // namespace

TEST_CASE("speech: the speaker table uses all four voices", "[speech]") {
  const auto table = synth::speakers();
  REQUIRE(table.size() >= 4);
  std::set<std::string> voices;
  for (size_t i = 0; i < table.size(); ++i) {
    CHECK(table[i].id == static_cast<int>(i));
    CHECK(table[i].rate > 0);
    CHECK(!table[i].description.empty());
    voices.insert(table[i].voice);
  }
  CHECK(voices == std::set<std::string>{"awb", "kal", "rms", "slt"});
  CHECK_THAT(error_of([] { synth::synthesize_speech("hello", 99); }), Contains("speaker 99") && Contains("0..5"));
  CHECK_THAT(error_of([] { synth::synthesize_speech(" * ", 0); }), Contains("no words"));
}

TEST_CASE("speech: a three-word text gives three timed words inside the audio", "[speech]") {
  const auto clip = synth::synthesize_speech("Hello brave world.", 0);
  REQUIRE(clip.words.size() == 3);
  CHECK(clip.words[0].text == "hello");
  CHECK(clip.words[1].text == "brave");
  CHECK(clip.words[2].text == "world");
  CHECK(clip.sample_rate == 16000);  // kal speaks at 8 kHz: resampled
  CHECK(clip.audio.dim() == 1);
  CHECK(clip.duration > 0.8);
  CHECK(clip.duration < 4.0);
  check_word_timings(clip);
  CHECK(clip.words[0].start > 0.0);       // flite starts with a short pause
  CHECK(clip.words[2].emphasis >= 0.85);  // sentence-final
  test::TempDir dir("synth-speech-wav");
  io::write_wav(dir.file("hello.wav"), clip.audio, clip.sample_rate);
  CHECK(io::decode_audio(dir.file("hello.wav")).samples.size(0) == clip.audio.size(0));
}

TEST_CASE("speech: the same text twice gives identical samples, for every voice", "[speech]") {
  for (int speaker : {0, 1, 2, 4}) {
    INFO("speaker " << speaker);
    const auto a = synth::synthesize_speech("The river was quiet, and the bridge was old.", speaker);
    synth::synthesize_speech("Something else in between.", speaker);  // would advance rand() in clustergen voices
    const auto b = synth::synthesize_speech("The river was quiet, and the bridge was old.", speaker);
    CHECK(torch::equal(a.audio, b.audio));
    REQUIRE(a.words.size() == b.words.size());
    for (size_t i = 0; i < a.words.size(); ++i) CHECK(a.words[i].end == b.words[i].end);
  }
}

TEST_CASE("speech: marked words get full emphasis and louder audio; function words stay low", "[speech]") {
  const auto plain = synth::synthesize_speech("I saw a strange picture in the kitchen.", 4);
  const auto marked = synth::synthesize_speech("I saw a *strange* picture in the kitchen.", 4);
  REQUIRE(plain.words.size() == 8);
  REQUIRE(marked.words.size() == 8);
  CHECK(marked.words[3].text == "strange");
  CHECK(marked.words[3].emphasis == 1.0);
  CHECK(plain.words[3].emphasis < 1.0);
  CHECK(plain.words[2].emphasis <= 0.35);  // "a"
  CHECK(plain.words[7].emphasis >= 0.85);  // sentence-final "kitchen"
  CHECK(plain.words[7].before_pause);
  const auto& w = marked.words[3];
  CHECK(power(marked.audio, 16000, w.start, w.end) > 1.5 * power(plain.audio, 16000, w.start, w.end));
}

TEST_CASE("speech: sentences are seeded, varied and punctuated", "[speech]") {
  const auto a = synth::make_sentences(3, 5);
  CHECK(a == synth::make_sentences(3, 5));
  CHECK(a != synth::make_sentences(4, 5));
  CHECK(std::count_if(a.begin(), a.end(), [](char c) { return c == '.' || c == '?' || c == '!'; }) >= 5);
  std::set<std::string> distinct;
  for (uint64_t s = 0; s < 20; ++s) distinct.insert(synth::make_sentences(s, 1));
  CHECK(distinct.size() >= 18);
  CHECK(synth::make_sentences(1, 0).empty());
  CHECK_THAT(error_of([] { synth::make_sentences(1, -1); }), Contains("-1"));
}

TEST_CASE("speech: energy is in the words, pauses are quiet", "[speech]") {
  for (int speaker : {0, 2, 5}) {
    const auto text = synth::make_sentences(10 + speaker, 3);
    const auto clip = synth::synthesize_speech(text, speaker);
    INFO("speaker " << speaker << ": " << text);
    check_word_timings(clip);
    double in_words = 0, in_words_time = 0, in_pauses = 0, in_pauses_time = 0;
    double previous_end = 0;
    int pauses = 0;
    for (const auto& w : clip.words) {
      // Gaps of 60 ms or more between words are pauses; keep 15 ms off their edges (segment boundaries are
      // frame-quantised).
      if (w.start - previous_end >= 0.06) {
        in_pauses += power(clip.audio, clip.sample_rate, previous_end + 0.015, w.start - 0.015) *
                     (w.start - previous_end);
        in_pauses_time += w.start - previous_end;
        ++pauses;
      }
      in_words += power(clip.audio, clip.sample_rate, w.start, w.end) * (w.end - w.start);
      in_words_time += w.end - w.start;
      previous_end = w.end;
    }
    REQUIRE(pauses >= 3);  // the leading silence and at least two sentence or clause breaks
    CHECK(in_words / in_words_time > 10 * (in_pauses / in_pauses_time));
  }
}

TEST_CASE("speech: each speaker has a measurably different pitch", "[speech]") {
  const auto table = synth::speakers();
  const std::string text =
      "We should paint a golden picture by the sea, don't you think? The storm was really strange.";
  std::vector<double> pitch;
  std::printf("\n%-7s %-5s %8s %8s %6s\n", "speaker", "voice", "target", "median", "rate");
  for (const auto& s : table) {
    const auto clip = synth::synthesize_speech(text, s.id);
    pitch.push_back(synth::estimate_pitch(clip.audio, clip.sample_rate));
    std::printf("%-7d %-5s %8.1f %8.1f %6.2f\n", s.id, s.voice.c_str(), s.f0_mean, pitch.back(), s.rate);
  }
  for (size_t i = 0; i < pitch.size(); ++i) {
    CHECK(pitch[i] > 60);
    for (size_t j = i + 1; j < pitch.size(); ++j) {
      INFO("speakers " << i << " and " << j << ": " << pitch[i] << " Hz vs " << pitch[j] << " Hz");
      CHECK(std::max(pitch[i], pitch[j]) / std::min(pitch[i], pitch[j]) > 1.08);
    }
  }
}

TEST_CASE("speech: estimate_pitch finds a synthetic tone's frequency", "[speech]") {
  const auto t = torch::arange(16000, torch::kFloat32) / 16000.0;
  // A 150 Hz pulse-like tone (harmonics 1-4): the strongest autocorrelation peak is the period, not a multiple.
  auto x = torch::zeros_like(t);
  for (int h = 1; h <= 4; ++h) x += torch::sin(2 * M_PI * 150 * h * t) / h;
  CHECK(synth::estimate_pitch(x, 16000) == Approx(150).epsilon(0.02));
  CHECK(synth::estimate_pitch(torch::zeros({16000}), 16000) == 0.0);
}
