#include "cli/compose.h"

#include <algorithm>
#include <filesystem>
#include <set>

#include <fmt/format.h>
#include <torch/torch.h>

#include "cli/common.h"
#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"
#include "io/motion_file.h"

namespace ude2::cli {

namespace {

const std::vector<std::string> kSignals = {"text", "music", "speech"};

std::string signal_list() { return "text, music or speech"; }

// A signal of `domain` from `source` (a caption, or an audio file), for `what`.
generator::Signal make_signal(const std::string& domain, const std::string& source, int64_t speaker,
                              const generator::LoadedGenerator& loaded, const std::string& what) {
  if (std::find(kSignals.begin(), kSignals.end(), domain) == kSignals.end())
    throw UserError(what + ": signal " + quote(domain) + " is not " + signal_list());
  if (std::find(loaded.domains.begin(), loaded.domains.end(), domain) == loaded.domains.end()) {
    std::string known;
    for (const auto& d : loaded.domains) known += (known.empty() ? "" : ", ") + d;
    throw UserError(what + ": signal " + quote(domain) + " is not one " + loaded.checkpoint +
                    " was trained on (its signals: " + known + ")");
  }
  generator::Signal s;
  s.domain = domain;
  s.condition.domain = parse_domain(domain, what);
  if (source.empty()) throw UserError(what + ": no " + (domain == "text" ? "caption" : "audio file") + " given");
  if (domain == "text") {
    s.condition.captions.push_back(Caption{source, "", 0.0, 0.0});
    s.label = "\"" + source + "\"";
    return s;
  }
  if (!fs::exists(source)) throw UserError(what + ": " + source + ": no such file");
  s.condition.waveform = io::decode_audio(source, io::kAudioRate).samples;
  if (s.condition.waveform.numel() == 0) throw UserError(what + ": " + source + ": no audio samples");
  s.label = std::filesystem::path(source).filename().string();
  const int64_t speakers = loaded.options.generator.encoder.num_speakers;
  if (domain == "speech" && speakers > 0) {
    const int64_t id = speaker < 0 ? 0 : speaker;
    if (id >= speakers)
      throw UserError(what + ": speaker " + std::to_string(id) + ": the generator was trained with " +
                      std::to_string(speakers) + " speakers (ids 0.." + std::to_string(speakers - 1) + ")");
    s.condition.speaker = id;
  }
  return s;
}

std::vector<std::string> split(const std::string& text, char sep) {
  std::vector<std::string> out;
  size_t at = 0;
  while (true) {
    const size_t next = text.find(sep, at);
    out.push_back(text.substr(at, next == std::string::npos ? std::string::npos : next - at));
    if (next == std::string::npos) break;
    at = next + 1;
  }
  return out;
}

std::vector<generator::PartRoute> read_routes(generator::SynthesisModel& model,
                                              const generator::LoadedGenerator& loaded,
                                              const std::vector<std::string>& specs, int64_t speaker) {
  std::vector<generator::PartRoute> routes;
  for (const auto& spec : specs) {
    const std::string what = "--part " + spec;
    const size_t eq = spec.find('='), colon = spec.find(':', eq == std::string::npos ? 0 : eq);
    if (eq == std::string::npos || colon == std::string::npos || eq == 0)
      throw UserError(what + ": expected PART=SIGNAL:SOURCE (torso=music:song.wav, hands=speech:talk.wav, "
                             "torso=text:a person waves)");
    generator::PartRoute r;
    r.parts = generator::expand_parts(model, split(spec.substr(0, eq), ','), what);
    r.signal = make_signal(spec.substr(eq + 1, colon - eq - 1), spec.substr(colon + 1), speaker, loaded, what);
    routes.push_back(std::move(r));
  }
  return routes;
}

std::vector<generator::TimelineSpan> read_timeline(const generator::LoadedGenerator& loaded, const std::string& path,
                                                   int64_t speaker) {
  const Json j = config::parse_json(fs::read_file(path), path);
  if (!j.is_object() || !j.contains("spans") || !j["spans"].is_array() || j["spans"].empty())
    throw UserError(path + ": expected {\"spans\": [{\"signal\": ..., \"begin\": s, \"end\": s, ...}, ...]}");
  for (auto it = j.begin(); it != j.end(); ++it)
    if (it.key() != "spans") throw UserError(path + ": unknown key " + quote(it.key()) + " (expected spans)");
  std::vector<generator::TimelineSpan> spans;
  const std::set<std::string> keys = {"signal", "begin", "end", "text", "audio", "offset", "speaker"};
  for (size_t i = 0; i < j["spans"].size(); ++i) {
    const auto& s = j["spans"][i];
    const std::string at = path + ": spans[" + std::to_string(i) + "]";
    if (!s.is_object()) throw UserError(at + ": expected an object");
    for (auto it = s.begin(); it != s.end(); ++it)
      if (!keys.count(it.key()))
        throw UserError(at + ": unknown key " + quote(it.key()) +
                        " (expected signal, begin, end, text, audio, offset, speaker)");
    const auto number = [&](const char* key, double fallback) {
      if (!s.contains(key)) return fallback;
      if (!s[key].is_number()) throw UserError(at + "." + key + ": expected seconds (a number)");
      return s[key].get<double>();
    };
    if (!s.contains("signal") || !s["signal"].is_string()) throw UserError(at + ".signal: expected " + signal_list());
    if (!s.contains("begin") || !s.contains("end")) throw UserError(at + ": begin and end (seconds) are required");
    generator::TimelineSpan span;
    span.begin = number("begin", 0);
    span.end = number("end", 0);
    const std::string domain = s["signal"].get<std::string>();
    const int64_t id = s.contains("speaker") ? config::json_int(s["speaker"], at + ".speaker", 0) : speaker;
    const std::string source = domain == "text" ? s.value("text", std::string()) : s.value("audio", std::string());
    if (domain == "text" && s.contains("audio")) throw UserError(at + ".audio: a text span takes \"text\"");
    if (domain != "text" && s.contains("text")) throw UserError(at + ".text: a " + domain + " span takes \"audio\"");
    span.signal = make_signal(domain, source, id, loaded, at);
    const double offset = number("offset", 0);
    if (offset < 0) throw UserError(at + ".offset: must be >= 0 seconds");
    if (offset > 0 && domain != "text") {
      const int64_t from = std::llround(offset * io::kAudioRate);
      auto& w = span.signal.condition.waveform;
      if (from >= w.numel()) throw UserError(at + ".offset: " + std::to_string(offset) + " s is past the audio's end");
      w = w.narrow(0, from, w.numel() - from).clone();
    }
    spans.push_back(std::move(span));
  }
  return spans;
}

// A signal's audio in a composition's track: from clip time `at`, at most `seconds` of it (0: all).
struct AudioPiece {
  double at = 0;
  const generator::Signal* signal = nullptr;
  double seconds = 0;
};

// The audio track of a composition: its pieces mixed, 16 kHz, `seconds` long, scaled down if it clips; undefined
// when no piece has audio (text alone).
torch::Tensor audio_track(const std::vector<AudioPiece>& pieces, double seconds) {
  const int64_t n = std::llround(seconds * io::kAudioRate);
  auto track = torch::zeros({n});
  int64_t count = 0;
  for (const auto& piece : pieces) {
    const auto& w = piece.signal->condition.waveform;
    if (piece.signal->domain == "text" || !w.defined()) continue;
    const int64_t from = std::llround(piece.at * io::kAudioRate);
    int64_t len = std::min<int64_t>(w.numel(), n - from);
    if (piece.seconds > 0) len = std::min<int64_t>(len, std::llround(piece.seconds * io::kAudioRate));
    if (len <= 0) continue;
    track.narrow(0, from, len).add_(w.narrow(0, 0, len).to(torch::kFloat));
    ++count;
  }
  if (count == 0) return {};
  const double peak = track.abs().max().item<double>();
  if (peak > 1.0) track.div_(peak);
  return track;
}

}  // namespace

void add_compose_options(CLI::App& app, ComposeArgs& a) {
  app.add_option("--part", a.parts,
                 "part-routed generation, repeated: PART=SIGNAL:SOURCE, e.g. --part torso=music:song.wav --part "
                 "hands=speech:talk.wav (PART: torso, left_hand, right_hand, hands, or a comma list; SIGNAL: text, "
                 "music, speech; SOURCE: a caption or an audio file); docs/compose.md");
  app.add_option("--timeline", a.timeline,
                 "a timeline JSON: {\"spans\": [{\"signal\": \"speech\", \"audio\": F, \"begin\": 0, \"end\": 8}, "
                 "{\"signal\": \"text\", \"text\": T, \"begin\": 8, \"end\": 12}, ...]}: one motion, one context");
  app.add_option("--edit", a.edit,
                 "re-drive this motion (BVH or npz on the model's skeleton) under --text/--music/--speech, keeping "
                 "--keep parts and --keep-span spans exactly");
  app.add_option("--keep", a.keep, "--edit: parts kept from the input (comma-separated; hands is both hands)");
  app.add_option("--keep-span", a.keep_span,
                 "--edit: spans kept from the input, A-B[,C-D] in seconds (A-end: to the end); 0-A continues the "
                 "input, 0-A,B-end fills in between");
  app.add_option("--infill", a.infill,
                 "--edit gaps with kept motion after them: auto (the decoder sees it when trained with "
                 "decoder.infill), on (required), off (causal)")
      ->check(CLI::IsMember({"auto", "on", "off"}));
  app.add_option("--blend", a.blend,
                 "seconds over which the generated side of a seam is blended onto the kept pose (--edit), or a part "
                 "the next span does not drive eases to rest (--timeline); default 0.25")
      ->check(finite_number(0));
  app.add_option("--switch-context", a.switch_context,
                 "--timeline: context tokens of a span whose signal differs from the one before (default 2; -1: the "
                 "checkpoint's sample.context_tokens; docs/compose.md measures both)")
      ->check(CLI::Range(int64_t{-1}, int64_t{1 << 16}));
  app.add_flag("--no-couple", a.no_couple,
               "--part: generate every route on its own and splice them (the baseline); by default a later route "
               "sees the parts an earlier one made");
}

void check_compose_args(const ComposeArgs& a, bool has_condition) {
  const int modes = (!a.parts.empty()) + (!a.timeline.empty()) + (!a.edit.empty());
  if (modes > 1) throw UserError("--part, --timeline and --edit: one mode at a time");
  if ((!a.keep.empty() || !a.keep_span.empty()) && a.edit.empty())
    throw UserError(std::string(!a.keep.empty() ? "--keep" : "--keep-span") + ": only with --edit");
  if (a.no_couple && a.parts.empty()) throw UserError("--no-couple: only with --part");
  if (!a.any()) return;
  if (!a.parts.empty() && has_condition)
    throw UserError("--part: each route names its signal (PART=SIGNAL:SOURCE); no --text/--music/--speech");
  if (!a.timeline.empty()) {
    if (has_condition) throw UserError("--timeline: its spans name their signals; no --text/--music/--speech");
    if (!fs::exists(a.timeline)) throw UserError("--timeline " + a.timeline + ": no such file");
  }
  if (!a.edit.empty()) {
    if (!has_condition) throw UserError("--edit: the signal that drives the new motion: --text, --music or --speech");
    if (!fs::exists(a.edit)) throw UserError("--edit " + a.edit + ": no such file");
    if (a.keep.empty() && a.keep_span.empty())
      throw UserError("--edit: nothing kept; give --keep PARTS and/or --keep-span A-B (without them it is a plain "
                      "generation)");
    if (!a.keep_span.empty()) generator::parse_keep_spans(a.keep_span, "--keep-span");
  }
}

ComposeRun run_compose(generator::SynthesisModel& model, const generator::LoadedGenerator& loaded, const ComposeArgs& a,
                       const generator::ComposeOptions& o, const Condition& edit_signal, const std::string& edit_domain,
                       double seconds, int64_t speaker) {
  ComposeRun run;
  if (!a.parts.empty()) {
    const auto routes = read_routes(model, loaded, a.parts, speaker);
    run.result = generator::compose_parts(model, routes, seconds, o);
    std::vector<AudioPiece> pieces;
    std::string desc;
    for (const auto& r : routes) {
      pieces.push_back({0.0, &r.signal, 0.0});
      std::string ps;
      for (const auto& p : r.parts) ps += (ps.empty() ? "" : ",") + p;
      desc += (desc.empty() ? "" : "; ") + ps + " <- " + r.signal.domain + " " + r.signal.label;
    }
    run.audio = audio_track(pieces, run.result.clip.duration());
    run.summary = "part-routed (" + std::string(o.couple ? "coupled" : "splice") + "): " + desc;
    return run;
  }
  if (!a.timeline.empty()) {
    const auto spans = read_timeline(loaded, a.timeline, speaker);
    run.result = generator::compose_timeline(model, spans, o);
    std::vector<AudioPiece> pieces;  // each span's audio over its span only
    std::string desc;
    for (const auto& s : spans) {
      desc += fmt::format("{}{:g}-{:g} s {}", desc.empty() ? "" : ", ", s.begin, s.end, s.signal.domain);
      pieces.push_back({s.begin, &s.signal, s.end - s.begin});
    }
    run.audio = audio_track(pieces, run.result.clip.duration());
    std::string switches;
    for (const auto fr : run.result.switch_frames) switches += fmt::format("{}{}", switches.empty() ? "" : ", ", fr);
    run.summary = "timeline: " + desc + " (switches at frames " + switches + ")";
    return run;
  }
  // --edit
  MotionClip input = io::read_motion(a.edit);
  generator::Signal signal;
  signal.domain = edit_domain;
  signal.condition = edit_signal;
  signal.label = edit_domain == "text"
                     ? "\"" + (edit_signal.captions.empty() ? "" : edit_signal.captions[0].text) + "\""
                     : std::filesystem::path(edit_signal.audio_path).filename().string();
  const auto keep = a.keep.empty() ? std::vector<std::string>{}
                                   : generator::expand_parts(model, split(a.keep, ','), "--keep");
  const auto spans = a.keep_span.empty() ? std::vector<generator::KeepSpan>{}
                                         : generator::parse_keep_spans(a.keep_span, "--keep-span");
  run.result = generator::edit_motion(model, input, signal, keep, spans, o);
  if (edit_domain != "text") run.audio = audio_track({{0.0, &signal, 0.0}}, run.result.clip.duration());
  std::string gen;
  for (const auto& [b, e] : run.result.generated) gen += fmt::format("{}{}-{}", gen.empty() ? "" : ", ", b, e);
  run.summary = "edit of " + a.edit + " under " + edit_domain + " " + signal.label + ": generated frames " + gen +
                (run.result.infill.empty() ? "" : "; in-betweening: " + run.result.infill);
  return run;
}

}  // namespace ude2::cli
