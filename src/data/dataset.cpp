#include "data/dataset.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <sstream>

#include "core/fs.h"
#include "io/audio.h"

namespace ude2 {

namespace stdfs = std::filesystem;

Condition crop_condition(const Condition& c, double fps, int64_t begin, int64_t end) {
  Condition out = c;
  out.audio_path.clear();
  if (c.waveform.defined() && c.waveform.numel() > 0) {
    const int64_t n = c.waveform.size(0);
    const int64_t s0 = std::clamp<int64_t>(std::llround(begin / fps * io::kAudioRate), 0, n - 1);
    const int64_t s1 = std::clamp<int64_t>(std::llround(end / fps * io::kAudioRate), s0 + 1, n);
    out.waveform = c.waveform.narrow(0, s0, s1 - s0).clone();
  }
  out.words.clear();
  for (const auto& w : c.words)
    if (w.end * fps > begin && w.start * fps < end)
      out.words.push_back({w.text, std::max(0.0, w.start - begin / fps), w.end - begin / fps});
  return out;
}

std::string domain_name(Domain d) {
  switch (d) {
    case Domain::text: return "text";
    case Domain::music: return "music";
    case Domain::speech: return "speech";
  }
  return "?";
}

Domain parse_domain(const std::string& name, const std::string& where) {
  if (name == "text") return Domain::text;
  if (name == "music") return Domain::music;
  if (name == "speech") return Domain::speech;
  throw UserError(where + ": domain " + quote(name) + ": expected text, music or speech");
}

std::vector<SampleRef> Dataset::split(const std::string& name) const {
  std::vector<SampleRef> out;
  for (const auto& r : index_)
    if (r.split == name) out.push_back(r);
  return out;
}

std::string assign_split(const std::string& name, const SplitOptions& o) {
  // FNV-1a of the name and seed: stable across runs, platforms and dataset sizes.
  uint64_t h = 1469598103934665603ULL ^ static_cast<uint64_t>(o.seed);
  for (unsigned char c : name) {
    h ^= c;
    h *= 1099511628211ULL;
  }
  const double u = static_cast<double>(h % 1000003ULL) / 1000003.0;
  if (u < o.test_fraction) return "test";
  if (u < o.test_fraction + o.val_fraction) return "val";
  return "train";
}

std::vector<Caption> read_captions(const std::string& path) {
  std::istringstream in(fs::read_file(path));
  std::vector<Caption> out;
  int line_no = 0;
  for (std::string line; std::getline(in, line);) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;
    std::vector<std::string> parts;
    std::stringstream ss(line);
    for (std::string p; std::getline(ss, p, '#');) parts.push_back(p);
    Caption c;
    c.text = parts.empty() ? std::string() : parts[0];
    if (parts.size() > 1) c.tokens = parts[1];
    try {
      if (parts.size() > 2 && !parts[2].empty()) c.start = std::stod(parts[2]);
      if (parts.size() > 3 && !parts[3].empty()) c.end = std::stod(parts[3]);
    } catch (const std::exception&) {
      throw UserError(path + ":" + std::to_string(line_no) + ": caption time span is not a number: " + quote(line));
    }
    if (c.start != c.start || c.end != c.end || c.start < 0 || (c.end != 0 && c.end < c.start))
      throw UserError(path + ":" + std::to_string(line_no) + ": caption time span [" + std::to_string(c.start) + ", " +
                      std::to_string(c.end) + "] is not a valid interval");
    if (c.text.empty()) throw UserError(path + ":" + std::to_string(line_no) + ": empty caption");
    out.push_back(c);
  }
  if (out.empty()) throw UserError(path + ": no captions");
  return out;
}

namespace {
std::string spaced(std::string s) {
  for (auto& c : s)
    if (c == '-' || c == '_') c = ' ';
  return s;
}
}  // namespace

std::vector<Caption> bandai_captions(const std::string& content, const std::string& style) {
  // content: walk, walk-turn-left, run, wave-both-hands, raise-up-left-hand, ...; style: active, elderly, ...
  static const std::map<std::string, std::vector<std::string>> kVerbs = {
      {"walk", {"walks", "is walking", "takes a walk"}},
      {"walk-turn-left", {"walks and turns left", "walks, turning to the left", "turns left while walking"}},
      {"walk-turn-right", {"walks and turns right", "walks, turning to the right", "turns right while walking"}},
      {"run", {"runs", "is running", "jogs quickly"}},
      {"wave-both-hands", {"waves both hands", "waves with both hands", "waves both arms"}},
      {"wave-left-hand", {"waves the left hand", "waves with the left hand", "raises the left hand and waves"}},
      {"wave-right-hand", {"waves the right hand", "waves with the right hand", "raises the right hand and waves"}},
      {"raise-up-both-hands", {"raises both hands", "lifts both hands up", "puts both hands up"}},
      {"raise-up-left-hand", {"raises the left hand", "lifts the left hand up", "puts the left hand up"}},
      {"raise-up-right-hand", {"raises the right hand", "lifts the right hand up", "puts the right hand up"}},
  };
  static const std::map<std::string, std::vector<std::string>> kStyles = {
      {"active", {"an energetic person", "someone full of energy", "a lively person"}},
      {"elderly", {"an elderly person", "an old person", "a senior"}},
      {"exhausted", {"an exhausted person", "a tired person", "someone worn out"}},
      {"feminine", {"a person", "someone", "a person"}},
      {"masculine", {"a person", "someone", "a person"}},
      {"normal", {"a person", "someone", "a man"}},
      {"youthful", {"a young person", "a youthful person", "a kid"}},
  };
  static const std::map<std::string, std::string> kManner = {{"feminine", " in a feminine way"},
                                                             {"masculine", " in a masculine way"},
                                                             {"active", " energetically"},
                                                             {"elderly", " slowly"},
                                                             {"exhausted", " wearily"},
                                                             {"youthful", " playfully"},
                                                             {"normal", ""}};
  std::vector<std::string> verbs = {spaced(content) + "s"};
  if (auto it = kVerbs.find(content); it != kVerbs.end()) verbs = it->second;
  std::vector<std::string> who = {"a " + spaced(style) + " person", "someone", "a person"};
  if (auto it = kStyles.find(style); it != kStyles.end()) who = it->second;
  const std::string manner = kManner.count(style) ? kManner.at(style) : " in a " + spaced(style) + " way";
  std::vector<Caption> out;
  for (size_t i = 0; i < 3; ++i) {
    Caption c;
    c.text = who[i % who.size()] + " " + verbs[i % verbs.size()] + (i == 1 ? manner : std::string()) + ".";
    out.push_back(c);
  }
  return out;
}

}  // namespace ude2
