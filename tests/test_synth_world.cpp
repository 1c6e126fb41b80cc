#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <thread>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "data/dataset.h"
#include "helpers.h"
#include "synth/world.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

// Every file under `root`: relative path -> bytes.
std::map<std::string, std::string> tree(const std::string& root) {
  std::map<std::string, std::string> out;
  for (const auto& e : std::filesystem::recursive_directory_iterator(root))
    if (e.is_regular_file()) out[std::filesystem::relative(e.path(), root).string()] = fs::read_file(e.path().string());
  return out;
}

synth::SynthOptions tiny(const std::string& out, uint64_t seed) {
  synth::SynthOptions o;
  o.out = out;
  o.text_clips = 20;
  o.music_pieces = 2;
  o.music_seconds = 8;
  o.speech_clips = 3;
  o.speech_sentences = 1;
  o.seed = seed;
  return o;
}

}  // namespace

TEST_CASE("synth world: captions are paraphrases with paired modifiers", "[synth]") {
  std::mt19937_64 rng(3);
  synth::Primitive walk;
  walk.action = synth::Action::walk;
  walk.direction = synth::Direction::backward;
  walk.speed = synth::Speed::fast;
  const auto caps = synth::make_captions({walk}, rng);
  CHECK(caps.size() >= 3);
  CHECK(caps.size() <= 5);
  for (const auto& c : caps) {
    INFO(c);
    CHECK((c.find("back") != std::string::npos || c.find("reverse") != std::string::npos));
    CHECK((c.find("quick") != std::string::npos || c.find("fast") != std::string::npos ||
           c.find("rapid") != std::string::npos));
  }
  synth::Primitive wave;
  wave.action = synth::Action::wave;
  wave.side = synth::Side::left;
  const auto two = synth::make_captions({walk, wave}, rng);
  for (const auto& c : two) {
    INFO(c);
    CHECK((c.find("then") != std::string::npos || c.find("afterwards") != std::string::npos));
    CHECK(c.find("left") != std::string::npos);
  }
  // Odd clips flip their predecessor's paired modifiers.
  int flipped = 0;
  for (int64_t i = 1; i < 40; i += 2) {
    const auto a = synth::text_clip_primitives(1, i - 1), b = synth::text_clip_primitives(1, i);
    if (a.size() == b.size() && a[0].action == b[0].action &&
        (a[0].direction != b[0].direction || a[0].side != b[0].side))
      ++flipped;
  }
  CHECK(flipped >= 12);
  CHECK_THAT(error_of([] {
               synth::SynthOptions o;
               o.out = "x";
               o.domains = {"dance"};
               synth::check(o);
             }),
             Contains("synth.domains") && Contains("'dance'"));
  CHECK_THAT(error_of([] {
               synth::SynthOptions o;
               synth::check(o);
             }),
             Contains("synth.out"));
}

TEST_CASE("synth world: a tiny world is deterministic, loads through the real loaders, and previews render",
          "[synth][slow]") {
  test::TempDir dir("synth-world");
  const std::string a = dir.file("a"), b = dir.file("b"), c = dir.file("c");
  const auto sum = synth::write_synth_world(tiny(a, 1));
  CHECK(sum.text_clips == 20);
  CHECK(sum.music_pieces == 2);
  CHECK(sum.speech_clips == 3);
  synth::write_synth_world(tiny(b, 1));
  synth::write_synth_world(tiny(c, 2));
  const auto ta = tree(a), tb = tree(b), tc = tree(c);
  CHECK(ta.size() == tb.size());
  int64_t differ = 0;
  for (const auto& [path, bytes] : ta) {
    INFO(path);
    REQUIRE(tb.count(path));
    CHECK(tb.at(path) == bytes);
    if (!tc.count(path) || tc.at(path) != bytes) ++differ;
  }
  CHECK(differ > static_cast<int64_t>(ta.size()) / 2);
  CHECK(ta.count("README.txt"));
  CHECK(ta.count("text/labels.jsonl"));
  CHECK(ta.count("music/labels.jsonl"));
  CHECK(ta.count("speech/labels.jsonl"));
  CHECK(ta.count("music/wav/HO00.wav"));
  CHECK(ta.count("music/motions/ghouse_s01_mHO00_ch01.npz"));

  DatasetOptions text;
  text.kind = "humanml3d";
  text.root = fs::join(a, "text");
  const auto ht = open_dataset(text, "test");
  CHECK(ht->index().size() == 20);
  CHECK(ht->split("train").size() == 16);
  const auto s = ht->load(ht->index().front());
  CHECK(s.condition.captions.size() >= 3);
  CHECK(s.clip.skeleton.num_joints() == 55);
  CHECK(s.clip.fps == 30.0);

  DatasetOptions music;
  music.kind = "aistpp";
  music.root = fs::join(a, "music");
  const auto am = open_dataset(music, "test");
  REQUIRE(am->index().size() == 2);
  const auto refs = am->index();
  const auto house =
      std::find_if(refs.begin(), refs.end(), [](const SampleRef& r) { return r.name == "ghouse_s01_mHO00_ch01"; });
  REQUIRE(house != refs.end());
  const auto m = am->load(*house);
  CHECK(m.condition.genre == "house");
  CHECK(m.condition.waveform.size(0) == 8 * 16000);
  CHECK(m.clip.num_frames() == 240);

  DatasetOptions speech;
  speech.kind = "beat";
  speech.root = fs::join(a, "speech");
  const auto bs = open_dataset(speech, "test");
  REQUIRE(bs->index().size() == 3);
  const auto sp = bs->load(bs->index().front());
  CHECK(sp.condition.speaker == 0);
  CHECK(!sp.condition.words.empty());
  CHECK(sp.clip.skeleton.num_joints() == 55);
  CHECK(sp.clip.num_frames() > 10);

  const auto previews = synth::write_previews(a, dir.file("preview"), 1);
  CHECK(previews.size() == 3);
  for (const auto& p : previews) CHECK(fs::read_file(p).substr(1, 3) == "PNG");
}

TEST_CASE("synth world: speech written beside text and music gives the bytes of each domain written alone, with "
          "progress for every clip",
          "[synth][slow]") {
  test::TempDir dir("synth-concurrent");
  const std::string all = dir.file("all"), text_music = dir.file("tm"), speech = dir.file("s");
  std::map<std::string, int64_t> last;
  int64_t calls = 0;
  bool within = true;
  const auto sum = synth::write_synth_world(tiny(all, 3), [&](const std::string& d, int64_t done, int64_t total) {
    // Called under the world's lock, from either thread: plain state is safe here, Catch's assertions are not.
    ++calls;
    within = within && done >= 1 && done <= total;
    last[d] = std::max(last[d], done);
  });
  CHECK(within);
  CHECK(sum.text_clips == 20);
  CHECK(sum.speech_clips == 3);
  CHECK(sum.speech_seconds > 0);
  CHECK(calls == 20 + 2 + 3);
  CHECK(last == std::map<std::string, int64_t>{{"music", 2}, {"speech", 3}, {"text", 20}});

  auto o = tiny(text_music, 3);
  o.domains = {"text", "music"};
  const auto sum_tm = synth::write_synth_world(o);
  o = tiny(speech, 3);
  o.domains = {"speech"};
  const auto sum_s = synth::write_synth_world(o);
  // README.txt names the domains written; every other file must be identical.
  CHECK(sum.files == sum_tm.files + sum_s.files - 1);
  const auto t_all = tree(all), t_tm = tree(text_music), t_s = tree(speech);
  int64_t compared = 0;
  for (const auto& [path, bytes] : t_all) {
    if (path == "README.txt") continue;
    INFO(path);
    const auto& alone = path.rfind("speech/", 0) == 0 ? t_s : t_tm;
    REQUIRE(alone.count(path));
    CHECK(alone.at(path) == bytes);
    ++compared;
  }
  CHECK(compared == static_cast<int64_t>(t_all.size()) - 1);
  CHECK(compared == static_cast<int64_t>(t_tm.size() + t_s.size()) - 2);
}

TEST_CASE("synth world: an error on the speech thread reaches the caller after the other domains are written",
          "[synth]") {
  test::TempDir dir("synth-speech-error");
  const std::string out = dir.file("w");
  fs::make_directories(out);
  fs::write_file_atomic(fs::join(out, "speech"), "a file where the speech folder goes\n");
  auto o = tiny(out, 1);
  o.music_pieces = 0;
  o.domains = {"text", "speech"};
  CHECK_THAT(error_of([&] { synth::write_synth_world(o); }),
             Contains(fs::join(out, "speech")) && Contains("cannot create directory"));
  CHECK(fs::exists(fs::join(out, "text/labels.jsonl")));
  CHECK(!fs::exists(fs::join(out, "README.txt")));
}

// The child of the next test: a world of music and speech written by a fresh process (fluidsynth fills its dither
// table from rand() once per process, at its first synthesizer), one domain's thread held back by
// UDE2_TEST_SYNTH_DELAY = "<domain>:<ms>" before each of its clips. Hidden: run only by that test.
TEST_CASE("synth world child: music and speech, one thread slowed down", "[.synth-child]") {
  const char* out = std::getenv("UDE2_TEST_SYNTH_OUT");
  const char* delay = std::getenv("UDE2_TEST_SYNTH_DELAY");
  if (!out || !delay) {
    SUCCEED("run only as the child of the next test");  // selected by the file's tag in CTest
    return;
  }
  const std::string spec = delay;
  const std::string slowed = spec.substr(0, spec.find(':'));
  const int ms = std::stoi(spec.substr(spec.find(':') + 1));
  auto o = tiny(out, 5);
  o.domains = {"music", "speech"};
  o.music_pieces = 1;
  o.music_seconds = 4;
  o.speech_clips = 6;
  o.before_clip = [&](const std::string& d, int64_t) {
    if (d == slowed) std::this_thread::sleep_for(std::chrono::milliseconds(ms));
  };
  CHECK(synth::write_synth_world(o).speech_clips == 6);
}

TEST_CASE("synth world: the speech bytes do not depend on when music starts beside them", "[synth]") {
  // On 61b5dd4 fluidsynth's first synthesizer drew ~96,000 values from the C library's rand() while flite, on the
  // speech thread, drew its excitation noise from the same state: the speech WAV being synthesised then changed
  // (one or two files per world, different ones per run). Each run here starts music at another moment of the
  // speech thread's work; every speech file must equal the one written with no music at all.
  test::TempDir dir("synth-rand");
  auto o = tiny(dir.file("alone"), 5);
  o.domains = {"speech"};
  o.speech_clips = 6;
  synth::write_synth_world(o);
  const auto alone = tree(dir.file("alone"));
  int64_t compared = 0;
  for (const std::string delay : {"music:0", "music:120", "music:300", "speech:150"}) {
    const std::string out = dir.file("run-" + delay.substr(0, delay.find(':')) + delay.substr(delay.find(':') + 1));
    const auto r = test::run_command("UDE2_TEST_SYNTH_OUT=" + out + " UDE2_TEST_SYNTH_DELAY=" + delay + " " +
                                     test::program("ude2-tests") + " '[.synth-child]' 2>&1");
    INFO(delay << ": " << r.output);
    REQUIRE(r.status == 0);
    for (const auto& [path, bytes] : tree(out)) {
      if (path.rfind("speech/", 0) != 0) continue;
      INFO(delay << ": " << path);
      REQUIRE(alone.count(path));
      CHECK(alone.at(path) == bytes);
      ++compared;
    }
  }
  CHECK(compared == 4 * static_cast<int64_t>(alone.size() - 1));  // every speech file but README.txt, each run
}
