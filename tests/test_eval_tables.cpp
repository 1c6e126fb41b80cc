#include <catch2/catch.hpp>
#include <cmath>
#include <torch/torch.h>

#include "cli/kinds.h"
#include "core/config.h"
#include "core/runtime.h"
#include "eval/tables.h"
#include "evaluator_fixture.h"
#include "evaluators/emage.h"
#include "helpers.h"
#include "motion/skeleton.h"
#include "render/video.h"
#include "synth/world.h"
#include "train/options.h"
#include "train/task.h"
#include "train/trainer.h"
#include "trainer_fixture.h"

using namespace ude2;
using Catch::Matchers::Contains;
using ude2::test::error_of;

namespace {

// A clip whose root walks `metres` along +z of the world while its root is turned by `yaw` about +y.
MotionClip walking_clip(double yaw, double metres, int64_t frames = 31) {
  MotionClip c;
  c.skeleton = smpl24();
  c.fps = 30;
  c.rotations = torch::zeros({frames, c.skeleton.num_joints(), 3});
  c.rotations.index_put_({torch::indexing::Slice(), 0, 1}, static_cast<float>(yaw));
  c.root_translation = torch::zeros({frames, 3});
  c.root_translation.index_put_({torch::indexing::Slice(), 2}, torch::linspace(0, metres, frames));
  c.root_translation.index_put_({torch::indexing::Slice(), 1}, 0.9f);
  return c;
}

eval::EvalTableOptions parse_options(const std::string& json) {
  auto doc = config::from_string(json, "table.json");
  config::Reader r(&doc.json, "", &doc.sources);
  eval::EvalTableOptions o;
  r.section("eval", o);
  r.finish();
  return o;
}

}  // namespace

TEST_CASE("forward displacement follows the first frame's facing", "[eval_tables]") {
  // Facing +z (rest pose) and walking +z: forward.
  CHECK(eval::forward_displacement(walking_clip(0.0, 1.5)) == Approx(1.5).margin(1e-5));
  // Turned round (yaw pi faces -z) but still moving +z: that is walking backward.
  CHECK(eval::forward_displacement(walking_clip(M_PI, 1.5)) == Approx(-1.5).margin(1e-5));
  // Turned a quarter (faces +x) and moving +z: sideways, nothing along the facing.
  CHECK(eval::forward_displacement(walking_clip(M_PI / 2, 1.5)) == Approx(0.0).margin(1e-5));
  // Vertical motion is not travel.
  auto jump = walking_clip(0.0, 0.0);
  jump.root_translation.index_put_({torch::indexing::Slice(), 1}, torch::linspace(0.9, 1.4, 31));
  CHECK(eval::forward_displacement(jump) == Approx(0.0).margin(1e-6));
}

TEST_CASE("table options are checked with messages that name the key", "[eval_tables]") {
  const std::string base = R"({"eval": {"domain": "text", "datasets": [{"kind": "synth", "root": "x"}],
    "evaluators": {"motion_ae": "a", "text_motion": "b"}, )";
  CHECK_NOTHROW(eval::check(parse_options(base + R"("rows": [{"name": "GT", "source": "ground_truth"}]}})")));
  CHECK_THAT(error_of([&] { eval::check(parse_options(base + R"("rows": []}})")); }), Contains("eval.rows: empty"));
  CHECK_THAT(error_of([&] {
               eval::check(parse_options(base + R"("rows": [{"name": "Ours", "source": "generator"}]}})"));
             }),
             Contains("eval.rows[0].path: missing; a generator row needs"));
  CHECK_THAT(error_of([&] {
               eval::check(parse_options(
                   base +
                   R"("rows": [{"name": "GT", "source": "ground_truth"}, {"name": "GT", "source": "shuffled"}]}})"));
             }),
             Contains("eval.rows[1].name = \"GT\": used by an earlier row"));
  CHECK_THAT(error_of([&] { parse_options(base + R"("rows": [{"name": "GT", "source": "groundtruth"}]}})"); }),
             Contains("eval.rows[0].source"));
  CHECK_THAT(error_of([&] {
               eval::check(parse_options(R"({"eval": {"domain": "music", "datasets": [{"kind": "synth", "root": "x"}],
                 "evaluators": {"motion_ae": "a"}, "rows": [{"name": "GT", "source": "ground_truth"}]}})"));
             }),
             Contains("eval.evaluators.mdsc: missing"));
  CHECK_THAT(error_of([&] {
               eval::check(parse_options(base + R"("rows": [{"name": "GT", "source": "ground_truth"}],
                 "probes": [{"text": "walk", "sign": 2}]}})"));
             }),
             Contains("eval.probes[0].sign"));
}

TEST_CASE("tables print every column with its interval, chance and probes; CSV and JSON carry the same",
          "[eval_tables]") {
  eval::EvalTable t;
  t.domain = "speech";
  t.columns = {"ID-Acc", "I2I", "FID", "Diversity", "MModality"};
  t.items = 12;
  t.chance["ID-Acc"] = 1.0 / 6;
  eval::EvalRowResult gt{"GT", "ground_truth", {}, {}, 0, ""};
  gt.metrics["ID-Acc"] = metrics::summarize({0.9, 0.8});
  gt.metrics["I2I"] = metrics::summarize({0.5, 0.5});
  gt.metrics["FID"] = metrics::summarize({0.01, 0.03});
  gt.metrics["Diversity"] = metrics::summarize({2.0, 2.0});
  t.rows.push_back(gt);
  const std::string md = eval::table_markdown(t);
  CHECK_THAT(md, Contains("Table 3 (speech-to-gesture): 12 items"));
  CHECK_THAT(md, Contains("| Method | ID-Acc (%) | I2I | FID | Diversity | MModality |"));
  // 0.85 +- 1.96 * 0.05 / sqrt(2) = 0.0693 -> in percent.
  CHECK_THAT(md, Contains("| GT | 85.00 ± 6.93 | 0.500 ± 0.000 | 0.020 ± 0.014 | 2.000 ± 0.000 | - |"));
  CHECK_THAT(md, Contains("| chance | 16.67 | - | - | - | - |"));
  const std::string csv = eval::table_csv(t);
  CHECK_THAT(csv, Contains("method,source,decode,ID-Acc,ID-Acc_ci95,I2I,I2I_ci95"));
  CHECK_THAT(csv, Contains("\"GT\",ground_truth,\"\",0.85,0.0692965,0.5,0,0.02,0.0138593,2,0,,"));
  CHECK(md.find("Decode") == std::string::npos);  // no row generated: no Decode column
  const Json j = eval::table_json(t);
  CHECK(j["rows"][0]["metrics"]["ID-Acc"]["mean"].get<double>() == Approx(0.85));
  CHECK(j["rows"][0]["metrics"]["ID-Acc"]["values"].size() == 2);
  CHECK(j["chance"]["ID-Acc"].get<double>() == Approx(1.0 / 6));

  t.rows[0].probes["a person walks forward"] = 1.25;
  CHECK_THAT(eval::table_markdown(t), Contains("| GT | a person walks forward | +1.250 |"));

  // A generator row prints the decode path its token steps ran, and the table the evaluators it scored with.
  eval::EvalRowResult ours{"Ours", "generator", {}, {}, 0, "packed int8"};
  ours.metrics["ID-Acc"] = metrics::summarize({0.5, 0.5});
  t.rows.push_back(ours);
  t.evaluators["motion_ae"] = "runs/ae/checkpoints/step-00000100";
  t.evaluators["speaker_id"] = "runs/sid/checkpoints/step-00000040 (FALLBACK to latest: best checkpoint failed: x)";
  const std::string with = eval::table_markdown(t);
  CHECK_THAT(with, Contains("| Method | ID-Acc (%) | I2I | FID | Diversity | MModality | Decode |"));
  CHECK_THAT(with, Contains("| GT | 85.00 ± 6.93 | 0.500 ± 0.000 | 0.020 ± 0.014 | 2.000 ± 0.000 | - | - |"));
  CHECK_THAT(with, Contains("| Ours | 50.00 ± 0.00 | - | - | - | - | packed int8 |"));
  CHECK_THAT(with, Contains("| chance | 16.67 | - | - | - | - | - |"));
  CHECK_THAT(with, Contains("Evaluators: motion_ae runs/ae/checkpoints/step-00000100; speaker_id "
                            "runs/sid/checkpoints/step-00000040 (FALLBACK to latest: best checkpoint failed: x)"));
  CHECK(eval::table_json(t)["rows"][1]["decode"] == "packed int8");
  CHECK_THAT(eval::table_csv(t), Contains("\"Ours\",generator,\"packed int8\",0.5,"));
}

TEST_CASE("the text table on a small synthetic world: ground truth far above chance, shuffled conditions near it",
          "[eval_tables][slow]") {
  test::TempDir dir("eval_tables_world");
  synth::SynthOptions so;
  so.out = dir.file("world");
  so.domains = {"text"};
  so.text_clips = 400;  // 10% test: about 40 clips, one R-precision batch of 32 per repeat
  synth::write_synth_world(so);
  const std::string data = R"("data": {"datasets": [{"kind": "synth", "root": ")" + so.out +
                           R"(", "domains": ["text"]}],
                              "domains": ["text"], "batch_size": 32})";
  const std::string train =
      R"("train": {"max_steps": 200, "log_every": 100, "optimizer": {"kind": "adamw", "lr": 0.001}})";
  test::train_config(R"({"run": {"name": "ae", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" +
                     dir.file("ae") + R"("}, )" + train +
                     R"(, "model": {"kind": "motion_ae", "d_model": 32, "layers": 1, "heads": 2, "ff_dim": 64,
               "max_frames": 196, "min_frames": 40, "hands": false}, )" +
                     data + "}");
  test::train_config(R"({"run": {"name": "tm", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" +
                     dir.file("tm") + R"("}, )" + train + R"(, "model": {"kind": "text_motion", "motion_ae": ")" +
                     dir.file("ae") +
                     R"(", "d": 32, "adapter_hidden": 64, "text": {"kind": "builtin", "max_words": 24,
               "transformer": {"d_model": 32, "layers": 1, "heads": 2, "ff_dim": 64}}}, )" +
                     data + "}");

  auto o = parse_options(R"({"eval": {"domain": "text", "datasets": [{"kind": "synth", "root": ")" + so.out +
                         R"(", "domains": ["text"]}], "evaluators": {"motion_ae": ")" + dir.file("ae") +
                         R"(", "text_motion": ")" + dir.file("tm") + R"("}, "repeats": 5, "diversity_pairs": 20,
                         "rows": [{"name": "GT", "source": "ground_truth"}, {"name": "Shuffled", "source": "shuffled"},
                                  {"name": "One body", "source": "tokenizer", "path": "unused"}]}})");
  // "One body": the ground truth performed by the first item's body, as a tokenizer that decodes onto one
  // skeleton would give it back; the world's bodies vary by up to 8% in size.
  const auto one_body = [](const eval::EvalRowOptions&, const std::string&) -> eval::MotionSource {
    return [](const std::vector<const Condition*>&, const std::vector<const MotionClip*>& ref, uint64_t) {
      std::vector<MotionClip> out;
      for (const auto* c : ref) out.push_back(retarget(*c, ref[0]->skeleton));
      return out;
    };
  };
  o.videos = 2;
  o.videos_dir = dir.file("videos");
  const auto t = eval::evaluate_table(o, one_body);
  REQUIRE(t.rows.size() == 3);
  // eval.videos: two items, the three rows side by side (400 x 300 each), no audio for text.
  REQUIRE(t.videos.size() == 2);
  CHECK(t.json.at("videos").size() == 2);
  const auto video = render::probe_video(t.videos[0]);
  CHECK(video.width == 3 * 400);
  CHECK(video.height == 300);
  CHECK(video.audio_streams == 0);
  CHECK(video.video_frames > 0);
  o.videos = 0;
  const auto& gt = t.rows[0].metrics;
  const auto& sh = t.rows[1].metrics;
  INFO(t.markdown);
  CHECK(gt.at("R-Top3").mean > 3 * 3.0 / 32);  // far above chance (9.4%)
  CHECK(sh.at("R-Top3").mean < 2 * 3.0 / 32);  // near chance
  CHECK(gt.at("MM-Dist").mean < sh.at("MM-Dist").mean);
  // FID of two random 80% subsets of the same set: finite, and the same for both rows (same motions, same draws).
  CHECK(std::isfinite(gt.at("FID").mean));
  CHECK(gt.at("FID").mean == Approx(sh.at("FID").mean));
  CHECK(gt.at("R-Top3").ci95 > 0);                                    // the repeats draw other batches
  CHECK(gt.at("Diversity").mean == Approx(sh.at("Diversity").mean));  // the same motions, the same pairs
  // Performed by each item's own body again (eval.reference_skeleton, the default), "One body" is the ground
  // truth up to rounding; left on the one body, its FID rises far above the ground truth's.
  const auto& one = t.rows[2].metrics;
  CHECK(one.at("FID").mean == Approx(gt.at("FID").mean).margin(1e-3));
  CHECK(one.at("R-Top3").mean == Approx(gt.at("R-Top3").mean).margin(0.01));
  o.reference_skeleton = false;
  o.rows = {o.rows[0], o.rows[2]};
  const auto kept = eval::evaluate_table(o, one_body);
  INFO(kept.markdown);
  CHECK(kept.rows[1].metrics.at("FID").mean > 2 * gt.at("FID").mean + 0.1);
}

TEST_CASE("full_then_crop: each whole clip is made once, as long as its input, and the segments cut from it",
          "[eval_tables]") {
  // Two whole clips (100 and 70 frames) and their five 30-frame segments, as load_eval_items cuts them.
  std::vector<eval::EvalItem> wholes(2), items;
  for (int64_t w = 0; w < 2; ++w) {
    wholes[w].name = "clip" + std::to_string(w);
    wholes[w].motion = walking_clip(0.0, 1.0, w == 0 ? 100 : 70);
    wholes[w].condition.domain = Domain::speech;
    wholes[w].condition.speaker = w;
    for (int64_t b = 0; b + 15 <= wholes[w].motion.num_frames(); b += 30) {
      const int64_t e = std::min<int64_t>(b + 30, wholes[w].motion.num_frames());
      if (e - b < 15) break;
      items.push_back({wholes[w].name + "@" + std::to_string(b / 30), slice(wholes[w].motion, b, e),
                       wholes[w].condition, w, b});
    }
  }
  REQUIRE(items.size() == 5);  // [0, 30) [30, 60) [60, 90) of clip 0, [0, 30) [30, 60) of clip 1 ([60, 70) dropped)
  // The made motion's root x is 1000 * speaker + frame, so a crop shows where it came from; clip 0 comes out
  // 80 frames long (shorter than its input).
  int calls = 0;
  size_t made = 0;
  eval::MotionSource whole = [&](const std::vector<const Condition*>& cs, const std::vector<const MotionClip*>& rs,
                                 uint64_t) {
    ++calls;
    made += cs.size();
    std::vector<MotionClip> out;
    for (size_t i = 0; i < cs.size(); ++i) {
      const int64_t t = cs[i]->speaker == 0 ? 80 : rs[i]->num_frames();
      MotionClip m = walking_clip(0.0, 1.0, t);
      m.root_translation.select(1, 0).copy_(torch::arange(t, torch::kFloat) +
                                            1000.0f * static_cast<float>(cs[i]->speaker));
      out.push_back(m);
    }
    return out;
  };
  const auto source = eval::full_then_crop(whole, items, wholes);
  std::vector<const Condition*> cs;
  std::vector<const MotionClip*> rs;
  for (const auto& it : items) {
    cs.push_back(&it.condition);
    rs.push_back(&it.motion);
  }
  const auto clips = source(cs, rs, 1);
  CHECK(calls == 1);
  CHECK(made == 2);  // once per whole clip, not per segment
  REQUIRE(clips.size() == 5);
  const std::vector<std::pair<float, int64_t>> expect = {{0, 30}, {30, 30}, {60, 20}, {1000, 30}, {1030, 30}};
  for (size_t i = 0; i < clips.size(); ++i) {
    INFO("item " << items[i].name);
    CHECK(clips[i].num_frames() == expect[i].second);  // clip 0's last segment clamped to the 80 frames made
    CHECK(clips[i].root_translation[0][0].item<float>() == expect[i].first);
  }
  // The first k items only (MultiModality's conditions): only their whole clips are made.
  calls = 0;
  made = 0;
  const auto first = source({cs[0], cs[1]}, {rs[0], rs[1]}, 2);
  CHECK(made == 1);
  CHECK(first.size() == 2);
  CHECK_THAT(error_of([] { parse_options(R"({"eval": {"domain": "music", "protocol": "whole"}})"); }),
             Contains("eval.protocol") && Contains("whole"));
}

TEST_CASE("the speech table with EMAGE's protocol beside it: FGD, BC and L1div of the synthetic world's speech",
          "[eval_tables][emage][slow]") {
  test::TempDir dir("eval_tables_emage");
  synth::SynthOptions so;
  so.out = dir.file("world");
  so.domains = {"speech"};
  so.speech_clips = 60;
  synth::write_synth_world(so);
  test::train_tiny_speech_evaluators(dir, so.out);
  const std::string fixtures = std::string(UDE2_SOURCE_DIR) + "/tests/data/emage";
  evaluators::EmageImportOptions io{fixtures + "/AESKConv_240_100.bin", fixtures + "/mean_vel_smplxflame_30.npy",
                                    dir.file("emage")};
  evaluators::import_emage_evaluator(io);
  // Whole utterances (segment_seconds 0: EMAGE's protocol), so that BC sees more than its 2 s at each end.
  auto o = parse_options(R"({"eval": {"domain": "speech", "datasets": [{"kind": "synth", "root": ")" + so.out +
                         R"(", "domains": ["speech"]}], "segment_seconds": 0, "evaluators": {"motion_ae": ")" +
                         dir.file("ae") + R"(", "speaker_id": ")" + dir.file("sid") + R"("}, "repeats": 2,
                         "diversity_pairs": 4, "emage_evaluator": ")" +
                         dir.file("emage") + R"(",
                         "rows": [{"name": "GT", "source": "ground_truth"}, {"name": "Shuffled", "source": "shuffled"},
                                  {"name": "Still", "source": "tokenizer", "path": "unused"}]}})");
  // "Still": every item's first pose held: no beats (BC 0), no spread (L1div 0), latents far from the truth.
  const auto still = [](const eval::EvalRowOptions&, const std::string&) -> eval::MotionSource {
    return [](const std::vector<const Condition*>&, const std::vector<const MotionClip*>& ref, uint64_t) {
      std::vector<MotionClip> out;
      for (const auto* c : ref) {
        MotionClip s = *c;
        s.rotations = c->rotations.narrow(0, 0, 1).expand_as(c->rotations).clone();
        s.root_translation = c->root_translation.narrow(0, 0, 1).expand_as(c->root_translation).clone();
        out.push_back(s);
      }
      return out;
    };
  };
  const auto t = eval::evaluate_table(o, still);
  INFO(t.markdown);
  REQUIRE(t.rows.size() == 3);
  CHECK_THAT(t.markdown, Contains("FGD (EMAGE)") && Contains("BC (EMAGE)") && Contains("L1div (EMAGE)") &&
                             Contains("AESKConv sha256 "));
  const auto& gt = t.rows[0].metrics;
  const auto& sh = t.rows[1].metrics;
  const auto& st = t.rows[2].metrics;
  CHECK(gt.at("FGD (EMAGE)").mean == Approx(0.0).margin(1e-3));  // the ground truth against itself
  CHECK(sh.at("FGD (EMAGE)").mean == Approx(0.0).margin(1e-3));  // the same motions, other conditions
  CHECK(st.at("FGD (EMAGE)").mean > 100 * (gt.at("FGD (EMAGE)").mean + 1e-3));
  CHECK(gt.at("L1div (EMAGE)").mean > 0.05);
  CHECK(gt.at("L1div (EMAGE)").mean == Approx(sh.at("L1div (EMAGE)").mean));
  CHECK(st.at("L1div (EMAGE)").mean == Approx(0.0).margin(1e-9));
  REQUIRE(gt.count("BC (EMAGE)"));
  CHECK(gt.at("BC (EMAGE)").mean > 0.0);
  CHECK(gt.at("BC (EMAGE)").mean <= 1.0);
  CHECK(st.at("BC (EMAGE)").mean == 0.0);
  // The synthetic world's gestures beat with its speech: against other items' audio, their BC falls.
  CHECK(gt.at("BC (EMAGE)").mean > sh.at("BC (EMAGE)").mean + 0.05);
}
