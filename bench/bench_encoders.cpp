// Real-time factor of the audio front ends and the built-in encoders, at 1 and 2 intra-op threads.
//
// RTF = processing time / audio duration (lower is faster; 0.01 = 100x faster than real time). The input is
// 10 s of synthetic music (chords + a click on every beat at 120 bpm) at 16 kHz. Text has no duration: its
// row gives captions per second for a batch of 32. Each figure is the median of 5 runs after one warm-up.
// Usage: ude2-bench-encoders [seconds of audio, default 10]
#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <iostream>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "encoders/audio_features.h"
#include "encoders/encoders.h"

using namespace ude2::encoders;

namespace {

double median_seconds(const std::function<void()>& f, int runs = 5) {
  f();  // warm-up
  std::vector<double> t;
  for (int i = 0; i < runs; ++i) {
    const auto start = std::chrono::steady_clock::now();
    f();
    t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(t.begin(), t.end());
  return t[t.size() / 2];
}

torch::Tensor synthetic_music(double seconds) {
  const int rate = 16000;
  const auto n = static_cast<int64_t>(seconds * rate);
  const auto t = torch::arange(n, torch::kFloat64) / rate;
  auto x = torch::zeros({n}, torch::kFloat64);
  for (double hz : {220.0, 277.18, 329.63}) x += torch::sin(t * (2 * M_PI * hz)) * 0.15;
  for (double b = 0; b < seconds; b += 0.5) {
    const auto at = static_cast<int64_t>(b * rate);
    if (at + 160 < n) x.narrow(0, at, 160) += torch::randn({160}, torch::kFloat64) * 0.4;
  }
  return x.to(torch::kFloat32);
}

TransformerOptions bench_transformer() {
  TransformerOptions t;  // the defaults: d 256, 4 layers, 4 heads, FF 1024
  t.dropout = 0.0;
  t.max_length = 2048;
  return t;
}

}  // namespace

int main(int argc, char** argv) {
  const double seconds = argc > 1 ? std::stod(argv[1]) : 10.0;
  const auto wave = synthetic_music(seconds);
  ude2::Condition music_c, speech_c;
  music_c.domain = ude2::Domain::music;
  music_c.waveform = wave;
  speech_c.domain = ude2::Domain::speech;
  speech_c.waveform = wave;
  torch::NoGradGuard no_grad;

  AudioEncoderOptions music_o = default_music_options();
  music_o.transformer = bench_transformer();
  AudioEncoderOptions speech_o = default_speech_options();
  speech_o.transformer = bench_transformer();
  AudioFrontEndOptions no_beat = music_o.front_end;
  no_beat.features = {"log_mel", "mfcc", "chroma", "onset"};

  TextEncoderOptions text_o;
  text_o.transformer = bench_transformer();
  std::vector<std::string> captions;
  for (int i = 0; i < 32; ++i)
    captions.push_back("a person walks forward then turns around and waves with the left hand " + std::to_string(i));
  auto text = std::dynamic_pointer_cast<BuiltinTextEncoderImpl>(make_text_encoder(text_o, "text", captions));
  auto music = make_audio_encoder(ude2::Domain::music, music_o, "music");
  auto speech = make_audio_encoder(ude2::Domain::speech, speech_o, "speech");
  text->eval();
  music->eval();
  speech->eval();

  struct Row {
    std::string name;
    std::function<void()> run;
    bool per_caption = false;
  };
  const std::vector<Row> rows = {
      {"STFT power (n_fft 1024, hop 160)", [&] { power_spectrogram(wave, music_o.front_end); }},
      {"log-mel 80 (music front end)", [&] { log_mel(power_spectrogram(wave, music_o.front_end), music_o.front_end); }},
      {"log-mel 80 at 50 Hz (speech front end)", [&] { compute_features(wave, speech_o.front_end); }},
      {"MFCC 20",
       [&] {
         AudioFrontEndOptions o = no_beat;
         o.features = {"mfcc"};
         compute_features(wave, o);
       }},
      {"chroma 12",
       [&] {
         AudioFrontEndOptions o = no_beat;
         o.features = {"chroma"};
         compute_features(wave, o);
       }},
      {"onset strength",
       [&] {
         AudioFrontEndOptions o = no_beat;
         o.features = {"onset"};
         compute_features(wave, o);
       }},
      {"beats + tempo (aubio, incl. resampling to 44.1 kHz)", [&] { ude2::io::track_beats(wave, 16000); }},
      {"music front end, all 114 channels at 30 fps", [&] { compute_features(wave, music_o.front_end); }},
      {"built-in music encoder (front end + conv + 4-layer transformer)", [&] { music->forward({&music_c}); }},
      {"built-in speech encoder (50 Hz log-mel + convs + 4-layer transformer)", [&] { speech->forward({&speech_c}); }},
      {"built-in text encoder, batch of 32 captions", [&] { text->encode_texts(captions); }, true},
  };

  std::cout << "| " << seconds << " s of 16 kHz audio | RTF, 1 thread | RTF, 2 threads | speed-up |\n"
            << "|---|---|---|---|\n";
  for (const auto& row : rows) {
    double t[2];
    for (int k = 0; k < 2; ++k) {
      at::set_num_threads(k + 1);
      t[k] = median_seconds(row.run);
    }
    char line[256];
    if (row.per_caption) {
      std::snprintf(line, sizeof line, "| %s | %.0f captions/s | %.0f captions/s | %.2fx |", row.name.c_str(),
                    32 / t[0], 32 / t[1], t[0] / t[1]);
    } else {
      std::snprintf(line, sizeof line, "| %s | %.5f | %.5f | %.2fx |", row.name.c_str(), t[0] / seconds, t[1] / seconds,
                    t[0] / t[1]);
    }
    std::cout << line << "\n";
  }
  return 0;
}
