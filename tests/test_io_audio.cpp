#include <unistd.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <functional>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/pcm_stream.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

torch::Tensor sine(double freq, int rate, int64_t n, double amplitude) {
  const auto t = torch::arange(n, torch::kDouble) / rate;
  return (amplitude * torch::sin(2 * M_PI * freq * t)).to(torch::kFloat);
}

// The frequency (1 Hz steps in [lo, hi]) where the DFT magnitude of the middle half second of `x` peaks
// (a pure tone's DFT peaks at its frequency for any window length; half a second keeps the test quick).
double peak_frequency(const torch::Tensor& signal, int rate, int lo, int hi) {
  const int64_t len = std::min<int64_t>(signal.size(0), rate / 2);
  const auto x = signal.slice(0, (signal.size(0) - len) / 2, (signal.size(0) - len) / 2 + len);
  const auto n = torch::arange(x.size(0), torch::kDouble);
  const auto f = torch::arange(lo, hi + 1, torch::kDouble);
  const auto phase = 2 * M_PI * torch::outer(f, n) / rate;
  const auto xd = x.to(torch::kDouble);
  const auto re = torch::mv(torch::cos(phase), xd);
  const auto im = torch::mv(torch::sin(phase), xd);
  const auto mag = re * re + im * im;
  return lo + mag.argmax().item<int64_t>();
}

// Rising zero crossings per second: an independent estimate of the same frequency.
double zero_crossing_rate(const torch::Tensor& x, int rate) {
  const auto a = x.slice(0, 0, -1), b = x.slice(0, 1);
  const auto rising = ((a < 0) & (b >= 0)).sum().item<int64_t>();
  return static_cast<double>(rising) * rate / x.size(0);
}

}  // namespace

TEST_CASE("audio: PCM16/24/32 and float stereo WAVs at 44.1 kHz decode to 16 kHz mono", "[audio]") {
  test::TempDir dir("audio-wav");
  const int64_t n = 44100;  // one second
  const auto left = sine(440, 44100, n, 0.5);
  const auto right = sine(440, 44100, n, 0.3);
  const auto stereo = torch::stack({left, right});
  const std::vector<std::pair<io::WavEncoding, const char*>> encodings = {{io::WavEncoding::pcm16, "16 bit"},
                                                                          {io::WavEncoding::pcm24, "24 bit"},
                                                                          {io::WavEncoding::pcm32, "32 bit"},
                                                                          {io::WavEncoding::float32, "float"}};
  for (const auto& [enc, name] : encodings) {
    INFO(name);
    const auto p = dir.file(std::string("s-") + name + ".wav");
    io::write_wav(p, stereo, 44100, enc);
    CHECK(!fs::exists(p + ".tmp-" + std::to_string(::getpid())));
    const auto clip = io::decode_audio(p);
    CHECK_THAT(clip.format, Contains("WAV") && Contains(name));
    CHECK(clip.original_rate == 44100);
    CHECK(clip.channels == 2);
    CHECK(clip.original_frames == n);
    CHECK(clip.rate == 16000);
    CHECK(clip.samples.scalar_type() == torch::kFloat);
    CHECK(clip.samples.size(0) == 16000);  // round(44100 * 16000 / 44100)
    CHECK(clip.duration() == Approx(1.0));
    // Downmix averages: (0.5 + 0.3) / 2 = 0.4 peak, away from the resampler's edges.
    const auto mid = clip.samples.slice(0, 1000, 15000);
    CHECK(mid.abs().max().item<float>() == Approx(0.4).margin(0.003));
    CHECK(peak_frequency(clip.samples, 16000, 300, 600) == 440);
    CHECK(zero_crossing_rate(mid, 16000) == Approx(440).margin(3));
  }
}

TEST_CASE("audio: 8 kHz upsamples; the target rate is a parameter; same rate passes samples through", "[audio]") {
  test::TempDir dir("audio-8k");
  const auto tone = sine(440, 8000, 12000, 0.8);  // 1.5 s
  const auto p = dir.file("tone8k.wav");
  io::write_wav(p, tone, 8000, io::WavEncoding::pcm16);
  const auto clip = io::decode_audio(p);
  CHECK(clip.original_rate == 8000);
  CHECK(clip.channels == 1);
  CHECK(clip.samples.size(0) == 24000);
  CHECK(clip.duration() == Approx(1.5));
  CHECK(peak_frequency(clip.samples, 16000, 300, 600) == 440);
  CHECK(zero_crossing_rate(clip.samples.slice(0, 500, 23500), 16000) == Approx(440).margin(3));

  const auto c22 = io::decode_audio(p, 22050);
  CHECK(c22.rate == 22050);
  CHECK(c22.samples.size(0) == 33075);
  CHECK(peak_frequency(c22.samples, 22050, 300, 600) == 440);

  // No resampling at the file's rate: PCM16 quantisation is the only change.
  const auto same = io::decode_audio(p, 8000);
  REQUIRE(same.samples.size(0) == 12000);
  CHECK((same.samples - tone).abs().max().item<float>() <= 2.0f / 32768);  // written x 32767, read / 32768
  // Float WAV at its own rate is bit exact; values beyond [-1, 1] clip in PCM.
  const auto pf = dir.file("f.wav");
  io::write_wav(pf, tone, 8000, io::WavEncoding::float32);
  CHECK(io::decode_audio(pf, 8000).samples.equal(tone));
  const auto pc = dir.file("clip.wav");
  io::write_wav(pc, torch::tensor({2.0f, -2.0f, 0.5f}), 8000);
  const auto clipped = io::decode_audio(pc, 8000).samples;
  CHECK(clipped[0].item<float>() == Approx(1.0).margin(1e-4));
  CHECK(clipped[1].item<float>() == Approx(-1.0).margin(1e-4));
  CHECK(clipped[2].item<float>() == Approx(0.5).margin(1e-4));
}

TEST_CASE("audio: non-audio files and bad arguments are user errors naming the file", "[audio]") {
  test::TempDir dir("audio-errors");
  const auto txt = dir.write("notes.wav", "this is a text file, not audio\n");
  CHECK_THAT(error_of([&] { io::decode_audio(txt); }), Contains(txt + ": not a recognised audio file (libsndfile:"));
  CHECK_THAT(error_of([&] { io::decode_audio(dir.file("missing.flac")); }), Contains("missing.flac: no such file"));
  CHECK_THAT(error_of([&] { io::decode_audio(dir.path()); }), Contains(": is a directory"));
  CHECK_THAT(error_of([&] { io::decode_audio(txt, 0); }), Contains("target sample rate must be > 0"));
  CHECK_THAT(error_of([&] {
               io::write_wav(dir.file("x.wav"), torch::zeros({2, 2, 2}), 16000);
             }),
             Contains("x.wav: samples must be [N] or [channels, N]"));
  CHECK_THAT(error_of([&] { io::write_wav(dir.file("no/such/dir/x.wav"), torch::zeros({4}), 16000); }),
             Contains("x.wav: cannot write"));
  // 8 Hz was libsamplerate's ratio error (an internal error); 1 kHz is the lowest rate read.
  io::write_wav(dir.file("8hz.wav"), torch::zeros({16}), 8);
  CHECK(error_of([&] { io::decode_audio(dir.file("8hz.wav")); }) ==
        dir.file("8hz.wav") + ": sample rate 8 Hz; expected 1000 to 768000 Hz");
  io::write_wav(dir.file("1khz.wav"), torch::zeros({1000}), 1000);
  CHECK(io::decode_audio(dir.file("1khz.wav")).samples.size(0) == 16000);
  CHECK_THAT(error_of([] { io::resample(torch::zeros({4}), 10, 16000); }), Contains("outside 1/256 .. 256"));
}

TEST_CASE("audio: every real speech and music file decodes to 16 kHz with its duration", "[audio]") {
  const auto root = test::shared_data();
  if (!ude2::test::have_input(!root.empty(), "../shared/data")) return;
  struct Expected {
    std::string file;
    int rate;  // from the file's header
    int channels;
    double duration;  // seconds at the original rate
    double tolerance;
  };
  // Durations from the headers, decoded by hand: WAV data size / (channels * bytes per sample) / rate;
  // FLAC STREAMINFO total samples 302400 / 44100 (16 beats at 140 bpm); Ogg last granule 2575872 / 44100;
  // MP3: 1100 MPEG-1 layer III frames of 1152 samples at 44.1 kHz, the first a Xing header: 1099 * 1152 / 44100
  // = 28.708 s, less the decoder delay libsndfile (mpg123) trims.
  const std::vector<Expected> files = {
      {"beat/2_scott_0_2_2.wav", 16000, 1, 62.0, 1e-9},
      {"beat/2_scott_0_1_1.wav", 16000, 1, 1025558.0 / 16000, 1e-9},
      {"beat/2_scott_0_103_103_28s.wav", 44100, 2, 28.708, 0.05},
      {"music/loop_amen_full.flac", 44100, 2, 16 * 60.0 / 140, 1e-6},
      {"music/hr3-caves.ogg", 44100, 2, 2575872.0 / 44100, 1e-6},
  };
  for (const auto& e : files) {
    INFO(e.file);
    const auto clip = io::decode_audio(root + "/" + e.file);
    CHECK(clip.rate == 16000);
    CHECK(clip.original_rate == e.rate);
    CHECK(clip.channels == e.channels);
    CHECK(clip.original_duration() == Approx(e.duration).margin(e.tolerance));
    CHECK(clip.samples.size(0) == std::llround(clip.original_frames * 16000.0 / e.rate));
    CHECK(clip.duration() == Approx(e.duration).margin(e.tolerance + 1.0 / 16000));
    CHECK(torch::isfinite(clip.samples).all().item<bool>());
    CHECK(clip.samples.abs().max().item<float>() <= 1.5f);
    CHECK(clip.samples.abs().max().item<float>() > 0.01f);  // not silence
  }
  // Values at 16 kHz are the file's own samples (no resampling): PCM16 / 32768 and raw float32.
  const auto pcm = io::decode_audio(root + "/beat/2_scott_0_2_2.wav");
  CHECK(pcm.samples[1000].item<float>() == -6.0f / 32768);
  CHECK(pcm.samples[500000].item<float>() == 3273.0f / 32768);
  const auto flt = io::decode_audio(root + "/beat/2_scott_0_1_1.wav");
  CHECK_THAT(flt.format, Contains("float"));
  CHECK(flt.samples[500000].item<float>() == 0.12699228525161743f);

  // The container comes from the bytes, not the name: the MP3 named .wav, and a copy named .txt.
  const auto mp3 = io::decode_audio(root + "/beat/2_scott_0_103_103_28s.wav");
  CHECK_THAT(mp3.format, Contains("MPEG"));
  test::TempDir dir("audio-sniff");
  std::filesystem::copy_file(root + "/beat/2_scott_0_103_103_28s.wav", dir.file("speech.txt"));
  const auto copy = io::decode_audio(dir.file("speech.txt"));
  CHECK(copy.samples.equal(mp3.samples));
}

namespace {

// The bytes of a WAV header: RIFF/WAVE, a fmt chunk (format, channels, rate, bits), a data chunk of `data_size`.
std::string wav_header(uint16_t format, uint16_t channels, uint32_t rate, uint16_t bits, uint32_t data_size) {
  std::string h;
  const auto u32 = [&](uint32_t v) {
    for (int i = 0; i < 4; ++i) h.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
  };
  const auto u16 = [&](uint16_t v) {
    for (int i = 0; i < 2; ++i) h.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
  };
  h += "RIFF";
  u32(36 + data_size);
  h += "WAVEfmt ";
  u32(16);
  u16(format);
  u16(channels);
  u32(rate);
  u32(rate * channels * bits / 8);
  u16(static_cast<uint16_t>(channels * bits / 8));
  u16(bits);
  h += "data";
  u32(data_size);
  return h;
}

std::string s16le(const std::vector<int16_t>& v) {
  std::string out;
  for (const int16_t x : v) {
    out.push_back(static_cast<char>(x & 0xff));
    out.push_back(static_cast<char>((static_cast<uint16_t>(x) >> 8) & 0xff));
  }
  return out;
}

std::vector<float> read_all(const std::string& path) {
  io::PcmStreamReader reader(path, /*idle_s=*/0.0);
  std::vector<float> all;
  for (auto piece = reader.next(); !piece.empty(); piece = reader.next())
    all.insert(all.end(), piece.begin(), piece.end());
  return all;
}

}  // namespace

TEST_CASE("pcm stream: raw s16le, WAV with a known or an unknown data size, trailing chunks not audio", "[audio][io]") {
  test::TempDir dir("pcm-stream");
  const std::vector<int16_t> samples = {0, 16384, -32768, 32767, -1, 8192};
  const std::vector<float> expected = {0.0f, 0.5f, -1.0f, 32767 / 32768.0f, -1 / 32768.0f, 0.25f};
  fs::write_file_atomic(dir.file("raw.pcm"), s16le(samples));
  CHECK(read_all(dir.file("raw.pcm")) == expected);
  fs::write_file_atomic(dir.file("sized.wav"),
                        wav_header(1, 1, 16000, 16, 12) + s16le(samples) + "LIST" + s16le({4, 0, 7, 7}));
  CHECK(read_all(dir.file("sized.wav")) == expected);  // the LIST chunk after the data is not read as samples
  fs::write_file_atomic(dir.file("open.wav"), wav_header(1, 1, 16000, 16, 0xFFFFFFFFu) + s16le(samples));
  CHECK(read_all(dir.file("open.wav")) == expected);
  // An odd byte at the end waits for its pair: a half sample is never returned.
  fs::write_file_atomic(dir.file("odd.pcm"), s16le(samples) + "x");
  CHECK(read_all(dir.file("odd.pcm")).size() == samples.size());
}

TEST_CASE("pcm stream: a WAV of another format, a RIFF that is not WAVE, a missing file: errors naming it",
          "[audio][io]") {
  test::TempDir dir("pcm-stream-bad");
  fs::write_file_atomic(dir.file("cd.wav"), wav_header(1, 2, 44100, 16, 8) + s16le({1, 2, 3, 4}));
  CHECK_THAT(error_of([&] { read_all(dir.file("cd.wav")); }),
             Contains(dir.file("cd.wav") + ": WAV of 2 channel(s) at 44100 Hz, 16 bits (format 1); a stream must be "
                                           "16 kHz mono 16-bit PCM"));
  fs::write_file_atomic(dir.file("avi.wav"), std::string("RIFF\x10\0\0\0AVI LIST", 16));
  CHECK_THAT(error_of([&] { read_all(dir.file("avi.wav")); }),
             Contains(dir.file("avi.wav") + ": a RIFF stream that is not WAVE"));
  CHECK_THAT(error_of([&] { io::PcmStreamReader r(dir.file("none.wav")); }), Contains(dir.file("none.wav") + ": "));
}
