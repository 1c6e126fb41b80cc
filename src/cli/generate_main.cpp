// ude2-generate: whole-body motion from text, music or speech with a trained generator checkpoint.
//
// Everything the user named is checked before anything is generated (the condition file, the output and render
// extensions, the checkpoint's kind and domains, the speaker), so a bad input writes nothing; files are written
// atomically.
#include <algorithm>
#include <chrono>
#include <iostream>

#include <fmt/format.h>
#include <torch/torch.h>

#include "cli/common.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "io/audio.h"
#include "synth/world.h"

namespace {

bool ends_with_png(const std::string& path) {
  if (path.size() < 4) return false;
  std::string ext = path.substr(path.size() - 4);
  for (auto& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".png";
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ude2-generate: turn text, music or speech into whole-body (torso + hands) motion with a trained "
               "generator."};
  std::string checkpoint, which = "best", text, music, speech, out, render, sampling, log_level = "warn";
  int64_t num = 1, seed = 1, speaker = -1, top_k = -1, threads = 1;
  double seconds = 0.0, temperature = 0.0, sas_temperature = 0.0, top_p = 0.0;
  bool no_cache = false;
  app.add_option("--checkpoint", checkpoint, "generator run directory or checkpoint directory")->required();
  app.add_option("--which", which, "checkpoint of a run directory: best or latest")
      ->check(CLI::IsMember({"best", "latest"}));
  auto* t = app.add_option("--text", text, "caption to animate");
  auto* m = app.add_option("--music", music, "music file (wav, flac, ogg, mp3)");
  auto* s = app.add_option("--speech", speech, "speech file (wav, flac, ogg, mp3)");
  t->excludes(m)->excludes(s);
  m->excludes(s);
  app.add_option("--speaker", speaker, "speaker id for speech (one of the trained speakers; default 0)");
  app.add_option("--num", num, "samples per condition (N > 1 writes FILE_000.ext, FILE_001.ext, ...)")
      ->check(CLI::Range(int64_t{1}, int64_t{1000}));
  app.add_option("--seed", seed, "sampling seed (same seed, same motion)")->check(CLI::NonNegativeNumber);
  app.add_option("--out", out, "output file: FILE.bvh (Blender imports it) or FILE.npz (rotations, joints)")
      ->required();
  app.add_option("--render", render, "also write a PNG strip of poses (FILE.png; numbered like --out)");
  app.add_option("--seconds", seconds, "seconds of motion (audio: at most its length, default all of it; text: "
                                       "a fixed length instead of stopping at EOS)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--sampling", sampling, "greedy, sas (semantic-aware, Eq. 5), topk or topp (default: the "
                                         "checkpoint's sample section, else sas)")
      ->check(CLI::IsMember({"greedy", "sas", "topk", "topp"}));
  app.add_option("--temperature", temperature, "softmax temperature of the logits (sas, topk, topp)")
      ->check(CLI::PositiveNumber);
  app.add_option("--sas-temperature", sas_temperature, "t of Eq. 5 (semantic-aware; default 2.0)")
      ->check(CLI::PositiveNumber);
  app.add_option("--top-k", top_k, "keep the k most likely tokens (0: all; default 20)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--top-p", top_p, "nucleus mass for topp (default 0.9)")->check(CLI::Range(1e-9, 1.0));
  app.add_flag("--no-cache", no_cache, "decode without the KV cache (slower; the same motion)");
  // Batch-1 decoding is many small ops: on 2 cores the paper-scale model generated 10 s of speech in 2389 ms with
  // 1 thread and 7908 ms with 2 (ude2-bench-generator, KV cache), so 1 is the default.
  app.add_option("--threads", threads, "intra-op threads (default 1, the fastest for one sample at a time; 0: all cores)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");
  return ude2::cli::run_main(app, argc, argv, [&] {
    using namespace ude2;
    if (text.empty() && music.empty() && speech.empty())
      throw UserError("one condition is required: --text, --music or --speech");
    // Inputs first: nothing is written unless all of them are good.
    const std::string format = generator::motion_format(out);
    if (!render.empty() && !ends_with_png(render))
      throw UserError("--render " + render + ": expected a .png file");
    const std::string audio_path = !music.empty() ? music : speech;
    if (!audio_path.empty() && !fs::exists(audio_path))
      throw UserError(std::string(!music.empty() ? "--music " : "--speech ") + audio_path + ": no such file");
    if (speaker >= 0 && speech.empty()) throw UserError("--speaker " + std::to_string(speaker) + ": only with --speech");
    log::init(log_level);
    runtime::set_threads(threads);
    const std::string domain = !text.empty() ? "text" : !music.empty() ? "music" : "speech";

    auto loaded = generator::load_generator(checkpoint, which);
    if (std::find(loaded.domains.begin(), loaded.domains.end(), domain) == loaded.domains.end())
      throw UserError(loaded.checkpoint + ": the generator has no heads for " + quote(domain) + " (it generates " +
                      join(loaded.domains) + ")");
    const int64_t speakers = loaded.options.generator.encoder.num_speakers;
    if (domain == "speech" && speakers > 0) {
      if (speaker < 0) speaker = 0;
      if (speaker >= speakers)
        throw UserError("--speaker " + std::to_string(speaker) + ": the generator was trained with " +
                        std::to_string(speakers) + " speakers (ids 0.." + std::to_string(speakers - 1) + ")");
    } else if (speaker >= 0) {
      throw UserError("--speaker " + std::to_string(speaker) + ": the generator was trained without speaker ids");
    }

    // Sampling: the checkpoint's sample section, then the command line.
    auto o = generator::synthesis_options_from(loaded.config.value("sample", Json::object()),
                                               loaded.checkpoint + "/config.json: sample");
    if (sampling == "greedy") o.sampling.kind = "greedy";
    if (sampling == "sas") o.sampling.kind = "semantic_aware";
    if (sampling == "topk" || sampling == "topp") o.sampling.kind = "sample";
    if (sampling == "topp") {
      o.sampling.top_k = 0;
      o.sampling.top_p = top_p > 0 ? top_p : 0.9;
    }
    if (top_k >= 0) o.sampling.top_k = top_k;
    if (top_p > 0) o.sampling.top_p = top_p;
    if (temperature > 0) o.sampling.temperature = temperature;
    if (sas_temperature > 0) o.sampling.sas_temperature = sas_temperature;
    if (no_cache) o.use_cache = false;
    o.num_samples = num;
    o.seed = seed;
    o.seconds = seconds;
    generator::validate(o.sampling);

    Condition condition;
    condition.domain = parse_domain(domain, "--" + domain);
    if (domain == "text") {
      condition.captions.push_back(Caption{text, "", 0.0, 0.0});
    } else {
      condition.audio_path = audio_path;
      condition.waveform = io::decode_audio(audio_path, 16000).samples;
      condition.speaker = speaker;
      if (condition.waveform.size(0) == 0) throw UserError(audio_path + ": no audio samples");
    }

    generator::SynthesisModel model;
    model.generator = loaded.model->generator;
    model.tokenizers = loaded.tokenizers.get();
    model.encode = [&loaded](const Condition& c, const std::string& d) { return loaded.model->encode({&c}, d, 0); };
    model.fps = loaded.fps;
    model.frames_per_token = loaded.factor;

    torch::NoGradGuard no_grad;
    loaded.model->eval();
    const auto t0 = std::chrono::steady_clock::now();
    const auto result = generator::synthesize(model, condition, domain, o);
    const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    const auto paths = generator::numbered_paths(out, num);
    const auto renders = render.empty() ? std::vector<std::string>{} : generator::numbered_paths(render, num);
    for (size_t i = 0; i < result.clips.size(); ++i) {
      const auto& clip = result.clips[i];
      if (!fs::parent_dir(paths[i]).empty()) fs::make_directories(fs::parent_dir(paths[i]));
      generator::write_motion(paths[i], clip);
      std::cout << fmt::format("wrote {} ({}: {} frames, {:.2f} s at {:g} fps)\n", paths[i], format,
                               clip.num_frames(), clip.duration(), clip.fps);
      if (!renders.empty()) {
        if (!fs::parent_dir(renders[i]).empty()) fs::make_directories(fs::parent_dir(renders[i]));
        synth::render_preview(clip, renders[i]);
        std::cout << fmt::format("wrote {} (pose strip)\n", renders[i]);
      }
    }
    double motion_seconds = 0;
    for (const auto& c : result.clips) motion_seconds += c.duration();
    std::cout << fmt::format("generated {} sample(s) of {} from {} (step {}) in {:.2f} s ({}{}, {:.1f}x real time)\n",
                             result.clips.size(), domain, loaded.checkpoint, loaded.step, took, o.sampling.kind,
                             result.windows.empty() ? "" : fmt::format(", {} windows", result.windows.size()),
                             took > 0 ? motion_seconds / took : 0.0);
    return 0;
  });
}
