#include "synth/world.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>
#include <tuple>

#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/motion_file.h"
#include "io/textgrid.h"
#include "render/video.h"
#include "synth/dance.h"
#include "synth/gesture.h"
#include "synth/music.h"
#include "synth/speech.h"

namespace ude2::synth {

namespace {

// SplitMix64: independent seeds per (world seed, stream, index).
uint64_t mix_seed(uint64_t seed, uint64_t stream, uint64_t index) {
  uint64_t z = seed * 0x9E3779B97F4A7C15ULL + stream * 0xBF58476D1CE4E5B9ULL + index * 0x94D049BB133111EBULL + 1;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

template <class T>
const T& pick(const std::vector<T>& v, std::mt19937_64& rng) {
  return v[rng() % v.size()];
}

std::string fmt(const char* f, int64_t a) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, static_cast<long long>(a));
  return buf;
}

double round3(double x) { return std::round(x * 1000.0) / 1000.0; }

// ---------------------------------------------------------------- captions

const std::vector<std::string>& subjects() {
  static const std::vector<std::string> s = {"a person",   "someone", "the man",   "a woman",
                                             "the person", "a man",   "the woman", "a figure"};
  return s;
}

std::vector<std::string> verbs(const Primitive& p) {
  const bool fast = p.speed == Speed::fast, slow = p.speed == Speed::slow;
  switch (p.action) {
    case Action::walk:
      if (p.direction == Direction::backward)
        return {"walks", "steps", std::string("takes a few ") + (fast ? "quick " : slow ? "slow " : "") + "steps back"};
      if (p.direction == Direction::forward)
        return {"walks", "strolls",
                std::string("takes a few ") +
                    (fast   ? "quick "
                     : slow ? "slow "
                            : "") +
                    "steps forward"};
      return {"walks", "is walking", "strolls"};
    case Action::run: return {"runs", "jogs", "is running"};
    case Action::jump: return {"jumps", "leaps", "hops"};
    case Action::turn: return {"turns", "turns around", "rotates"};
    case Action::wave: return {"waves", "waves hello", "is waving"};
    case Action::raise_hand: {
      const std::string h = p.side == Side::both ? "both hands" : "the " + side_name(p.side) + " hand";
      const std::string a = p.side == Side::both ? "both arms" : "the " + side_name(p.side) + " arm";
      const std::string t = p.side == Side::both ? "their hands" : "their " + side_name(p.side) + " hand";
      return {"raises " + h, "lifts " + a + " up", "puts " + t + " up in the air"};
    }
    case Action::kick: return {"kicks", "does a kick", "kicks out"};
    case Action::squat: return {"squats", "does squats", "squats down and stands back up"};
    case Action::sit_down: return {"sits down", "takes a seat", "lowers into a sitting position"};
    case Action::crawl: return {"crawls", "crawls on hands and knees", "moves on all fours"};
    case Action::bow: return {"bows", "takes a bow", "bends forward in a bow"};
    case Action::dance: return {"dances", "is dancing", "dances around"};
    case Action::gesture: return {"gestures while talking", "talks with their hands", "gesticulates"};
    case Action::idle: return {"stands still", "stands in place", "waits while standing"};
  }
  return {"moves"};
}

std::vector<std::string> direction_phrases(const Primitive& p) {
  switch (p.direction) {
    case Direction::forward: return {"forward", "ahead", "straight ahead"};
    case Direction::backward: return {"backward", "backwards", "in reverse"};
    case Direction::left:
      if (p.action == Action::turn) return {"to the left", "to their left", "left"};
      return {"to the left", "sideways to the left", "leftward"};
    case Direction::right:
      if (p.action == Action::turn) return {"to the right", "to their right", "right"};
      return {"to the right", "sideways to the right", "rightward"};
    case Direction::clockwise:
      return {"in a clockwise circle", "around in a circle clockwise", "clockwise in a circle"};
    case Direction::counterclockwise:
      return {"in a counterclockwise circle", "around in a circle counterclockwise", "counterclockwise in a circle"};
    default:
      if (p.action == Action::jump) return {"in place", "up", "on the spot"};
      return {""};
  }
}

std::vector<std::string> side_phrases(const Primitive& p) {
  if (p.action == Action::raise_hand || p.side == Side::none) return {""};
  const std::string s = side_name(p.side);
  if (p.action == Action::kick)
    return {"with the " + s + " leg", "with their " + s + " foot", "using the " + s + " leg"};
  if (p.side == Side::both) return {"with both hands", "using both hands", "with both arms"};
  return {"with the " + s + " hand", "with their " + s + " hand", "using the " + s + " hand"};
}

std::vector<std::string> speed_phrases(Speed s) {
  if (s == Speed::slow) return {"slowly", "at a slow pace", "leisurely"};
  if (s == Speed::fast) return {"quickly", "fast", "rapidly"};
  return {""};
}

std::vector<std::string> style_phrases(Style s) {
  switch (s) {
    case Style::energetic: return {"energetically", "with a lot of energy", "vigorously"};
    case Style::tired: return {"wearily", "in a tired way", "as if exhausted"};
    case Style::elderly: return {"like an old person", "stiffly like an elderly person", "in an elderly manner"};
    case Style::happy: return {"happily", "cheerfully", "joyfully"};
    default: return {""};
  }
}

// One paraphrase of a primitive without its subject ("quickly walks backwards with ...").
std::string phrase(const Primitive& p, std::mt19937_64& rng) {
  const std::string verb = pick(verbs(p), rng);
  const bool steps = verb.find("steps back") != std::string::npos || verb.find("steps forward") != std::string::npos;
  const std::string dir = steps ? "" : pick(direction_phrases(p), rng);
  const std::string side = pick(side_phrases(p), rng);
  std::string speed = pick(speed_phrases(p.speed), rng);
  if (steps) speed.clear();  // "quick steps" already says it
  const std::string style = pick(style_phrases(p.style), rng);
  std::vector<std::string> parts;
  const bool speed_first = speed == "slowly" || speed == "quickly" || speed == "rapidly" ? rng() % 2 == 0 : false;
  if (speed_first) parts.push_back(speed);
  parts.push_back(verb);
  std::vector<std::string> tail;
  if (!dir.empty()) tail.push_back(dir);
  if (!side.empty()) tail.push_back(side);
  if (!speed_first && !speed.empty()) tail.push_back(speed);
  if (!style.empty()) tail.push_back(style);
  if (tail.size() > 1 && !speed.empty() && !speed_first && style.empty() && rng() % 3 == 0)
    std::swap(tail[tail.size() - 1], tail[tail.size() - 2]);  // "... quickly to the left" / "... to the left quickly"
  parts.insert(parts.end(), tail.begin(), tail.end());
  std::string out;
  for (const auto& s : parts) out += (out.empty() ? "" : " ") + s;
  return out;
}

std::string tokens_of(const std::string& caption) {
  std::string out, word;
  auto flush = [&] {
    if (!word.empty()) out += (out.empty() ? "" : " ") + word + "/OTHER";
    word.clear();
  };
  for (char ch : caption) {
    if (std::isalpha(static_cast<unsigned char>(ch)))
      word += static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    else flush();
  }
  flush();
  return out;
}

Direction opposite(Direction d) {
  switch (d) {
    case Direction::forward: return Direction::backward;
    case Direction::backward: return Direction::forward;
    case Direction::left: return Direction::right;
    case Direction::right: return Direction::left;
    case Direction::clockwise: return Direction::counterclockwise;
    case Direction::counterclockwise: return Direction::clockwise;
    default: return d;
  }
}
Side opposite(Side s) { return s == Side::left ? Side::right : s == Side::right ? Side::left : s; }

nlohmann::json primitive_json(const Primitive& p, double start, double end) {
  return {{"action", action_name(p.action)}, {"direction", direction_name(p.direction)},
          {"speed", speed_name(p.speed)},    {"side", side_name(p.side)},
          {"style", style_name(p.style)},    {"amplitude", round3(p.amplitude)},
          {"start", round3(start)},          {"end", round3(end)}};
}

std::string split_of(int64_t i) { return i % 10 == 8 ? "val" : i % 10 == 9 ? "test" : "train"; }

std::string join_lines(const std::vector<std::string>& lines) {
  std::string s;
  for (const auto& l : lines) s += l + "\n";
  return s;
}

void notify(const SynthProgress& p, const std::string& d, int64_t done, int64_t total) {
  if (p) p(d, done, total);
}

// ---------------------------------------------------------------- domains

// Whether odd clip `odd` is the modifier-flipped copy of clip odd - 1.
bool is_flipped_pair(uint64_t seed, int64_t odd) {
  const auto a = text_clip_primitives(seed, odd - 1), b = text_clip_primitives(seed, odd);
  if (a.size() != b.size()) return false;
  bool differs = false;
  for (size_t k = 0; k < a.size(); ++k) {
    if (a[k].action != b[k].action || a[k].speed != b[k].speed || a[k].style != b[k].style) return false;
    differs = differs || a[k].direction != b[k].direction || a[k].side != b[k].side;
  }
  return differs;
}

void write_text(const SynthOptions& o, SynthSummary& sum, const SynthProgress& progress) {
  const std::string root = fs::join(o.out, "text");
  fs::make_directories(fs::join(root, "motions"));
  fs::make_directories(fs::join(root, "texts"));
  std::map<std::string, std::vector<std::string>> splits;
  std::vector<std::string> labels;
  for (int64_t i = 0; i < o.text_clips; ++i) {
    if (o.before_clip) o.before_clip("text", i);
    const std::string id = fmt("%06lld", i);
    const auto prims = text_clip_primitives(o.seed, i);
    const auto gen = generate_motion(prims, mix_seed(o.seed, 11, i));
    std::mt19937_64 rng(mix_seed(o.seed, 12, i));
    const auto captions = make_captions(prims, rng);
    std::string text;
    for (const auto& c : captions) text += c + "#" + tokens_of(c) + "#0.0#0.0\n";
    io::write_motion_npz(fs::join(root, "motions/" + id + ".npz"), gen.clip, false);
    fs::write_file_atomic(fs::join(root, "texts/" + id + ".txt"), text);
    const std::string split = split_of(i);
    splits[split].push_back(id);
    nlohmann::json j;
    j["id"] = id;
    j["split"] = split;
    j["frames"] = gen.clip.num_frames();
    j["duration"] = round3(gen.clip.duration());
    j["primitives"] = nlohmann::json::array();
    for (size_t k = 0; k < prims.size(); ++k)
      j["primitives"].push_back(primitive_json(prims[k], gen.spans[k].first, gen.spans[k].second));
    j["captions"] = captions;
    const int64_t partner = i % 2 == 1 ? i - 1 : i + 1;
    j["pair"] = partner < o.text_clips && is_flipped_pair(o.seed, std::max(i, partner)) ? fmt("%06lld", partner) : "";
    labels.push_back(j.dump());
    sum.text_clips++;
    sum.text_seconds += gen.clip.duration();
    sum.files += 2;
    notify(progress, "text", i + 1, o.text_clips);
  }
  for (const std::string s : {"train", "val", "test"})
    fs::write_file_atomic(fs::join(root, s + ".txt"), join_lines(splits[s]));
  fs::write_file_atomic(fs::join(root, "labels.jsonl"), join_lines(labels));
  sum.files += 4;
}

void write_music(const SynthOptions& o, SynthSummary& sum, const SynthProgress& progress) {
  const std::string root = fs::join(o.out, "music");
  fs::make_directories(fs::join(root, "motions"));
  fs::make_directories(fs::join(root, "wav"));
  fs::make_directories(fs::join(root, "splits"));
  const auto genres = music_genres();
  std::map<std::string, std::vector<std::string>> splits;
  std::vector<std::string> labels;
  for (int64_t i = 0; i < o.music_pieces; ++i) {
    if (o.before_clip) o.before_clip("music", i);
    const std::string genre = genres[i % genres.size()];
    const std::string music_id = genre_code(genre) + fmt("%02lld", i);
    const std::string name = "g" + genre + "_s" + fmt("%02lld", i % 10 + 1) + "_m" + music_id + "_ch01";
    const MusicPiece piece = compose_music(genre, mix_seed(o.seed, 21, i), o.music_seconds);
    const Dance dance = make_dance(piece, mix_seed(o.seed, 22, i), o.dance_jitter_ms);
    io::write_wav(fs::join(root, "wav/" + music_id + ".wav"), piece.audio, piece.sample_rate);
    io::write_motion_npz(fs::join(root, "motions/" + name + ".npz"), dance.clip, false);
    const std::string split = split_of(i);
    splits[split].push_back(name);
    auto rounded = [](const std::vector<double>& v) {
      std::vector<double> r;
      for (double x : v) r.push_back(round3(x));
      return r;
    };
    nlohmann::json j;
    j["name"] = name;
    j["music"] = music_id;
    j["genre"] = genre;
    j["split"] = split;
    j["bpm"] = round3(piece.bpm);
    j["beats_per_bar"] = piece.beats_per_bar;
    j["key"] = piece.key;
    j["duration"] = round3(piece.duration);
    j["beat_times"] = rounded(piece.beat_times);
    j["downbeat_times"] = rounded(piece.downbeat_times);
    j["accents"] = rounded(piece.accents);
    j["kinematic_beats"] = rounded(dance.key_times);
    j["moves"] = dance.moves;
    labels.push_back(j.dump());
    sum.music_pieces++;
    sum.music_seconds += dance.clip.duration();
    sum.files += 2;
    notify(progress, "music", i + 1, o.music_pieces);
  }
  for (const std::string s : {"train", "val", "test"})
    fs::write_file_atomic(fs::join(root, "splits/crossmodal_" + s + ".txt"), join_lines(splits[s]));
  fs::write_file_atomic(fs::join(root, "labels.jsonl"), join_lines(labels));
  sum.files += 4;
}

const std::vector<std::string>& speaker_names() {
  static const std::vector<std::string> n = {"kalm", "rmss", "awbs", "kalf", "sltm", "slth"};
  return n;
}

void write_speech(const SynthOptions& o, SynthSummary& sum, const SynthProgress& progress) {
  const std::string root = fs::join(o.out, "speech");
  fs::make_directories(root);
  const auto voices = speakers();
  std::vector<std::string> labels;
  for (int64_t i = 0; i < o.speech_clips; ++i) {
    if (o.before_clip) o.before_clip("speech", i);
    const int speaker = static_cast<int>(i % static_cast<int64_t>(voices.size()));
    const int sentences =
        1 + static_cast<int>(mix_seed(o.seed, 31, i) % static_cast<uint64_t>(std::max(1, o.speech_sentences)));
    const std::string text = make_sentences(mix_seed(o.seed, 32, i), sentences);
    const SpeechClip speech = synthesize_speech(text, speaker);
    const Gestures g = make_gestures(speech, mix_seed(o.seed, 33, i));
    const std::string n = std::to_string(i);
    const std::string name = std::to_string(speaker) + "_" + speaker_names()[speaker % speaker_names().size()] + "_0_" +
                             n + "_" + n;
    const std::string base = fs::join(root, name);
    io::write_bvh(base + ".bvh", g.clip);
    io::write_wav(base + ".wav", speech.audio, speech.sample_rate);
    io::TextGrid tg;
    tg.xmin = 0;
    tg.xmax = speech.duration;
    io::TextGridTier tier;
    tier.name = "words";
    tier.xmin = 0;
    tier.xmax = speech.duration;
    double t = 0;
    auto r5 = [](double x) { return std::round(x * 1e5) / 1e5; };  // flite's float times, without float noise
    for (const auto& w : speech.words) {
      if (r5(w.start) > t + 1e-4) tier.intervals.push_back({t, r5(w.start), ""});
      tier.intervals.push_back({std::max(t, r5(w.start)), r5(w.end), w.text});
      t = r5(w.end);
    }
    if (speech.duration > t + 1e-4) tier.intervals.push_back({t, speech.duration, ""});
    tg.tiers.push_back(tier);
    io::write_textgrid(base + ".TextGrid", tg);
    nlohmann::json j;
    j["name"] = name;
    j["speaker"] = speaker;
    j["voice"] = voices[speaker].voice;
    j["style"] = gesture_style(speaker).description;
    j["text"] = text;
    j["duration"] = round3(speech.duration);
    j["words"] = nlohmann::json::array();
    for (const auto& w : speech.words)
      j["words"].push_back({{"text", w.text},
                            {"start", round3(w.start)},
                            {"end", round3(w.end)},
                            {"emphasis", round3(w.emphasis)},
                            {"before_pause", w.before_pause}});
    std::vector<double> strokes;
    for (double s : g.stroke_times) strokes.push_back(round3(s));
    j["stroke_times"] = strokes;
    j["stroke_hands"] = g.stroke_hands;
    labels.push_back(j.dump());
    sum.speech_clips++;
    sum.speech_seconds += g.clip.duration();
    sum.files += 3;
    notify(progress, "speech", i + 1, o.speech_clips);
  }
  fs::write_file_atomic(fs::join(root, "labels.jsonl"), join_lines(labels));
  sum.files += 1;
}

std::string readme(const SynthOptions& o) {
  std::ostringstream r;
  r << "ude2 synthetic world (written by ude2-data synth; seed " << o.seed << ")\n\n"
    << "All motion is SMPL-X (smplx55 skeleton, metres, y up, the body faces +z, its left is +x) at 30 fps,\n"
    << "with per-clip body proportions (scaled skeleton offsets). Semantics are known by construction.\n\n"
    << "text/   HumanML3D-like (kind humanml3d): motions/<id>.npz (ude2 motion npz: trans, poses, offsets, ...),\n"
    << "        texts/<id>.txt (3-5 paraphrased captions, 'caption#word/OTHER ...#0.0#0.0'), train/val/test.txt\n"
    << "        (80/10/10 by id), labels.jsonl: one JSON object per clip: id, split, frames, duration,\n"
    << "        primitives [{action, direction, speed, side, style, amplitude, start, end}] (seconds),\n"
    << "        captions, pair (the clip whose paired modifiers are flipped: forward<->backward, left<->right,\n"
    << "        clockwise<->counterclockwise). Actions: idle walk run jump turn wave raise_hand kick squat sit_down\n"
    << "        crawl bow dance gesture; directions: none forward backward left right clockwise counterclockwise;\n"
    << "        speed: normal slow fast; side (hand, or leg for kick): none left right both;\n"
    << "        style: neutral energetic tired elderly happy.\n"
    << "music/  AIST++-like (kind aistpp): motions/g<genre>_s<nn>_m<CODE><nn>_ch01.npz, wav/<CODE><nn>.wav (16 kHz\n"
    << "        PCM16), splits/crossmodal_{train,val,test}.txt; CODE per genre: house HO, hiphop HH, waltz WA,\n"
    << "        rock RO, salsa SA, techno TE, reggae RE, ballet BA. labels.jsonl: name, music, genre, split, bpm,\n"
    << "        beats_per_bar, key, duration, beat_times, downbeat_times, accents (one per beat), kinematic_beats\n"
    << "        (the dance's keys: a beat + N(0, " << o.dance_jitter_ms << " ms) each), moves (one per bar).\n"
    << "speech/ BEAT-like (kind beat): <speaker>_<name>_0_<n>_<n>.bvh (smplx55 joints, metres), .wav (16 kHz),\n"
    << "        .TextGrid (tier 'words', empty intervals for pauses). speaker = index of synth::speakers() (0-5).\n"
    << "        labels.jsonl: name, speaker, voice, style, text (with *emphasis* marks), words [{text, start, end,\n"
    << "        emphasis, before_pause}], stroke_times (wrist-speed peaks of the gesture strokes, just before\n"
    << "        emphasised words), stroke_hands (0 left, 1 right, 2 both).\n";
  return r.str();
}

}  // namespace

void check(const SynthOptions& o) {
  if (o.out.empty()) throw UserError("synth.out: missing; expected the output folder");
  if (o.domains.empty()) throw UserError("synth.domains: empty; expected some of text, music, speech");
  for (const auto& d : o.domains)
    if (d != "text" && d != "music" && d != "speech")
      throw UserError("synth.domains: " + quote(d) + " is not a domain; expected text, music or speech");
  if (o.text_clips < 0) throw UserError("synth.text_clips = " + std::to_string(o.text_clips) + ": must be >= 0");
  if (o.music_pieces < 0) throw UserError("synth.music_pieces = " + std::to_string(o.music_pieces) + ": must be >= 0");
  if (o.speech_clips < 0) throw UserError("synth.speech_clips = " + std::to_string(o.speech_clips) + ": must be >= 0");
  if (!(o.music_seconds > 1 && o.music_seconds <= 600))
    throw UserError("synth.music_seconds = " + std::to_string(o.music_seconds) + ": must be in (1, 600]");
  if (o.speech_sentences < 1) throw UserError("synth.speech_sentences must be >= 1");
  if (!(o.dance_jitter_ms >= 0 && o.dance_jitter_ms <= 200))
    throw UserError("synth.dance_jitter_ms = " + std::to_string(o.dance_jitter_ms) + ": must be in [0, 200]");
}

std::vector<Primitive> text_clip_primitives(uint64_t seed, int64_t index) {
  auto draw = [&](int64_t i) {
    std::mt19937_64 rng(mix_seed(seed, 10, i));
    const uint64_t u = rng() % 20;
    const int n = u < 10 ? 1 : u < 17 ? 2 : 3;
    std::vector<Primitive> prims;
    for (int k = 0; k < n; ++k) prims.push_back(random_primitive(rng));
    return prims;
  };
  if (index % 2 == 0) return draw(index);
  // Odd clips flip their predecessor's paired modifiers (when it has any; otherwise a fresh draw).
  auto prims = draw(index - 1);
  bool flipped = false;
  for (auto& p : prims) {
    // Flip only to modifiers the action has (a crawl has no backward).
    const auto dirs = directions_for(p.action);
    const auto sides = sides_for(p.action);
    auto d = opposite(p.direction);
    auto s = opposite(p.side);
    if (std::find(dirs.begin(), dirs.end(), d) == dirs.end()) d = p.direction;
    if (std::find(sides.begin(), sides.end(), s) == sides.end()) s = p.side;
    flipped = flipped || d != p.direction || s != p.side;
    p.direction = d;
    p.side = s;
  }
  return flipped ? prims : draw(index);
}

std::vector<std::string> make_captions(const std::vector<Primitive>& prims, std::mt19937_64& rng) {
  static const std::vector<std::string> joins = {" then ", " and then ", ", then ", ", and then ", " and afterwards "};
  const size_t want = 3 + rng() % 3;
  std::vector<std::string> out;
  std::set<std::string> seen;
  for (int attempt = 0; attempt < 40 && out.size() < want; ++attempt) {
    std::string c = pick(subjects(), rng);
    for (size_t k = 0; k < prims.size(); ++k) {
      if (k > 0) c += pick(joins, rng);
      c += " " + phrase(prims[k], rng);
    }
    // Collapse double spaces from the joins.
    std::string clean;
    for (char ch : c)
      if (!(ch == ' ' && !clean.empty() && clean.back() == ' ')) clean += ch;
    if (seen.insert(clean).second) out.push_back(clean);
  }
  return out;
}

void set_sizes(SynthOptions& o, int64_t clips, int64_t music_pieces, int64_t speech_clips) {
  const SynthOptions defaults;
  if (clips >= 0) {
    o.text_clips = clips;
    const auto scaled = [&](int64_t at_default) {
      return std::max<int64_t>(clips > 0 ? 1 : 0, clips * at_default / defaults.text_clips);
    };
    o.music_pieces = scaled(defaults.music_pieces);
    o.speech_clips = scaled(defaults.speech_clips);
  }
  if (music_pieces >= 0) o.music_pieces = music_pieces;
  if (speech_clips >= 0) o.speech_clips = speech_clips;
}

SynthSummary write_synth_world(const SynthOptions& o, const SynthProgress& progress) {
  check(o);
  fs::make_directories(o.out);
  auto has = [&](const std::string& d) { return std::find(o.domains.begin(), o.domains.end(), d) != o.domains.end(); };
  // Every clip is seeded by its world seed and index alone, so the domains can be written side by side: speech
  // (flite, the slowest) on a second thread, text and then music (fluidsynth) here. The files are the same bytes
  // as one after another; the progress callback is called under a lock, from either thread.
  std::mutex progress_mutex;
  SynthProgress locked;
  if (progress)
    locked = [&](const std::string& d, int64_t done, int64_t total) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      progress(d, done, total);
    };
  SynthSummary sum, speech_sum;
  std::exception_ptr speech_error;
  std::thread speech;
  if (has("speech"))
    speech = std::thread([&] {
      at::init_num_threads();  // this thread's intra-op pool the size the caller set, not the machine's
      try {
        write_speech(o, speech_sum, locked);
      } catch (...) {
        speech_error = std::current_exception();
      }
    });
  try {
    if (has("text")) write_text(o, sum, locked);
    if (has("music")) write_music(o, sum, locked);
  } catch (...) {
    if (speech.joinable()) speech.join();
    throw;
  }
  if (speech.joinable()) speech.join();
  if (speech_error) std::rethrow_exception(speech_error);
  sum.speech_clips = speech_sum.speech_clips;
  sum.speech_seconds = speech_sum.speech_seconds;
  sum.files += speech_sum.files;
  fs::write_file_atomic(fs::join(o.out, "README.txt"), readme(o));
  sum.files += 1;
  if (o.preview_clips > 0) {
    sum.previews = write_previews(o.out, fs::join(o.out, "preview"), o.preview_clips);
    sum.files += static_cast<int64_t>(sum.previews.size());
  }
  return sum;
}

// ---------------------------------------------------------------- previews

std::vector<std::string> write_previews(const std::string& out, const std::string& preview_dir, int per_domain) {
  fs::make_directories(preview_dir);
  std::vector<std::string> written;
  auto sorted_files = [](const std::string& dir, const std::string& ext) {
    std::vector<std::string> v;
    std::error_code ec;
    if (!fs::is_directory(dir)) return v;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec))
      if (e.is_regular_file() && e.path().extension() == ext) v.push_back(e.path().string());
    std::sort(v.begin(), v.end());
    return v;
  };
  const std::vector<std::tuple<std::string, std::string, std::string>> sources = {
      {"text", fs::join(out, "text/motions"), ".npz"},
      {"music", fs::join(out, "music/motions"), ".npz"},
      {"speech", fs::join(out, "speech"), ".bvh"}};
  for (const auto& [domain, dir, ext] : sources) {
    const auto files = sorted_files(dir, ext);
    // Spread over the sorted names, so that the previews show several genres and speakers.
    const int64_t n = std::min<int64_t>(per_domain, static_cast<int64_t>(files.size()));
    for (int64_t i = 0; i < n; ++i) {
      const std::string& file = files[i * static_cast<int64_t>(files.size()) / n];
      const MotionClip clip = io::read_motion(file);
      const std::string png =
          fs::join(preview_dir, domain + "_" + std::filesystem::path(file).stem().string() + ".png");
      // Text from the side (walks cross the strip), music and speech from the front (arms and hands face it).
      render::write_strip(clip, png, 8, "", render::strip_camera(domain == "text" ? 90.0 : 0.0));
      written.push_back(png);
    }
  }
  return written;
}

}  // namespace ude2::synth
