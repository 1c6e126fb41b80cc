// ude2-data import-official (official/import.h): what it refuses, in one line naming the file and the key, and
// that nothing is left half-written; the tensor-name mapping; MANO's hand PCA from a (made-up) SMPL-X model file.
// The released-layout folder is the fixture scripts/official_fixtures.py wrote (tests/data/official), with its
// broken variants (bad/).
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "evaluators/evaluator_models.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/npy.h"
#include "motion/parts.h"
#include "motion/skeleton.h"
#include "official/import.h"
#include "tokenizers/tokenizer.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

const std::string kFixtures = std::string(UDE2_SOURCE_DIR) + "/tests/data/official";

// A writable copy of the fixture folder (pretrained_models/ and config.yaml) in `dir`.
official::ImportOptions copy_fixtures(const test::TempDir& dir) {
  std::filesystem::copy(fs::join(kFixtures, "pretrained_models"), dir.file("pretrained_models"),
                        std::filesystem::copy_options::recursive);
  std::filesystem::copy_file(fs::join(kFixtures, "config.yaml"), dir.file("config.yaml"));
  official::ImportOptions o;
  o.from = dir.file("pretrained_models");
  o.config = dir.file("config.yaml");
  o.out = dir.file("out");
  return o;
}

void replace_released(const official::ImportOptions& o, const std::string& bad) {
  std::filesystem::copy_file(fs::join(kFixtures, "bad/" + bad), fs::join(o.from, "vqvae/s2m/vqvae_left_best.pth"),
                             std::filesystem::copy_options::overwrite_existing);
}

// The import fails with a message containing `expected`, in one line, and leaves no output behind.
void check_refused(const official::ImportOptions& o, const std::string& expected) {
  const std::string message = test::error_of([&] { official::import_official(o); });
  INFO(message);
  CHECK_THAT(message, Contains(expected));
  CHECK(message.find('\n') == std::string::npos);
  CHECK_FALSE(fs::exists(o.out));
  for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(o.out).parent_path()))
    CHECK(e.path().filename().string().find(".partial-") == std::string::npos);
}

std::string edited_config(const std::string& path, const std::string& from, const std::string& to) {
  std::string text = fs::read_file(path);
  const auto at = text.find(from);
  REQUIRE(at != std::string::npos);
  text.replace(at, from.size(), to);
  return text;
}

}  // namespace

TEST_CASE("import-official refuses a truncated, renamed, mis-shaped or incomplete released file",
          "[official][errors]") {
  test::TempDir dir("official-bad-files");
  auto o = copy_fixtures(dir);
  const std::string left = fs::join(o.from, "vqvae/s2m/vqvae_left_best.pth");
  SECTION("truncated") {
    const auto bytes = fs::read_file(left);
    fs::write_file_atomic(left, bytes.substr(0, bytes.size() / 2));
    check_refused(o, left + ":");
  }
  SECTION("a renamed tensor") {
    replace_released(o, "renamed.pth");
    check_refused(o,
                  left + ": left_vqdecoder.main.0.model.0.weight_renamed: no such tensor in the config's v1 tokenizer");
  }
  SECTION("a wrong shape") {
    replace_released(o, "wrong_shape.pth");
    check_refused(o,
                  left + ": left_quantizer.embedding.weight: shape [23, 16], the config's tokenizer expects [24, 16]");
  }
  SECTION("a missing tensor") {
    replace_released(o, "missing.pth");
    check_refused(o, left + ": left_vqencoder.main.2.model.2.bias: missing (the config's v1 tokenizer has it)");
  }
  SECTION("a renamed tensor of the motion prior") {
    const std::string prior = fs::join(o.from, "perception/motionvae_best.pth");
    std::filesystem::copy_file(fs::join(kFixtures, "bad/prior_renamed.pth"), prior,
                               std::filesystem::copy_options::overwrite_existing);
    check_refused(o, prior + ": encoder.encoder.layers.1.linear_1.bias: no such tensor in the config's motion prior");
  }
  SECTION("a missing file") {
    std::filesystem::remove(left);
    check_refused(o, left + ": no such file (a released checkpoint the config names)");
  }
}

TEST_CASE("import-official refuses a config with a missing, unknown or wrong key", "[official][errors]") {
  test::TempDir dir("official-bad-config");
  auto o = copy_fixtures(dir);
  SECTION("a missing key") {
    fs::write_file_atomic(o.config, edited_config(o.config, "          n_resblk: 3\n", ""));
    check_refused(o, o.config + ": model.vqvae.t2m.body.vqdecoder.n_resblk: missing (model.vqvae.t2m.body.vqdecoder "
                                "has: ");
  }
  SECTION("an unknown key") {
    fs::write_file_atomic(o.config, edited_config(o.config, "          n_resblk: 3\n",
                                                  "          n_resblk: 3\n          n_blocks: 2\n"));
    check_refused(o, "model.vqvae.t2m.body.vqdecoder.n_blocks: unknown key (allowed: ");
  }
  SECTION("a network ude2 does not import") {
    fs::write_file_atomic(o.config, edited_config(o.config, "VQDecoderV2", "VQDecoderV4"));
    check_refused(o, "model.vqvae.t2m.body.vqdecoder.arch_name: 'VQDecoderV4' is not a network ude2 imports");
  }
  SECTION("widths that do not chain") {
    fs::write_file_atomic(o.config, edited_config(o.config, "          n_down: 2\n", "          n_down: 3\n"));
    check_refused(o, "model.vqvae.t2m.body.vqencoder.n_down: 3 with 2 channels");
  }
  SECTION("no checkpoint path") {
    fs::write_file_atomic(o.config,
                          edited_config(o.config, "        body: pretrained_models/vqvae/t2m/vqvae_best.pth\n", ""));
    check_refused(o, "eval.checkpoints.vqvae.t2m.body: missing");
  }
  SECTION("not YAML") {
    fs::write_file_atomic(o.config, "model: [1, 2\n");
    check_refused(o, o.config + ":2:1: not valid YAML");
  }
  SECTION("an existing output") {
    fs::make_directories(o.out);
    const std::string message = test::error_of([&] { official::import_official(o); });
    CHECK_THAT(message, Contains(o.out + ": exists; import-official writes a new directory"));
  }
}

TEST_CASE("ude2-data import-official exits 2 with one line and writes nothing", "[official][errors][cli]") {
  test::TempDir dir("official-cli");
  auto o = copy_fixtures(dir);
  replace_released(o, "wrong_shape.pth");
  const auto r = test::run_command(test::program("ude2-data") + " import-official --from " + o.from + " --config " +
                                   o.config + " --out " + o.out + " 2>&1");
  INFO(r.output);
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("left_quantizer.embedding.weight: shape [23, 16]"));
  CHECK(std::count(r.output.begin(), r.output.end(), '\n') == 1);
  CHECK_FALSE(fs::exists(o.out));
}

TEST_CASE("official tensor names map onto ude2's and back", "[official]") {
  const std::vector<std::tuple<std::string, std::string, std::string, std::string>> cases = {
      {"vqencoder", "main.0.weight", "v2", "encoder.0.weight"},
      {"vqencoder", "main.2.model.0.bias", "v2", "encoder.2.conv1.bias"},
      {"vqencoder", "main.5.model.2.weight", "v1", "encoder.5.conv2.weight"},
      {"vqdecoder", "main.3.model.0.weight", "v1", "decoder.3.conv1.weight"},
      {"vqdecoder", "convs.0.weight", "v2", "decoder.0.weight"},
      {"vqdecoder", "convs_2.down_layer1.2.model.2.bias", "v2", "refiner.down_layer1.2.conv2.bias"},
      {"vqdecoder", "convs_2.up_res_1.model.0.weight", "v2", "refiner.up_res_1.conv1.weight"},
      {"vqdecoder", "transformer.layers.1.self_attn.in_proj_weight", "v3",
       "refiner.transformer.layers.1.self_attn.in_proj_weight"},
      {"vqdecoder", "position_encoding.pe", "v3", "refiner.position_encoding.pe"},
      {"vqdecoder", "s2g_linear.weight", "v3", "refiner.s2g_linear.weight"},
      {"quantizer", "embedding.weight", "v1", "quantizer.codebook"},
  };
  for (const auto& [module, key, decoder, ude2_name] : cases) {
    INFO(module << " " << key);
    CHECK(official::tokenizer_tensor_name(module, key, decoder) == ude2_name);
    std::string back_module;
    CHECK(official::official_tensor_name(ude2_name, decoder, back_module) == key);
    CHECK(back_module == module);
  }
  CHECK(official::tokenizer_tensor_name("vqdecoder", "convs_2.inp_layer.weight", "v3") == "");
  CHECK(official::tokenizer_tensor_name("vqdecoder", "main.0.weight", "v2") == "");
}

TEST_CASE("the hands become finger rotations through MANO's PCA from an SMPL-X model file", "[official][tokenizer]") {
  test::TempDir dir("official-mano");
  auto o = copy_fixtures(dir);
  // A made-up SMPLX_NEUTRAL.npz of the real layout: orthonormal 45 x 45 components (one per row), a mean pose.
  torch::manual_seed(3);
  const auto ql = std::get<0>(torch::linalg::qr(torch::randn({45, 45}, torch::kDouble))).t().contiguous();
  const auto qr = std::get<0>(torch::linalg::qr(torch::randn({45, 45}, torch::kDouble))).t().contiguous();
  const auto ml = torch::randn({45}, torch::kDouble) * 0.1, mr = torch::randn({45}, torch::kDouble) * 0.1;
  o.smplx_model = dir.file("SMPLX_NEUTRAL.npz");
  io::write_npz(o.smplx_model, {{"hands_componentsl", ql},
                                {"hands_componentsr", qr},
                                {"hands_meanl", ml},
                                {"hands_meanr", mr},
                                {"shapedirs", torch::zeros({4, 3})}});
  const auto report = official::import_official(o);
  CHECK(report.hands_as_rotations);
  auto set = tokenizers::TokenizerSet::load(fs::join(o.out, "tokenizers"));
  auto& left = set.at("left_hand", "speech");
  const auto clip = test::random_clip(smplx55(), 16, 5);
  const auto raw = part_features(clip, left.part(), RootMode::global);  // [16, 45] finger axis-angles
  // The official hand features: coefficients c with pose = c @ components[:12] + mean (flat_hand_mean = False).
  const auto expected = (raw.to(torch::kDouble) - ml).matmul(ql.narrow(0, 0, 12).t());
  const auto features = left.features(clip).local;
  CHECK(features.sizes() == torch::IntArrayRef({16, 12}));
  CHECK(torch::allclose(features.to(torch::kDouble), expected, 1e-5, 1e-5));
  // And back: a decoded window writes rotations c @ components[:12] + mean into the clip's fingers.
  const auto out = left.decode(left.encode(clip));
  auto written = clip;
  left.apply(written, out, torch::zeros({4}));
  const auto rotations = part_features(written, left.part(), RootMode::global).to(torch::kDouble);
  CHECK(torch::allclose(rotations, out.to(torch::kDouble).matmul(ql.narrow(0, 0, 12)) + ml, 1e-4, 1e-5));

  SECTION("without the model file the hands stay coefficients, and a clip is refused in one line") {
    test::TempDir plain("official-no-mano");
    auto p = copy_fixtures(plain);
    official::import_official(p);
    auto coefficients = tokenizers::TokenizerSet::load(fs::join(p.out, "tokenizers"));
    const std::string message = test::error_of([&] { coefficients.at("right_hand", "speech").features(clip); });
    CHECK_THAT(message, Contains("part 'right_hand': its features are 12 PCA coefficients without a basis") &&
                            Contains("import-official --smplx-model SMPLX_NEUTRAL.npz"));
  }
  SECTION("a model file without the hand components is refused") {
    io::write_npz(o.smplx_model, {{"hands_componentsl", ql}, {"hands_meanl", ml}});
    o.out = dir.file("out2");
    CHECK_THAT(test::error_of([&] { official::import_official(o); }),
               Contains(o.smplx_model) && Contains("hands_componentsr"));
  }
}

TEST_CASE("the full-size manifest of the released files imports (config_exp1's sizes, random weights)", "[official]") {
  test::TempDir dir("official-manifest");
  official::ImportOptions o;
  o.manifest = fs::join(kFixtures, "full/manifest.json");
  o.config = fs::join(kFixtures, "full/config_exp1.yaml");
  o.out = dir.file("out");
  const auto report = official::import_official(o);
  REQUIRE(report.files.size() == 7);
  int64_t tensors = 0, values = 0;
  for (const auto& f : report.files) {
    tensors += f.tensors;
    values += f.values;
  }
  CHECK(tensors == 729);                    // every tensor of the manifest read and mapped
  CHECK(values > 200'000'000);              // the released sizes: 220M values
  CHECK(report.not_imported.size() == 24);  // 16 causal masks, 2 hand heads' extra rows, 6 unused
  // The motion prior: the released MotionEncoderV1 (6 layers, 512 wide, FF 768) as an evaluator of kind motion_ae.
  const auto prior = evaluators::read_evaluator_meta(resolve_checkpoint(report.prior));
  CHECK(prior.ae.architecture == "official");
  CHECK(prior.ae.d_model == 512);
  CHECK(prior.ae.layers == 6);
  CHECK(prior.ae.ff_dim == 768);
  CHECK(prior.feature_dim == 75);
  auto gen = official::load_imported_generator(fs::join(o.out, "generator"));
  const auto& opt = gen->options();
  CHECK(opt.transformer.d_model == 512);
  CHECK(opt.transformer.heads == 8);
  CHECK(opt.transformer.ff_dim == 2048);
  CHECK(opt.encoder.layers == 8);
  CHECK(opt.encoder.max_length == 128);
  CHECK(opt.encoder.official.ff_dim == 1024);
  CHECK(opt.encoder.official.d_speech == 1024);
  CHECK(opt.encoder.num_speakers == 30);
  CHECK(opt.decoder.base_layers == 6);
  CHECK(opt.decoder.head_layers == 2);
  CHECK(opt.decoder.max_tokens == 1024);
  CHECK(opt.heads.size() == 5);
  CHECK(gen->vocabulary("left_hand", "speech").codebook_size == 512);
  CHECK(gen->vocabulary("torso", "text").codebook_size == 1024);
  SECTION("a manifest whose tensor has another shape is refused like a file") {
    auto text = fs::read_file(o.manifest);
    const std::string from = "\"decoder.base.cond_emb.weight\": \"float32[512, 512]\"";
    REQUIRE(text.find(from) != std::string::npos);
    text.replace(text.find(from), from.size(), "\"decoder.base.cond_emb.weight\": \"float32[512, 256]\"");
    o.manifest = dir.write("bad_manifest.json", text);
    o.out = dir.file("out2");
    CHECK_THAT(test::error_of([&] { official::import_official(o); }),
               Contains("ude2/ude2_best.pth: model.decoder.base.cond_emb.weight: shape [512, 256], the config's "
                        "generator expects [512, 512]"));
  }
}

TEST_CASE("with the pretrained encoders as TorchScript files the import is a generator run ude2-generate loads",
          "[official][cli]") {
  if (!test::have_input(test::run_command("/usr/bin/python3 -c 'import torch'").status == 0,
                        "Python's torch (/usr/bin/python3 with python3-torch)"))
    return;
  test::TempDir dir("official-run");
  auto o = copy_fixtures(dir);
  // Random modules of ude2's encoder contracts at the fixture's widths (config.yaml: d_text 10, d_audio 12,
  // d_speech 14), written by Python as a user's exports would be.
  for (const auto& [kind, width] :
       std::vector<std::pair<std::string, int>>{{"text", 10}, {"music", 12}, {"speech", 14}}) {
    const auto r = test::run_command("/usr/bin/python3 scripts/export_encoders.py random --kind " + kind +
                                     " --output-dim " + std::to_string(width) + " --frame-rate 50 --out " +
                                     dir.file(kind + ".pt"));
    INFO(r.output);
    REQUIRE(r.status == 0);
  }
  SECTION("without them: no run, and one line saying which files are missing") {
    const auto report = official::import_official(o);
    CHECK(report.checkpoint.empty());
    CHECK_THAT(report.no_checkpoint_reason, Contains("--music-encoder, --speech-encoder, --text-encoder"));
  }
  SECTION("with them") {
    o.text_encoder = dir.file("text.pt");
    o.music_encoder = dir.file("music.pt");
    o.speech_encoder = dir.file("speech.pt");
    const auto report = official::import_official(o);
    REQUIRE_FALSE(report.checkpoint.empty());
    CHECK(fs::exists(fs::join(report.checkpoint, "tokenizers/tokenizers.json")));
    // Every option of the imported model, through the trainer's own reader.
    const auto printed = test::run_command(test::program("ude2-train") + " --config " +
                                           fs::join(o.out, "finetune.json") + " --print-config 2>&1");
    INFO(printed.output);
    CHECK(printed.status == 0);
    CHECK_THAT(printed.output, Contains("\"architecture\": \"official_gpt\"") &&
                                   Contains("\"architecture\": \"official\"") && Contains("\"kind\": \"none\"") &&
                                   Contains("\"schedule\": \"official\"") && Contains("\"sas_kernel\": \"cosine\""));
    // The semantic term reads the released prior (32 wide in the fixtures).
    CHECK_THAT(printed.output,
               Contains("\"motion_prior\": \"" + fs::join(o.out, "prior") + "\"") && Contains("\"motion_dim\": 32"));
    const auto wave = torch::sin(torch::arange(16000 * 3, torch::kFloat) * (2 * M_PI * 220 / 16000)) * 0.3;
    io::write_wav(dir.file("speech.wav"), wave, 16000);
    const std::string generate = test::program("ude2-generate") + " --checkpoint " + o.out + " --speech " +
                                 dir.file("speech.wav") + " --speaker 11 --emotion 0 --sampling greedy --seconds 2 ";
    const auto bvh = test::run_command(generate + "--out " + dir.file("s.bvh") + " 2>&1");
    INFO(bvh.output);
    CHECK(bvh.status == 0);
    CHECK(fs::exists(dir.file("s.bvh")));
    CHECK_THAT(bvh.output, Contains("greedy"));
    const auto text = test::run_command(test::program("ude2-generate") + " --checkpoint " + o.out +
                                        " --text 'a person waves' --sampling greedy --out " + dir.file("t.npz") +
                                        " 2>&1");
    INFO(text.output);
    CHECK(text.status == 0);
    // The hand tokenizers were imported without an SMPL-X model file: the hands stay at rest, and one line says why.
    CHECK_THAT(bvh.output, Contains("left at rest: its tokens are 12 MANO PCA coefficients") &&
                               Contains("--smplx-model SMPLX_NEUTRAL.npz"));
    const auto emotion = test::run_command(test::program("ude2-generate") + " --checkpoint " + o.out + " --speech " +
                                           dir.file("speech.wav") + " --emotion 8 --out " + dir.file("e.bvh") +
                                           " 2>&1");
    CHECK(emotion.status == 2);
    CHECK_THAT(emotion.output, Contains("--emotion 8: the generator has 8 emotions"));
    const auto hands = test::run_command(generate + "--out " + dir.file("s.smplx.npz") + " 2>&1");
    CHECK(hands.status == 0);
    CHECK(fs::exists(dir.file("s.smplx.npz")));
  }
}
