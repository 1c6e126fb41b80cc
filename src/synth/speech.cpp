#include "synth/speech.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <torch/torch.h>

#include "core/error.h"
#include "core/runtime.h"
#include "io/audio.h"

// flite is C; its headers define TRUE/FALSE and allocation macros, so they stay in this file.
extern "C" {
#include <flite/flite.h>  // flite ships no pkg-config file; its own includes are relative
// The voices ship as libraries without headers.
cst_voice* register_cmu_us_kal(const char* voxdir);
cst_voice* register_cmu_us_awb(const char* voxdir);
cst_voice* register_cmu_us_rms(const char* voxdir);
cst_voice* register_cmu_us_slt(const char* voxdir);
}

namespace ude2::synth {
namespace {

constexpr int kRate = io::kAudioRate;

// Measured with estimate_pitch on make_sentences output (see tests/test_synth_speech.cpp): kal honours
// int_f0_target_mean closely, awb and slt approximately, rms not at all, so rms sits at its natural ~105 Hz and
// the others are spaced around it at least ~15% apart.
const std::vector<SpeakerStyle>& speaker_table() {
  static const std::vector<SpeakerStyle> table = {
      {0, "kal", 80, 10, 1.00, "kal diphone voice, low and steady"},
      {1, "rms", 100, 12, 0.90, "rms clustergen voice, natural pitch, slow"},
      {2, "awb", 132, 18, 1.05, "awb clustergen voice (Scottish), mid pitch"},
      {3, "kal", 148, 28, 1.15, "kal diphone voice, raised and lively, fast"},
      {4, "slt", 180, 25, 1.00, "slt clustergen voice (female), mid-high"},
      {5, "slt", 228, 35, 1.12, "slt clustergen voice (female), high and fast"},
  };
  return table;
}

struct Voices {
  cst_voice* kal = nullptr;
  cst_voice* awb = nullptr;
  cst_voice* rms = nullptr;
  cst_voice* slt = nullptr;
  cst_voice* get(const std::string& name) const {
    if (name == "kal") return kal;
    if (name == "awb") return awb;
    if (name == "rms") return rms;
    return slt;
  }
};

// flite's voices are process-wide objects whose features we change per call, and its clustergen voices draw
// excitation noise from rand(): one lock, the process's rand() lock (runtime::c_rand_mutex, which fluidsynth's
// first synthesizer takes too), covers initialisation, the feature changes, the reseed and synthesis.
std::mutex& flite_mutex() { return runtime::c_rand_mutex(); }

const Voices& voices_locked() {
  static Voices v;
  static bool ready = false;
  if (!ready) {
    flite_init();
    v.kal = register_cmu_us_kal(nullptr);
    v.awb = register_cmu_us_awb(nullptr);
    v.rms = register_cmu_us_rms(nullptr);
    v.slt = register_cmu_us_slt(nullptr);
    if (!v.kal || !v.awb || !v.rms || !v.slt) throw std::runtime_error("flite: cannot register the CMU voices");
    ready = true;
  }
  return v;
}

uint64_t fnv1a(const std::string& s) {
  uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : s) h = (h ^ c) * 1099511628211ULL;
  return h;
}

// Lower-case letters and digits only: how a written token and flite's token name are compared.
std::string normalise_token(const std::string& s) {
  std::string out;
  for (unsigned char c : s)
    if (std::isalnum(c)) out += static_cast<char>(std::tolower(c));
  return out;
}

// The text flite speaks (marks removed) and the normalised tokens that were marked *like this*, in order.
struct MarkedText {
  std::string spoken;
  std::vector<std::string> tokens;  // every whitespace token, normalised
  std::vector<bool> marked;         // per token
};

MarkedText strip_marks(const std::string& text) {
  MarkedText m;
  size_t i = 0;
  while (i < text.size()) {
    while (i < text.size() && std::isspace(static_cast<unsigned char>(text[i]))) ++i;
    if (i >= text.size()) break;
    size_t j = i;
    while (j < text.size() && !std::isspace(static_cast<unsigned char>(text[j]))) ++j;
    std::string token = text.substr(i, j - i);
    const bool marked = token.find('*') != std::string::npos;
    token.erase(std::remove(token.begin(), token.end(), '*'), token.end());
    if (!token.empty()) {
      m.spoken += (m.spoken.empty() ? "" : " ") + token;
      m.tokens.push_back(normalise_token(token));
      m.marked.push_back(marked);
    }
    i = j;
  }
  return m;
}

bool is_function_word(const std::string& w) {
  static const char* const words[] = {
      "a",     "an",    "the",  "and",   "or",   "but",   "so",    "of",   "to",    "in",   "on",   "at",   "by",
      "for",   "with",  "from", "up",    "as",   "is",    "are",   "was",  "were",  "be",   "been", "am",   "it",
      "its",   "i",     "you",  "we",    "they", "he",    "she",   "me",   "us",    "them", "my",   "your", "our",
      "their", "his",   "her",  "this",  "that", "these", "those", "do",   "did",   "does", "have", "has",  "had",
      "will",  "would", "can",  "could", "then", "than",  "if",    "when", "there", "here", "what", "who",  "why",
      "how",   "not",   "no",   "just",  "very", "into",  "about", "all",
  };
  for (const char* f : words)
    if (w == f) return true;
  return false;
}

// Make a marked word audibly stronger: +4 dB with 10 ms ramps (flite itself has no per-word emphasis control).
void boost(std::vector<float>& audio, double start, double end) {
  const double gain = 1.585;
  const int64_t a = std::llround(start * kRate), b = std::llround(end * kRate), ramp = kRate / 100;
  for (int64_t i = std::max<int64_t>(0, a - ramp); i < std::min<int64_t>(audio.size(), b + ramp); ++i) {
    double w = 1.0;
    if (i < a) w = static_cast<double>(i - (a - ramp)) / ramp;
    if (i >= b) w = static_cast<double>(b + ramp - i) / ramp;
    audio[static_cast<size_t>(i)] *= static_cast<float>(1.0 + (gain - 1.0) * w);
  }
}

}  // namespace

std::vector<SpeakerStyle> speakers() { return speaker_table(); }

SpeechClip synthesize_speech(const std::string& text, int speaker) {
  const auto& table = speaker_table();
  if (speaker < 0 || speaker >= static_cast<int>(table.size()))
    throw UserError("speaker " + std::to_string(speaker) + ": expected 0.." + std::to_string(table.size() - 1));
  const SpeakerStyle& style = table[static_cast<size_t>(speaker)];
  const MarkedText marked = strip_marks(text);
  bool any_word = false;
  for (const auto& t : marked.tokens) any_word = any_word || !t.empty();
  if (!any_word) throw UserError("speech text " + quote(text) + ": no words to speak");

  SpeechClip clip;
  clip.speaker = speaker;
  clip.text = text;
  clip.sample_rate = kRate;
  std::vector<float> audio;
  std::vector<bool> boosted;  // per word: marked in the text
  int wave_rate = 0;
  {
    std::lock_guard<std::mutex> lock(flite_mutex());
    cst_voice* voice = voices_locked().get(style.voice);
    flite_feat_set_float(voice->features, "int_f0_target_mean", static_cast<float>(style.f0_mean));
    flite_feat_set_float(voice->features, "int_f0_target_stddev", static_cast<float>(style.f0_stddev));
    flite_feat_set_float(voice->features, "duration_stretch", static_cast<float>(1.0 / style.rate));
    std::srand(static_cast<unsigned>(fnv1a(marked.spoken) & 0x7fffffffU));
    cst_utterance* utt = flite_synth_text(marked.spoken.c_str(), voice);
    if (!utt) throw std::runtime_error("flite: synthesis failed for " + quote(marked.spoken));
    const cst_wave* wave = utt_wave(utt);
    wave_rate = cst_wave_sample_rate(wave);
    const int n = cst_wave_num_samples(wave), channels = std::max(1, cst_wave_num_channels(wave));
    audio.resize(static_cast<size_t>(n));
    for (int i = 0; i < n; ++i)
      audio[static_cast<size_t>(i)] = wave->samples[static_cast<size_t>(i) * channels] / 32768.0f;

    // Words, their tokens (to find the marks again) and their segments.
    size_t next_token = 0;
    const cst_item* last_token = nullptr;
    bool last_marked = false;
    for (cst_item* w = relation_head(utt_relation(utt, "Word")); w; w = item_next(w)) {
      if (!flite_path_to_item(w, "R:SylStructure.daughter.daughter.R:Segment")) continue;  // nothing spoken
      SpokenWord sw;
      sw.text = item_feat_string(w, "name");
      sw.start = flite_ffeature_float(w, "R:SylStructure.daughter.daughter.R:Segment.p.end");
      sw.end = flite_ffeature_float(w, "R:SylStructure.daughtern.daughtern.R:Segment.end");
      const std::string next_segment = flite_ffeature_string(w, "R:SylStructure.daughtern.daughtern.R:Segment.n.name");
      sw.before_pause = next_segment == "pau" || next_segment == "0";
      // Match the word's token to the written tokens in order; several words can share a token ("42").
      const cst_item* token = flite_path_to_item(w, "R:Token.parent");
      if (token && token != last_token) {
        const std::string name = normalise_token(item_feat_string(token, "name"));
        last_marked = false;
        for (size_t k = next_token; k < marked.tokens.size(); ++k) {
          if (marked.tokens[k] == name) {
            last_marked = marked.marked[k];
            next_token = k + 1;
            break;
          }
        }
        last_token = token;
      }
      const std::string punc = token ? flite_ffeature_string(w, "R:Token.parent.punc") : "";
      const bool sentence_end = punc.find_first_of(".!?") != std::string::npos || !item_next(w);
      bool accented = false;
      for (const cst_item* syl = flite_path_to_item(w, "R:SylStructure.daughter"); syl; syl = item_next(syl))
        accented = accented || flite_ffeature_int(syl, "accented") != 0;
      const std::string lower = normalise_token(sw.text);
      double e = is_function_word(lower) ? 0.2 : 0.5;
      if (accented) e += 0.15;
      if (sw.before_pause) e = std::max(e, 0.7);
      if (sentence_end) e = std::max(e, 0.85);
      if (last_marked) e = 1.0;
      sw.emphasis = std::min(1.0, e);
      clip.words.push_back(sw);
      boosted.push_back(last_marked);
    }
    delete_utterance(utt);
  }

  if (wave_rate != kRate) {
    const torch::Tensor resampled = io::resample(
        torch::from_blob(audio.data(), {static_cast<int64_t>(audio.size())}, torch::kFloat32), wave_rate, kRate);
    audio.assign(resampled.data_ptr<float>(), resampled.data_ptr<float>() + resampled.size(0));
  }
  clip.duration = static_cast<double>(audio.size()) / kRate;
  double previous_end = 0;
  for (size_t i = 0; i < clip.words.size(); ++i) {
    auto& w = clip.words[i];
    w.start = std::clamp(std::max(w.start, previous_end), 0.0, clip.duration);
    w.end = std::clamp(w.end, w.start, clip.duration);
    previous_end = w.end;
    if (boosted[i]) boost(audio, w.start, w.end);
  }
  float peak = 0.0f;
  for (float v : audio) peak = std::max(peak, std::fabs(v));
  if (peak > 0.99f)
    for (float& v : audio) v *= 0.99f / peak;
  clip.audio = torch::from_blob(audio.data(), {static_cast<int64_t>(audio.size())}, torch::kFloat32).clone();
  return clip;
}

double estimate_pitch(const torch::Tensor& audio, int rate) {
  if (audio.dim() != 1)
    throw UserError("pitch estimation: expected mono audio [N], got " + std::to_string(audio.dim()) + " dimensions");
  if (rate <= 0) throw UserError("pitch estimation: sample rate " + std::to_string(rate) + " must be > 0");
  const auto x = audio.to(torch::kFloat32).contiguous();
  const float* s = x.data_ptr<float>();
  const int64_t n = x.size(0), frame = rate * 40 / 1000, hop = rate / 100;
  const int64_t min_lag = rate / 400, max_lag = rate / 60;
  if (n < frame + max_lag) return 0.0;
  // Frames quieter than 30 dB under the loudest are silence or breath, never voiced.
  std::vector<double> energy;
  for (int64_t p = 0; p + frame + max_lag <= n; p += hop) {
    double e = 0;
    for (int64_t i = 0; i < frame; ++i) e += static_cast<double>(s[p + i]) * s[p + i];
    energy.push_back(e);
  }
  const double loudest = *std::max_element(energy.begin(), energy.end());
  std::vector<double> f0s;
  std::vector<double> corr(static_cast<size_t>(max_lag + 1));
  for (size_t f = 0; f < energy.size(); ++f) {
    if (energy[f] < loudest * 1e-3 || energy[f] <= 0) continue;
    const int64_t p = static_cast<int64_t>(f) * hop;
    double best = 0;
    for (int64_t lag = min_lag; lag <= max_lag; ++lag) {
      double c = 0, e2 = 0;
      for (int64_t i = 0; i < frame; ++i) {
        c += static_cast<double>(s[p + i]) * s[p + i + lag];
        e2 += static_cast<double>(s[p + i + lag]) * s[p + i + lag];
      }
      corr[static_cast<size_t>(lag)] = c / std::sqrt(energy[f] * e2 + 1e-12);
      best = std::max(best, corr[static_cast<size_t>(lag)]);
    }
    if (best < 0.6) continue;  // unvoiced
    // The first local peak close to the best one: the shortest period, which avoids picking a sub-octave.
    for (int64_t lag = min_lag + 1; lag < max_lag; ++lag) {
      const double c = corr[static_cast<size_t>(lag)];
      if (c >= 0.9 * best && c >= corr[static_cast<size_t>(lag - 1)] && c >= corr[static_cast<size_t>(lag + 1)]) {
        f0s.push_back(static_cast<double>(rate) / lag);
        break;
      }
    }
  }
  if (f0s.empty()) return 0.0;
  std::nth_element(f0s.begin(), f0s.begin() + static_cast<long>(f0s.size() / 2), f0s.end());
  return f0s[f0s.size() / 2];
}

std::string make_sentences(uint64_t seed, int count) {
  if (count < 0) throw UserError("sentence count " + std::to_string(count) + ": expected >= 0");
  // SplitMix64, as in music.cpp: a sequence fixed by its definition.
  uint64_t state = seed * 0x9E3779B97F4A7C15ULL + 0x5eed;
  auto next = [&state]() {
    uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  };
  auto pick = [&](const std::vector<std::string>& v) { return v[next() % v.size()]; };
  auto chance = [&](int percent) { return static_cast<int>(next() % 100) < percent; };

  const std::vector<std::string> people = {"my sister",   "the teacher",  "our neighbour", "the captain", "my friend",
                                           "the old man", "the children", "everyone",      "the doctor",  "my brother"};
  const std::vector<std::string> nouns = {"garden", "river",  "window",  "letter",  "mountain", "kitchen", "story",
                                          "market", "bridge", "picture", "journey", "question", "music",   "storm"};
  const std::vector<std::string> adjectives = {"beautiful", "strange", "enormous",  "quiet",     "terrible", "perfect",
                                               "golden",    "simple",  "dangerous", "wonderful", "broken",   "bright"};
  const std::vector<std::string> verbs_past = {"found",   "painted", "opened",    "crossed",  "remembered", "finished",
                                               "carried", "noticed", "described", "followed", "visited"};
  const std::vector<std::string> verbs = {"build", "open", "paint", "cross", "find", "explain", "carry", "visit"};
  const std::vector<std::string> times = {"Yesterday",        "Last summer", "This morning", "Every winter",
                                          "Later that night", "On Sunday",   "Years ago"};
  const std::vector<std::string> places = {
      "near the station",       "by the sea",        "in the city", "behind the house",
      "at the top of the hill", "under the old tree"};
  const std::vector<std::string> adverbs = {"really", "completely", "almost", "truly", "suddenly", "clearly"};
  const std::vector<std::string> interjections = {"Well", "Honestly", "Look", "Oh", "Listen", "Right"};

  // One content word per sentence may be marked for emphasis.
  auto maybe_mark = [&](const std::string& w) { return chance(35) ? "*" + w + "*" : w; };
  std::string out;
  for (int i = 0; i < count; ++i) {
    std::string s;
    switch (next() % 8) {
      case 0:
        s = pick(times) + ", " + pick(people) + " " + pick(verbs_past) + " a " + maybe_mark(pick(adjectives)) + " " +
            pick(nouns) + " " + pick(places) + ".";
        break;
      case 1:
        s = "I think the " + pick(nouns) + " is " + maybe_mark(pick(adjectives)) + ", but the " + pick(nouns) + " is " +
            pick(adjectives) + ".";
        break;
      case 2:
        s = "Do you know why " + pick(people) + " " + pick(verbs_past) + " the " + maybe_mark(pick(nouns)) + "?";
        break;
      case 3: s = pick(interjections) + "! That was " + pick(adverbs) + " " + maybe_mark(pick(adjectives)) + "."; break;
      case 4:
        s = "First we " + pick(verbs) + " the " + pick(nouns) + "; then we " + pick(verbs) + " the " +
            maybe_mark(pick(nouns)) + ".";
        break;
      case 5:
        s = "When " + pick(people) + " " + pick(verbs_past) + " the " + pick(nouns) + ", nobody said a word.";
        break;
      case 6:
        s = "The " + pick(nouns) + ", the " + pick(nouns) + ", and the " + maybe_mark(pick(nouns)) + " were all " +
            pick(adjectives) + ".";
        break;
      default:
        s = "We should " + pick(verbs) + " a " + pick(adjectives) + " " + pick(nouns) + " " + pick(places) +
            ", don't you think?";
        break;
    }
    out += (out.empty() ? "" : " ") + s;
  }
  return out;
}

}  // namespace ude2::synth
