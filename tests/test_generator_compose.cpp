// Compose and edit (generator/compose.h): imposed tokens, part-routed generation against the splice, timelines,
// edits that keep joints exactly, the in-betweening memory, and ude2-generate's one-line errors for bad input.
#include <catch2/catch.hpp>

#include <string>
#include <vector>

#include <torch/torch.h>

#include "generator/compose.h"
#include "generator/train_task.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/motion_file.h"
#include "synthesis_fixture.h"

using namespace ude2;
using namespace ude2::generator;
using namespace ude2::test;
using Catch::Matchers::Contains;

namespace {

// The world's generator rebuilt with other decoder options (the same heads and codebooks).
void rebuild(World& w, const std::string& part_streams, bool infill = false) {
  auto o = w.model.generator->options();
  o.decoder.part_streams = part_streams;
  o.decoder.infill = infill;
  torch::manual_seed(11);
  w.model.generator = Generator(o);
  for (const auto& h : o.heads)
    w.model.generator->set_codebook(h.part, h.domain, w.set.at(h.part, h.domain).model()->quantizer()->codebook());
}

Signal signal_of(const std::string& domain, double seconds, int64_t speaker = 1, double pitch = 1.0) {
  Signal s;
  s.domain = domain;
  s.label = domain;
  if (domain == "text") {
    s.condition.domain = Domain::text;
    s.condition.captions.push_back(Caption{"a person waves", "", 0.0, 0.0});
    return s;
  }
  s.condition = speech(seconds, speaker);
  s.condition.waveform = s.condition.waveform * pitch;
  s.condition.domain = domain == "music" ? Domain::music : Domain::speech;
  if (domain == "music") s.condition.speaker = -1;
  return s;
}

std::vector<int64_t> joints_of(World& w, const std::string& part, const std::string& domain) {
  std::vector<int64_t> out;
  for (const auto& j : w.set.at(part, domain).part().joints)
    if (!j.empty()) out.push_back(w.skeleton.require(j));
  return out;
}

torch::Tensor pick(const MotionClip& c, const std::vector<int64_t>& joints) {
  return c.rotations.index_select(1, torch::tensor(joints, torch::kLong));
}

ComposeOptions small_options() {
  ComposeOptions o;
  o.window_frames = 40;
  o.context_tokens = 4;
  return o;
}

}  // namespace

TEST_CASE("imposed tokens: the step feeds them back, the other parts still draw; bad shapes are named", "[compose]") {
  World w;
  const auto input = w.model.encode(speech(2.0), "speech");
  GenerateOptions g;
  g.length = 6;
  g.seed = 3;
  const auto free = w.model.generator->generate(input, g);
  auto forced = torch::full({1, 6}, -1, torch::kLong);
  forced[0][1] = 5;
  forced[0][4] = 9;
  g.forced["torso"] = forced;
  const auto r = w.model.generator->generate(input, g);
  CHECK(r.ids.at("torso")[0][1].item<int64_t>() == 5);
  CHECK(r.ids.at("torso")[0][4].item<int64_t>() == 9);
  CHECK(r.ids.at("torso")[0][0].item<int64_t>() == free.ids.at("torso")[0][0].item<int64_t>());  // before: as drawn
  // With joint part streams the hands read the imposed torso: what they draw after it changes.
  CHECK_FALSE(torch::equal(r.ids.at("left_hand").narrow(1, 2, 4), free.ids.at("left_hand").narrow(1, 2, 4)));
  g.forced["torso"] = torch::full({1, 3}, -1, torch::kLong);
  CHECK_THROWS_WITH(w.model.generator->generate(input, g), Contains("generate.forced['torso']: expected [1, 6]"));
  g.forced["torso"] = torch::full({1, 6}, kCodes, torch::kLong);
  CHECK_THROWS_WITH(w.model.generator->generate(input, g), Contains("motion codes in [0, 64)"));
  g.forced.clear();
  g.forced["feet"] = forced;
  CHECK_THROWS_WITH(w.model.generator->generate(input, g), Contains("part 'feet' has no head"));
}

TEST_CASE("part-routed: the torso is the music's generation, the hands the speech's; own streams make the splice",
          "[compose]") {
  World w(/*with_music=*/true);
  const auto o = small_options();
  const Signal music = signal_of("music", 3.0, -1, 0.5), talk = signal_of("speech", 3.0, 2);
  const std::vector<PartRoute> routes = {{{"torso"}, music}, {{"left_hand", "right_hand"}, talk}};
  SynthesisOptions so = o;
  const auto dance = synthesize(w.model, music.condition, "music", so).clips.at(0);
  const auto gesture = synthesize(w.model, talk.condition, "speech", so).clips.at(0);
  const auto torso = joints_of(w, "torso", "music");
  auto hands = joints_of(w, "left_hand", "speech");
  for (const auto j : joints_of(w, "right_hand", "speech")) hands.push_back(j);

  auto splice_o = o;
  splice_o.couple = false;
  for (const std::string streams : {"joint", "own"}) {
    DYNAMIC_SECTION("part streams " << streams) {
      if (streams == "own") rebuild(w, "own");
      const auto dance_s = synthesize(w.model, music.condition, "music", so).clips.at(0);
      const auto gesture_s = synthesize(w.model, talk.condition, "speech", so).clips.at(0);
      const auto routed = compose_parts(w.model, routes, 0.0, o).clip;
      const auto splice = compose_parts(w.model, routes, 0.0, splice_o).clip;
      REQUIRE(routed.num_frames() == 90);
      // The torso and the root: the music's own generation, exactly, coupled or not.
      CHECK(torch::equal(pick(routed, torso), pick(dance_s, torso)));
      CHECK(torch::equal(routed.root_translation, dance_s.root_translation));
      CHECK(torch::equal(pick(splice, torso), pick(dance_s, torso)));
      // The splice's hands are the speech's own.
      CHECK(torch::equal(pick(splice, hands), pick(gesture_s, hands)));
      if (streams == "own") {
        // Each part reads only its own tokens: imposing the torso cannot move the hands.
        CHECK(torch::equal(pick(routed, hands), pick(splice, hands)));
      } else {
        CHECK_FALSE(torch::equal(pick(routed, hands), pick(splice, hands)));
      }
    }
  }
  (void)dance;
  (void)gesture;
  CHECK_THROWS_WITH(compose_parts(w.model, {{{"torso"}, music}, {{"torso"}, talk}}, 0.0, o),
                    Contains("part 'torso' is routed twice"));
  CHECK_THROWS_WITH(compose_parts(w.model, {{{"left_hand"}, music}}, 0.0, o),
                    Contains("the music signal has no head for part 'left_hand' (it drives torso)"));
  CHECK_THROWS_WITH(compose_parts(w.model, {{{"torso"}, signal_of("text", 0)}}, 0.0, o),
                    Contains("text routes alone need --seconds"));
  CHECK_THROWS_WITH(compose_parts(w.model, routes, 5.0, o), Contains("lasts 3.000000 s, shorter than the 5.000000 s"));
  CHECK_THROWS_WITH(expand_parts(w.model, {"feet"}, "--part feet=speech"),
                    Contains("--part feet=speech: part 'feet' is not one this checkpoint generates (its parts: "));
  CHECK(expand_parts(w.model, {"hands"}, "x") == std::vector<std::string>{"left_hand", "right_hand"});
}

TEST_CASE("timeline: one motion on one context, switching where the spans meet; bad spans are named", "[compose]") {
  World w(/*with_music=*/true);
  const auto o = small_options();
  const Signal talk = signal_of("speech", 2.0, 1), music = signal_of("music", 3.0, -1, 0.5);
  const std::vector<TimelineSpan> spans = {{0.0, 2.0, talk}, {2.0, 4.0, music}, {4.0, 5.0, signal_of("text", 0)}};
  const auto r = compose_timeline(w.model, spans, o);
  CHECK(r.clip.num_frames() == 150);
  CHECK(r.switch_frames == std::vector<int64_t>{60, 120});
  // The first span is the offline generation of its signal alone.
  SynthesisOptions so = o;
  so.seconds = 2.0;
  const auto alone = synthesize(w.model, talk.condition, "speech", so).clips.at(0);
  CHECK(torch::equal(r.clip.rotations.narrow(0, 0, 60), alone.rotations));
  CHECK(torch::equal(r.clip.root_translation.narrow(0, 0, 60), alone.root_translation));
  // The root continues across each switch (re-anchored on the last pose: no jump far beyond a step).
  for (const int64_t s : r.switch_frames) {
    const double jump = (r.clip.root_translation[s] - r.clip.root_translation[s - 1]).norm().item<double>();
    CHECK(jump < 0.5);
  }
  // The hands, which music and text do not drive, ease to rest: at rest 0.25 s after the switch to music.
  const auto hands = joints_of(w, "left_hand", "speech");
  CHECK(pick(r.clip, hands)[60 + 8].abs().max().item<double>() == 0.0);

  CHECK_THROWS_WITH(compose_timeline(w.model, {{0.0, 2.0, talk}, {1.5, 3.0, music}}, o),
                    Contains("timeline spans[1] (music): begins at 1.500000 s, inside the previous span (which ends at "
                             "2.000000 s): spans may not overlap"));
  CHECK_THROWS_WITH(compose_timeline(w.model, {{0.0, 2.0, talk}, {2.5, 3.0, music}}, o),
                    Contains("leaving a gap after 2.000000 s"));
  CHECK_THROWS_WITH(compose_timeline(w.model, {{0.0, 3.0, talk}}, o),
                    Contains("lasts 2.000000 s, shorter than the span's 3.000000 s"));
  World no_music;
  CHECK_THROWS_WITH(compose_timeline(no_music.model, {{0.0, 2.0, talk}, {2.0, 4.0, music}}, o),
                    Contains("signal 'music' is not one this model was trained on (its signals: text, speech)"));
}

TEST_CASE("edit: kept parts and spans come out exactly as they went in, the rest is generated", "[compose]") {
  World w;
  const auto o = small_options();
  const auto input = random_clip(w.skeleton, 120, 7, 30.0, 0.3, 0.02);
  const Signal talk = signal_of("speech", 4.0, 2);
  const auto torso = joints_of(w, "torso", "speech");
  const auto hands = joints_of(w, "left_hand", "speech");

  SECTION("keep the torso, re-gesture the hands") {
    const auto r = edit_motion(w.model, input, talk, {"torso"}, {}, o);
    CHECK(torch::equal(pick(r.clip, torso), pick(input, torso)));
    CHECK(torch::equal(r.clip.root_translation, input.root_translation));
    CHECK_FALSE(torch::equal(pick(r.clip, hands), pick(input, hands)));
    CHECK(r.generated == std::vector<std::pair<int64_t, int64_t>>{{0, 120}});
    CHECK(r.infill.empty());
  }
  SECTION("in-betweening: keep 0-1 s and 2 s to the end") {
    const auto r = edit_motion(w.model, input, talk, {}, {{0.0, 1.0}, {2.0, -1}}, o);
    CHECK(r.generated == std::vector<std::pair<int64_t, int64_t>>{{30, 60}});
    CHECK(torch::equal(r.clip.rotations.narrow(0, 0, 30), input.rotations.narrow(0, 0, 30)));
    CHECK(torch::equal(r.clip.rotations.narrow(0, 60, 60), input.rotations.narrow(0, 60, 60)));
    CHECK(torch::equal(r.clip.root_translation.narrow(0, 60, 60), input.root_translation.narrow(0, 60, 60)));
    CHECK_FALSE(torch::equal(r.clip.rotations.narrow(0, 30, 30), input.rotations.narrow(0, 30, 30)));
    CHECK(r.infill == "causal");  // the world's decoder was not trained with decoder.infill
    auto on = o;
    on.infill = "on";
    CHECK_THROWS_WITH(edit_motion(w.model, input, talk, {}, {{0.0, 1.0}, {2.0, -1}}, on),
                      Contains("--infill on: this generator was not trained to see the motion after a gap"));
    rebuild(w, "joint", /*infill=*/true);
    const auto f = edit_motion(w.model, input, talk, {}, {{0.0, 1.0}, {2.0, -1}}, on);
    CHECK(f.infill == "suffix memory");
    CHECK(torch::equal(f.clip.rotations.narrow(0, 60, 60), input.rotations.narrow(0, 60, 60)));
  }
  SECTION("continuation: keep 0-2 s") {
    const auto r = edit_motion(w.model, input, talk, {}, {{0.0, 2.0}}, o);
    CHECK(r.generated == std::vector<std::pair<int64_t, int64_t>>{{60, 120}});
    CHECK(r.infill.empty());
    // The generated motion starts where the kept one ends (re-anchored on its last root pose).
    CHECK((r.clip.root_translation[60] - input.root_translation[59]).norm().item<double>() < 0.5);
  }
  SECTION("bad spans and parts") {
    CHECK_THROWS_WITH(edit_motion(w.model, input, talk, {}, {{0.0, 9.0}}, o),
                      Contains("--keep-span 0.000000-9.000000: past the input's end (4.000000 s)"));
    CHECK_THROWS_WITH(edit_motion(w.model, input, talk, {}, {{0.0, 2.0}, {1.0, 3.0}}, o),
                      Contains("0.000000-2.000000 and 1.000000-3.000000 overlap"));
    CHECK_THROWS_WITH(edit_motion(w.model, input, talk, {"torso", "left_hand", "right_hand"}, {}, o),
                      Contains("--edit: nothing left to generate"));
    CHECK_THROWS_WITH(edit_motion(w.model, input, signal_of("speech", 2.0), {"torso"}, {}, o),
                      Contains("lasts 2.000000 s, shorter than the input's 4.000000 s"));
  }
  CHECK(parse_keep_spans("0-1.5,3-end", "--keep-span").size() == 2);
  CHECK(parse_keep_spans("3-", "--keep-span").at(0).end < 0);
  CHECK_THROWS_WITH(parse_keep_spans("2-1", "--keep-span"), Contains("--keep-span: '2-1': a span needs 0 <= A < B"));
  CHECK_THROWS_WITH(parse_keep_spans("a-b", "--keep-span"), Contains("expected A-B in seconds"));
}

TEST_CASE("the in-betweening memory: the kept suffix moves the logits; only with decoder.infill", "[compose]") {
  World w;
  const auto input = w.model.encode(speech(2.0), "speech");
  std::map<std::string, torch::Tensor> ids;
  for (const auto& p : w.model.generator->parts("speech")) ids[p] = torch::randint(0, kCodes, {1, 8}, torch::kLong);
  auto sos = ids;
  for (auto& [p, t] : sos) t = torch::cat({torch::full({1, 1}, kCodes, torch::kLong), t.narrow(1, 0, 7)}, 1);
  CHECK_THROWS_WITH(w.model.generator->forward(input, sos, ids, torch::ones({1, 8}, torch::kBool)),
                    Contains("in-betweening: this generator was not trained to see the motion after a gap"));
  rebuild(w, "joint", /*infill=*/true);
  w.model.generator->eval();
  torch::NoGradGuard no_grad;
  const auto plain = w.model.generator->forward(input, sos);
  auto valid = torch::zeros({1, 8}, torch::kBool);
  const auto none = w.model.generator->forward(input, sos, ids, valid);  // nothing kept: the same logits
  CHECK(torch::allclose(none.logits.at("torso"), plain.logits.at("torso"), 1e-5, 1e-6));
  valid.narrow(1, 5, 3).fill_(true);
  const auto kept = w.model.generator->forward(input, sos, ids, valid);
  CHECK((kept.logits.at("torso") - plain.logits.at("torso")).abs().max().item<double>() > 1e-3);
  // The training option needs the model option.
  UnifiedOptions u;
  GeneratorDataOptions d;
  d.infill_share = 0.25;
  CHECK_THROWS_WITH(check(u, d), Contains("data.infill_share: 0.250000 needs model.generator.decoder.infill: true"));
}

TEST_CASE("ude2-generate --part, --timeline, --edit: bad input is one line, exit 2, nothing written", "[compose]") {
  TempDir dir("compose_cli");
  World world(/*with_music=*/true);
  const std::string ckpt = write_checkpoint(dir, world);
  io::write_wav(dir.file("talk.wav"), speech(3.0).waveform, 16000);
  io::write_motion(dir.file("in.bvh"), random_clip(world.skeleton, 90, 7, 30.0, 0.3, 0.02));
  const std::string gen = program("ude2-generate") + " --threads 1 --checkpoint " + ckpt;
  const auto fails = [&](const std::string& args, const std::string& message) {
    const auto f = run_command(gen + " " + args + " --out " + dir.file("bad.bvh"));
    INFO(f.output);
    CHECK(f.status == 2);
    CHECK_THAT(f.output, Contains("error: " + message) || Contains(message));
    const auto error = f.output.substr(std::min(f.output.size(), f.output.find("error:")));
    CHECK(error.find('\n') == error.size() - 1);  // one line
    CHECK_FALSE(fs::exists(dir.file("bad.bvh")));
  };
  const auto timeline = [&](const std::string& name, const std::string& spans) {
    fs::write_file_atomic(dir.file(name), "{\"spans\": [" + spans + "]}");
    return dir.file(name);
  };
  const std::string talk = dir.file("talk.wav");
  fails("--timeline " +
            timeline("overlap.json", "{\"signal\": \"speech\", \"audio\": \"" + talk +
                                         "\", \"begin\": 0, \"end\": 2}, {\"signal\": \"text\", \"text\": \"a person "
                                         "waves\", \"begin\": 1, \"end\": 3}"),
        "spans may not overlap");
  fails("--part feet=speech:" + talk, "part 'feet' is not one this checkpoint generates");
  fails("--edit " + dir.file("in.bvh") + " --speech " + talk + " --keep-span 0-9", "past the input's end");
  fails("--timeline " +
            timeline("dance.json", "{\"signal\": \"dance\", \"audio\": \"" + talk + "\", \"begin\": 0, \"end\": 2}"),
        "signal 'dance' is not text, music or speech");
  fails("--timeline " +
            timeline("typo.json", "{\"signal\": \"speech\", \"audio\": \"" + talk + "\", \"begin\": 0, \"ends\": 2}"),
        "unknown key 'ends'");
  fails("--keep torso --speech " + talk, "--keep: only with --edit");
  fails("--stream --speech " + talk + " --stream-switch 1=dance",
        "--stream-switch 1=dance: signal 'dance': expected music or speech");
  fails("--speech " + talk + " --stream-switch 1=music", "--stream-switch: only with --stream");

  // A checkpoint without music: a timeline's music span is refused by name.
  TempDir other("compose_cli_nomusic");
  World plain;
  const std::string ckpt2 = write_checkpoint(other, plain);
  const auto f = run_command(program("ude2-generate") + " --threads 1 --checkpoint " + ckpt2 + " --timeline " +
                             timeline("music.json", "{\"signal\": \"music\", \"audio\": \"" + talk +
                                                        "\", \"begin\": 0, \"end\": 2}") +
                             " --out " + dir.file("bad.bvh"));
  CHECK(f.status == 2);
  CHECK_THAT(f.output, Contains("signal 'music' is not one") && Contains("was trained on (its signals: "));
  CHECK_FALSE(fs::exists(dir.file("bad.bvh")));

  // And a good one of each mode writes its file.
  const auto ok = run_command(gen + " --part torso=music:" + talk + " --part hands=speech:" + talk + " --out " +
                              dir.file("routed.bvh"));
  INFO(ok.output);
  CHECK(ok.status == 0);
  CHECK_THAT(ok.output, Contains("part-routed (coupled): torso <- music talk.wav; left_hand,right_hand <- speech"));
  CHECK(io::read_motion(dir.file("routed.bvh")).num_frames() == 90);
}

TEST_CASE("a stream switches from speech to music on one context; its frames stay on the first skeleton",
          "[compose][streaming]") {
  World w(/*with_music=*/true);
  SynthesisOptions o;
  o.window_frames = 40;
  o.step_tokens = 2;
  o.context_tokens = 8;
  const auto talk = speech(2.0, 1), tune = speech(2.0, 1);
  Condition base;
  base.domain = Domain::speech;
  base.speaker = 1;
  StreamingSynthesis s(w.model, base, "speech", o);
  std::vector<MotionClip> out;
  for (int64_t at = 0; at < talk.waveform.numel(); at += 1000) {
    const int64_t n = std::min<int64_t>(1000, talk.waveform.numel() - at);
    for (auto& c : s.push(talk.waveform.data_ptr<float>() + at, n)) out.push_back(c);
  }
  Condition music;
  music.domain = Domain::music;
  for (auto& c : s.switch_signal(music, "music")) out.push_back(c);
  CHECK(s.domain() == "music");
  int64_t before = 0;
  for (const auto& c : out) before += c.num_frames();
  CHECK(before == 60);  // the 2 s of speech, all of it: the switch ran its last whole tokens
  const auto waveform = (tune.waveform * 0.5).contiguous();
  for (auto& c : s.push(waveform.data_ptr<float>(), waveform.numel())) out.push_back(c);
  for (auto& c : s.finish()) out.push_back(c);
  int64_t total = 0;
  for (const auto& c : out) {
    CHECK(c.skeleton.joints == w.skeleton.joints);
    total += c.num_frames();
  }
  CHECK(total == 120);
  // The first music frame continues the speech's root (re-anchored on its last pose).
  std::vector<torch::Tensor> roots;
  for (const auto& c : out) roots.push_back(c.root_translation);
  const auto root = torch::cat(roots);
  CHECK((root[60] - root[59]).norm().item<double>() < 0.5);
  // The hands, which music does not drive, ease to rest: on their way at the switch, at rest 8 frames (0.25 s) on.
  std::vector<torch::Tensor> poses;
  for (const auto& c : out) poses.push_back(c.rotations);
  const auto pose = torch::cat(poses);
  const auto hands = joints_of(w, "left_hand", "speech");
  const auto idx = torch::tensor(hands, torch::kLong);
  CHECK(pose[59].index_select(0, idx).abs().max().item<double>() > 0.0);
  CHECK(pose[60].index_select(0, idx).abs().max().item<double>() > 0.0);
  CHECK(pose[68].index_select(0, idx).abs().max().item<double>() == 0.0);
  CHECK_THROWS_WITH(s.switch_signal(music, "music"), Contains("switch after finish"));
  StreamingSynthesis t(w.model, base, "speech", o);
  CHECK_THROWS_WITH(t.switch_signal(music, "text"), Contains("text has no stream"));
}
