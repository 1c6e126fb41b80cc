// ude2-generate: whole-body motion from text, music or speech with a trained generator checkpoint.
//
// Everything the user named is checked before anything is generated (the condition file, the output and render
// extensions, the checkpoint's kind and domains, the speaker), so a bad input writes nothing; files are written
// atomically.
#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iostream>
#include <map>
#include <optional>
#include <tuple>

#include <fmt/format.h>
#include <torch/torch.h>

#include "cli/common.h"
#include "cli/compose.h"
#include "cli/stream.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "data/inspect.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "io/audio.h"
#include "io/npy.h"
#include "io/pickle.h"
#include "render/video.h"

namespace {

// ".png", ".mp4" or "" (another extension), from the end of `path`, in any case.
std::string render_kind(const std::string& path) {
  if (path.size() < 4) return "";
  std::string ext = path.substr(path.size() - 4);
  for (auto& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".png" || ext == ".mp4" ? ext : "";
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

// What the command line asks for.
struct GenerateArgs {
  std::string checkpoint, which = "best", text, music, speech, out, render, sampling, log_level = "warn";
  std::string render_size = "640x480";
  int64_t num = 1, seed = 1, speaker = -1, emotion = -1, threads = 0;
  double seconds = 0.0;
  // Sampling flags: read only when given (sample_override), over the checkpoint's sample section.
  int64_t top_k = 0;
  double temperature = 1.0, sas_temperature = 2.0, top_p = 0.9;
  bool no_cache = false, stream = false;
  std::string weights, encoder_linear, sas_kernel, schedule, tokens_out, demo_npy, tokens_in, logits_out;
  std::string retarget;  // a rig (BVH / glTF file or preset) the samples are performed by before they are written
  int64_t stream_tokens = 2;
  double stream_idle = 1.0;
  std::vector<std::string> stream_switch;  // --stream-switch SECONDS=SIGNAL[@SPEAKER]
  ude2::cli::ComposeArgs compose;          // --part, --timeline, --edit (cli/compose.h)
  std::string domain() const { return !text.empty() ? "text" : !music.empty() ? "music" : "speech"; }
  std::string audio_path() const { return !music.empty() ? music : speech; }
};

void add_options(CLI::App& app, GenerateArgs& a) {
  app.add_option("--checkpoint", a.checkpoint, "generator run directory or checkpoint directory")->required();
  app.add_option("--which", a.which, "checkpoint of a run directory: best or latest")
      ->check(CLI::IsMember({"best", "latest"}));
  auto* t = app.add_option("--text", a.text, "caption to animate");
  auto* m = app.add_option("--music", a.music, "music file (wav, flac, ogg, mp3)");
  auto* s = app.add_option("--speech", a.speech, "speech file (wav, flac, ogg, mp3)");
  t->excludes(m)->excludes(s);
  m->excludes(s);
  app.add_option("--speaker", a.speaker, "speaker id for speech (one of the trained speakers; default 0)");
  app.add_option("--emotion", a.emotion,
                 "emotion id for speech, a generator with the official condition encoder only (BEAT's 8: 0 neutral, 1 "
                 "happiness, 2 anger, 3 sadness, 4 contempt, 5 surprise, 6 fear, 7 disgust; default none)");
  app.add_option("--num", a.num, "samples per condition (N > 1 writes FILE_000.ext, FILE_001.ext, ...)")
      ->check(CLI::Range(int64_t{1}, int64_t{1000}));
  app.add_option("--seed", a.seed, "sampling seed (same seed, same motion)")->check(CLI::NonNegativeNumber);
  app.add_option("--out", a.out,
                 "output file: FILE.bvh (Blender imports it), FILE.npz (ude2's motion npz with the FK "
                 "joints), FILE.smplx.npz (SMPL-X as BEAT2 / AMASS, y-up; SMPL-X generators only) or FILE.glb / "
                 "FILE.gltf (glTF 2.0: the skeleton skinned to a proxy body; engines and three.js import it); "
                 "required but with --logits-out");
  app.add_option("--retarget", a.retarget,
                 "perform each sample on this rig before writing it: a BVH or glTF file (its skeleton: Mixamo, "
                 "Unreal, VRM, SMPL-X, BEAT, Bandai-Namco, CMU names) or a preset (smpl24, smplx55); see ude2-data "
                 "retarget");
  app.add_option("--render", a.render,
                 "also write a video (FILE.mp4: H.264 with the condition's audio) or a strip "
                 "of poses (FILE.png); numbered like --out");
  app.add_option("--render-size", a.render_size, "--render FILE.mp4: WIDTHxHEIGHT (default 640x480)");
  app.add_option("--seconds", a.seconds,
                 "seconds of motion (audio: at most its length, default all of it; text: "
                 "a fixed length instead of stopping at EOS)")
      ->check(ude2::cli::finite_number(0));
  app.add_option("--sampling", a.sampling,
                 "greedy, sas (semantic-aware, Eq. 5), topk or topp (default: the "
                 "checkpoint's sample section, else sas)")
      ->check(CLI::IsMember({"greedy", "sas", "topk", "topp"}));
  app.add_option("--temperature", a.temperature, "softmax temperature of the logits (sas, topk, topp)")
      ->check(ude2::cli::finite_number(0, /*exclusive=*/true));
  app.add_option("--sas-temperature", a.sas_temperature,
                 "t of Eq. 5 (semantic-aware; default: the checkpoint's "
                 "sample.sas_temperature, 32 in the synthetic configs, 2 in "
                 "the paper configs)")
      ->check(ude2::cli::finite_number(0, /*exclusive=*/true));
  app.add_option("--sas-kernel", a.sas_kernel,
                 "kernel of Eq. 5: l2 (the paper) or cosine (the official code); "
                 "default: the checkpoint's sample.sas_kernel")
      ->check(CLI::IsMember({"l2", "cosine"}));
  app.add_option("--top-k", a.top_k,
                 "keep the k most likely tokens (0: all; default: the checkpoint's "
                 "sample.top_k: 20 in the synthetic configs, 0 (all) in the paper configs)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--top-p", a.top_p, "nucleus mass for topp (default 0.9)")
      ->check(ude2::cli::finite_number(0, /*exclusive=*/true, 1.0, /*has_max=*/true));
  app.add_flag("--no-cache", a.no_cache, "decode without the KV cache (slower; the same motion)");
  app.add_option("--schedule", a.schedule,
                 "windows (ours: windows with context, the KV cache) or official (the official code's loops: text to "
                 "the first special token, at most 54; music and speech 40 tokens, then one per step over a sliding "
                 "window; docs/official.md); default: the checkpoint's sample.schedule")
      ->check(CLI::IsMember({"windows", "official"}));
  app.add_option("--demo-npy", a.demo_npy,
                 "with --schedule official: also write demo.py's output, FILE.npy (a pickled dict: pred (body, left, "
                 "right as [1, C, T]), audio [1, 1, N], caption; np.load(F, allow_pickle=True).item())");
  app.add_option(
      "--tokens-in", a.tokens_in,
      "teacher forcing: JSON {part: [ids]} (or --tokens-out's file: its first sample), the motion codes after "
      "SOS over the first window (sample.window_frames of audio; the text)");
  app.add_option("--logits-out", a.logits_out,
                 "with --tokens-in: FILE.npz of the decoder's logits at every position, [positions, K + 3] per part "
                 "(rows: SOS, then each given code; columns: the codes 0 .. K-1, then SOS, EOS, PAD); no motion");
  app.add_option("--tokens-out", a.tokens_out,
                 "also write the generated tokens: JSON {\"samples\": [{part: [ids]}]} (motion codes, 0-based)");
  app.add_option("--weights", a.weights,
                 "decoder weights of the token steps: fp32 (the model as trained), fp16 or "
                 "int8 (faster; docs/speed.md gives their effect on the metrics)")
      ->check(CLI::IsMember({"fp32", "fp16", "int8"}));
  app.add_option("--encoder-linear", a.encoder_linear,
                 "the condition encoder's Linear layers: blas (the default), onednn (the same function by oneDNN), "
                 "bf16 or int8 (faster; docs/speed.md)")
      ->check(CLI::IsMember({"blas", "onednn", "bf16", "int8"}));
  app.add_flag("--stream", a.stream,
               "music/speech as it is recorded: 16 kHz mono 16-bit PCM (raw or WAV) from "
               "--speech/--music - (stdin) or a growing file; frames leave as they are made "
               "(--out - : BVH frame lines on stdout; FILE.bvh; FILE.npz: one per window)");
  app.add_option("--stream-tokens", a.stream_tokens,
                 "--stream: new tokens per window (the latency: each waits for "
                 "this many tokens of audio; default 2; 0: the offline windows, "
                 "the motion of the same command without --stream)")
      ->check(CLI::Range(int64_t{0}, int64_t{1 << 16}));
  app.add_option("--stream-switch", a.stream_switch,
                 "--stream: at SECONDS of the stream's audio, SIGNAL (music or speech, @SPEAKER for speech) drives "
                 "the rest on one context, as ude2-serve's switch message does; repeated, in time order "
                 "(docs/compose.md)");
  app.add_option("--stream-idle", a.stream_idle,
                 "--stream from a file: it has ended once it has not grown for this "
                 "many seconds (default 1)")
      ->check(ude2::cli::finite_number(0));
  // With packed decoding the token steps share LibTorch's thread pool: on 2 cores the paper-scale model generated
  // 10 s of speech in 2055 ms on 1 thread and 1302 ms on 2 (ude2-bench-generator, fp32); the synthetic world's
  // took 0.20 s either way. So all cores is the default.
  app.add_option("--threads", a.threads,
                 "intra-op threads (default 0: all cores; the token steps split their weights "
                 "over them)")
      ->check(CLI::NonNegativeNumber);
  ude2::cli::add_compose_options(app, a.compose);
  app.add_option("--log-level", a.log_level, "trace, debug, info, warn, error");
}

// --render-size WIDTHxHEIGHT as video options.
ude2::render::VideoOptions video_options(const GenerateArgs& a) {
  ude2::render::VideoOptions o;
  std::tie(o.width, o.height) = ude2::cli::parse_size(a.render_size, "--render-size");
  return o;
}

// The inputs, checked before anything is loaded or written.
void check_inputs(const GenerateArgs& a) {
  using ude2::UserError;
  const bool has_condition = !a.text.empty() || !a.music.empty() || !a.speech.empty();
  ude2::cli::check_compose_args(a.compose, has_condition);  // --keep without --edit, two modes, ...
  if (a.compose.any()) {
    if (a.stream || a.num != 1 || !a.tokens_in.empty() || !a.logits_out.empty() || !a.demo_npy.empty() ||
        !a.tokens_out.empty())
      throw UserError("--part, --timeline, --edit: one sample (--num 1); no --stream, --tokens-in, --logits-out, "
                      "--tokens-out or --demo-npy");
    if (a.schedule == "official") throw UserError("--part, --timeline, --edit: the windows schedule only");
    if (a.compose.parts.empty() && a.seconds > 0)
      throw UserError("--seconds: only with --part (a timeline's spans and an edit's input set the length)");
    if (!has_condition) {
      if (a.out.empty()) throw UserError("--out: required (the motion file to write)");
      ude2::generator::motion_format(a.out);
      if (!a.retarget.empty()) ude2::RigRetarget{a.retarget};
      if (!a.render.empty() && render_kind(a.render).empty())
        throw UserError("--render " + a.render + ": expected a .mp4 (video) or .png (pose strip) file");
      if (render_kind(a.render) == ".mp4") ude2::render::validate(video_options(a));
      return;
    }
  }
  if (!has_condition) throw UserError("one condition is required: --text, --music or --speech");
  if (a.tokens_in.empty() != a.logits_out.empty())
    throw UserError(a.tokens_in.empty() ? "--logits-out: needs --tokens-in (the tokens to teacher-force)"
                                        : "--tokens-in: needs --logits-out (where the logits go)");
  if (!a.logits_out.empty()) {
    if (a.stream || a.num != 1 || !a.out.empty() || !a.render.empty() || !a.retarget.empty())
      throw UserError(
          "--logits-out: teacher forcing writes logits only (no --out, --render, --retarget, --stream or --num)");
    if (!ude2::fs::exists(a.tokens_in)) throw UserError("--tokens-in " + a.tokens_in + ": no such file");
    if (!a.audio_path().empty() && !ude2::fs::exists(a.audio_path()))
      throw UserError(std::string(!a.music.empty() ? "--music " : "--speech ") + a.audio_path() + ": no such file");
    return;
  }
  if (a.out.empty()) throw UserError("--out: required (the motion file to write)");
  const std::string audio = a.audio_path();
  if (a.stream) {
    if (!a.text.empty()) throw UserError("--stream: only --music or --speech (text has no stream)");
    if (a.num != 1) throw UserError("--stream: one sample at a time (--num 1)");
    if (a.seconds > 0) throw UserError("--stream: the stream's end is the motion's end (no --seconds)");
    if (!a.render.empty()) throw UserError("--stream: no --render (render the finished file with ude2-data)");
    if (!a.retarget.empty())
      throw UserError("--stream: no --retarget (retarget the finished file with ude2-data retarget)");
    if (a.out != "-") ude2::generator::motion_format(a.out);
    if (audio != "-" && !ude2::fs::exists(audio))
      throw UserError(std::string(!a.music.empty() ? "--music " : "--speech ") + audio + ": no such file");
    return;
  }
  if (!a.stream_switch.empty()) throw UserError("--stream-switch: only with --stream");
  if (audio == "-")
    throw UserError(std::string(!a.music.empty() ? "--music" : "--speech") + " -: stdin only with --stream");
  if (a.out == "-") throw UserError("--out -: stdout only with --stream");
  ude2::generator::motion_format(a.out);
  if (!a.retarget.empty()) ude2::RigRetarget{a.retarget};  // a bad rig fails before anything is generated
  if (!a.render.empty() && render_kind(a.render).empty())
    throw UserError("--render " + a.render + ": expected a .mp4 (video) or .png (pose strip) file");
  if (render_kind(a.render) == ".mp4") ude2::render::validate(video_options(a));
  if (!audio.empty() && !ude2::fs::exists(audio))
    throw UserError(std::string(!a.music.empty() ? "--music " : "--speech ") + audio + ": no such file");
  if (a.speaker >= 0 && a.speech.empty())
    throw UserError("--speaker " + std::to_string(a.speaker) + ": only with --speech");
  if (!a.tokens_out.empty() && a.stream) throw UserError("--tokens-out: not with --stream");
  if (!a.demo_npy.empty() && (a.num != 1 || a.stream))
    throw UserError("--demo-npy: one sample (--num 1), not with --stream");
  if (a.emotion >= 0 && a.speech.empty())
    throw UserError("--emotion " + std::to_string(a.emotion) + ": only with --speech");
}

// The speaker id a speech generation uses (0 by default), checked against the generator's speakers; -1 otherwise.
int64_t checked_speaker(const ude2::generator::LoadedGenerator& loaded, const GenerateArgs& a) {
  using ude2::UserError;
  const std::string domain = a.domain();
  if (std::find(loaded.domains.begin(), loaded.domains.end(), domain) == loaded.domains.end())
    throw UserError(loaded.checkpoint + ": the generator has no heads for " + ude2::quote(domain) + " (it generates " +
                    join(loaded.domains) + ")");
  const int64_t speakers = loaded.options.generator.encoder.num_speakers;
  int64_t speaker = a.speaker;
  if (domain == "speech" && speakers > 0) {
    if (speaker < 0) speaker = 0;
    if (speaker >= speakers)
      throw UserError("--speaker " + std::to_string(speaker) + ": the generator was trained with " +
                      std::to_string(speakers) + " speakers (ids 0.." + std::to_string(speakers - 1) + ")");
  } else if (speaker >= 0) {
    throw UserError("--speaker " + std::to_string(speaker) + ": the generator was trained without speaker ids");
  }
  const auto& encoder = loaded.options.generator.encoder;
  if (a.emotion >= 0 && (encoder.architecture != "official" || a.emotion >= encoder.official.num_emotions))
    throw UserError("--emotion " + std::to_string(a.emotion) + ": " +
                    (encoder.architecture != "official"
                         ? std::string("the generator has no emotion token (the official condition encoder has)")
                         : "the generator has " + std::to_string(encoder.official.num_emotions) + " emotions"));
  return speaker;
}

// The sampling flags given on the command line, as an override of the checkpoint's "sample" section: the keys
// its readers know (SynthesisOptions), so the one reader the configs use checks them.
ude2::Json sample_override(const CLI::App& app, const GenerateArgs& a) {
  ude2::Json s = ude2::Json::object();
  if (app.count("--sampling")) {
    const std::map<std::string, std::string> kinds = {
        {"greedy", "greedy"}, {"sas", "semantic_aware"}, {"topk", "sample"}, {"topp", "sample"}};
    s["kind"] = kinds.at(a.sampling);
    if (a.sampling == "topp") s["top_k"] = 0, s["top_p"] = 0.9;  // --top-p, when given, replaces 0.9 below
  }
  if (app.count("--top-k")) s["top_k"] = a.top_k;
  if (app.count("--top-p")) s["top_p"] = a.top_p;
  if (app.count("--temperature")) s["temperature"] = a.temperature;
  if (app.count("--sas-temperature")) s["sas_temperature"] = a.sas_temperature;
  if (app.count("--sas-kernel")) s["sas_kernel"] = a.sas_kernel;
  if (app.count("--weights")) s["weights"] = a.weights;
  if (app.count("--encoder-linear")) s["encoder_linear"] = a.encoder_linear;
  if (a.no_cache) s["use_cache"] = false;
  if (app.count("--schedule")) s["schedule"] = a.schedule;
  s["num_samples"] = a.num;
  s["seed"] = a.seed;
  s["seconds"] = a.seconds;
  return s;
}

// Sampling: the checkpoint's sample section, then the command line's override of it.
ude2::generator::SynthesisOptions synthesis_options(const ude2::generator::LoadedGenerator& loaded, const CLI::App& app,
                                                    const GenerateArgs& a) {
  const auto base = ude2::generator::synthesis_options_from(loaded.config.value("sample", ude2::Json::object()),
                                                            loaded.checkpoint + "/config.json: sample");
  return ude2::generator::synthesis_options_from(sample_override(app, a), "the command line's sample", base,
                                                 /*strict=*/true);
}

ude2::Condition make_condition(const GenerateArgs& a, int64_t speaker) {
  ude2::Condition c;
  const std::string domain = a.domain();
  c.domain = ude2::parse_domain(domain, "--" + domain);
  if (domain == "text") {
    c.captions.push_back(ude2::Caption{a.text, "", 0.0, 0.0});
    return c;
  }
  c.audio_path = a.audio_path();
  c.waveform = ude2::io::decode_audio(c.audio_path, ude2::io::kAudioRate).samples;
  c.speaker = speaker;
  c.emotion = a.emotion;
  if (c.waveform.size(0) == 0) throw ude2::UserError(c.audio_path + ": no audio samples");
  return c;
}

// Teacher forcing (--tokens-in, --logits-out): the logits of SOS and the given codes of every part, over the first
// window's condition.
void write_teacher_forced(ude2::generator::SynthesisModel& model, const ude2::generator::SynthesisOptions& o,
                          ude2::Condition condition, const std::string& domain, const GenerateArgs& a) {
  using namespace ude2;
  Json j = config::parse_json(fs::read_file(a.tokens_in), a.tokens_in);
  if (j.is_object() && j.contains("samples") && j["samples"].is_array() && !j["samples"].empty()) j = j["samples"][0];
  if (!j.is_object()) throw UserError(a.tokens_in + ": expected {part: [motion ids]}");
  if (domain != "text") {
    const auto n = std::min<int64_t>(condition.waveform.size(0),
                                     static_cast<int64_t>(o.window_frames * io::kAudioRate / model.fps));
    condition.waveform = condition.waveform.narrow(0, 0, n).clone();
    condition.audio_path.clear();
  }
  std::map<std::string, torch::Tensor> ids;
  for (const auto& part : model.generator->parts(domain)) {
    if (!j.contains(part) || !j[part].is_array())
      throw UserError(a.tokens_in + ": " + part + ": missing; expected the motion ids of every part of " + domain);
    const auto v = model.generator->vocabulary(part, domain);
    std::vector<int64_t> row{v.sos()};
    for (size_t i = 0; i < j[part].size(); ++i) {
      const int64_t id = config::json_int(j[part][i], a.tokens_in + ": " + part + "[" + std::to_string(i) + "]", 0,
                                          v.codebook_size - 1);
      row.push_back(id);
    }
    ids[part] = torch::tensor(row, torch::kLong).unsqueeze(0);
  }
  const auto out = model.generator->forward(model.encode(condition, domain), ids);
  std::map<std::string, torch::Tensor> arrays;
  for (const auto& [part, logits] : out.logits) arrays[part] = logits.squeeze(0).to(torch::kFloat).contiguous();
  io::write_npz(a.logits_out, arrays);
  std::cout << "wrote " << a.logits_out << " (teacher-forced logits of " << arrays.size()
            << " part(s), [positions, K + 3]: codes, then SOS, EOS, PAD)\n";
}

// demo.py's npy of the first sample: {"pred": {"body": [1, C, T], ...}, "audio": [1, 1, N], "caption": ...} (text:
// the caption in a list, no audio).
void write_demo_npy(const ude2::generator::SynthesisResult& result, const ude2::Condition& condition,
                    const GenerateArgs& a) {
  using namespace ude2;
  if (result.features.empty())
    throw UserError("--demo-npy: demo.py's outputs come from the official schedule (--schedule official)");
  const std::map<std::string, std::string> names = {{"torso", "body"}, {"left_hand", "left"}, {"right_hand", "right"}};
  io::PickleDict pred;
  for (const char* official : {"body", "left", "right"})
    for (const auto& [part, f] : result.features.front())
      if (names.count(part) && names.at(part) == official)
        pred.items.emplace_back(io::PickleValue{std::string(official)},
                                io::PickleValue{f.t().unsqueeze(0).contiguous().to(torch::kFloat)});
  io::PickleDict dict;
  dict.items.emplace_back(io::PickleValue{std::string("pred")}, io::PickleValue{std::move(pred)});
  if (a.domain() == "text") {
    io::PickleList caption;
    caption.items.push_back(io::PickleValue{a.text});
    dict.items.emplace_back(io::PickleValue{std::string("caption")}, io::PickleValue{std::move(caption)});
  } else {
    dict.items.emplace_back(io::PickleValue{std::string("audio")},
                            io::PickleValue{condition.waveform.to(torch::kFloat).view({1, 1, -1}).contiguous()});
    dict.items.emplace_back(io::PickleValue{std::string("caption")},
                            io::PickleValue{[&] {  // os.path.split(f)[1].split(".")[0], as demo.py names it
                              const std::string name = std::filesystem::path(a.audio_path()).filename().string();
                              return name.substr(0, name.find('.'));
                            }()});
  }
  io::write_npy_object(a.demo_npy, io::PickleValue{std::move(dict)});
  std::cout << "wrote " << a.demo_npy << " (demo.py's dict: pred, " << (a.domain() == "text" ? "" : "audio, ")
            << "caption)\n";
}

// Each sample as --out (numbered when --num > 1) and its video or pose strip as --render; a line per file.
void write_outputs(const ude2::generator::SynthesisResult& result, const GenerateArgs& a) {
  using namespace ude2;
  const std::string format = generator::motion_format(a.out);
  const auto paths = generator::numbered_paths(a.out, a.num);
  const auto renders = a.render.empty() ? std::vector<std::string>{} : generator::numbered_paths(a.render, a.num);
  const auto rig = a.retarget.empty() ? std::optional<RigRetarget>() : std::optional<RigRetarget>(a.retarget);
  const std::string audio = a.text.empty() ? std::filesystem::path(a.audio_path()).filename().string() : "";
  for (size_t i = 0; i < result.clips.size(); ++i) {
    const auto clip = rig ? (*rig)(result.clips[i]) : result.clips[i];
    if (!fs::parent_dir(paths[i]).empty()) fs::make_directories(fs::parent_dir(paths[i]));
    generator::write_motion(paths[i], clip, {a.text, audio});
    std::cout << fmt::format("wrote {} ({}: {} frames, {:.2f} s at {:g} fps)\n", paths[i], format, clip.num_frames(),
                             clip.duration(), clip.fps);
    if (renders.empty()) continue;
    const std::string caption = !a.text.empty() ? a.text : a.domain() + ": " + audio;
    if (render_kind(renders[i]) == ".png") {
      render::write_strip(clip, renders[i], 8, caption);
      std::cout << fmt::format("wrote {} (pose strip)\n", renders[i]);
      continue;
    }
    const auto o = video_options(a);
    const auto stats = render::write_video({{clip, "", caption}}, renders[i], a.audio_path(), o);
    std::cout << fmt::format("wrote {} (H.264 {}x{}, {} frames at {:g} fps{}; drawn at {:.0f} frames/s, encoded at "
                             "{:.0f} frames/s)\n",
                             renders[i], o.width, o.height, stats.frames, clip.fps,
                             stats.audio ? ", with the " + a.domain() + " as AAC" : "",
                             stats.frames / std::max(1e-9, stats.render_seconds),
                             stats.frames / std::max(1e-9, stats.encode_seconds));
  }
}

// --part, --timeline, --edit: one motion (cli/compose.h) as --out, its video with the composition's audio as --render.
int write_composition(ude2::generator::SynthesisModel& model, ude2::generator::LoadedGenerator& loaded,
                      const ude2::generator::SynthesisOptions& o, const GenerateArgs& a, int64_t speaker) {
  using namespace ude2;
  generator::ComposeOptions co;
  static_cast<generator::SynthesisOptions&>(co) = o;
  co.couple = !a.compose.no_couple;
  co.blend_seconds = a.compose.blend;
  co.infill = a.compose.infill;
  co.switch_context_tokens = a.compose.switch_context;
  const bool has_condition = !a.text.empty() || !a.music.empty() || !a.speech.empty();
  const Condition condition = has_condition ? make_condition(a, speaker) : Condition{};
  torch::NoGradGuard no_grad;
  loaded.model->eval();
  const auto t0 = std::chrono::steady_clock::now();
  const auto run =
      cli::run_compose(model, loaded, a.compose, co, condition, has_condition ? a.domain() : "", a.seconds, speaker);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto rig = a.retarget.empty() ? std::optional<RigRetarget>() : std::optional<RigRetarget>(a.retarget);
  const auto clip = rig ? (*rig)(run.result.clip) : run.result.clip;
  if (!fs::parent_dir(a.out).empty()) fs::make_directories(fs::parent_dir(a.out));
  generator::write_motion(a.out, clip, {a.text, ""});
  std::cout << fmt::format("wrote {} ({}: {} frames, {:.2f} s at {:g} fps)\n", a.out, generator::motion_format(a.out),
                           clip.num_frames(), clip.duration(), clip.fps);
  if (!a.render.empty()) {
    if (render_kind(a.render) == ".png") {
      render::write_strip(clip, a.render, 8, run.summary);
      std::cout << fmt::format("wrote {} (pose strip)\n", a.render);
    } else {
      const auto vo = video_options(a);
      const auto stats = run.audio.defined()
                             ? render::write_video({{clip, "", run.summary}}, a.render, run.audio, io::kAudioRate, vo)
                             : render::write_video({{clip, "", run.summary}}, a.render, "", vo);
      std::cout << fmt::format("wrote {} (H.264 {}x{}, {} frames{})\n", a.render, vo.width, vo.height, stats.frames,
                               stats.audio ? ", with the composition's audio as AAC" : "");
    }
  }
  std::string decode;
  for (const auto& p : run.result.decode_paths) decode += (decode.empty() ? "" : " + ") + p;
  std::cout << fmt::format("{}\ngenerated {:.2f} s of motion from {} (step {}) in {:.2f} s ({}, decode {})\n",
                           run.summary, clip.duration(), loaded.checkpoint, loaded.step, took,
                           generator::Sampler(o.sampling).describe(), decode);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ude2-generate: turn text, music or speech into whole-body (torso + hands) motion with a trained "
               "generator."};
  GenerateArgs args;
  add_options(app, args);
  return ude2::cli::run_main(app, argc, argv, [&] {
    using namespace ude2;
    check_inputs(args);  // nothing is written unless all inputs are good
    log::init(args.log_level);
    runtime::set_threads(args.threads);
    const std::string domain = args.domain();
    auto loaded = generator::load_generator(args.checkpoint, args.which);
    const bool signals_named = !args.compose.parts.empty() || !args.compose.timeline.empty();
    const int64_t speaker = signals_named ? args.speaker : checked_speaker(loaded, args);
    auto o = synthesis_options(loaded, app, args);
    generator::SynthesisModel model = generator::synthesis_model(loaded);
    if (args.logits_out.empty() && !signals_named)
      generator::check_output(model, domain, args.out);  // SMPL-X output needs SMPL-X
    if (args.compose.any()) return write_composition(model, loaded, o, args, speaker);
    if (args.stream && o.schedule == "official")
      throw UserError("--stream: the official schedule re-encodes a whole window per token and has no stream form "
                      "(sample.schedule official; use --schedule windows)");
    if (args.stream) {
      // Windows of the generator's length whose context is everything but the new tokens.
      const int64_t per_window = o.window_frames / std::max<int64_t>(1, model.frames_per_token);
      if (args.stream_tokens >= per_window)
        throw UserError("--stream-tokens " + std::to_string(args.stream_tokens) + ": must be below the " +
                        std::to_string(per_window) + " tokens of a window (sample.window_frames " +
                        std::to_string(o.window_frames) + ")");
      if (args.stream_tokens > 0) {
        o.step_tokens = args.stream_tokens;
        o.context_tokens = per_window - args.stream_tokens;
      }
      Condition base;
      base.domain = parse_domain(domain, "--" + domain);
      base.speaker = speaker;
      base.emotion = args.emotion;
      torch::NoGradGuard no_grad;
      loaded.model->eval();
      generator::StreamingSynthesis stream(model, base, domain, o);
      cli::StreamIo io{args.audio_path(), args.out, args.stream_idle, {}};
      for (const auto& spec : args.stream_switch) {
        const size_t eq = spec.find('=');
        cli::StreamSwitch sw;
        std::string signal = eq == std::string::npos ? "" : spec.substr(eq + 1);
        int64_t who = -1;
        try {
          if (eq == std::string::npos) throw std::invalid_argument("");
          size_t used = 0;
          sw.at_s = std::stod(spec.substr(0, eq), &used);
          if (used != eq || !(sw.at_s >= 0)) throw std::invalid_argument("");
          const size_t at = signal.find('@');
          if (at != std::string::npos) {
            who = std::stoll(signal.substr(at + 1), &used);
            if (used != signal.size() - at - 1) throw std::invalid_argument("");
            signal = signal.substr(0, at);
          }
        } catch (const std::exception&) {
          throw UserError("--stream-switch " + spec + ": expected SECONDS=SIGNAL[@SPEAKER] (8=music, 12.5=speech@2)");
        }
        if (signal != "music" && signal != "speech")
          throw UserError("--stream-switch " + spec + ": signal " + quote(signal) + ": expected music or speech");
        if (std::find(loaded.domains.begin(), loaded.domains.end(), signal) == loaded.domains.end())
          throw UserError("--stream-switch " + spec + ": the generator has no heads for " + quote(signal) +
                          " (it generates " + join(loaded.domains) + ")");
        if (!io.switches.empty() && sw.at_s < io.switches.back().at_s)
          throw UserError("--stream-switch " + spec + ": switches go in time order");
        sw.domain = signal;
        sw.base.domain = parse_domain(signal, "--stream-switch");
        const int64_t speakers = loaded.options.generator.encoder.num_speakers;
        if (signal == "speech" && speakers > 0) {
          sw.base.speaker = who < 0 ? 0 : who;
          if (sw.base.speaker >= speakers)
            throw UserError("--stream-switch " + spec + ": the generator was trained with " + std::to_string(speakers) +
                            " speakers");
        } else if (who >= 0) {
          throw UserError("--stream-switch " + spec + ": a speaker only for speech");
        }
        io.switches.push_back(sw);
      }
      const auto report = cli::run_stream(stream, io);
      std::cerr << cli::describe(report, model.fps);
      std::string decode;
      for (const auto& p : stream.decode_paths()) decode += (decode.empty() ? "" : " + ") + p;
      std::cerr << "stream: decode " << (decode.empty() ? std::string("none (no window was generated)") : decode)
                << "\n";
      return 0;
    }
    const Condition condition = make_condition(args, speaker);

    torch::NoGradGuard no_grad;
    loaded.model->eval();
    if (!args.logits_out.empty()) {
      write_teacher_forced(model, o, condition, domain, args);
      return 0;
    }
    const auto t0 = std::chrono::steady_clock::now();
    const auto result = generator::synthesize(model, condition, domain, o);
    const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    write_outputs(result, args);
    if (!args.demo_npy.empty()) write_demo_npy(result, condition, args);
    if (!args.tokens_out.empty()) {
      Json j{{"samples", Json::array()}};
      for (const auto& sample : result.tokens) {
        Json parts = Json::object();
        for (const auto& [part, ids] : sample) {
          const auto c = ids.to(torch::kLong).contiguous();
          parts[part] = std::vector<int64_t>(c.data_ptr<int64_t>(), c.data_ptr<int64_t>() + c.numel());
        }
        j["samples"].push_back(parts);
      }
      fs::write_file_atomic(args.tokens_out, j.dump() + "\n");
      std::cout << "wrote " << args.tokens_out << " (tokens)\n";
    }
    double motion_seconds = 0;
    for (const auto& c : result.clips) motion_seconds += c.duration();
    std::string decode;
    for (const auto& p : result.decode_paths) decode += (decode.empty() ? "" : " + ") + p;
    std::cout << fmt::format(
        "generated {} sample(s) of {} from {} (step {}) in {:.2f} s ({}{}, decode {}, {:.1f}x real "
        "time)\n",
        result.clips.size(), domain, loaded.checkpoint, loaded.step, took, generator::Sampler(o.sampling).describe(),
        result.windows.empty() ? "" : fmt::format(", {} windows", result.windows.size()), decode,
        took > 0 ? motion_seconds / took : 0.0);
    return 0;
  });
}
