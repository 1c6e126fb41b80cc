#include "io/audio.h"

#include <aubio/aubio.h>
#include <samplerate.h>
#include <sndfile.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <torch/torch.h>
#include <vector>

#include "core/error.h"
#include "core/fs.h"

namespace ude2::io {

namespace {

constexpr int kAubioRate = 44100;

[[noreturn]] void fail(const std::string& path, const std::string& what) { throw UserError(path + ": " + what); }

std::string format_name(int format) {
  SF_FORMAT_INFO major{};
  major.format = format & SF_FORMAT_TYPEMASK;
  SF_FORMAT_INFO sub{};
  sub.format = format & SF_FORMAT_SUBMASK;
  std::string out = sf_command(nullptr, SFC_GET_FORMAT_INFO, &major, sizeof major) == 0 && major.name
                        ? major.name
                        : "unknown container";
  if (sf_command(nullptr, SFC_GET_FORMAT_INFO, &sub, sizeof sub) == 0 && sub.name) out += std::string(" / ") + sub.name;
  return out;
}

struct SndCloser {
  void operator()(SNDFILE* f) const {
    if (f) sf_close(f);
  }
};

}  // namespace

torch::Tensor resample(const torch::Tensor& samples, double from_rate, double to_rate) {
  if (!(from_rate > 0) || !(to_rate > 0)) {
    throw UserError("resample: sample rates must be > 0, got " + std::to_string(from_rate) + " -> " +
                    std::to_string(to_rate) + " Hz");
  }
  if (samples.dim() != 1) {
    throw UserError("resample: expected mono samples [N], got " + std::to_string(samples.dim()) + " dimensions");
  }
  const torch::Tensor in = samples.to(torch::kCPU, torch::kFloat).contiguous();
  if (from_rate == to_rate) return in.clone();
  const double ratio = to_rate / from_rate;
  if (ratio > 256 || ratio < 1.0 / 256)
    throw UserError("resample: " + fmt::format("{:g} -> {:g} Hz", from_rate, to_rate) +
                    " is a ratio outside 1/256 .. 256 (libsamplerate's range)");
  const auto n = in.size(0);
  const auto expected = static_cast<int64_t>(std::llround(static_cast<double>(n) * ratio));
  if (n == 0 || expected == 0) return torch::zeros({expected}, torch::kFloat);
  std::vector<float> out(static_cast<size_t>(expected) + 64);
  int err = 0;
  SRC_STATE* state = src_new(SRC_SINC_MEDIUM_QUALITY, 1, &err);
  if (!state) throw std::runtime_error(std::string("libsamplerate: cannot start the resampler: ") + src_strerror(err));
  SRC_DATA d{};
  d.data_in = in.data_ptr<float>();
  d.input_frames = static_cast<long>(n);
  d.src_ratio = ratio;
  d.end_of_input = 1;
  int64_t produced = 0;
  // With end_of_input set the converter drains its filter over several calls; stop when it yields nothing.
  while (true) {
    d.data_out = out.data() + produced;
    d.output_frames = static_cast<long>(static_cast<int64_t>(out.size()) - produced);
    if (d.output_frames == 0) break;
    err = src_process(state, &d);
    if (err) {
      src_delete(state);
      throw std::runtime_error(std::string("libsamplerate: resampling failed: ") + src_strerror(err));
    }
    d.data_in += d.input_frames_used;
    d.input_frames -= d.input_frames_used;
    produced += d.output_frames_gen;
    if (d.output_frames_gen == 0 && d.input_frames == 0) break;
  }
  src_delete(state);
  out.resize(static_cast<size_t>(expected), 0.0f);
  return torch::from_blob(out.data(), {expected}, torch::kFloat).clone();
}

AudioClip decode_audio(const std::string& path, int target_rate) {
  if (target_rate <= 0) fail(path, "target sample rate must be > 0, got " + std::to_string(target_rate));
  if (!fs::exists(path)) fail(path, "no such file");
  if (fs::is_directory(path)) fail(path, "is a directory, expected an audio file");
  // format = 0: libsndfile detects the container from the bytes (RIFF, fLaC, OggS, ID3/MPEG frames...).
  SF_INFO info{};
  std::unique_ptr<SNDFILE, SndCloser> f(sf_open(path.c_str(), SFM_READ, &info));
  if (!f) fail(path, std::string("not a recognised audio file (libsndfile: ") + sf_strerror(nullptr) + ")");
  if (info.channels <= 0 || info.samplerate <= 0) {
    fail(path, "audio file reports " + std::to_string(info.channels) + " channels at " +
                   std::to_string(info.samplerate) + " Hz");
  }
  // Below 1 kHz nothing is speech or music, and the resampler's ratio would leave its range (8 Hz was an internal
  // error; a FLAC header claiming 63 Hz took 29 s and 770 MB to resample).
  if (info.samplerate < 1000 || info.samplerate > 768000)
    fail(path, "sample rate " + std::to_string(info.samplerate) + " Hz; expected 1000 to 768000 Hz");
  AudioClip clip;
  clip.original_rate = info.samplerate;
  clip.channels = info.channels;
  clip.format = format_name(info.format);
  // Integer PCM reads back normalised to [-1, 1); float files are passed through unscaled.
  const int ch = info.channels;
  const sf_count_t chunk = 65536;
  std::vector<float> buf(static_cast<size_t>(chunk * ch));
  std::vector<float> mono;
  // The header's frame count is a claim: reserve at most 16 M frames ahead; the vector grows with what decodes.
  if (info.frames > 0) mono.reserve(static_cast<size_t>(std::min<sf_count_t>(info.frames, sf_count_t{1} << 24)));
  // Read until the decoder stops: compressed streams may report an estimated frame count.
  while (true) {
    const sf_count_t n = sf_readf_float(f.get(), buf.data(), chunk);
    if (n <= 0) break;
    for (sf_count_t i = 0; i < n; ++i) {
      float sum = 0;
      for (int c = 0; c < ch; ++c) sum += buf[static_cast<size_t>(i * ch + c)];
      mono.push_back(sum / ch);
    }
  }
  if (sf_error(f.get()) != SF_ERR_NO_ERROR) fail(path, std::string("decoding failed: ") + sf_strerror(f.get()));
  clip.original_frames = static_cast<int64_t>(mono.size());
  clip.rate = target_rate;
  clip.samples = torch::from_blob(mono.data(), {static_cast<int64_t>(mono.size())}, torch::kFloat).clone();
  if (info.samplerate != target_rate) clip.samples = resample(clip.samples, info.samplerate, target_rate);
  return clip;
}

void write_wav(const std::string& path, const torch::Tensor& samples, int rate, WavEncoding encoding) {
  if (rate <= 0) fail(path, "sample rate must be > 0, got " + std::to_string(rate));
  if (samples.dim() != 1 && samples.dim() != 2) {
    fail(path, "samples must be [N] or [channels, N], got " + std::to_string(samples.dim()) + " dimensions");
  }
  // libsndfile takes interleaved frames: [N, C] row-major.
  const torch::Tensor frames =
      (samples.dim() == 1 ? samples.reshape({-1, 1}) : samples.t()).to(torch::kCPU, torch::kFloat).contiguous();
  const int channels = static_cast<int>(frames.size(1));
  if (channels < 1) fail(path, "samples have no channels");
  SF_INFO info{};
  info.samplerate = rate;
  info.channels = channels;
  int sub = SF_FORMAT_PCM_16;
  if (encoding == WavEncoding::pcm24) sub = SF_FORMAT_PCM_24;
  if (encoding == WavEncoding::pcm32) sub = SF_FORMAT_PCM_32;
  if (encoding == WavEncoding::float32) sub = SF_FORMAT_FLOAT;
  info.format = SF_FORMAT_WAV | sub;
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid());
  std::error_code ec;
  {
    std::unique_ptr<SNDFILE, SndCloser> f(sf_open(tmp.c_str(), SFM_WRITE, &info));
    if (!f) fail(path, std::string("cannot write: ") + sf_strerror(nullptr));
    sf_command(f.get(), SFC_SET_CLIPPING, nullptr, SF_TRUE);  // out-of-range samples clip instead of wrapping
    const sf_count_t n = frames.size(0);
    if (sf_writef_float(f.get(), frames.data_ptr<float>(), n) != n) {
      const std::string msg = sf_strerror(f.get());
      f.reset();
      std::filesystem::remove(tmp, ec);
      fail(path, "write failed: " + msg);
    }
  }
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    const std::string why = ec.message();  // before remove() overwrites ec
    std::filesystem::remove(tmp, ec);
    fail(path, "cannot rename temporary file into place: " + why);
  }
}

// aubio's tracker works in frames of its onset function: its preferred beat period and its lag resolution were
// tuned for hop 512 at 44.1 kHz (86 frames/s). At 16 kHz the same hop gives 31 frames/s, which pulls every
// estimate to half tempo and quantises it by ~3%, so the audio goes to 44.1 kHz first.
BeatTrack track_beats(const torch::Tensor& wave, int64_t sample_rate) {
  if (!wave.defined() || wave.dim() != 1)
    throw UserError(std::string("beat tracking: expected a mono waveform [N], got ") +
                    (wave.defined() ? std::to_string(wave.dim()) + " dimensions" : std::string("no tensor")));
  if (wave.size(0) == 0) throw UserError("beat tracking: the waveform is empty");
  const torch::Tensor x = resample(wave, static_cast<double>(sample_rate), kAubioRate);
  const float* data = x.data_ptr<float>();
  const int64_t n = x.size(0);
  const uint_t win = 1024, hop = 512;
  aubio_tempo_t* tempo = new_aubio_tempo("default", win, hop, kAubioRate);
  if (!tempo) throw std::runtime_error("aubio: cannot create the tempo tracker");
  fvec_t* in = new_fvec(hop);
  fvec_t* out = new_fvec(1);
  BeatTrack r;
  for (int64_t pos = 0; pos < n; pos += hop) {
    for (uint_t i = 0; i < hop; ++i) in->data[i] = pos + i < n ? data[pos + i] : 0.0f;
    aubio_tempo_do(tempo, in, out);
    if (out->data[0] != 0) r.beat_times.push_back(aubio_tempo_get_last_s(tempo));
  }
  r.bpm = r.beat_times.empty() ? 0.0 : aubio_tempo_get_bpm(tempo);
  del_fvec(out);
  del_fvec(in);
  del_aubio_tempo(tempo);
  return r;
}

}  // namespace ude2::io
