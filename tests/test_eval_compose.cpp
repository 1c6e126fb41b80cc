// The compose evaluation (eval/compose.h): its config's errors, its motion figures on hand-made clips with known
// values, its printing, and the edits section end to end on a tiny untrained generator.
#include <catch2/catch.hpp>
#include <cmath>
#include <set>
#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "eval/compose.h"
#include "evaluator_fixture.h"
#include "helpers.h"
#include "motion/skeleton.h"
#include "synth/world.h"
#include "trainer_fixture.h"

using namespace ude2;
using Catch::Matchers::Contains;
using ude2::test::error_of;

namespace {

eval::ComposeEvalOptions parse_compose(const std::string& json) {
  auto doc = config::from_string(json, "compose.json");
  config::Reader r(&doc.json, "", &doc.sources);
  eval::ComposeEvalOptions o;
  r.section("compose", o);
  r.finish();
  return o;
}

const std::string kValid = R"("datasets": [{"kind": "synth", "root": "x"}], "path": "runs/g",
  "evaluators": {"motion_ae": "a", "mdsc": "b", "speaker_id": "c"})";

// SMPL's body at rest whose root moves along +x by 1 cm a frame up to frame 10, then 3 cm a frame (in units of
// `metres_per_unit`): the only velocity change is at frame 11 (by 2 cm a frame), the acceleration changes at
// frames 11 (+2) and 12 (-2). Forward kinematics runs in float32: the figures hold to its rounding.
MotionClip step_clip(double metres_per_unit, int64_t frames = 30) {
  MotionClip c;
  c.skeleton = smpl24();
  c.skeleton.metres_per_unit = metres_per_unit;
  c.fps = 30;
  c.rotations = torch::zeros({frames, c.skeleton.num_joints(), 3});
  c.root_translation = torch::zeros({frames, 3});
  for (int64_t t = 0; t < frames; ++t)
    c.root_translation[t][0] = 0.01f * static_cast<float>(t <= 10 ? t : 10 + 3 * (t - 10));
  return c;
}

}  // namespace

TEST_CASE("compose eval options: a misspelt key, a bad section, a missing checkpoint or gap name the key", "[eval]") {
  CHECK_NOTHROW(eval::check(parse_compose(R"({"compose": {)" + kValid + "}}")));
  CHECK_THAT(error_of([&] { parse_compose(R"({"compose": {)" + kValid + R"(, "repeets": 5}})"); }),
             Contains("compose.repeets: unknown key") && Contains("did you mean \"repeats\"?"));
  CHECK_THAT(error_of([&] { parse_compose(R"({"compose": {)" + kValid + R"(, "sections": ["parts", "edit"]}})"); }),
             Contains("compose.sections[1]") && Contains("edit"));
  CHECK_THAT(error_of([&] { parse_compose(R"({"compose": {)" + kValid + R"(, "evaluators": {"speaker": "c"}}})"); }),
             Contains("compose.evaluators.speaker: unknown key"));
  auto o = parse_compose(R"({"compose": {)" + kValid + "}}");
  CHECK(o.repeats == 5);
  CHECK(o.sections == std::vector<std::string>{"parts", "timeline", "edits"});
  auto bad = o;
  bad.path.clear();
  CHECK_THAT(error_of([&] { eval::check(bad); }), Contains("compose.path: missing"));
  bad = o;
  bad.sections = {"edits", "edits"};
  CHECK_THAT(error_of([&] { eval::check(bad); }), Contains("compose.sections[1] = \"edits\": listed twice"));
  bad = o;
  bad.evaluators.mdsc.clear();
  CHECK_THAT(error_of([&] { eval::check(bad); }), Contains("compose.evaluators.mdsc: missing"));
  bad.sections = {"edits"};  // the edits section scores no music
  CHECK_NOTHROW(eval::check(bad));
  bad = o;
  bad.gap_end = 9;  // past edit_seconds (8)
  CHECK_THAT(error_of([&] { eval::check(bad); }), Contains("compose.gap_end = 9"));
  bad = o;
  bad.switch_seconds = 2;  // a switch's window would reach the middle of the 4 s span
  CHECK_THAT(error_of([&] { eval::check(bad); }), Contains("compose.switch_seconds = 2"));
}

TEST_CASE("configs/eval/compose.json: every key read, every run it reads trained by its needs", "[eval]") {
  const std::string root = std::string(UDE2_SOURCE_DIR) + "/";
  const auto doc = config::load(root + "configs/eval/compose.json");
  config::Reader r(&doc.json, "", &doc.sources);
  eval::ComposeEvalOptions o;
  r.section("compose", o);  // strict: an unknown key throws
  REQUIRE_NOTHROW(eval::check(o));
  CHECK(o.sections == std::vector<std::string>{"parts", "timeline", "edits"});
  CHECK(o.segment_seconds == 4.0);
  // The run directories its needs write, following needs of needs.
  std::set<std::string> outputs;
  std::vector<std::string> queue = doc.json.at("needs").get<std::vector<std::string>>();
  while (!queue.empty()) {
    const auto need = config::load(root + queue.back()).json;
    queue.pop_back();
    outputs.insert(need.at("run").at("out_dir").get<std::string>());
    if (need.contains("needs"))
      for (const auto& n : need.at("needs")) queue.push_back(n.get<std::string>());
  }
  for (const auto& run : {o.evaluators.motion_ae, o.evaluators.mdsc, o.evaluators.speaker_id, o.path, o.infill_path}) {
    INFO(run);
    CHECK(outputs.count(run) == 1);
  }
  CHECK(o.infill_path == "runs/compose/stage3_speech_infill");
}

TEST_CASE("ude2-eval --config with a compose section: a misspelt key exits 2 naming it", "[eval]") {
  test::TempDir dir("eval-compose-cli");
  const auto cfg = dir.write("compose.json", R"({"run": {"out_dir": ")" + dir.file("out") + R"("}, "compose": {)" +
                                                 kValid + R"(, "max_itms": 4}})");
  const auto r = test::run_command(test::program("ude2-eval") + " --skip-needs --config " + cfg);
  INFO(r.output);
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains(cfg + ": compose.max_itms: unknown key") && Contains("did you mean \"max_items\"?"));
  const auto v = test::run_command(test::program("ude2-eval") + " --skip-needs --videos 2 --config " + cfg);
  CHECK(v.status == 2);
  CHECK_THAT(v.output, Contains("--videos: the compose evaluation"));
  CHECK_FALSE(fs::exists(dir.file("out")));
}

TEST_CASE("switch jumps and seam jerk of a clip with a known step in its velocity", "[eval]") {
  const auto clip = step_clip(1.0);
  const auto x = eval::joints_in_metres(clip);
  REQUIRE(x.size(0) == 30);
  // Every joint moves with the root: velocity change 0.02 m/frame at frame 11 -> 0.02 * 30 m/s; acceleration
  // change 0.02 m/frame^2 at frames 11 and 12 -> 0.02 * 900 m/s^2.
  const auto at_step = eval::switch_jumps(x, 30, 11, 2);
  CHECK(at_step.velocity == Approx(0.6).epsilon(1e-3));
  CHECK(at_step.acceleration == Approx(18.0).epsilon(1e-3));
  // The window of frame 13 (11..15) still holds the step; that of frame 5 (3..7) is uniform motion.
  CHECK(eval::switch_jumps(x, 30, 13, 2).velocity == Approx(0.6).epsilon(1e-3));
  const auto away = eval::switch_jumps(x, 30, 5, 2);
  CHECK(away.velocity == Approx(0.0).margin(1e-4));
  CHECK(away.acceleration == Approx(0.0).margin(1e-2));
  // A window at the start is clamped to t >= 3 (frames 0..2 have no acceleration change); one wholly before it is
  // refused.
  CHECK(eval::switch_jumps(x, 30, 0, 3).velocity == Approx(0.0).margin(1e-4));
  CHECK_THAT(error_of([&] { eval::switch_jumps(x, 30, 0, 2); }), Contains("switch_jumps: no frame"));
  // Third differences of frames within 3 of frame 11 end at frames 11..14: |+2|, |-2|, 0, 0 cm -> mean 0.01
  // m/frame^3 -> 270 m/s^3; around frame 8 they end at 8..11: 0, 0, 0, 2 -> 135.
  CHECK(eval::seam_jerk(x, 30, 11, 3) == Approx(270.0).epsilon(1e-3));
  CHECK(eval::seam_jerk(x, 30, 8, 3) == Approx(135.0).epsilon(1e-3));
  CHECK(eval::seam_jerk(x, 30, 25, 3) == Approx(0.0).margin(0.1));
  CHECK_THAT(error_of([&] { eval::seam_jerk(x, 30, 29, 0); }), Contains("seam_jerk: no third difference"));
  // In centimetres the same numbers are a hundredth as fast.
  const auto cm = eval::joints_in_metres(step_clip(0.01));
  CHECK(eval::switch_jumps(cm, 30, 11, 2).velocity == Approx(0.006).epsilon(1e-3));
  CHECK(eval::seam_jerk(cm, 30, 11, 3) == Approx(2.7).epsilon(1e-3));
  // Half the joints still: the mean over joints halves.
  auto half = x.clone();
  half.slice(1, 0, 12).copy_(x.slice(1, 0, 12).select(0, 0).unsqueeze(0).expand({30, 12, 3}));
  CHECK(eval::switch_jumps(half, 30, 11, 2).velocity == Approx(0.3).epsilon(1e-3));
}

TEST_CASE("kept joints' error: 0 where nothing kept changed, the largest change where something did", "[eval]") {
  const auto in = test::random_clip(smpl24(), 30, 7);
  auto out = in;
  out.rotations = in.rotations.clone();
  out.root_translation = in.root_translation.clone();
  out.rotations[20][5][1] += 0.25f;    // joint 5 at frame 20
  out.root_translation[3][2] += 0.5f;  // the root at frame 3
  CHECK(eval::kept_max_error(out, in, {0, 1, 2, 3, 4}, false, {{0, 30}}) == 0.0);
  CHECK(eval::kept_max_error(out, in, {0, 1, 2, 3, 4}, true, {{0, 10}}) == Approx(0.5).epsilon(1e-6));
  CHECK(eval::kept_max_error(out, in, {0, 1, 2, 3, 4}, true, {{5, 30}}) == 0.0);
  CHECK(eval::kept_max_error(out, in, {5}, false, {{15, 25}}) == Approx(0.25).epsilon(1e-5));
  CHECK(eval::kept_max_error(out, in, {5}, false, {{0, 20}, {21, 30}}) == 0.0);
  CHECK(eval::kept_max_error(out, in, {}, false, {{0, 30}}) == 0.0);
  CHECK_THAT(error_of([&] {
               eval::kept_max_error(slice(out, 0, 20), in, {5}, false, {{0, 20}});
             }),
             Contains("kept_max_error: 20 frames"));
}

TEST_CASE("compose tables print intervals, plain figures, text cells, missing figures and chance", "[eval]") {
  eval::ComposeEvalResult r;
  eval::ComposeTable t;
  t.key = "edits";
  t.title = "Compose, edits";
  t.repeats = 2;
  t.columns = {{"Kept max abs err", false, false}, {"ID-Acc", true, true}, {"FID", false, true}, {"Gap", false, false}};
  t.chance["ID-Acc"] = 1.0 / 6;
  eval::ComposeRow row{"Continuation", {}, 0};
  row.cells["Kept max abs err"].value = metrics::summarize({0.0});
  row.cells["ID-Acc"].value = metrics::summarize({0.9, 0.8});
  row.cells["Gap"].text = "causal";
  t.rows.push_back(row);
  t.notes = {"FID: not printed here."};
  r.tables.push_back(t);
  r.sources["generator"] = "runs/g/checkpoints/step-1";
  const auto md = eval::compose_markdown(r);
  CHECK_THAT(md, Contains("### Compose, edits, mean ± 1.96 sd / sqrt(2)"));
  CHECK_THAT(md, Contains("| Method | Kept max abs err | ID-Acc (%) | FID | Gap |"));
  // 0.85 +- 1.96 * 0.05 / sqrt(2) in percent; the kept error prints as it is (0 exactly), FID is missing.
  CHECK_THAT(md, Contains("| Continuation | 0 | 85.00 ± 6.93 | - | causal |"));
  CHECK_THAT(md, Contains("| chance | - | 16.67 | - | - |"));
  CHECK_THAT(md, Contains("- FID: not printed here.") && Contains("Models: generator runs/g/checkpoints/step-1"));
  const auto csv = eval::compose_csv(r);
  CHECK_THAT(csv, Contains("section,method,metric,mean,ci95,text\n"));
  CHECK_THAT(csv, Contains("edits,\"Continuation\",\"ID-Acc\",0.85,0.0692965,\n"));
  CHECK_THAT(csv, Contains("edits,\"Continuation\",\"Gap\",,,\"causal\"\n"));
  CHECK(csv.find("\"FID\"") == std::string::npos);
  const auto j = eval::compose_json(r);
  CHECK(j["tables"][0]["rows"][0]["cells"]["ID-Acc"]["values"].size() == 2);
  CHECK(j["tables"][0]["rows"][0]["cells"]["Gap"]["text"] == "causal");
}

TEST_CASE("the edits section on a tiny untrained generator: kept joints come back exactly, every figure printed",
          "[eval][slow]") {
  test::TempDir dir("eval_compose_edits");
  synth::SynthOptions so;
  so.out = dir.file("world");
  so.domains = {"speech"};
  so.speech_clips = 120;
  synth::write_synth_world(so);
  test::train_tiny_speech_evaluators(dir, so.out);
  // The golden generation checkpoint: tiny, untrained, SMPL-X speech parts (no decoder.infill).
  const std::string ckpt = std::string(UDE2_SOURCE_DIR) + "/tests/data/golden/generate/checkpoint";
  // The world's speech read as BEAT, with the three speakers the checkpoint's condition encoder knows.
  auto o = parse_compose(R"({"compose": {"datasets": [{"kind": "beat", "root": ")" + so.out +
                         R"(/speech", "speakers": [0, 1, 2]}], "sections": ["edits"], "segment_seconds": 2,
                         "evaluators": {"motion_ae": ")" +
                         dir.file("ae") + R"(", "speaker_id": ")" + dir.file("sid") + R"("}, "path": ")" + ckpt +
                         R"(", "max_items": 4, "repeats": 2,
                         "edit_seconds": 3, "gap_begin": 1, "gap_end": 2}})");
  std::vector<std::string> lines;
  const auto r = eval::evaluate_compose(o, [&](const std::string& l) { lines.push_back(l); });
  INFO(r.markdown);
  REQUIRE(r.tables.size() == 1);
  const auto& t = r.tables[0];
  CHECK(t.key == "edits");
  REQUIRE(t.items >= 2);
  CHECK_THAT(r.markdown, Contains("In-betweening with the infill checkpoint: skipped, compose.infill_path is empty."));
  REQUIRE(t.rows.size() >= 2);
  CHECK_THAT(t.rows[0].name, Contains("Continuation (keep 0-1.5 s)"));
  CHECK_THAT(t.rows[1].name, Contains("In-betweening, causal"));
  for (const auto& row : t.rows) {
    INFO(row.name);
    CHECK(row.cells.at("Kept max abs err").value.mean == 0.0);  // exactly: kept joints are copied, not decoded
    CHECK(std::isfinite(row.cells.at("FID").value.mean));
    CHECK(row.cells.at("FID").value.values.size() == 2);
    CHECK(row.cells.count("ID-Acc") == 1);
  }
  // Continuation and in-betweening have seams in time; keep torso (when the split has two speakers) has none.
  CHECK(t.rows[0].cells.count("Seam jerk (m/s³)") == 1);
  CHECK(t.rows[1].cells.at("Gap").text == "causal");
  CHECK(t.rows[1].cells.at("GT seam jerk (m/s³)").value.mean > 0);
  if (t.rows.size() == 3) CHECK(t.rows[2].cells.count("Seam jerk (m/s³)") == 0);
  CHECK(lines.size() == 1 + t.rows.size());  // the loading line, then one per row
  CHECK_THAT(r.markdown, Contains("Wall time:"));
}
