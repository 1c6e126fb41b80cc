// The paper's own path, part 2: every real-data pipeline, run. A dataset folder in each real layout is built from
// the real files in ../shared/data:
//   data/amass + data/HumanML3D   the AMASS SMPL-H npz cropped by an index.csv, captions in texts/, HumanML3D's own
//                                 train/val/test lists, Mean/Std
//   data/aistpp                   the AIST++ pickle under AIST++ sequence names of two genres, each paired with a
//                                 music file made from ../shared/data/music (wav/mXX0.wav), crossmodal splits
//   data/beat                     BEAT's speech (../shared/data/beat, cut into 8 s pieces) under four speaker ids of
//                                 the paper (and one it leaves out), each with a BVH in BEAT's skeleton and a
//                                 TextGrid of its script's words
//   data/clip                     CLIP's BPE vocabulary
//   models/                       TorchScript encoders of each modality's contract (scripts/export_encoders.py
//                                 random, run by Debian's python3-torch) standing in for CLIP, MTR and HuBERT
// and the paper configs run on it from nothing, in the working directory of that folder, with `--set` overrides
// that only shrink widths, steps and batches: the tokenizers, the three motion priors, the evaluators, curriculum
// stages 1 -> 2 -> 3 (semantic enhancement on in all three), each domain's table, and Bandai-Namco's paper-mode
// tokenizer with Table 4's whole-clip MPJPE and FID. Nothing here measures quality: a few steps of tiny models.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <cmath>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "data/dataset.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/textgrid.h"

using namespace ude2;
using test::program;
using test::run_command;

namespace {

std::string src(const std::string& path) { return std::string(UDE2_SOURCE_DIR) + "/" + path; }

void link(const std::string& target, const std::string& at) {
  fs::make_directories(fs::parent_dir(at));
  REQUIRE(::symlink(target.c_str(), at.c_str()) == 0);
}

void write(const std::string& path, const std::string& text) {
  fs::make_directories(fs::parent_dir(path));
  std::ofstream(path) << text;
}

// `seconds` of 16 kHz audio from `file` starting at `from` (looped when the file is shorter).
torch::Tensor audio_piece(const std::string& file, double from, double seconds) {
  const auto a = io::decode_audio(file, 16000).samples;
  const int64_t n = static_cast<int64_t>(seconds * 16000), s0 = static_cast<int64_t>(from * 16000) % a.size(0);
  return torch::cat({a, a, a}).narrow(0, s0, n).contiguous();
}

// A caption's HumanML3D tokens ("a/DET person/NOUN ..."), as HumanML3D's texts carry them (the t2m evaluator reads
// the parts of speech).
std::string tagged(const std::string& caption) {
  static const std::map<std::string, std::string> pos = {
      {"a", "DET"},      {"the", "DET"},     {"both", "DET"},   {"person", "NOUN"},  {"man", "NOUN"},
      {"hand", "NOUN"},  {"circle", "NOUN"}, {"arms", "NOUN"},  {"someone", "PRON"}, {"walks", "VERB"},
      {"waves", "VERB"}, {"turns", "VERB"},  {"jumps", "VERB"}, {"raises", "VERB"},  {"forward", "ADV"},
      {"around", "ADV"}, {"up", "ADV"},      {"down", "ADV"},   {"left", "ADJ"},     {"and", "CCONJ"},
      {"in", "ADP"}};
  std::string out, word;
  for (char ch : caption + " ") {
    if (ch != ' ') {
      word += ch;
      continue;
    }
    out += (out.empty() ? "" : " ") + word + "/" + pos.at(word);
    word.clear();
  }
  return out;
}

// The HumanML3D layout over the AMASS sample: 27 crops of 40 frames (20 fps) named as HumanML3D's ids 000000 ..
// 000026, so HumanML3D's own split lists put 5 in test, 2 in val and 20 in train (and their mirrors "M...").
void humanml3d_layout(const std::string& root, const std::string& shared) {
  link(shared + "/amass/amass_sample.npz", root + "/data/amass/Sample/amass_sample.npz");
  std::string index = "source_path,start_frame,end_frame,new_name\n";
  const std::vector<std::string> captions = {"a person walks forward",    "a person waves the left hand",
                                             "a person turns around",     "a person jumps up and down",
                                             "someone walks in a circle", "a man raises both arms"};
  for (int i = 0; i < 27; ++i) {
    const std::string id = fmt::format("{:06d}", i);
    const int start = (i * 3) % 40;
    index += fmt::format("./pose_data/Sample/amass_sample.npy,{},{},{}.npy\n", start, start + 40, id);
    const auto& c = captions[static_cast<size_t>(i) % captions.size()];
    const auto& d = captions[static_cast<size_t>(i + 1) % captions.size()];
    write(root + "/data/HumanML3D/texts/" + id + ".txt",
          c + "#" + tagged(c) + "#0.0#0.0\n" + d + "#" + tagged(d) + "#0.0#0.0\n");
    write(root + "/data/HumanML3D/texts/M" + id + ".txt", c + "#" + tagged(c) + "#0.0#0.0\n");
  }
  write(root + "/data/HumanML3D/index.csv", index);
  for (const char* f : {"train.txt", "val.txt", "test.txt", "all.txt", "Mean.npy", "Std.npy"})
    link(shared + "/humanml3d/" + f, root + "/data/HumanML3D/" + f);
}

// AIST++: sixteen sequences of two genres (10 train, 2 val, 4 test), each a distinct crop of the real pickle (96 of
// its 127 frames at 60 fps from frame 2k, written by Python's pickle as AIST++ ships them), music of each genre's
// piece.
void aistpp_layout(const std::string& root, const std::string& shared) {
  const std::string a = root + "/data/aistpp";
  fs::make_directories(a + "/wav");
  fs::make_directories(a + "/motions");
  const std::string crop = a + "/crop.py";
  write(crop, R"(import pickle, sys
src, out, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
d = pickle.load(open(src, "rb"))
s = 2 * k
crop = {"smpl_poses": d["smpl_poses"][s:s + 96].copy(), "smpl_trans": d["smpl_trans"][s:s + 96].copy()}
if "smpl_scaling" in d: crop["smpl_scaling"] = d["smpl_scaling"]
pickle.dump(crop, open(out, "wb"), protocol=4)
)");
  io::write_wav(a + "/wav/mBR0.wav", audio_piece(shared + "/music/loop_amen_full.flac", 0.0, 4.0), 16000);
  io::write_wav(a + "/wav/mPO0.wav", audio_piece(shared + "/music/hr3-caves.ogg", 20.0, 4.0), 16000);
  std::string train, val, test;
  int crop_index = 0;
  for (int k = 1; k <= 8; ++k)
    for (const std::string g : {"BR", "PO"}) {
      const std::string name = fmt::format("g{}_sBM_cAll_d0{}_m{}0_ch0{}", g, k, g, k);
      const auto r = run_command(fmt::format("/usr/bin/python3 {} {}/aistpp/sample.pkl {}/motions/{}.pkl {}", crop,
                                             shared, a, name, crop_index++));
      INFO(r.output);
      REQUIRE(r.status == 0);
      (k <= 5 ? train : k == 6 ? val : test) += name + "\n";
    }
  write(a + "/splits/crossmodal_train.txt", train);
  write(a + "/splits/crossmodal_val.txt", val);
  write(a + "/splits/crossmodal_test.txt", test);
}

// BEAT: per speaker 2, 4, 6, 8 (and 3, which the paper leaves out) 8 s of real speech, a BVH in BEAT's skeleton at
// 120 fps and a TextGrid of the script's first words. Names are picked so that every speaker has clips in train and
// at least two speakers in test (BEAT has no split lists: ude2 splits by a hash of the name).
void beat_layout(const std::string& root, const std::string& shared) {
  const std::string b = root + "/data/beat";
  fs::make_directories(b);
  const std::vector<std::pair<int, std::string>> speakers = {
      {2, "scott"}, {4, "lawrence"}, {6, "carla"}, {8, "catherine"}, {3, "solomon"}};
  std::string script;
  std::getline(std::ifstream(shared + "/beat/beat_words.txt"), script);
  std::vector<std::string> words;
  for (size_t p = 0, q; p < script.size() && words.size() < 12; p = q + 1) {
    q = script.find(' ', p);
    if (q == std::string::npos) q = script.size();
    if (q > p) words.push_back(script.substr(p, q - p));
  }
  const Skeleton skeleton = test::beat_skeleton();
  SplitOptions split;
  int piece = 0;
  for (const auto& [id, name] : speakers) {
    int train = 0, test = 0, val = 0;
    for (int k = 1; k < 60 && (train < 2 || (test < 1 && id <= 4) || (val < 1 && id == 2)); ++k) {
      const std::string stem = fmt::format("{}_{}_0_{}_{}", id, name, k, k);
      const std::string s = assign_split(stem, split);
      if ((s == "train" && train >= 2) || (s == "test" && (test >= 1 || id > 4)) ||
          (s == "val" && (val >= 1 || id != 2)))
        continue;
      (s == "train" ? train : s == "test" ? test : val) += 1;
      const std::string wav = piece % 2 == 0 ? "2_scott_0_2_2.wav" : "2_scott_0_1_1.wav";
      io::write_wav(b + "/" + stem + ".wav", audio_piece(shared + "/beat/" + wav, 8.0 * (piece / 2), 8.0), 16000);
      io::write_bvh(b + "/" + stem + ".bvh",
                    test::random_clip(skeleton, 960, static_cast<uint64_t>(10 + piece), 120.0, 0.15, 0.002));
      io::TextGrid tg;
      tg.xmax = 8.0;
      io::TextGridTier tier;
      tier.name = "words";
      tier.xmax = 8.0;
      for (size_t w = 0; w < words.size(); ++w)
        tier.intervals.push_back({0.6 * static_cast<double>(w), 0.6 * static_cast<double>(w) + 0.5, words[w]});
      tg.tiers.push_back(tier);
      io::write_textgrid(b + "/" + stem + ".TextGrid", tg);
      ++piece;
    }
  }
}

// The --set overrides that shrink a config of each kind to a few steps of a tiny model (no value of the paper's
// choices: the options items 1-4 of the [paper] config test check stay as the files have them).
std::string steps(int n) {
  return fmt::format(" --set run.threads=1 --set train.max_steps={0} --set train.validate_every={0}"
                     " --set train.checkpoint_every={0} --set train.log_every=1 --set train.schedule.warmup_steps=1",
                     n);
}
const std::string kTokenizer =
    steps(3) +
    " --set model.width=32 --set model.res_blocks=1 --set 'model.refiner_channels=[16,32,64]'"
    " --set model.quantizer.usage_window=3 --set model.quantizer.reinit.every=2 --set data.window.batch_size=8";
const std::string kPrior =
    steps(3) + " --set model.d_model=64 --set model.layers=1 --set model.ff_dim=128 --set model.min_frames=16"
               " --set model.max_frames=64 --set data.batch_size=8";
const std::string kEvaluator = steps(3) + " --set model.d=64 --set model.adapter_hidden=128 --set data.batch_size=8";
const std::string kGenerator =
    steps(2) +
    " --set train.max_epochs=0 --set model.generator.transformer.d_model=64 --set model.generator.transformer.heads=4"
    " --set model.generator.transformer.ff_dim=128 --set model.generator.encoder.layers=1"
    " --set model.generator.decoder.base_layers=1 --set model.generator.decoder.head_layers=1"
    " --set model.encoders.adapter.d=64 --set model.encoders.adapter.hidden=128 --set data.batch_size=4"
    " --set data.samples=1 --set data.max_val_clips=4";
const std::string kTable = " --set run.threads=1 --set eval.repeats=2 --set eval.sample_repeats=2"
                           " --set eval.diversity_pairs=4 --set eval.mm_conditions=2 --set eval.mm_samples=2"
                           " --set eval.mm_pairs=1";

}  // namespace

TEST_CASE("[paper] every real pipeline runs the paper configs from nothing on the real samples", "[paper]") {
  const std::string shared = test::shared_data();
  if (!ude2::test::have_input(!shared.empty(), "../shared/data")) return;
  if (!ude2::test::have_input(run_command("/usr/bin/python3 -c 'import torch, numpy'").status == 0,
                              "Python's torch (/usr/bin/python3 with python3-torch)"))
    return;
  test::TempDir dir("paper-pipeline");
  const std::string root = dir.path();
  humanml3d_layout(root, shared);
  aistpp_layout(root, shared);
  beat_layout(root, shared);
  link(shared + "/clip/bpe_simple_vocab_16e6.txt.gz", root + "/data/clip/bpe_simple_vocab_16e6.txt.gz");
  for (const auto& [kind, file, dim, rate] :
       {std::tuple<const char*, const char*, int, double>{"text", "clip_text.pt", 512, 50.0},
        {"music", "music.pt", 768, 75.0},
        {"speech", "hubert.pt", 1024, 50.0}}) {
    const auto r =
        run_command(fmt::format("/usr/bin/python3 scripts/export_encoders.py random --kind {} --out '{}/models/{}' "
                                "--output-dim {} --frame-rate {}",
                                kind, root, file, dim, rate));
    INFO(r.output);
    REQUIRE(r.status == 0);
  }

  // Every step runs in the dataset folder, as a user of the paper configs would.
  auto run = [&](const std::string& what, const std::string& command) {
    const auto r = run_command("cd '" + root + "' && " + command);
    INFO(what << ":\n" << command << "\n" << r.output);
    REQUIRE(r.status == 0);
    return r.output;
  };
  auto train = [&](const std::string& config, const std::string& sets) {
    return run(config, program("ude2-train") + " --config " + src(config) + " --skip-needs" + sets);
  };

  // Tokenizers (world frame, uniform codebook start), on each dataset's own skeleton.
  train("configs/humanml3d/tokenizers/torso_text.json", kTokenizer);
  train("configs/aistpp/tokenizers/torso_music.json", kTokenizer);
  for (const char* part : {"torso", "left_hand", "right_hand"})
    train(std::string("configs/beat/tokenizers/") + part + "_speech.json", kTokenizer);
  // The hand tokenizers read BEAT's finger joints from its BVH (18 per hand, 12 PCA components).
  const Json hand = Json::parse(
      fs::read_file(root + "/runs/beat/tokenizers/left_hand_speech/checkpoints/step-00000003/tokenizer.json"));
  CHECK(hand.at("part").at("joints").size() == 18);

  // The semantic priors, one per dataset and skeleton, and the evaluators.
  train("configs/humanml3d/evaluators/motion_ae.json", kPrior);
  // AIST++'s motion AE comes through its MDSC evaluator's needs, as a user runs it (no --skip-needs): tiny
  // configs that extend the paper's, so that what a need trains is as small as the rest.
  write(root + "/tiny/aistpp_motion_ae.json",
        R"({"extends": ")" + src("configs/aistpp/evaluators/motion_ae.json") +
            R"(", "run": {"threads": 1}, "train": {"max_steps": 3, "validate_every": 3, "checkpoint_every": 3,
        "log_every": 1, "schedule": {"warmup_steps": 1}}, "model": {"d_model": 64, "layers": 1, "ff_dim": 128,
        "min_frames": 16, "max_frames": 64}, "data": {"batch_size": 8, "windows_per_clip": 1}})");
  write(root + "/tiny/aistpp_mdsc.json",
        R"({"extends": ")" + src("configs/aistpp/evaluators/mdsc.json") +
            R"(", "needs": ["tiny/aistpp_motion_ae.json"], "run": {"threads": 1}, "train": {"max_steps": 3,
        "validate_every": 3, "checkpoint_every": 3, "log_every": 1, "schedule": {"warmup_steps": 1}},
        "model": {"d": 64, "adapter_hidden": 128}, "data": {"batch_size": 8, "windows_per_clip": 1}})");
  const auto chain =
      run("the MDSC evaluator through its needs", program("ude2-train") + " --config tiny/aistpp_mdsc.json");
  CHECK_THAT(chain, Catch::Contains("training tiny/aistpp_motion_ae.json"));
  CHECK(fs::exists(root + "/runs/aistpp/evaluators/motion_ae/checkpoints/step-00000003/state.json"));
  CHECK(fs::exists(root + "/runs/aistpp/evaluators/mdsc/checkpoints/step-00000003/state.json"));
  train("configs/beat/evaluators/motion_ae.json", kPrior + " --set data.windows_per_clip=1");
  train("configs/humanml3d/evaluators/text_motion.json", kEvaluator);
  train("configs/beat/evaluators/speaker_id.json", kEvaluator + " --set data.windows_per_clip=1");

  // The curriculum: each stage starts from the previous one, semantic enhancement on in all three (each domain's
  // e_m from its own prior).
  const std::vector<std::pair<std::string, std::vector<std::string>>> stages = {
      {"configs/generator/paper/stage1_humanml3d.json", {"text"}},
      {"configs/generator/paper/stage2_aistpp.json", {"text", "music"}},
      {"configs/generator/paper/stage3_beat.json", {"text", "music", "speech"}}};
  for (const auto& [config, domains] : stages) {
    const auto out = train(config, kGenerator + " --log-level info");
    for (const auto& d : domains) {
      CHECK_THAT(out, Catch::Contains("generator " + d + ": motion prior runs/"));
    }
    CHECK_THAT(out, Catch::Contains(": semantic "));  // the semantic enhancement term is in the loss
  }
  CHECK(fs::exists(root + "/runs/paper/stage3_beat/checkpoints/step-00000002/tokenizers/tokenizers.json"));

  // The three tables.
  // With the field's HumanML3D evaluator beside ude2's (ours, off in the paper config): the fixtures' small
  // released-layout evaluator, imported as a user imports the released one.
  const std::string t2m = src("tests/data/t2m_evaluator");
  run("t2m evaluator import", program("ude2-data") + " import-t2m-evaluator --checkpoint " + t2m +
                                  "/finest.tar --glove " + t2m + "/glove --mean " + t2m + "/mean.npy --std " + t2m +
                                  "/std.npy --target " + shared + "/humanml3d/new_joints/012314.npy --out " + root +
                                  "/t2m_evaluator");
  const auto text = run("text table", program("ude2-eval") + " --config " + src("configs/humanml3d/eval/text.json") +
                                          " --skip-needs" + kTable +
                                          " --set eval.batch=4 --set eval.t2m_evaluator=" + root + "/t2m_evaluator");
  CHECK_THAT(text, Catch::Contains("R-Top3") && Catch::Contains("| Ours |") && Catch::Contains("R-Top1 (T2M)") &&
                       Catch::Contains("FID (T2M)") && Catch::Contains("MM-Dist (T2M)") &&
                       Catch::Contains("finest.tar sha256"));
  // With AIST++'s standard FID_k and FID_g beside the paper's columns (ours, off in the paper config).
  const auto music = run("music table", program("ude2-eval") + " --config " + src("configs/aistpp/eval/music.json") +
                                            " --skip-needs" + kTable +
                                            " --set eval.segment_seconds=1.0 --set eval.bailando_metrics=true");
  CHECK_THAT(music, Catch::Contains("BAS") && Catch::Contains("MDSC-Acc") && Catch::Contains("| Ours |") &&
                        Catch::Contains("FID_k") && Catch::Contains("Div_g") &&
                        Catch::Contains("bailando kinetic and geometric features"));
  const auto speech = run("speech table", program("ude2-eval") + " --config " + src("configs/beat/eval/speech.json") +
                                              " --skip-needs" + kTable + " --set eval.segment_seconds=2.0");
  CHECK_THAT(speech, Catch::Contains("ID-Acc") && Catch::Contains("| Ours |"));
  // Numbers that can fail: the ground truth against itself (FID on the full sets, the paper's protocol) is 0 up to
  // rounding; shuffled conditions pair the same motions, so their FID and Diversity are the ground truth's; the
  // semantic columns are fractions.
  for (const auto& [domain, semantic] :
       {std::pair<std::string, std::string>{"text", "R-Top3"}, {"music", "MDSC-Acc"}, {"speech", "ID-Acc"}}) {
    const Json t = Json::parse(fs::read_file(root + "/runs/paper/eval/" + domain + "/table_" + domain + ".json"));
    std::map<std::string, Json> rows;
    for (const auto& r : t.at("rows")) rows[r.at("name").get<std::string>()] = r.at("metrics");
    INFO(domain << ": " << t.dump());
    REQUIRE(rows.count("GT"));
    REQUIRE(rows.count("Shuffled conditions"));
    const double gt_fid = rows["GT"].at("FID").at("mean").get<double>();
    CHECK(std::abs(gt_fid) < 1e-3);
    CHECK(rows["Shuffled conditions"].at("FID").at("mean").get<double>() == Approx(gt_fid).margin(1e-9));
    CHECK(rows["Shuffled conditions"].at("Diversity").at("mean").get<double>() ==
          Approx(rows["GT"].at("Diversity").at("mean").get<double>()));
    if (domain == "text") {  // the t2m evaluator's: the ground truth against itself is 0, shuffled the GT's
      CHECK(std::abs(rows["GT"].at("FID (T2M)").at("mean").get<double>()) < 1e-3);
      CHECK(rows["Ours"].contains("MModality (T2M)"));  // generator rows only
      CHECK_FALSE(rows["GT"].contains("MModality (T2M)"));
      CHECK(rows["Shuffled conditions"].at("Diversity (T2M)").at("mean").get<double>() ==
            Approx(rows["GT"].at("Diversity (T2M)").at("mean").get<double>()));
      for (const char* name : {"GT", "Tokenizer", "Ours"})
        WARN("Table 1 with the t2m evaluator on the HumanML3D layout, "
             << name << ": R-Top1 (T2M) " << rows[name].at("R-Top1 (T2M)").at("mean").get<double>() << ", FID (T2M) "
             << rows[name].at("FID (T2M)").at("mean").get<double>() << ", MM-Dist (T2M) "
             << rows[name].at("MM-Dist (T2M)").at("mean").get<double>());
    }
    if (domain == "music") {  // Bailando's: the ground truth against itself is 0; shuffled pairs the same motions
      CHECK(std::abs(rows["GT"].at("FID_k").at("mean").get<double>()) < 1e-3);
      CHECK(std::abs(rows["GT"].at("FID_g").at("mean").get<double>()) < 1e-3);
      CHECK(rows["Shuffled conditions"].at("Div_k").at("mean").get<double>() ==
            Approx(rows["GT"].at("Div_k").at("mean").get<double>()));
      CHECK(rows["Ours"].at("FID_k").at("mean").get<double>() > 0);
      for (const char* name : {"GT", "Tokenizer", "Ours"})
        WARN("Table 2 with Bailando's metrics on the AIST++ sample, "
             << name << ": FID_k " << rows[name].at("FID_k").at("mean").get<double>() << ", FID_g "
             << rows[name].at("FID_g").at("mean").get<double>() << ", Div_k "
             << rows[name].at("Div_k").at("mean").get<double>() << ", Div_g "
             << rows[name].at("Div_g").at("mean").get<double>());
    }
    for (const auto& [name, m] : rows) {
      const double v = m.at(semantic).at("mean").get<double>();
      CHECK((v >= 0 && v <= 1));
      CHECK(std::isfinite(m.at("FID").at("mean").get<double>()));
    }
    CHECK(rows["Ours"].at("FID").at("mean").get<double>() > gt_fid);  // generated motion is not the ground truth
  }

  // Bandai-Namco's paper-mode tokenizer and Table 4's columns (whole-clip MPJPE, FID in a motion AE's space).
  const std::string bandai_sets = " --set 'data.datasets=[{\"kind\": \"bandai\", \"root\": \"" + shared +
                                  "/bandai-namco-2\", \"max_clips\": 12, \"split\": {\"val_fraction\": 0.2, "
                                  "\"test_fraction\": 0.3, \"seed\": 1}}]'";
  train("configs/bandai/tokenizers/torso_text_paper.json", kTokenizer + bandai_sets);
  train("configs/bandai/evaluators/motion_ae.json", kPrior + bandai_sets + " --set run.out_dir=runs/bandai/motion_ae");
  const auto table4 =
      run("Table 4 row", program("ude2-eval") +
                             " tokenizer --checkpoint runs/bandai/tokenizers/torso_text_paper"
                             " --which best --split test --motion-ae runs/bandai/motion_ae --json t4.json");
  CHECK_THAT(table4, Catch::Contains("whole-clip MPJPE (m)") && Catch::Contains("| FID |"));
  // What ran, for a reader of the CI log (the figures of a few steps of tiny models mean nothing).
  const std::string record = std::string(UDE2_BIN_DIR) + "/../test-tmp/paper-pipeline-tables.md";
  fs::write_file_atomic(record, "# Text\n" + text + "\n# Music\n" + music + "\n# Speech\n" + speech +
                                    "\n# Table 4 row\n" + table4);
  WARN("the tables of the tiny pipeline are in " << record);
  const Json t4 = Json::parse(fs::read_file(root + "/t4.json"));
  CHECK(t4.at("fid").get<double>() >= 0);
  CHECK(t4.at("whole_clip_mpjpe").get<double>() > 0);
  // Three steps of a tiny tokenizer: an error of a body's scale, not of a wrong unit (cm) or a broken decoder.
  CHECK(t4.at("mpjpe").get<double>() > 0);
  CHECK(t4.at("mpjpe").get<double>() < 1.5);
  CHECK(t4.at("mpjpe_l1").get<double>() < t4.at("mpjpe").get<double>());  // |d|_1 / 3 <= |d|_2 per joint
}
